"""Configuration: static structure apart from vmappable hyperparameters.

* ``SessionConfig`` is static (hashable, a compile-time constant): method, network widths,
  history length, B, T, K, capacity, update counts. Changing it recompiles.
* ``HyperParams`` is a pytree of scalars: threshold factors, W, beta, learning rates,
  the HG-DAgger human model. ``vmap`` over it runs a grid in one compile.

``validate`` raises a ``ValueError`` naming the field, the value and what is allowed, before
anything is compiled.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional, Tuple

import jax
import jax.numpy as jnp
from flax import struct

from rnd_dagger_jax import spaces

METHODS = ("bc", "dagger", "lazy_dagger", "ensemble_dagger", "hg_dagger", "rnd_dagger")
# SessionConfig.method = ANY compiles one session for every method: the method becomes the
# vmappable ``HyperParams.method`` (an index into METHODS), so a methods x seeds batch shares
# one compile and one sequence of env steps.
ANY = "any"
TASK_METRICS = ("success", "return")
ZERO_FACTORS = ("off", "literal")  # thresholds.compute: a factor of 0 turns its criterion off, or gives 0
THRESHOLD_ROWS = ("heldout", "train")  # thresholds: mean over D's held-out slice, or its training rows


@dataclasses.dataclass(frozen=True)
class SessionConfig:
    """Static configuration of one active-imitation session (one env; one method, or ANY)."""

    method: str  # one of METHODS, or ANY (the method is then HyperParams.method)
    action_space: spaces.ActionSpace
    n_envs: int = 16  # B: parallel envs per seed during collection
    samples_per_iteration: int = 1000  # T: expert-labelled samples added per iteration
    n_iterations: int = 5  # K
    initial_steps: int = 100  # expert-driven steps of the initial dataset
    initial_envs: Optional[int] = None  # envs driven by the expert for D0 (None: n_envs)
    capacity: Optional[int] = None  # None: N0 + K * T
    chunk_steps: int = 16  # env steps per inner lax.scan of the collection loop
    # ``unroll`` of the collection's chunk scan and the evaluation's scan (``lax.scan``): the
    # same frames in fewer loop trips (a GPU pays a launch latency a trip), each step's code
    # inlined that many times more (compile time; MJX's step is most of HalfCheetah's)
    scan_unroll: int = 1
    max_steps_per_iteration: Optional[int] = None  # None: 100 * ceil(T / B); a safety stop
    # Episodes side by side (``Rollout.collect_episodes``): 0, the B envs' loop above; E > 0
    # (B must be 1): a round's episodes run one after another as the protocol counts them
    # (quota and step cap in that order), computed E fresh episodes at a time, each at most
    # ``episode_limit`` frames (the env's time limit). The same rounds for every E; E trades
    # memory for fewer sequential steps (an accelerator's width).
    wave_width: int = 0
    episode_limit: Optional[int] = None
    # Where a round's evaluation runs: apart (False: its own loop of env steps after the
    # fit), or in the next round's collection (True: the same policy drives both, so each
    # fit's evaluation steps its envs in the collection loop that follows it, one batch, one
    # env step in the program instead of two; ``init`` runs round 1's collection with
    # iteration 0's evaluation). The same sessions either way (up to float rounding of the
    # batched env step); the state carries the collected round until ``iterate`` fits it.
    eval_in_collection: bool = False
    policy_hidden: Tuple[int, ...] = (256, 256)
    ensemble_size: int = 5  # N, used by ensemble_dagger only (others train one policy)
    bc_updates: int = 1000  # gradient steps of each fit (one fit per iteration)
    bc_updates_initial: Optional[int] = None  # steps of the first fit, on D0 (None: bc_updates)
    bc_batch_size: int = 256
    bc_from_scratch: bool = True  # retrain BC from a fresh init each iteration, or continue
    rnd_hidden: int = 32
    rnd_layers: int = 0
    rnd_out: int = 64
    history_length: int = 0  # past observations stacked into the RND input
    rnd_updates: int = 1000
    rnd_updates_initial: Optional[int] = None  # steps of the first RND fit (None: rnd_updates)
    rnd_batch_size: int = 256
    n_eval_episodes: int = 32
    eval_steps: int = 200  # longest evaluation episode (steps)
    task_metric: str = "success"  # "success" rate or undiscounted "return"
    obs_size: Optional[int] = None  # None: taken from the env; else checked against it
    # Goal-conditioned BC (GCBC): where the goal sits in the observation and where the
    # achieved position (same units) sits, as (start, stop); set both to allow hindsight
    # relabelling, whose probability is HyperParams.hindsight_prob (0: plain GCBC).
    goal_slice: Optional[Tuple[int, int]] = None
    achieved_slice: Optional[Tuple[int, int]] = None
    # Under ANY: the methods its lanes run (None: any of METHODS). What none of them reads is
    # not computed: without RND-DAgger, no RND predictor is trained and no window stored.
    any_methods: Optional[Tuple[str, ...]] = None
    # Under ANY: each lane computes only what its own method reads, under ``lax.cond`` on
    # HyperParams.method: the RND predictor's fit and measure for RND-DAgger's lanes, all N
    # policies for Ensemble-DAgger's; the other lanes train and run member 0 alone (their
    # other members stay at their init, so their doubt is 0), and a lane whose method does
    # not collect (BC) skips the round's refit it would discard. A real branch where lanes run
    # one after another (``lax.map``: the benchmark's ``--method-axis map``, its CPU
    # default); under ``vmap`` both branches would run, so it stays off there.
    method_branches: bool = False
    # The threshold rule's two open readings (rnd_dagger_jax/thresholds.py).
    zero_factor: str = "off"
    threshold_rows: str = "heldout"
    # RND's input (rnd.InputSpec, rnd.features): the std floor of its standardisation
    # ("absolute": 1e-3 alone; "relative": also rnd_std_floor_ratio x the median std), the
    # feature groups it sees ((start, stop, bins) triples, weighted equally; None: the
    # whole observation) and the goal-relative position (goal_slice - achieved_slice).
    rnd_std_floor: str = "relative"
    rnd_std_floor_ratio: float = 0.1
    rnd_groups: Optional[Tuple[Tuple[int, int, int], ...]] = None
    rnd_goal_relative: bool = False

    @property
    def n_members(self) -> int:
        return self.ensemble_size if self.method in ("ensemble_dagger", ANY) else 1

    @property
    def initial_size(self) -> int:
        """N0 = initial_envs x initial_steps."""
        return (self.initial_envs or self.n_envs) * self.initial_steps

    @property
    def buffer_capacity(self) -> int:
        if self.capacity is not None:
            return self.capacity
        return self.initial_size + self.collected_per_session

    @property
    def collected_per_session(self) -> int:
        return 0 if self.method == "bc" else self.n_iterations * self.samples_per_iteration

    @property
    def step_cap(self) -> int:
        if self.max_steps_per_iteration is not None:
            return self.max_steps_per_iteration
        return 100 * math.ceil(self.samples_per_iteration / self.n_envs)


@struct.dataclass
class HyperParams:
    """Vmappable hyperparameters (every leaf a scalar array). Defaults: Table 4, RaceCar."""

    lambda_factor: jax.Array = 2.0  # RND-DAgger: lambda = factor x mean RND error on D
    min_expert_time: jax.Array = 0  # W, for every gated method (Table 3 adds it to baselines)
    beta0: jax.Array = 0.5  # DAgger: expert drives a frame with probability beta0^(i-1)
    lazy_beta_h_factor: jax.Array = 1.5  # Lazy-DAgger: beta_H = factor x mean discrepancy
    lazy_divider: jax.Array = 2.0  # Lazy-DAgger: beta_R = beta_H / divider
    ensemble_chi_factor: jax.Array = 1.5  # Ensemble-DAgger doubt threshold factor
    ensemble_tau_factor: jax.Array = 1.5  # Ensemble-DAgger discrepancy threshold factor
    hg_risk_threshold: jax.Array = 1.0  # simulated human: risk level that alarms it
    hg_reaction_delay: jax.Array = 3  # frames of continuous risk before the human acts
    bc_lr: jax.Array = 1e-3
    rnd_lr: jax.Array = 1e-3
    method: jax.Array = -1  # index into METHODS, read only by SessionConfig.method = ANY
    hindsight_prob: jax.Array = 0.0  # GCBC: probability of a hindsight goal per BC sample
    hg_trend_horizon: jax.Array = 0  # simulated human: frames it extrapolates the risk trend over
    hg_lost_risk: jax.Array = float("inf")  # simulated human gives up above this risk (inf: never)

    @staticmethod
    def create(**kw) -> "HyperParams":
        """Build with explicit dtypes (int32 counts, float32 values): no weak types. A
        non-integer value of a count (``min_expert_time=2.7``) is refused, not truncated."""
        ints = set(INT_FIELDS)
        base = dataclasses.asdict(HyperParams())
        unknown = set(kw) - set(base)
        if unknown:
            raise ValueError(
                f"HyperParams: unknown field(s) {sorted(unknown)}; allowed: {sorted(base)}"
            )
        base.update(kw)
        if isinstance(base["method"], str):
            if base["method"] not in METHODS:
                raise ValueError(
                    f"HyperParams.method = {base['method']!r} is not a known method; allowed: "
                    + ", ".join(METHODS))
            base["method"] = METHODS.index(base["method"])
        for k in ints:
            _check_integral(k, base[k])
        return HyperParams(
            **{k: jnp.asarray(v, jnp.int32 if k in ints else jnp.float32) for k, v in base.items()}
        )


INT_FIELDS = ("min_expert_time", "hg_reaction_delay", "method", "hg_trend_horizon")


def _check_integral(name: str, v) -> None:
    """Refuse a non-integer value of an integer field (it would be truncated silently)."""
    import numpy as np
    if isinstance(v, jax.core.Tracer):
        return
    a = np.asarray(v)
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise ValueError(f"HyperParams.{name} = {v!r} is invalid; allowed: an int")
    if np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a) & (a == np.round(a))):
        raise ValueError(f"HyperParams.{name} = {a.tolist()!r} is invalid; allowed: an int "
                         "(a non-integer value would be truncated)")


def strong(hp: HyperParams) -> HyperParams:
    """``hp`` with every leaf cast to its field's dtype (int32 counts, float32 values):
    strong types, so that a compiled session is not traced again for a Python scalar."""
    return hp.replace(**{f.name: jnp.asarray(getattr(hp, f.name),
                                             jnp.int32 if f.name in INT_FIELDS else jnp.float32)
                         for f in dataclasses.fields(hp)})


def _positive_int(cfg: SessionConfig, name: str, allow_zero: bool = False) -> None:
    v = getattr(cfg, name)
    ok = isinstance(v, int) and not isinstance(v, bool) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        rule = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"SessionConfig.{name} = {v!r} is invalid; allowed: an int {rule}")


def validate_config(cfg: SessionConfig) -> None:
    if cfg.method not in METHODS + (ANY,):
        raise ValueError(
            f"SessionConfig.method = {cfg.method!r} is not a known method; allowed: "
            + ", ".join(METHODS + (ANY,))
        )
    if cfg.any_methods is not None:
        if cfg.method != ANY:
            raise ValueError(f"SessionConfig.any_methods = {cfg.any_methods!r} is invalid for method "
                             f"{cfg.method!r}; allowed: None (any_methods is for method = 'any')")
        bad = [m for m in cfg.any_methods if m not in METHODS]
        if not cfg.any_methods or bad or len(set(cfg.any_methods)) != len(cfg.any_methods):
            raise ValueError(f"SessionConfig.any_methods = {cfg.any_methods!r} is invalid; allowed: None "
                             "or a non-empty tuple of distinct names from " + ", ".join(METHODS))
    if not isinstance(cfg.eval_in_collection, bool):
        raise ValueError(f"SessionConfig.eval_in_collection = {cfg.eval_in_collection!r} is invalid; "
                         "allowed: True or False")
    if not isinstance(cfg.method_branches, bool) or (cfg.method_branches and cfg.method != ANY):
        raise ValueError(f"SessionConfig.method_branches = {cfg.method_branches!r} is invalid for method "
                         f"{cfg.method!r}; allowed: True or False under method = 'any', else False")
    spaces.validate_space(cfg.action_space)
    for name in (
        "n_envs", "samples_per_iteration", "n_iterations", "initial_steps", "chunk_steps",
        "scan_unroll", "ensemble_size", "bc_updates", "bc_batch_size", "rnd_hidden", "rnd_out",
        "rnd_updates", "rnd_batch_size", "n_eval_episodes", "eval_steps",
    ):
        _positive_int(cfg, name)
    for name in ("bc_updates_initial", "rnd_updates_initial"):
        v = getattr(cfg, name)
        if v is not None and not (isinstance(v, int) and not isinstance(v, bool) and v > 0):
            raise ValueError(f"SessionConfig.{name} = {v!r} is invalid; allowed: None or an int > 0")
    for name in ("rnd_layers", "history_length"):
        _positive_int(cfg, name, allow_zero=True)
    if not cfg.policy_hidden or any(
        not isinstance(w, int) or w <= 0 for w in cfg.policy_hidden
    ):
        raise ValueError(
            f"SessionConfig.policy_hidden = {cfg.policy_hidden!r} is invalid; allowed: "
            "a non-empty tuple of positive ints"
        )
    for name, allowed in (("zero_factor", ZERO_FACTORS), ("threshold_rows", THRESHOLD_ROWS)):
        if getattr(cfg, name) not in allowed:
            raise ValueError(f"SessionConfig.{name} = {getattr(cfg, name)!r} is invalid; allowed: "
                             + ", ".join(allowed))
    if cfg.task_metric not in TASK_METRICS:
        raise ValueError(
            f"SessionConfig.task_metric = {cfg.task_metric!r} is invalid; allowed: "
            + ", ".join(TASK_METRICS)
        )
    slices = (cfg.goal_slice, cfg.achieved_slice)
    if (slices[0] is None) != (slices[1] is None):
        raise ValueError(
            "SessionConfig.goal_slice and achieved_slice must be given together; got "
            f"goal_slice = {cfg.goal_slice!r}, achieved_slice = {cfg.achieved_slice!r}")
    if slices[0] is not None:
        for name, sl in (("goal_slice", slices[0]), ("achieved_slice", slices[1])):
            if (not isinstance(sl, tuple) or len(sl) != 2 or not all(isinstance(i, int) for i in sl)
                    or not 0 <= sl[0] < sl[1]):
                raise ValueError(f"SessionConfig.{name} = {sl!r} is invalid; allowed: (start, stop) "
                                 "ints with 0 <= start < stop")
        if slices[0][1] - slices[0][0] != slices[1][1] - slices[1][0]:
            raise ValueError(
                f"SessionConfig.goal_slice = {slices[0]!r} and achieved_slice = {slices[1]!r} "
                "must have the same length")
    if cfg.initial_envs is not None:
        _positive_int(cfg, "initial_envs")
    if cfg.max_steps_per_iteration is not None:
        _positive_int(cfg, "max_steps_per_iteration")
    _positive_int(cfg, "wave_width", allow_zero=True)
    if cfg.wave_width:
        if cfg.n_envs != 1:
            raise ValueError(f"SessionConfig.n_envs = {cfg.n_envs!r} is invalid with wave_width = "
                             f"{cfg.wave_width}; allowed: 1 (episodes run one after another)")
        if not (isinstance(cfg.episode_limit, int) and not isinstance(cfg.episode_limit, bool)
                and cfg.episode_limit > 0):
            raise ValueError(f"SessionConfig.episode_limit = {cfg.episode_limit!r} is invalid with "
                             f"wave_width = {cfg.wave_width}; allowed: an int > 0 (the env's time limit)")
    need = cfg.initial_size + cfg.collected_per_session
    if cfg.capacity is not None and (not isinstance(cfg.capacity, int) or cfg.capacity < need):
        raise ValueError(
            f"SessionConfig.capacity = {cfg.capacity!r} is too small; allowed: an int >= "
            f"initial dataset + K x T = {cfg.initial_size} + {cfg.n_iterations} x "
            f"{cfg.samples_per_iteration} = {need}"
        )


_FACTORS = (
    "hindsight_prob", "lambda_factor", "lazy_beta_h_factor", "ensemble_chi_factor", "ensemble_tau_factor",
    "hg_risk_threshold", "bc_lr", "rnd_lr",
)


# A method whose every trigger is turned off (a factor of 0 under zero_factor = "off")
# would never hand the expert control and collect nothing: an error, not a silent run.
_TRIGGERS = {
    "rnd_dagger": ("lambda_factor",),
    "lazy_dagger": ("lazy_beta_h_factor",),
    "ensemble_dagger": ("ensemble_chi_factor", "ensemble_tau_factor"),
}


def validate_triggers(hp: HyperParams, method: str, zero_factor: str = "off") -> None:
    """Under ``zero_factor = "off"``, refuse lanes of a gated method whose triggers are all
    0 (for ``method = ANY``: the lanes whose ``hp.method`` is that method)."""
    import numpy as np
    if zero_factor != "off":
        return
    leaves = [getattr(hp, f) for fs in _TRIGGERS.values() for f in fs] + [hp.method]
    if any(isinstance(v, jax.core.Tracer) for v in leaves):
        return
    shape = np.broadcast_shapes(*(np.shape(np.asarray(v)) for v in leaves))
    lane_method = np.broadcast_to(np.asarray(hp.method), shape)
    for name, fields in _TRIGGERS.items():
        if method == ANY:
            lanes = lane_method == METHODS.index(name)
        else:
            lanes = np.full(shape, method == name)
        off = lanes.copy()
        for f in fields:
            off &= np.broadcast_to(np.asarray(getattr(hp, f)), shape) == 0
        if np.any(off):
            got = ", ".join(f"HyperParams.{f} = 0" for f in fields)
            raise ValueError(
                f"{got} turns every trigger of {name!r} off under SessionConfig.zero_factor = "
                f"'off' (it would never hand the expert control); allowed: a factor > 0 for "
                f"{' or '.join(fields)}, or zero_factor = 'literal' (threshold 0)")


def validate_hyperparams(hp: HyperParams, any_method: bool = False,
                         any_methods: Optional[Tuple[str, ...]] = None) -> None:
    """Check concrete hyperparameters (a grid: every point). Traced values are skipped.
    ``any_method``: for SessionConfig.method = ANY, whose lanes run ``any_methods``
    (None: any method)."""
    import numpy as np

    def values(name):
        v = getattr(hp, name)
        if isinstance(v, jax.core.Tracer):
            return None
        return np.asarray(v)

    for name in _FACTORS:
        v = values(name)
        if v is not None and (not np.all(np.isfinite(v)) or np.any(v < 0)):
            raise ValueError(
                f"HyperParams.{name} = {v.tolist()!r} is invalid; allowed: finite values >= 0"
            )
    for name in ("bc_lr", "rnd_lr"):
        v = values(name)
        if v is not None and np.any(v <= 0):
            raise ValueError(f"HyperParams.{name} = {v.tolist()!r} is invalid; allowed: > 0")
    v = values("lazy_divider")
    if v is not None and (not np.all(np.isfinite(v)) or np.any(v < 1)):
        raise ValueError(
            f"HyperParams.lazy_divider = {v.tolist()!r} is invalid; allowed: finite values "
            ">= 1 (beta_R = beta_H / divider must not exceed beta_H)"
        )
    v = values("hindsight_prob")
    if v is not None and np.any(v > 1):
        raise ValueError(f"HyperParams.hindsight_prob = {v.tolist()!r} is invalid; allowed: 0 <= p <= 1")
    v = values("beta0")
    if v is not None and (not np.all(np.isfinite(v)) or np.any(v < 0) or np.any(v > 1)):
        raise ValueError(f"HyperParams.beta0 = {v.tolist()!r} is invalid; allowed: 0 <= beta0 <= 1")
    v = values("method")
    if any_method and v is not None and (np.any(v < 0) or np.any(v >= len(METHODS))):
        raise ValueError(
            f"HyperParams.method = {v.tolist()!r} is invalid for SessionConfig.method = 'any'; "
            f"allowed: indices 0..{len(METHODS) - 1} of " + ", ".join(METHODS))
    if any_method and v is not None and any_methods is not None:
        allowed = sorted(METHODS.index(m) for m in any_methods)
        if not np.all(np.isin(v, allowed)):
            raise ValueError(
                f"HyperParams.method = {v.tolist()!r} is invalid for SessionConfig.any_methods = "
                f"{tuple(any_methods)!r}; allowed: indices {allowed} of " + ", ".join(METHODS))
    for name in INT_FIELDS:
        _check_integral(name, getattr(hp, name))
    for name in ("min_expert_time", "hg_reaction_delay", "hg_trend_horizon"):
        v = values(name)
        if v is not None and np.any(v < 0):
            raise ValueError(
                f"HyperParams.{name} = {v.tolist()!r} is invalid; allowed: an int >= 0"
            )
    v, thr = values("hg_lost_risk"), values("hg_risk_threshold")
    if v is not None and (np.any(np.isnan(v)) or (thr is not None and np.any(v <= thr))):
        raise ValueError(
            f"HyperParams.hg_lost_risk = {v.tolist()!r} is invalid; allowed: values > "
            f"hg_risk_threshold = {thr.tolist()!r} (inf: the human never gives up)"
        )
