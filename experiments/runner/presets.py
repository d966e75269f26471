"""What the benchmark runs: each env's builder, its Table 4 hyperparameters (and where we
replaced one, ``OVERRIDES``, each with its reason), the presets, and the paper's own numbers
(Tables 1 and 6) to print beside ours.

Table 4 (the paper's best values per env) gives each method's defaults. The paper's
Table 1 baselines run without a minimal expert time (Table 3 adds it as an ablation), so
W = 0 for Lazy and Ensemble-DAgger, and RND-DAgger's W is its own Table 4 value.
HG-DAgger's simulated human (our model, see ``rnd_dagger_jax.gates.hg_dagger_gate``) reacts
after 3 alarmed frames (0.3 s at 10 Hz), hands back after 10 calm frames, and per env
(``HG_HUMAN``) anticipates the risk trend and gives up once the situation is lost.

Table 4 gives HalfCheetah a factor of 0 for Lazy-DAgger's beta_H and Ensemble-DAgger's chi.
Under the library's default reading (``SessionConfig.zero_factor = "off"``, see
``rnd_dagger_jax/thresholds.py``) a factor of 0 turns its criterion off: Ensemble-DAgger on
HalfCheetah gates on tau alone. Lazy-DAgger cannot run with beta_H off (it would never take
over: the library refuses it), so until our grid search chooses it on held-out seeds it
uses factor 1, the smallest non-zero value of Table 4's list (``OVERRIDES`` records this).
The literal reading (threshold 0: the expert drives every frame) stays available with
``--zero-factors literal``.

The collection protocol (``rnd_dagger_jax/rollout.py``): each round starts from fresh
resets and runs whole episodes until its T labels are in. Each preset's B (``n_envs``) is at
most T / the env's episode time limit (``EnvSpec.episode_length``), so that DAgger's T labels
are whole episodes; the width of the accelerator comes from seeds x methods. The paper
preset runs B = 1, the paper's one game at a time: a round's episodes one after another,
computed ``WAVE_WIDTH`` (at most) side by side (``SessionConfig.wave_width``; the frames past
the round's end are dropped, and no result depends on the width), so a round costs at most
one episode's sequential steps a wave. The quick preset runs B = 1 with auto-reset, one
frame after another (on a CPU width is not free). The step cap is ``STEP_CAP_FACTOR`` x T / B
frames per env (on HalfCheetah 10 x at the paper preset and 4 x at the quick one): a method
that labels fewer than one frame in that many may stop short of T, and the metrics and
table.md say so.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Dict, Optional, Tuple

from rnd_dagger_jax import spaces

ENVS = ("racecar", "maze", "halfcheetah")
TEST_ENVS = ("pointreach",)  # for the tests; not part of the default run
METHODS = ("expert", "bc", "dagger", "lazy_dagger", "ensemble_dagger", "hg_dagger", "rnd_dagger")
PRESETS = ("quick", "paper", "tiny")
# The benchmark's seeds per session when --seeds is not given. The paper's 8 on the paper
# preset; 4 on the quick one, which is sized for two CPU cores and 15 minutes (a CPU pays
# for every lane: a quick round takes 0.54x the time at 4 seeds as at 8, BENCHMARKS.md).
PRESET_SEEDS = {"quick": 4, "paper": 8, "tiny": 8}

METHOD_NAMES = {
    "expert": "Expert", "bc": "BC", "dagger": "DAgger", "lazy_dagger": "Lazy-DAgger",
    "ensemble_dagger": "Ensemble-DAgger", "hg_dagger": "HG-DAgger", "rnd_dagger": "RND-DAgger",
}


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    name: str
    build: Callable[[], Tuple[Any, Callable]]  # -> (env, expert)
    action_space: spaces.ActionSpace
    task_metric: str
    eval_steps: int
    episode_length: int  # the env's episode time limit (decisions): B <= T / episode_length
    render: Callable  # render_session(pos, expert_control, done, path, title, env)
    table4: Dict[str, Dict[str, Any]]  # method -> HyperParams fields and static RND knobs
    presets: Dict[str, Dict[str, Any]]  # preset -> SessionConfig fields


def _racecar():
    from envs.racecar import RaceCar, make_expert
    env = RaceCar()
    return env, make_expert(env)


# The benchmark's maze: the 8x8-cell layout. On it GCBC (2x256) from 200 oracle episodes
# scores 0.36-0.39, the paper's BC level (0.367); on the env's default 12x12 maze it stays
# near 0.1 at this data scale whatever the method (BENCHMARKS.md).
MAZE_LAYOUT = "8x8"


def _maze_env():
    from envs.maze import Maze
    from envs.maze.env import MazeParams
    from envs.maze.layout import LAYOUTS
    return Maze(MazeParams(layout=LAYOUTS[MAZE_LAYOUT]))


def _maze():
    from envs.maze import make_expert
    env = _maze_env()
    return env, make_expert(env)


def _halfcheetah():
    from envs.halfcheetah import HalfCheetah, make_expert
    env = HalfCheetah()
    return env, make_expert(env)


def _pointreach():
    from envs.toy import PointReach, make_expert
    env = PointReach("keys")
    return env, make_expert(env)


def _render(module: str, env_factory=None):
    def render(*args, **kw):
        import importlib
        if kw.get("env") is None and env_factory is not None:
            kw["env"] = env_factory()  # the map the benchmark ran on
        return importlib.import_module(module).render_session(*args, **kw)
    return render


HG = {"hg_risk_threshold": 1.0, "hg_reaction_delay": 3, "min_expert_time": 10}
# The human per env, measured with ``python -m experiments.tools.hg_human_probe`` (BENCHMARKS.md,
# "HG-DAgger's simulated human"): the horizon it extrapolates the risk trend over, and the
# risk above which it gives up (inf: the expert recovers from anything it sees there, or
# the episode ends first).
HG_HUMAN = {
    "racecar": {"hg_trend_horizon": 4, "hg_lost_risk": float("inf")},
    "maze": {"hg_trend_horizon": 0, "hg_lost_risk": float("inf")},
    "halfcheetah": {"hg_trend_horizon": 4, "hg_lost_risk": 2.0},
}


# BC and the RND predictor: a long first fit on D0, then each iteration continues from the
# last fit (warm start) on the aggregated D. RaceCar's BC from 10 oracle laps (2x256, batch
# 256) reaches 0.39 / 0.66 / 0.80 success after 2k / 4k / 8k steps (4 seeds,
# CPU): the fits must be long. BENCHMARKS.md has the sizing runs.
# The quick preset (2-core CPU): a 128x128 policy at learning rate 3e-3, whose BC from the
# same laps reaches 0.72 after 4k steps (0.59 after 8k: it starts to overfit). On RaceCar
# and Maze its rounds are SGD-bound (80-93% of a round, BENCHMARKS.md), so the fits are
# sized for the 15-minute target: 2,500 BC steps on D0 (3,000 gave BC 0.46 on RaceCar),
# then 300 a round, at batch 128 (half the cost of 256 a step on the CPU; from D0, 2,500
# steps: RaceCar 0.35 against 0.31 at 256, Maze 0.27 against 0.29, 4 seeds each,
# BENCHMARKS.md); the RND predictor 500, then 150.
WARM_BC_QUICK = dict(policy_hidden=(128, 128), bc_from_scratch=False, bc_updates_initial=2500,
                     bc_updates=300, bc_batch_size=128, rnd_updates_initial=500, rnd_updates=150,
                     hyper=dict(bc_lr=3e-3))
WARM_BC_PAPER = dict(policy_hidden=(256, 256), bc_from_scratch=False, bc_updates_initial=16000,
                     bc_updates=4000, rnd_updates_initial=8000, rnd_updates=2000)

STEP_CAP_FACTOR = 20


def whole_episodes(n_envs: int, samples: int, cap_factor: int = STEP_CAP_FACTOR, **kw) -> dict:
    """A preset's collection: B envs, T samples a round, a step cap of ``cap_factor`` x T / B
    frames per env (a method labelling fewer than one frame in ``cap_factor`` stops short)."""
    cap = cap_factor * -(-samples // n_envs)
    return dict(n_envs=n_envs, samples_per_iteration=samples, max_steps_per_iteration=cap, **kw)


# The paper preset's episodes computed side by side (``SessionConfig.wave_width``): at most
# this many, and no more than the step cap holds whole episodes. It changes no result (the
# protocol is one env, episodes one after another), only memory against sequential steps.
WAVE_WIDTH = 64


def episodes_in_turn(samples: int, episode_length: int, cap_factor: int = STEP_CAP_FACTOR,
                     wave_width: int = WAVE_WIDTH, **kw) -> dict:
    """A preset's collection as one env running its episodes one after another (B = 1, the
    paper's one game at a time), T samples a round, a cap of ``cap_factor`` x T frames,
    computed ``min(wave_width, cap // episode_length)`` episodes at a time."""
    cap = cap_factor * samples
    return dict(n_envs=1, samples_per_iteration=samples, max_steps_per_iteration=cap,
                episode_limit=episode_length, wave_width=max(1, min(wave_width, cap // episode_length)), **kw)


def _table4(beta, lazy_h, lazy_div, chi, tau, n, lam, hidden, layers, hist, w):
    return {
        "dagger": {"beta0": beta},
        "lazy_dagger": {"lazy_beta_h_factor": lazy_h, "lazy_divider": lazy_div, "min_expert_time": 0},
        "ensemble_dagger": {"ensemble_chi_factor": chi, "ensemble_tau_factor": tau,
                            "min_expert_time": 0, "ensemble_size": n},
        "rnd_dagger": {"lambda_factor": lam, "rnd_hidden": hidden, "rnd_layers": layers,
                       "history_length": hist, "min_expert_time": w},
        "hg_dagger": dict(HG),
    }


ENV_SPECS: Dict[str, EnvSpec] = {
    "racecar": EnvSpec(
        "racecar", _racecar, spaces.Keys(4), "success", 600, 600, _render("envs.racecar"),
        _table4(0.5, 1.5, 2.0, 1.5, 1.5, 5, 2.0, 32, 0, 10, 30),
        {
            "tiny": dict(n_envs=8, samples_per_iteration=200, n_iterations=2, initial_envs=2,
                         initial_steps=300, bc_updates=200, rnd_updates=200, n_eval_episodes=8),
            # D0: 10 oracle laps (a lap is ~380 decisions, the time limit 600); BC from it: ~0.66
            "quick": dict(**whole_episodes(1, 600, episode_limit=600), n_iterations=3, initial_envs=10,
                          initial_steps=400, **WARM_BC_QUICK, n_eval_episodes=32),
            "paper": dict(**episodes_in_turn(2000, 600), n_iterations=10, initial_envs=10,
                          initial_steps=400, **WARM_BC_PAPER, n_eval_episodes=256),
        },
    ),
    "maze": EnvSpec(
        "maze", _maze, spaces.Composite((spaces.Keys(4), spaces.Box(1))), "success", 300, 300,
        _render("envs.maze", _maze_env),
        _table4(0.8, 2.0, 2.5, 0.5, 3.0, 3, 2.0, 32, 0, 2, 5),
        {
            "tiny": dict(n_envs=8, samples_per_iteration=200, n_iterations=2, initial_envs=4,
                         initial_steps=200, goal_slice=(3, 6), achieved_slice=(0, 3), bc_updates=200, rnd_updates=200, n_eval_episodes=8),
            "quick": dict(**whole_episodes(1, 500, episode_limit=300), n_iterations=3, initial_envs=16,
                          initial_steps=300, goal_slice=(3, 6), achieved_slice=(0, 3),
                          **WARM_BC_QUICK, n_eval_episodes=32),
            "paper": dict(**episodes_in_turn(2000, 300), n_iterations=10, initial_envs=32,
                          initial_steps=300, goal_slice=(3, 6), achieved_slice=(0, 3),
                          **WARM_BC_PAPER, n_eval_episodes=256),
        },
    ),
    "halfcheetah": EnvSpec(
        "halfcheetah", _halfcheetah, spaces.Box(6), "return", 1000, 1000, _render("envs.halfcheetah"),
        _table4(0.7, 0.0, 1.5, 0.0, 1.5, 5, 2.0, 128, 2, 0, 5),
        {
            "tiny": dict(n_envs=4, samples_per_iteration=100, n_iterations=2, initial_envs=2,
                         initial_steps=100, bc_updates=100, rnd_updates=100, n_eval_episodes=2),
            # D0: one expert episode (BC from 3 or more already matches the expert).
            # Quick (MJX on two CPU cores runs ~5k steps/s): one env, T = one episode, a cap
            # of 2 episodes a round (a method must label half of its frames to fill T; the
            # gated methods label 4-17% and stop short either way: table.md says so; the
            # round's collection, MJX steps one after another, is 73% of a CPU round:
            # BENCHMARKS.md), and one 1000-step evaluation episode per seed and round (noisy
            # per-round returns)
            "quick": dict(**whole_episodes(1, 1000, cap_factor=2, episode_limit=1000), n_iterations=3, initial_envs=1,
                          initial_steps=1000, **WARM_BC_QUICK, n_eval_episodes=1),
            # paper: a cap of 10 x T = 20 episodes a round (all 20 computed side by side)
            "paper": dict(**episodes_in_turn(2000, 1000, cap_factor=10), n_iterations=10, initial_envs=1,
                          initial_steps=1000, **WARM_BC_PAPER, n_eval_episodes=32),
        },
    ),
    "pointreach": EnvSpec(
        "pointreach", _pointreach, spaces.Keys(4), "success", 40, 40, None,
        _table4(0.5, 1.5, 2.0, 1.5, 1.5, 3, 2.0, 32, 0, 2, 5),
        {
            "tiny": dict(n_envs=4, samples_per_iteration=40, n_iterations=2, initial_envs=2,
                         initial_steps=20, bc_updates=50, rnd_updates=50, n_eval_episodes=8,
                         policy_hidden=(32, 32), chunk_steps=8),
        },
    ),
}

for _env, _human in HG_HUMAN.items():
    ENV_SPECS[_env].table4["hg_dagger"].update(_human)

STATIC_KEYS = {"ensemble_size", "rnd_hidden", "rnd_layers", "history_length"}

# Where a default is not Table 4's: env -> method -> {field: (value, why)}. Only values chosen
# on seeds the benchmark does not report belong here (our earlier lambda factor 6 on RaceCar
# was chosen on the reported seeds 0-7 under the old collection protocol, so it is gone until
# the grid search chooses on held-out seeds), or a value Table 4 gives that cannot run.
OVERRIDES = {
    "halfcheetah": {"lazy_dagger": {"lazy_beta_h_factor": (
        1.0, "Table 4 gives 0, which turns Lazy-DAgger's only trigger off (zero_factor 'off'); "
             "1.0 is the smallest non-zero value of Table 4's list, until a grid search on held-out seeds")}},
}


def grid_choice(choices: Optional[dict], env: str, method: str, preset: str,
                overrides: Optional[dict] = None) -> Tuple[dict, Optional[str]]:
    """``(values, source)`` the grid search chose for (env, preset, method) in ``choices``
    (the parsed ``experiments/grid_choices.json``), or ``({}, None)`` when there is none or
    it was chosen under other threshold readings than ``overrides``'s."""
    c = (choices or {}).get(env, {}).get(preset, {}).get(method)
    if not c:
        return {}, None
    ov = overrides or {}
    if (c.get("zero_factors", "off") != ov.get("zero_factor", "off")
            or c.get("threshold_rows", "heldout") != ov.get("threshold_rows", "heldout")):
        return {}, None
    seeds = c["selection_seeds"]
    return dict(c["values"]), (f"grid search {c['grid']!r} in {c['source']} on seeds "
                               f"{seeds[0]}-{seeds[-1]} ({c.get('device', '?')})")


def same_tuning(choices: Optional[dict], envs, methods, preset: str,
                overrides: Optional[dict] = None) -> Tuple[Optional[dict], Dict[str, dict]]:
    """Every tuned method of an env gets the same tuning: ``(choices, withheld)``, ``choices``
    without an env's entries at ``preset`` where the grid has chosen (``grid_choice``) for some
    of ``methods``' tuned ones (``grids.GRID_METHODS``) and not for others, so that all of
    them keep Table 4's values; ``withheld``: ``{env: {"chosen": [...], "not_chosen": [...]}}``."""
    from experiments.runner.grids import GRID_METHODS
    withheld = {}
    tuned = [m for m in methods if m in GRID_METHODS]
    for e in envs:
        chosen = [m for m in tuned if grid_choice(choices, e, m, preset, overrides)[0]]
        if chosen and len(chosen) < len(tuned):
            withheld[e] = {"chosen": chosen, "not_chosen": [m for m in tuned if m not in chosen]}
            choices = {**choices, e: {k: v for k, v in choices[e].items() if k != preset}}
    return choices, withheld


def withheld_note(path, env: str, w: dict, preset: str,
                  hint: str = "run the grid search for the others, or pass --methods with only the chosen ones") -> str:
    """The line a command prints for ``same_tuning``'s ``withheld[env]``."""
    return (f"note: {path} has the grid's choices for {env}/{', '.join(w['chosen'])} but none for "
            f"{env}/{', '.join(w['not_chosen'])} at the {preset} preset: every method of {env} runs with "
            f"Table 4's values, so that all get the same tuning ({hint})")


def hyperparameter_sources(env: str, method: str, preset: Optional[str] = None,
                           choices: Optional[dict] = None, overrides: Optional[dict] = None) -> Dict[str, str]:
    """Field -> why its default is not Table 4's: ``OVERRIDES``, then the grid's choices."""
    out = {k: src for k, (_, src) in OVERRIDES.get(env, {}).get(method, {}).items()}
    values, src = grid_choice(choices, env, method, preset, overrides)
    out.update({k: src for k in values})
    return out


PROGRAMS = ("split", "per-env")


def programs_by_env(spec: str, envs, choices=PROGRAMS, default: str = "per-env") -> Dict[str, str]:
    """The grouping of each of ``envs`` (one of ``choices``) from the benchmark's
    ``--programs``: one for every env (``split``), or one for some envs and another for the
    rest (``per-env,racecar=split,maze=split``: Ensemble-DAgger apart on RaceCar and Maze
    only). An env no entry names takes the bare entry, or ``default`` without one. Raises
    ``ValueError`` naming the entry and the allowed values."""
    allowed = f"{', '.join(choices)}, or ENV=GROUPING entries (comma-separated)"
    named, bare = {}, []
    for item in spec.split(","):
        env, eq, grouping = item.rpartition("=")
        if grouping not in choices:
            raise ValueError(f"{item!r}: allowed: {allowed}")
        if not eq:
            bare.append(grouping)
        elif env not in ENV_SPECS:
            raise ValueError(f"{item!r}: unknown env {env!r}; allowed: {', '.join(ENV_SPECS)}")
        elif env not in envs:
            raise ValueError(f"{item!r}: env {env!r} is not among the run's envs ({', '.join(envs)})")
        elif env in named:
            raise ValueError(f"{item!r}: env {env!r} is named twice")
        else:
            named[env] = grouping
    if len(bare) > 1:
        raise ValueError(f"{spec!r}: at most one grouping without an env (for the envs no entry names)")
    return {e: named.get(e, bare[0] if bare else default) for e in envs}


def method_groups(methods, programs: str = "split"):
    """Learning methods grouped into compiled programs. ``"split"``: Ensemble-DAgger trains
    N policies, so it gets a program of its own and the single-policy methods share one with
    N = 1. ``"per-env"`` (the benchmark's default): all of an env's methods in one program
    with N policies per lane (the single-policy methods use member 0): one program compiles
    and runs instead of two. Each lane still fits only what its method reads: on a CPU the
    benchmark maps the methods (``--method-axis map``, ``SessionConfig.method_branches``); on
    an accelerator it vmaps them and batches each fit over the lanes that read it
    (``--fits read``, ``Session.iterate_rows``; BENCHMARKS.md, "The extra members on an
    accelerator"). Per env: ``programs_by_env``."""
    if programs not in PROGRAMS:
        raise ValueError(f"programs {programs!r}: allowed: {', '.join(PROGRAMS)}")
    if programs == "per-env":
        return [list(methods)] if methods else []
    single = [m for m in methods if m != "ensemble_dagger"]
    return [g for g in (single, [m for m in methods if m == "ensemble_dagger"]) if g]


def method_settings(env: str, method: str, preset: str, overrides: Optional[dict] = None,
                    choices: Optional[dict] = None):
    """``(SessionConfig kwargs, HyperParams kwargs)`` of one (env, method, preset);
    ``overrides``: SessionConfig fields set on top (the benchmark's protocol flags);
    ``choices``: the grid search's choices (``grid_choice``), on top of Table 4."""
    spec = ENV_SPECS[env]
    if preset not in spec.presets:
        raise ValueError(f"preset {preset!r} is not defined for env {env!r}; allowed: {', '.join(spec.presets)}")
    static = dict(spec.presets[preset])
    static.update(action_space=spec.action_space, task_metric=spec.task_metric,
                  eval_steps=spec.eval_steps)
    static.update(overrides or {})
    dynamic = dict(static.pop("hyper", {}))  # the preset's HyperParams (learning rates)
    chosen = {**spec.table4.get(method, {}),
              **{k: v for k, (v, _) in OVERRIDES.get(env, {}).get(method, {}).items()},
              **grid_choice(choices, env, method, preset, overrides)[0]}
    for k, v in chosen.items():
        (static if k in STATIC_KEYS else dynamic)[k] = v
    return static, dynamic


# The paper's numbers: RC, HC, Maze in the paper's order; we print them per env name.
PAPER_TABLE1 = {
    "task_performance": {
        "bc": {"racecar": "0.883 ± 0.029", "halfcheetah": "2455 ± 424", "maze": "0.367 ± 0.043"},
        "dagger": {"racecar": "0.940 ± 0.026", "halfcheetah": "2343 ± 209", "maze": "0.450 ± 0.074"},
        "lazy_dagger": {"racecar": "0.939 ± 0.025", "halfcheetah": "2314 ± 278", "maze": "0.575 ± 0.101"},
        "ensemble_dagger": {"racecar": "0.952 ± 0.018", "halfcheetah": "2489 ± 108", "maze": "0.626 ± 0.045"},
        "rnd_dagger": {"racecar": "0.944 ± 0.014", "halfcheetah": "2490 ± 160", "maze": "0.717 ± 0.018"},
    },
    "context_switches": {
        "lazy_dagger": {"racecar": "3437 ± 89", "halfcheetah": "312 ± 45", "maze": "1238 ± 79"},
        "ensemble_dagger": {"racecar": "2785 ± 41", "halfcheetah": "1452 ± 134", "maze": "2871 ± 94"},
        "rnd_dagger": {"racecar": "368 ± 11", "halfcheetah": "708 ± 130", "maze": "1214 ± 25"},
    },
}
PAPER_TABLE6 = {
    "rnd_dagger": {"racecar": "16664 ± 73", "halfcheetah": "11968 ± 107", "maze": "16173 ± 44"},
    "ensemble_dagger": {"racecar": "31394 ± 506", "halfcheetah": "21535 ± 774", "maze": "51434 ± 1507"},
}


def method_batch(env: str, methods, preset: str, overrides: Optional[dict] = None,
                 choices: Optional[dict] = None):
    """One compiled session of several methods (``SessionConfig(method="any")``):
    ``(config, HyperParams stacked over methods, each method's HyperParams kwargs)``."""
    import jax
    import jax.numpy as jnp
    from rnd_dagger_jax import HyperParams, SessionConfig
    static, dynamic = env_settings(env, methods, preset, overrides, choices)
    hps = [HyperParams.create(method=m, **dynamic[m]) for m in methods]
    cfg = SessionConfig(method="any", any_methods=tuple(methods), **static)
    return cfg, jax.tree.map(lambda *x: jnp.stack(x), *hps), dynamic


def method_session(env: str, methods, preset: str, overrides: Optional[dict] = None):
    """``method_batch`` and the session built on it: ``(config, HyperParams, session)``."""
    from rnd_dagger_jax import make_session
    cfg, hp, _ = method_batch(env, methods, preset, overrides)
    env_, expert = ENV_SPECS[env].build()
    return cfg, hp, make_session(env_, expert, cfg, hp)


def env_settings(env: str, methods, preset: str, overrides: Optional[dict] = None,
                 choices: Optional[dict] = None):
    """For one compiled session of several methods: the env's static config (the static
    knobs of every method merged: they only matter to the method that reads them) and each
    method's HyperParams kwargs."""
    static, dynamic = {"ensemble_size": 1}, {}
    for m in methods:
        st, dy = method_settings(env, m, preset, overrides, choices)
        static.update(st)
        dynamic[m] = dy
    return static, dynamic
