"""The gate for loops that live outside JAX: a game over a socket, a robot, a Gymnasium env,
a person at the keyboard.

``HostGate`` is a small stateful object around the session's pure functions. The host steps
its own env and, every frame, asks who drives::

    gate = HostGate(session, hp, jax.random.key(0))
    obs = env.reset()
    first = True
    while True:
        d = gate.observe(obs, first=first)        # the decision of this frame
        if d.label:                               # the expert drives (RND-/HG-DAgger) or
            a = expert(obs)                       # every frame is labelled (DAgger)
            gate.record(obs, a)
        else:
            a = d.action                          # the learner's action
        obs, done = env.step(a if d.expert_drives else d.action)
        first = done
        if gate.quota_filled:
            metrics = gate.end_round()            # aggregate, refit, new thresholds

The decision is the vectorised rollout's, not a second copy: ``observe`` calls
``Rollout.decide`` (the learner's action, the method's measures, ``gates.apply_gate``) on a
batch of one, with the same gate state and historic window that ``Rollout.gated_step``
carries, and ``end_round`` calls the session's ``learn`` (statistics, BC, RND, thresholds).
So on the same sequence of observations the host-side gate makes exactly the decisions of
the vectorised gate (``tests/core/test_host_gate.py``).

Phases: before the first ``end_round`` the expert drives every frame (the initial dataset D0,
``cfg.initial_size`` labels); the first ``end_round`` fits the learner on D0 (iteration 0),
and each later one closes a collection round of ``cfg.samples_per_iteration`` labels.
Counters and round statistics are the benchmark's (``IterationMetrics``); D0's frames are not
counted, as in a session. Task performance is the host's to measure (``end_round``'s
argument): the library cannot step an env it does not own.

HG-DAgger with a person (``observe(..., intervene=...)``): the person's key is the gate's
risk signal, with no reaction delay, no trend and W = 0, so the expert drives exactly the
frames on which the person holds control (``person_hyperparams``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import warnings
from typing import Any, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from rnd_dagger_jax import buffer as buffer_lib
from rnd_dagger_jax import gates, rnd, spaces
from rnd_dagger_jax.config import ANY, HyperParams, SessionConfig, strong, validate_hyperparams, validate_triggers
from rnd_dagger_jax.rollout import Counters, Learner, RoundStats
from rnd_dagger_jax.session import (IterationMetrics, Session, check_point, iteration_metrics, learner_of,
                                    make_session, round_warnings)
from rnd_dagger_jax.thresholds import Thresholds

FORMAT = 1  # of the files ``save`` writes


@struct.dataclass
class HostState:
    """Everything the host-side gate carries (a pytree: saved and loaded whole)."""

    initial_done: jax.Array  # [] bool: D0 has been fitted (iteration 0 is over)
    iteration: jax.Array  # [] int32: collection rounds closed (SessionState.iteration)
    key: jax.Array
    policy: Any
    rnd: Any
    stats: Any
    thresholds: Thresholds
    buffer: buffer_lib.Buffer
    gate: gates.GateState  # [1]
    history: jax.Array  # [1, H+1, d] the RND window, newest last
    episode: jax.Array  # [] int32 id of the current episode
    t: jax.Array  # [] int32 frame within it
    observed: jax.Array  # [] bool: a frame has been observed and not yet closed
    last_obs: jax.Array  # [d] the last observed frame
    last_window: jax.Array  # [(H+1) d] its RND input
    last_label: jax.Array  # [] bool: the last frame asked for a label
    last_recorded: jax.Array  # [] bool: it has been recorded
    counters: Counters
    round: RoundStats  # the open round (D0's while initial_done is False)


class Decision(NamedTuple):
    """One frame's decision (host values)."""

    expert_drives: bool
    label: bool  # the frame's expert action goes to D (record it): expert_drives, or DAgger
    action: np.ndarray  # the learner's action (what the policy would do)
    measure: float  # the method's measure (RND error, discrepancy, doubt, risk; NaN for none)
    threshold: float  # the threshold it is compared with (NaN for none)
    alarm: bool  # the method's trigger fired on this frame
    nonfinite: bool  # the measure was NaN or infinite (the expert drives)


# (measure field, threshold) per method: what Decision.measure / .threshold report
_PRIMARY = {
    "rnd_dagger": ("rnd_error", lambda th, hp: th.lam),
    "lazy_dagger": ("discrepancy", lambda th, hp: th.beta_h),
    "ensemble_dagger": ("doubt", lambda th, hp: th.chi),
    "hg_dagger": ("risk", lambda th, hp: hp.hg_risk_threshold),
}
_NEEDS_EXPERT = ("lazy_dagger", "ensemble_dagger")  # their measures read the expert's action


def person_hyperparams(hp: HyperParams) -> HyperParams:
    """HG-DAgger's gate for a person: the key is the risk (1 held, 0 not), acted on at once
    (threshold 0.5, no delay, no trend, never lost) and W = 0: the expert drives exactly the
    frames the person holds control."""
    f = lambda v, like: jnp.asarray(v, jnp.asarray(like).dtype)
    return hp.replace(hg_risk_threshold=f(0.5, hp.hg_risk_threshold), hg_reaction_delay=f(0, hp.hg_reaction_delay),
                      hg_trend_horizon=f(0, hp.hg_trend_horizon), hg_lost_risk=f(np.inf, hp.hg_lost_risk),
                      min_expert_time=f(0, hp.min_expert_time))


@struct.dataclass
class _ExternalState:
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    info: dict


class ExternalEnv:
    """The shape of an env the library does not step (a game, a robot, Gymnasium): what
    ``make_session`` checks before it builds the session's functions. Its ``reset`` gives a
    zero observation, and ``info`` holds zero ``risk`` / ``success`` for those checks only:
    the host reports who intervenes (``observe``) and measures task performance itself. It
    cannot be stepped."""

    def __init__(self, obs_size: int, action_size: int):
        for name, v in (("obs_size", obs_size), ("action_size", action_size)):
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ValueError(f"ExternalEnv: {name} = {v!r} is invalid; allowed: an int >= 1")
        self.observation_size, self.action_size = int(obs_size), int(action_size)

    def reset(self, key):
        z = jnp.zeros((), jnp.float32)
        return _ExternalState(jnp.zeros((self.observation_size,), jnp.float32), z, z,
                              {"risk": z, "success": z})

    def step(self, state, action):
        raise NotImplementedError("ExternalEnv is stepped by its host, not by the library "
                                  "(use HostGate.observe / record / end_round)")


def external_session(cfg: SessionConfig, obs_size: int) -> Session:
    """A session for an env outside JAX: only its learner (``learn``) and its decision code
    (``rollout.decide``) are used, by ``HostGate``. ``cfg.n_envs`` and the evaluation fields
    do not apply (the host collects one frame at a time and evaluates itself)."""
    env = ExternalEnv(obs_size, cfg.action_space.size)
    expert = lambda state, key: jnp.zeros((cfg.action_space.size,), jnp.float32)
    return make_session(env, expert, cfg)


def _vector(x, size: int, what: str, dtype=np.float32) -> np.ndarray:
    # a copy: the gate keeps the frame's obs (record's check), and a host that reuses its
    # array for the next frame must not change it
    a = np.array(x, dtype=dtype)
    if a.shape != (size,):
        raise ValueError(f"{what} has shape {a.shape}; expected ({size},)")
    return a


class HostGate:
    """Who drives, frame by frame, for a loop outside JAX (see the module docstring).

    ``session``: from ``make_session`` (a JAX env: the play command) or ``external_session``
    (an env the library cannot step). ``hp``: one point. ``person``: for HG-DAgger, the
    person's ``intervene`` key is the gate (``person_hyperparams``); with ``person=False``
    ``observe`` takes the env's ``risk`` and the simulated human's gate decides.
    """

    def __init__(self, session: Session, hp: HyperParams, key: jax.Array, person: bool = True):
        cfg = session.cfg
        if cfg.method == ANY:
            raise ValueError("HostGate: SessionConfig.method = 'any' is a batch of methods; "
                             "allowed: one of bc, dagger, lazy_dagger, ensemble_dagger, hg_dagger, rnd_dagger")
        if cfg.method == "bc":
            raise ValueError("HostGate: method 'bc' never collects after D0; allowed: dagger, "
                             "lazy_dagger, ensemble_dagger, hg_dagger, rnd_dagger")
        if not (hasattr(key, "dtype") and jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key)) or key.ndim:
            raise ValueError("HostGate: key must be one typed PRNG key (jax.random.key(seed))")
        check_point(hp, "HostGate")
        validate_hyperparams(hp)
        validate_triggers(hp, cfg.method, cfg.zero_factor)
        self.session, self.cfg, self.method = session, cfg, cfg.method
        self.person = bool(person) and cfg.method == "hg_dagger"
        self.hp = strong(person_hyperparams(hp) if self.person else hp)
        self._build()
        self.state = self._fresh(key)

    # --- the state and its host copy ---------------------------------------------------------
    @property
    def state(self) -> HostState:
        """The whole gate (a pytree of device arrays). Assigning it (an undo, ``load``) also
        refreshes the host's copy of its flags, which the frame-by-frame calls read instead
        of fetching them from the device each frame."""
        return self._state

    @state.setter
    def state(self, s: HostState) -> None:
        self._state = s
        f = jax.device_get((s.initial_done, s.iteration, s.round.labels, s.observed, s.last_label,
                            s.last_recorded, s.last_obs))
        self._host = _Flags(initial_done=bool(f[0]), iteration=int(f[1]), labels=int(f[2]),
                            observed=bool(f[3]), last_label=bool(f[4]), last_recorded=bool(f[5]),
                            last_obs=np.asarray(f[6]))

    # --- construction ----------------------------------------------------------------------
    def _fresh(self, key) -> HostState:
        cfg = self.cfg
        k_pol, k_rnd, key = jax.random.split(key, 3)
        parts = jax.jit(self.session.new_learner)(self.hp, k_pol, k_rnd)  # one program, not op by op
        d = parts.buffer.obs.shape[1]
        h = cfg.history_length + 1
        f = jnp.zeros((), bool)
        return HostState(
            initial_done=f, iteration=jnp.zeros((), jnp.int32), key=key, **parts._asdict(),
            gate=gates.init_gate((1,)), history=jnp.zeros((1, h, d), jnp.float32),
            episode=jnp.full((), -1, jnp.int32), t=jnp.zeros((), jnp.int32), observed=f,
            last_obs=jnp.zeros((d,), jnp.float32), last_window=jnp.zeros((h * d,), jnp.float32),
            last_label=f, last_recorded=f, counters=Counters.zeros(), round=RoundStats.zeros())

    @classmethod
    def from_learner(cls, session: Session, hp: HyperParams, learned, key: jax.Array,
                     person: bool = True) -> "HostGate":
        """A gate whose learner (policy, RND, statistics, thresholds, dataset) is taken from
        ``learned`` (a ``SessionState`` of one seed, say, trained in simulation): collection
        rounds go on from there. The dataset is copied: the gate writes its own in place
        (``record``), and ``learned`` stays whole."""
        gate = cls(session, hp, key, person)
        s = gate.state
        gate.state = s.replace(policy=learned.policy, rnd=learned.rnd, stats=learned.stats,
                               thresholds=learned.thresholds, buffer=jax.tree.map(jnp.copy, learned.buffer),
                               initial_done=jnp.ones((), bool),
                               iteration=jnp.asarray(getattr(learned, "iteration", 0), jnp.int32))
        return gate

    def _build(self):
        ro, cfg, method = self.session.rollout, self.cfg, self.method
        props = gates.METHOD_PROPERTIES[method]
        a_size = cfg.action_space.size

        def observe(hp, s: HostState, learner: Learner, obs, first, a_exp, risk, initial: bool):
            """One frame. ``s`` is the state without its learner and dataset (``_frame_part``):
            a frame does not change them, and not passing them keeps the call small."""
            key, k_gate = jax.random.split(s.key)
            first = first | ~s.observed  # after end_episode / end_round (and at the start)
            gate = jax.tree.map(lambda fresh, g: jnp.where(first, fresh, g), gates.init_gate((1,)), s.gate)
            history = jnp.where(first, rnd.history_init(obs[None], cfg.history_length),
                                rnd.history_push(s.history, obs[None], jnp.zeros((1,), bool)))
            m = "expert" if initial else method
            beta = hp.beta0 ** s.iteration.astype(jnp.float32)
            prev_expert = gate.expert_in_control[0]
            gate, expert, measures, a_pi = ro.decide(m, hp, learner, beta, gate, history, obs[None],
                                                     a_exp[None], risk[None], k_gate)
            expert = expert[0]
            label = expert | gates.prop(m, "labels_all_frames", hp)
            n_expert = expert.astype(jnp.int32)
            one = jnp.ones((), jnp.int32)
            count = (not initial)
            inc = Counters(
                context_switches=(expert & ~prev_expert).astype(jnp.int32),
                expert_frames=n_expert,
                total_expert_time=one if props.queries_every_frame else n_expert,
                watched_frames=one if props.watched_every_frame else n_expert,
                env_steps=one, episodes=jnp.zeros((), jnp.int32), rejected_nonfinite=jnp.zeros((), jnp.int32))
            counters = jax.tree.map(lambda a, b: a + b, s.counters, inc) if count else s.counters
            episode = jnp.where(first, s.episode + 1, s.episode)
            t = jnp.where(first, 0, s.t + 1).astype(jnp.int32)
            r = s.round
            i32 = lambda x: x.astype(jnp.int32)
            r = r.replace(frames=r.frames + 1, steps=r.steps + 1,
                          episodes_started=r.episodes_started + i32(first),
                          frame_reached=jnp.maximum(r.frame_reached, t + 1),
                          alarm_frames=r.alarm_frames + i32(gate.alarm[0]),
                          nonfinite_measures=r.nonfinite_measures + i32(gate.nonfinite[0]),
                          nonfinite_obs=r.nonfinite_obs + i32(~jnp.all(jnp.isfinite(obs))))
            s = s.replace(key=key, gate=gate, history=history, episode=episode, t=t, observed=True,
                          last_obs=obs, last_window=rnd.history_flat(history)[0], last_label=label,
                          last_recorded=False, counters=counters, round=r)
            field, thr = _PRIMARY.get(method, (None, None))
            nan = jnp.float32(jnp.nan)
            measure = nan if initial or field is None else getattr(measures, field)[0].astype(jnp.float32)
            threshold = nan if initial or field is None else jnp.asarray(thr(learner.thresholds, hp), jnp.float32)
            # one host transfer a frame: the decision's flags and numbers in one vector
            packed = jnp.stack([expert.astype(jnp.float32), label.astype(jnp.float32), measure, threshold,
                                gate.alarm[0].astype(jnp.float32), gate.nonfinite[0].astype(jnp.float32)])
            return s, (packed, a_pi[0])

        def record(s: HostState, buffer: buffer_lib.Buffer, a_exp, quota):
            """``s``: the frame's part of the state; ``buffer``: the dataset, donated (written
            in place, not copied: a copy would make each label cost the dataset's size)."""
            rnd_input = s.last_window[None] if ro.rnd_width(s.last_obs.shape[0]) > 0 \
                else jnp.zeros((1, 0), jnp.float32)
            limit = quota - s.round.labels
            buf, added, rejected = buffer_lib.add(
                buffer, s.last_obs[None], a_exp[None], rnd_input, jnp.ones((1,), bool), limit,
                s.episode[None], s.t[None])
            oob = ~spaces.in_bounds(cfg.action_space, a_exp[None])[0]
            r = s.round
            r = r.replace(labels=r.labels + added,
                          labels_out_of_bounds=r.labels_out_of_bounds + (oob & (added > 0)).astype(jnp.int32))
            counters = s.counters.replace(rejected_nonfinite=s.counters.rejected_nonfinite + rejected)
            return (s.replace(round=r, counters=counters, last_recorded=True), buf,
                    jnp.stack([added, rejected]).astype(jnp.int32))

        def end_episode(s: HostState, initial: bool):
            r = s.round.replace(episodes_finished=s.round.episodes_finished + 1)
            c = s.counters if initial else s.counters.replace(episodes=s.counters.episodes + 1)
            return s.replace(round=r, counters=c, observed=False)

        def learn(hp, s: HostState, first: bool):
            key, k_learn = jax.random.split(s.key)
            s, bc_loss, rnd_loss = self.session.learn(hp, s.replace(key=key), k_learn, first=first)
            return s, bc_loss, rnd_loss

        def act(learner: Learner, obs):
            return ro.policy_act_fn(learner, method, self.hp)(_Obs(obs[None]), None)[0]

        self._observe = jax.jit(observe, static_argnames=("initial",))
        self._act = jax.jit(act)
        self._record = jax.jit(record, donate_argnums=1)
        self._end_episode = jax.jit(end_episode, static_argnames=("initial",))
        self._learn = jax.jit(learn, static_argnames=("first",))
        self._a_size = a_size

    # --- the loop --------------------------------------------------------------------------
    @property
    def initial(self) -> bool:
        """True while the initial dataset D0 is collected (the expert drives every frame)."""
        return not self._host.initial_done

    @property
    def iteration(self) -> int:
        """Collection rounds closed so far (0 during D0 and after its fit)."""
        return self._host.iteration

    @property
    def quota(self) -> int:
        """Labels the open round takes: ``cfg.initial_size`` for D0, then T."""
        return self.cfg.initial_size if self.initial else self.cfg.samples_per_iteration

    @property
    def round_labels(self) -> int:
        return self._host.labels

    @property
    def quota_filled(self) -> bool:
        return self.round_labels >= self.quota

    @property
    def dataset_size(self) -> int:
        return int(self.state.buffer.count)

    @property
    def finished(self) -> bool:
        """All ``cfg.n_iterations`` collection rounds are closed (the dataset is full)."""
        return (not self.initial) and self.iteration >= self.cfg.n_iterations

    def observe(self, obs, first: bool = False, expert_action=None, risk=None,
                intervene: Optional[bool] = None) -> Decision:
        """The decision for this frame, whose observation is ``obs [obs_size]``.
        ``first``: the frame starts an episode (the gate and the window restart, as at an
        auto-reset); the first frame after ``end_episode`` or ``end_round`` always does
        (a round starts from fresh resets: reset the env). ``expert_action``: the expert's action now, needed by Lazy- and
        Ensemble-DAgger (their measures compare it with the learner's). HG-DAgger:
        ``intervene`` (a person holds control) or, with ``person=False``, the env's
        ``risk``."""
        if self.finished:
            raise ValueError(f"observe: the session is over ({self.cfg.n_iterations} rounds closed, "
                             "SessionConfig.n_iterations); save it, or start a new HostGate")
        if self.quota_filled:
            raise ValueError(f"observe: the round's quota of {self.quota} labels is filled; call end_round()")
        h = self._host
        if h.last_label and not h.last_recorded:
            raise ValueError("observe: the previous frame asked for a label (Decision.label) that was not "
                             "recorded; call record(obs, expert_action) first (a NaN action is refused and counted)")
        obs = _vector(obs, h.last_obs.shape[0], "observe: obs")
        initial = self.initial
        if expert_action is None:
            if self.method in _NEEDS_EXPERT and not initial:
                raise ValueError(f"observe: method {self.method!r} needs expert_action (its measure "
                                 "compares the expert's action with the learner's)")
            a_exp = np.zeros((self._a_size,), np.float32)
        else:
            a_exp = _vector(expert_action, self._a_size, "observe: expert_action")
        if self.method == "hg_dagger" and not initial:
            if self.person:
                if intervene is None or risk is not None:
                    raise ValueError("observe: hg_dagger with a person takes intervene=True/False "
                                     "(who holds control), not risk")
                risk_v = np.float32(1.0 if intervene else 0.0)
            else:
                if risk is None or intervene is not None:
                    raise ValueError("observe: hg_dagger with person=False takes the env's risk, not intervene")
                risk_v = np.float32(risk)
        else:
            if intervene is not None or risk is not None:
                raise ValueError(f"observe: intervene / risk are HG-DAgger's; method is {self.method!r}"
                                 + (" and D0 is being collected (the expert drives)" if initial else ""))
            risk_v = np.float32(0.0)
        # numpy in, not jnp.asarray: a jitted call takes host arrays without a dispatch each
        full = self._state
        part, (packed, a_pi) = self._observe(self.hp, _frame_part(full), learner_of(full), obs,
                                             np.asarray(bool(first)), a_exp, risk_v, initial=initial)
        self._state = _whole(part, full)
        packed, a_pi = jax.device_get((packed, a_pi))
        expert, label, measure, threshold, alarm, nonfinite = (float(x) for x in packed)
        h.observed, h.last_label, h.last_recorded, h.last_obs = True, bool(label), False, obs
        return Decision(bool(expert), bool(label), np.asarray(a_pi), measure, threshold, bool(alarm),
                        bool(nonfinite))

    def record(self, obs, expert_action) -> bool:
        """Add the last observed frame with the expert's label to D. ``obs`` must be that
        frame's observation (a check against a host that lost a frame). Returns True if the
        row entered D, False if it was refused as non-finite (counted: ``rejected_nonfinite``).
        The dataset's arrays are written in place (donated): a ``state`` read before this call
        no longer holds a dataset after it (keep ``jax.device_get(gate.state)`` for a copy)."""
        h = self._host
        if not h.observed:
            raise ValueError("record: no frame observed (call observe(obs) first)")
        if not h.last_label:
            raise ValueError("record: the last observed frame is not to be labelled (Decision.label "
                             "is False: the learner drives it)")
        if h.last_recorded:
            raise ValueError("record: the last observed frame is already recorded")
        obs = _vector(obs, h.last_obs.shape[0], "record: obs")
        if not np.array_equal(obs, h.last_obs, equal_nan=True):
            raise ValueError("record: obs is not the observation of the last observe() call")
        a = _vector(expert_action, self._a_size, "record: expert_action")
        full = self._state
        part, buf, counts = self._record(_frame_part(full), full.buffer, a, np.int32(self.quota))
        self._state = _whole(part, full, buffer=buf)
        added, _ = (int(x) for x in jax.device_get(counts))
        h.labels += added
        h.last_recorded = True
        return bool(added)

    def end_episode(self) -> bool:
        """The current episode ended (counted in ``episodes``); the next ``observe`` should
        pass ``first=True`` (it also restarts the window without this call).

        A label the last frame asked for and that was not recorded is dropped (warned, and
        the call returns True): the frame's episode is over, so it can no longer be
        recorded, and the gate would otherwise refuse every later frame. A host that loses
        its expert mid-frame (a socket client that disconnects) closes the episode this way."""
        h = self._host
        if not h.observed:
            raise ValueError("end_episode: no frame of an episode has been observed")
        dropped = h.last_label and not h.last_recorded
        full = self._state
        part = self._end_episode(_frame_part(full), initial=self.initial)
        self._state = _whole(part, full, last_label=jnp.zeros((), bool))
        h.observed, h.last_label = False, False
        if dropped:
            warnings.warn("end_episode: the last frame's label was not recorded; it is dropped",
                          RuntimeWarning, stacklevel=2)
        return dropped

    def end_round(self, task_performance: float = float("nan"), nonfinite_returns: int = 0) -> IterationMetrics:
        """Close the open round: fit the learner on D (statistics, BC, RND predictor,
        thresholds), and return the round's ``IterationMetrics`` (scalar leaves; the
        benchmark's schema). The first call fits D0 (iteration 0). A round closed before
        its quota is filled (even with no label: D is refitted as it is) is warned about
        (``session.round_warnings``), never hidden.
        ``task_performance``: the host's evaluation of the policy after the fit, if it has
        one yet; NaN otherwise (evaluate after the fit and set it in the returned metrics,
        ``m.replace(task_performance=...)``, as ``host_loop.run_session`` does; over the
        socket, ``set_task_performance``)."""
        if self.finished:
            raise ValueError(f"end_round: all {self.cfg.n_iterations} rounds are closed")
        initial = self.initial
        s = self.state
        if initial and self.round_labels == 0:
            raise ValueError("end_round: the round has no labels yet; nothing to fit")
        # a collection round may close with no label (HG-DAgger's human never took over
        # before the host's frame cap): D is refitted as it is, as the vectorised session
        # does at its step cap, and the short round is warned about below
        s, bc_loss, rnd_loss = self._learn(self.hp, s, first=initial)
        r = s.round.of_initial_dataset() if initial else s.round
        s = s.replace(initial_done=jnp.ones((), bool)) if initial else s.replace(iteration=s.iteration + 1)
        m = iteration_metrics(s, (jnp.float32(task_performance), jnp.int32(nonfinite_returns)), r,
                              bc_loss, rnd_loss)
        m = jax.device_get(m)
        # the next round starts a fresh episode: the host passes first=True (or the gate does)
        no = jnp.zeros((), bool)  # arrays, not Python bools: the next observe reuses its compile
        self.state = s.replace(round=RoundStats.zeros(), observed=no, last_label=no)
        for msg in round_warnings(int(m.iteration), self.cfg, self.hp,
                                  jax.tree.map(lambda x: np.asarray(x)[None], m), host=True):
            warnings.warn(msg, RuntimeWarning, stacklevel=2)
        return m

    def act(self, obs) -> np.ndarray:
        """The learner's action alone (evaluation in the host's env); changes nothing."""
        obs = _vector(obs, self._host.last_obs.shape[0], "act: obs")
        return np.asarray(self._act(learner_of(self._state), obs))

    # --- save / load -------------------------------------------------------------------------
    def _meta(self) -> dict:
        hp = {f.name: np.asarray(getattr(self.hp, f.name)).tolist() for f in dataclasses.fields(HyperParams)}
        return {"format": FORMAT, "method": self.method, "config": repr(self.cfg), "hyperparams": hp,
                "person": self.person}

    def save(self, path) -> pathlib.Path:
        """Write the whole state (learner, dataset, gate, counters, open round) to ``path``
        (an ``.npz``), atomically: an interrupted save leaves the previous file whole."""
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        leaves = jax.tree.leaves(self.state)
        arrays = {f"leaf_{i:04d}": np.asarray(jax.random.key_data(x) if _is_key(x) else x)
                  for i, x in enumerate(leaves)}
        arrays["meta"] = np.frombuffer(json.dumps(self._meta()).encode(), np.uint8)
        tmp = path.with_name(path.name + ".part")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        return path

    def load(self, path) -> "HostGate":
        """Restore a state written by ``save`` from a gate of the same method, config and
        hyperparameters (anything else is refused, naming what differs)."""
        with np.load(pathlib.Path(path)) as z:
            meta = json.loads(bytes(z["meta"]).decode())
            mine = self._meta()
            for k in ("format", "method", "config", "hyperparams", "person"):
                if meta.get(k) != mine[k]:
                    raise ValueError(f"load: {path} was saved with {k} = {meta.get(k)!r}; this gate has "
                                     f"{mine[k]!r}")
            template, treedef = jax.tree.flatten(self.state)
            leaves = []
            for i, x in enumerate(template):
                name = f"leaf_{i:04d}"
                if name not in z:
                    raise ValueError(f"load: {path} lacks {name}; it is not a HostGate state of this version")
                v = z[name]
                want = jax.random.key_data(x) if _is_key(x) else x
                if v.shape != want.shape or v.dtype != want.dtype:
                    raise ValueError(f"load: {path}'s {name} has {v.dtype}{list(v.shape)}; expected "
                                     f"{want.dtype}{list(want.shape)}")
                leaves.append(jax.random.wrap_key_data(jnp.asarray(v), impl=jax.random.key_impl(x))
                              if _is_key(x) else jnp.asarray(v))
        self.state = jax.tree.unflatten(treedef, leaves)
        return self


class _Obs(NamedTuple):
    obs: jax.Array


@dataclasses.dataclass
class _Flags:
    """The host's copy of the state's scalar flags (``HostGate._host``): what the frame-by-frame
    checks read, kept in step by each call, so that a frame fetches one vector from the device."""

    initial_done: bool
    iteration: int
    labels: int  # the open round's
    observed: bool
    last_label: bool
    last_recorded: bool
    last_obs: np.ndarray


def _frame_part(s: HostState) -> HostState:
    """The state without the learner and the dataset. A jitted call copies every array it
    returns, so a frame's calls take and return only what they change (``record`` takes the
    dataset apart, donated)."""
    return s.replace(policy=None, rnd=None, stats=None, thresholds=None, buffer=None)


def _whole(part: HostState, full: HostState, **changes) -> HostState:
    """``part`` (from a frame's call on ``_frame_part(full)``) with ``full``'s learner and
    dataset put back, and ``changes`` on top."""
    return part.replace(**{"policy": full.policy, "rnd": full.rnd, "stats": full.stats,
                           "thresholds": full.thresholds, "buffer": full.buffer, **changes})


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)
