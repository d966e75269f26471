"""Gated collection: a ``lax.scan`` over the steps of B envs with the gate in its carry.

One frame (``gated_step``): score the current state (RND error on the historic window,
discrepancy and doubt against the expert's action, the env's risk), let the method's gate
decide who drives, step the envs, auto-reset the finished ones, and emit the frame's sample
with its label mask. ``collect`` runs chunks of ``chunk_steps`` frames in a
``lax.while_loop`` until exactly T labelled samples have entered the buffer (extra samples
of the last frame are dropped) or the step cap is hit.

The collection protocol, the same for every method: a round starts its B envs from fresh
resets (the session builds a new carry for every round, ``init_carry``; no episode is
carried over), runs episodes to their end (auto-reset) until the round's T labels are in,
and stops where the quota is reached, mid-episode or not. With B at most T / episode length
(the presets), DAgger's T labels are whole episodes and every method labels states from
every phase of an episode. ``RoundStats`` records what a round did: labels added (a round
that hits the step cap first has not filled its quota), frames visited, episodes started and
finished, the furthest frame reached, alarms, non-finite measures and observations, and
labels outside the action space (``spaces.in_bounds``: the policy cannot reach them).

With B = 1, ``collect_episodes`` (``SessionConfig.wave_width`` = E > 0) gives the same rounds
with E episodes computed side by side: the protocol's order is kept (episode after episode,
the round ending where the quota or the cap falls), and an accelerator's width replaces
sequential steps.

Auto-reset uses a pool of fresh reset states drawn once per chunk (one ``reset`` per env per
chunk, not per step, since a physics reset can cost as much as a step).
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from rnd_dagger_jax import bc, gates, normalize, rnd, spaces
from rnd_dagger_jax import buffer as buffer_lib
from rnd_dagger_jax.config import ANY, METHODS, SessionConfig
from rnd_dagger_jax.thresholds import Thresholds


@struct.dataclass
class Learner:
    """What a frame needs of the current learner."""

    policy_params: Any  # [N, ...]
    rnd: rnd.RNDState
    stats: normalize.ObsStats
    thresholds: Thresholds


@struct.dataclass
class RolloutCarry:
    env_state: Any  # [B] env states
    gate: gates.GateState  # [B]
    history: jax.Array  # [B, H+1, obs_dim] the RND window, newest last
    episode: jax.Array  # [B] int32 id of each env's current episode (unique within a seed)
    t: jax.Array  # [B] int32 frame within the current episode
    key: jax.Array


@struct.dataclass
class Counters:
    """Cumulative over the session, per seed (int32 scalars)."""

    context_switches: jax.Array  # learner-to-expert transitions
    expert_frames: jax.Array  # frames the expert drove
    total_expert_time: jax.Array  # frames on which an expert action was needed
    watched_frames: jax.Array  # frames a human supervisor would have to watch
    env_steps: jax.Array
    episodes: jax.Array  # episodes that ended during collection
    rejected_nonfinite: jax.Array  # labelled frames refused by the buffer (NaN/inf)

    @staticmethod
    def zeros() -> "Counters":
        z = jnp.zeros((), jnp.int32)
        return Counters(z, z, z, z, z, z, z)


@struct.dataclass
class RoundStats:
    """What one collection round did, per seed (int32 scalars)."""

    labels: jax.Array  # samples added to D (the quota T unless the step cap stopped it)
    frames: jax.Array  # frames visited (all B envs)
    steps: jax.Array  # frames per env (the while loop's steps)
    episodes_started: jax.Array  # episodes that had at least one frame in the round
    episodes_finished: jax.Array  # episodes that ended (done) in the round
    episodes_cut: jax.Array  # episodes stopped at ``cfg.episode_limit`` before the env ended them
    frame_reached: jax.Array  # furthest frame of an episode reached (1-based)
    alarm_frames: jax.Array  # frames on which the method's trigger fired
    nonfinite_measures: jax.Array  # frames whose gate measure was NaN or infinite
    nonfinite_obs: jax.Array  # frames whose observation was NaN or infinite
    labels_out_of_bounds: jax.Array  # labels the policy cannot reach (spaces.in_bounds)

    @staticmethod
    def zeros() -> "RoundStats":
        z = jnp.zeros((), jnp.int32)
        return RoundStats(z, z, z, z, z, z, z, z, z, z, z)

    def of_initial_dataset(self) -> "RoundStats":
        """What iteration 0's metrics report of D0's collection: its steps, non-finite
        observations and out-of-bounds labels (D0 is not a round: the rest is zero)."""
        return RoundStats.zeros().replace(steps=self.steps, nonfinite_obs=self.nonfinite_obs,
                                          labels_out_of_bounds=self.labels_out_of_bounds)


class _Pending(NamedTuple):
    """What a frame's decision leaves for the frame's second half (``Rollout.gated_land``)."""

    key: jax.Array
    a_exp: jax.Array
    gate: gates.GateState
    expert: jax.Array
    measures: gates.Measures


class Evaluation(NamedTuple):
    """An evaluation under way (``Rollout.eval_begin``): the ``n_eval_episodes`` envs, which
    have ended, their returns and successes so far, the steps taken and every step's key."""

    state: Any  # [e] env states
    finished: jax.Array  # [e] bool
    ret: jax.Array  # [e] float32 undiscounted return so far
    success: jax.Array  # [e] float32
    t: jax.Array  # [] int32 steps taken
    keys: jax.Array  # [eval_steps] the policy's key of each step


class Frame(NamedTuple):
    """What one frame emits, ``[B, ...]`` each."""

    obs: jax.Array
    action: jax.Array  # the expert's label
    rnd_input: jax.Array
    label: jax.Array  # bool: goes to the dataset
    pos: jax.Array  # [B, 2] for pictures
    expert: jax.Array  # bool: the expert drove
    done: jax.Array  # bool: the episode ended on this frame
    episode: jax.Array  # int32 episode id of the frame
    t: jax.Array  # int32 frame within the episode
    success: jax.Array  # bool: the episode ended on this frame, successfully
    measures: gates.Measures  # what the gate saw (zeros for measures the method does not use)
    alarm: jax.Array  # bool: the method's trigger fired
    nonfinite: jax.Array  # bool: the gate's measure was not finite (the expert drove)
    nonfinite_obs: jax.Array  # bool: the observation was not finite
    out_of_bounds: jax.Array  # bool: the expert's label lies outside the action space


def _before(x: jax.Array) -> jax.Array:
    """Exclusive prefix sum of ``x [M]`` (bool or int) as int32: entry i sums ``x[:i]``."""
    x = x.astype(jnp.int32)
    return jnp.cumsum(x) - x


def select(pred: jax.Array, on_true, on_false):
    """Tree-wise ``where`` with ``pred [B]`` broadcast over trailing axes."""
    def sel(a, b):
        p = pred.reshape(pred.shape + (1,) * (a.ndim - pred.ndim))
        return jnp.where(p, a, b)
    return jax.tree.map(sel, on_true, on_false)


class Rollout:
    """Collection and evaluation for one (env, expert, static config)."""

    def __init__(self, env, expert: Callable, cfg: SessionConfig, policy_net, rnd_target, rnd_predictor):
        self.env, self.expert, self.cfg = env, expert, cfg
        self.policy_net, self.rnd_target, self.rnd_predictor = policy_net, rnd_target, rnd_predictor
        self.space = cfg.action_space
        # The env and the expert, batched, as jitted functions: a session calls them in
        # several loops (D0, collection, evaluation, the map's trace), and jit traces each
        # once per shape and reuses the jaxpr (and its vmapped forms) at every call site
        # instead of tracing MJX's step again in each loop. XLA inlines them: same program.
        self._reset = jax.jit(jax.vmap(env.reset))
        self._step = jax.jit(jax.vmap(env.step))
        self._expert = jax.jit(jax.vmap(expert))

    def policy_mean(self, member_means: jax.Array, method: str, hp) -> jax.Array:
        """The learner's expected action from its members' ``[N, ..., a]``: the ensemble
        mean for Ensemble-DAgger, member 0 for single-policy methods (under ANY every
        method trains N members and uses what its own method prescribes)."""
        if method != ANY:
            return jnp.mean(member_means, axis=0)
        return jnp.where(hp.method == METHODS.index("ensemble_dagger"),
                         jnp.mean(member_means, axis=0), member_means[0])

    def member_means(self, policy_params, obs_n: jax.Array, method: str, hp) -> jax.Array:
        """Every member's expected action ``[N, ..., a]`` on normalised observations. With
        ``cfg.method_branches`` only Ensemble-DAgger's lanes run the N members; the others
        run member 0 and repeat it (``policy_mean`` reads member 0 for them; doubt is 0)."""
        all_members = lambda: bc.member_means(self.policy_net, self.space, policy_params, obs_n)
        if not self.cfg.method_branches:
            return all_members()

        def first():
            m0 = bc.member_means(self.policy_net, self.space, jax.tree.map(lambda x: x[:1], policy_params), obs_n)
            return jnp.broadcast_to(m0, (jax.tree.leaves(policy_params)[0].shape[0],) + m0.shape[1:])
        return jax.lax.cond(gates.prop(method, "uses_ensemble_doubt", hp), all_members, first)

    def rnd_error(self, learner_rnd, features: jax.Array, method: str, hp) -> jax.Array:
        """The RND measure ``[...]`` of standardised inputs ``[..., in]`` (0 in lanes whose
        method does not read it, with ``cfg.method_branches``)."""
        err = lambda: rnd.error(self.rnd_target, self.rnd_predictor, learner_rnd, features)
        if not self.cfg.method_branches:
            return err()
        return jax.lax.cond(gates.prop(method, "uses_rnd", hp), err,
                            lambda: jnp.zeros(features.shape[:-1], jnp.float32))

    # --- env plumbing -------------------------------------------------------------------
    def reset_batch(self, key: jax.Array, n: int):
        return self._reset(jax.random.split(key, n))

    def step_batch(self, state, action):
        return self._step(state, action)

    def init_carry(self, key: jax.Array, n_envs: int | None = None, first_episode=0) -> RolloutCarry:
        """Fresh resets of ``n_envs`` envs. ``first_episode`` (an int or a traced scalar)
        offsets the episode ids (ids grow by ``n_envs`` per episode)."""
        n_envs = self.cfg.n_envs if n_envs is None else n_envs
        k_env, key = jax.random.split(key)
        state = self.reset_batch(k_env, n_envs)
        return RolloutCarry(
            env_state=state,
            gate=gates.init_gate((n_envs,)),
            history=rnd.history_init(state.obs, self.cfg.history_length),
            episode=first_episode + jnp.arange(n_envs, dtype=jnp.int32),
            t=jnp.zeros((n_envs,), jnp.int32),
            key=key,
        )

    def rnd_width(self, obs_dim: int) -> int:
        if self.cfg.history_length == 0 or not gates.computes_rnd(self.cfg):
            return 0
        return (self.cfg.history_length + 1) * obs_dim

    # --- one frame ---------------------------------------------------------------------
    def decide(self, method: str, hp, learner: Learner, beta, gate: gates.GateState,
               history: jax.Array, obs: jax.Array, a_exp: jax.Array, risk: jax.Array, key: jax.Array):
        """Who drives this frame, for ``B`` envs: the learner's action, the measures the
        method reads (RND error on the historic window ``history [B, H+1, d]``, discrepancy
        and doubt against the expert's ``a_exp [B, a]``, the ``risk [B]``), and the method's
        gate. Returns ``(gate, expert_drives [B], measures, a_pi [B, a])``. The vectorised
        rollout (``gated_step``) and the host-side gate (``host_gate.HostGate``) both call
        this: one decision code for both."""
        n = obs.shape[0]
        means = self.member_means(learner.policy_params, normalize.normalize(learner.stats, obs),
                                  method, hp)  # [N, B, a]
        mean = self.policy_mean(means, method, hp)
        a_pi = self.space.act(mean)
        if gates.computes_rnd(self.cfg):
            rnd_error = self.rnd_error(learner.rnd, rnd.features(rnd.input_spec(self.cfg), learner.stats,
                                                                 rnd.history_flat(history)), method, hp)
        else:
            rnd_error = jnp.zeros((n,), jnp.float32)
        measures = gates.Measures(
            rnd_error=rnd_error,
            discrepancy=spaces.discrepancy(a_exp, mean),
            doubt=spaces.doubt(means),
            risk=risk.astype(jnp.float32),
        )
        gate, expert = gates.apply_gate(method, gate, measures, learner.thresholds, hp, beta, key)
        return gate, expert, measures, a_pi

    def gated_step(self, method: str, hp, learner: Learner, beta, carry: RolloutCarry, reset_pool):
        """One frame of the B envs. Returns ``(carry, frame, counter increments)``: the
        frame's decision (``gated_act``), the env step, then what it leaves (``gated_land``)."""
        action, pending = self.gated_act(method, hp, learner, beta, carry)
        return self.gated_land(method, hp, carry, pending, self.step_batch(carry.env_state, action), reset_pool)

    def gated_act(self, method: str, hp, learner: Learner, beta, carry: RolloutCarry):
        """A frame's first half: who drives and with what action, ``(action [B, a], pending)``;
        ``pending`` is what ``gated_land`` needs once the envs have stepped. Apart from
        ``gated_step`` so that a round's collection can step its envs together with other
        envs (the evaluation's, ``collect_round(..., evaluation=...)``)."""
        state = carry.env_state
        obs = state.obs  # [B, d]
        n = obs.shape[0]
        key, k_exp, k_gate = jax.random.split(carry.key, 3)
        a_exp = self._expert(state, jax.random.split(k_exp, n))  # [B, a]
        risk = state.info.get("risk", jnp.zeros((n,), jnp.float32)) if method in ("hg_dagger", ANY) \
            else jnp.zeros((n,), jnp.float32)
        gate, expert, measures, a_pi = self.decide(method, hp, learner, beta, carry.gate,
                                                   carry.history, obs, a_exp, risk, k_gate)
        action = jnp.where(expert[:, None], a_exp, a_pi)
        return action, _Pending(key, a_exp, gate, expert, measures)

    def gated_land(self, method: str, hp, carry: RolloutCarry, pending: "_Pending", next_state, reset_pool):
        """A frame's second half, from the stepped envs ``next_state``: auto-reset from
        ``reset_pool``, the frame's sample and label, the counters' increments. Returns
        ``(carry, frame, counter increments)`` as ``gated_step`` does."""
        key, a_exp, gate, expert, measures = pending
        state = carry.env_state
        obs = state.obs  # [B, d]
        n = obs.shape[0]
        window = rnd.history_flat(carry.history)  # [B, (H+1) d]
        alarm, nonfinite = gate.alarm, gate.nonfinite
        done = next_state.done > 0.5
        success = done & (next_state.info["success"] > 0.5) if "success" in next_state.info \
            else jnp.zeros((n,), bool)
        next_state = select(done, reset_pool, next_state)
        gate = select(done, gates.init_gate((n,)), gate)
        history = rnd.history_push(carry.history, next_state.obs, done)

        rnd_input = window if self.rnd_width(obs.shape[1]) > 0 else jnp.zeros((n, 0), jnp.float32)
        labelled = expert | gates.prop(method, "labels_all_frames", hp)
        finite = buffer_lib.finite_rows(obs, a_exp, rnd_input)
        frame = Frame(obs, a_exp, rnd_input, labelled & finite,
                      jnp.asarray(state.info["pos"], jnp.float32) if "pos" in state.info else jnp.zeros((n, 2)),
                      expert, done, carry.episode, carry.t, success, measures,
                      alarm, nonfinite, ~jnp.all(jnp.isfinite(obs), axis=-1),
                      ~spaces.in_bounds(self.space, a_exp))
        n_expert = jnp.sum(expert.astype(jnp.int32))
        inc = Counters(
            context_switches=jnp.sum((expert & ~carry.gate.expert_in_control).astype(jnp.int32)),
            expert_frames=n_expert,
            total_expert_time=jnp.where(gates.prop(method, "queries_every_frame", hp), n, n_expert).astype(jnp.int32),
            watched_frames=jnp.where(gates.prop(method, "watched_every_frame", hp), n, n_expert).astype(jnp.int32),
            env_steps=jnp.int32(n),
            episodes=jnp.sum(done.astype(jnp.int32)),
            rejected_nonfinite=jnp.sum((labelled & ~finite).astype(jnp.int32)),
        )
        episode = jnp.where(done, carry.episode + n, carry.episode)
        t = jnp.where(done, 0, carry.t + 1).astype(jnp.int32)
        return RolloutCarry(next_state, gate, history, episode, t, key), frame, inc

    def step_joint(self, state_a, action_a: jax.Array, state_b, action_b: jax.Array):
        """Two batches of env states stepped as one batch (one env step in the program where
        two would be): ``(next states of a, next states of b)``."""
        n = action_a.shape[0]
        both = jax.tree.map(lambda x, y: jnp.concatenate([x, y]), state_a, state_b)
        nxt = self.step_batch(both, jnp.concatenate([action_a, action_b]))
        return jax.tree.map(lambda x: x[:n], nxt), jax.tree.map(lambda x: x[n:], nxt)

    # --- collection -----------------------------------------------------------------------
    def collect(self, method: str, hp, learner: Learner, beta, carry: RolloutCarry,
                buf: buffer_lib.Buffer, counters: Counters, quota, step_cap: int, evaluation=None,
                max_quota: Optional[int] = None):
        """Collect until ``quota`` samples entered ``buf`` (or ``step_cap`` frames per env).

        Returns ``(carry, buf, counters, stats)`` with ``stats`` a ``RoundStats``, and with
        ``evaluation`` (see ``collect_round``) the evaluation's result after them.

        ``max_quota`` (static; a concrete ``quota`` above it is a ``ValueError``, and a
        traced one is the caller's to bound: the session's rounds pass their quota's
        ceiling, and a lane past it would come back short): the round's rows go into a
        staging buffer of that many rows, appended to ``buf`` once after the loop (the same
        rows in the same order). Under ``vmap`` the loop selects its whole carry on every
        chunk (lanes end apart), so a D carried through it costs its full size each chunk:
        on RaceCar's quick preset most of the collection (BENCHMARKS.md, "Against the floors:
        the collection's writes into D"). None: rows go straight into ``buf``.
        """
        start_count = buf.count
        stage = None
        if max_quota is not None:
            if int(max_quota) < 0:
                raise ValueError(f"collect: max_quota = {max_quota}; allowed: an int >= 0 (or None)")
            if not isinstance(quota, jax.core.Tracer) and bool(np.any(np.asarray(quota) > int(max_quota))):
                raise ValueError(f"collect: quota {np.asarray(quota).tolist()} exceeds max_quota = "
                                 f"{max_quota}, the staging buffer's rows; allowed: a quota of at most "
                                 "max_quota (or max_quota=None)")
            stage = buffer_lib.init(min(int(max_quota), buf.capacity), buf.obs.shape[1], buf.action.shape[1],
                                    buf.rnd_input.shape[1])
        into, into_start = (buf, start_count) if stage is None else (stage, jnp.zeros((), jnp.int32))
        chunk = self.cfg.chunk_steps
        n_envs = carry.history.shape[0]
        step = self._stepper(method, hp, learner, beta, evaluation)

        def cond(c):
            _, _, _, added, stats, ev = c
            return ((added < quota) & (stats.steps < step_cap)) | self._eval_live(ev)

        def body(c):
            carry, into, counters, added, stats, ev = c
            k_reset, key = jax.random.split(carry.key)
            pool = self.reset_batch(k_reset, n_envs)
            carry = carry.replace(key=key)

            def frame_fn(fc, _):
                carry, counters, added, stats, ev = fc
                active = (added < quota) & (stats.steps < step_cap)
                (new_carry, frame, inc), ev = step(carry, pool, ev)
                carry = select(active, new_carry, carry).replace(key=new_carry.key)
                counters = jax.tree.map(lambda a, b: a + jnp.where(active, b, 0), counters, inc)
                frame = frame._replace(label=frame.label & active)
                added = added + jnp.sum(frame.label.astype(jnp.int32))
                count = lambda x: jnp.where(active, jnp.sum(x.astype(jnp.int32)), 0)
                stats = stats.replace(
                    frames=stats.frames + count(jnp.ones_like(frame.done)),
                    steps=stats.steps + active.astype(jnp.int32),
                    episodes_started=stats.episodes_started + count(frame.t == 0),
                    episodes_finished=stats.episodes_finished + count(frame.done),
                    frame_reached=jnp.maximum(stats.frame_reached,
                                              jnp.where(active, jnp.max(frame.t) + 1, 0)),
                    alarm_frames=stats.alarm_frames + count(frame.alarm),
                    nonfinite_measures=stats.nonfinite_measures + count(frame.nonfinite),
                    nonfinite_obs=stats.nonfinite_obs + count(frame.nonfinite_obs),
                    labels_out_of_bounds=stats.labels_out_of_bounds + count(frame.label & frame.out_of_bounds))
                return (carry, counters, added, stats, ev), frame

            (carry, counters, added, stats, ev), frames = jax.lax.scan(
                frame_fn, (carry, counters, added, stats, ev), None, length=chunk,
                unroll=self.cfg.scan_unroll)
            flat = lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:])  # [chunk*B, ...]
            into, _, _ = buffer_lib.add(
                into, flat(frames.obs), flat(frames.action), flat(frames.rnd_input),
                flat(frames.label), quota - (into.count - into_start),
                flat(frames.episode), flat(frames.t))
            return carry, into, counters, added, stats, ev

        zero = jnp.zeros((), jnp.int32)
        carry, into, counters, _, stats, ev = jax.lax.while_loop(
            cond, body, (carry, into, counters, zero, RoundStats.zeros(), self._eval_start(evaluation)))
        if stage is None:
            buf = into
        else:  # the staged rows, all finite and within the quota, in their order
            buf, _, _ = buffer_lib.add(buf, into.obs, into.action, into.rnd_input,
                                       jnp.arange(into.capacity) < into.count, into.count, into.episode, into.t)
        return self._with_result((carry, buf, counters, stats.replace(labels=buf.count - start_count)), ev)

    # --- a round's collection with the evaluation in its loop ------------------------------
    def _stepper(self, method: str, hp, learner: Learner, beta, evaluation):
        """``step(carry, reset_pool, ev) -> (gated_step's triple, ev)``: a collection frame of
        B envs, and with ``evaluation = (act_fn, key)`` a step of the evaluation ``ev``
        (``Evaluation``) in the same env step (``step_joint``); without, ``ev`` is None."""
        if evaluation is None:
            return lambda c, pool, ev: (self.gated_step(method, hp, learner, beta, c, pool), ev)
        act_fn = evaluation[0]

        def step(c, pool, ev):
            action, pending = self.gated_act(method, hp, learner, beta, c)
            nxt, nxt_ev = self.step_joint(c.env_state, action, ev.state, self.eval_act(act_fn, ev))
            return self.gated_land(method, hp, c, pending, nxt, pool), self.eval_land(ev, nxt_ev)
        return step

    def _eval_start(self, evaluation):
        return None if evaluation is None else self.eval_begin(evaluation[1])

    def _eval_live(self, ev) -> jax.Array:
        return jnp.bool_(False) if ev is None else self.eval_live(ev)

    def _with_result(self, out: tuple, ev) -> tuple:
        return out if ev is None else out + (self.eval_result(ev),)

    def collect_round(self, method: str, hp, learner: Learner, beta, carry: RolloutCarry,
                      buf: buffer_lib.Buffer, counters: Counters, quota, step_cap: int, evaluation=None,
                      max_quota: Optional[int] = None):
        """A round's collection under the config's protocol: ``collect_episodes`` when
        ``cfg.wave_width`` > 0, else ``collect`` (same arguments and returns).

        ``evaluation = (act_fn, key)``: also evaluate ``act_fn`` as ``evaluate_counted(act_fn,
        key)`` does, its envs stepped in the collection's env step (one batch: one env
        step in the program instead of two, and on an accelerator one chain of steps a
        round instead of two); the loop runs until both are done (with ``quota`` 0, the
        evaluation alone: the collection's frames are computed and dropped). Returns
        ``(carry, buf, counters, stats, (task performance, non-finite episodes))``; the
        round and the performance are those of the two apart (up to float rounding of the
        batched env step)."""
        if self.cfg.wave_width:  # its waves append to D once a wave already
            return self.collect_episodes(method, hp, learner, beta, carry, buf, counters, quota, step_cap,
                                         evaluation)
        return self.collect(method, hp, learner, beta, carry, buf, counters, quota, step_cap, evaluation,
                            max_quota)

    def wave_bytes(self, obs_dim: int) -> int:
        """Bytes a seed's wave holds while it runs (``collect_episodes``: every frame of E
        episodes until they are ordered; 0 without waves), for sizing batches of lanes."""
        if not self.cfg.wave_width:
            return 0
        frames = self.cfg.wave_width * -(-self.cfg.episode_limit // self.cfg.chunk_steps) * self.cfg.chunk_steps
        floats = obs_dim + self.space.size + self.rnd_width(obs_dim)
        return frames * (4 * floats + 7 + 4 * 7)  # the rows, 7 flags, 7 counters

    def collect_episodes(self, method: str, hp, learner: Learner, beta, carry: RolloutCarry,
                         buf: buffer_lib.Buffer, counters: Counters, quota, step_cap: int, evaluation=None):
        """``collect`` for one env whose episodes run one after another (B = 1,
        ``cfg.wave_width`` = E > 0), computed E at a time.

        The round's episodes ``g = 0, 1, ...`` each start from a fresh reset drawn from
        ``fold_in(carry.key, g)`` and run to their end or ``cfg.episode_limit`` frames. A wave
        runs E of them side by side (no auto-reset: an episode's slot stops at its end) until
        every one has ended or the round's end among them is known. Their frames are then
        taken in the protocol's order, episode by episode, while the round's labels are under
        ``quota`` and its frames under ``step_cap``, exactly as one env running the episodes
        one after another would take them (the frames past that point were computed and are
        dropped). So D, the counters and ``RoundStats`` do not depend on E (up to float
        rounding of the batched arithmetic): E buys fewer sequential steps (at most
        ``episode_limit`` a wave) for width, which an accelerator has and a CPU does not.
        Returns ``(carry, buf, counters, stats)`` as ``collect`` does; ``carry.episode``
        holds the id of the round's last episode taken. With ``evaluation`` (see
        ``collect_round``) the evaluation's envs step with the wave's slots, and the waves
        go on until it is done too."""
        E, L, chunk = self.cfg.wave_width, self.cfg.episode_limit, self.cfg.chunk_steps
        n_chunks = -(-L // chunk)
        first = carry.episode[0]
        step = self._wave_stepper(method, hp, learner, beta, evaluation)
        steps_at = jnp.arange(n_chunks * chunk, dtype=jnp.int32)  # [L_pad]

        def wave(c):
            w, buf, counters, added, stats, ev = c
            g = w * E + jnp.arange(E, dtype=jnp.int32)
            slots = jax.vmap(lambda i: self.init_carry(jax.random.fold_in(carry.key, i), 1, first + i))(g)

            def unknown(lab, length, ended):
                """The round's end is not yet known from the finished episodes."""
                before = _before(~ended) == 0  # every earlier episode has ended
                labs = added + _before(lab)
                frames = stats.frames + _before(length)
                known = before & ((labs + lab >= quota) | (frames + length >= step_cap))
                return ~jnp.any(known) & ~jnp.all(ended)

            def chunk_cond(cc):
                t0, _, lab, length, ended, _, ev = cc
                return (t0 < L) & (unknown(lab, length, ended) | self._eval_live(ev))

            def advance(fc, t):
                """Frame ``t`` of every slot: the new slot state and what the frame leaves."""
                slots, lab, length, ended, ev = fc
                (slots, frame, inc), ev = step(slots, ev)
                frame = jax.tree.map(lambda x: x[:, 0], frame)  # [E, 1, ...] -> [E, ...]
                live = ~ended & (t < L)
                lab = lab + (frame.label & live).astype(jnp.int32)
                length = length + live.astype(jnp.int32)
                ended = ended | (live & (frame.done | (t + 1 >= L)))
                rec = (live, frame.obs, frame.action, frame.rnd_input, frame.label, frame.done,
                       frame.alarm, frame.nonfinite, frame.nonfinite_obs, frame.out_of_bounds, inc)
                return (slots, lab, length, ended, ev), rec

            def chunk_body(cc):
                t0, slots, lab, length, ended, staged, ev = cc
                (slots, lab, length, ended, ev), recs = jax.lax.scan(
                    advance, (slots, lab, length, ended, ev), t0 + jnp.arange(chunk, dtype=jnp.int32),
                    unroll=self.cfg.scan_unroll)
                staged = jax.tree.map(lambda a, r: jax.lax.dynamic_update_slice_in_dim(a, r, t0, 0),
                                      staged, recs)
                return t0 + chunk, slots, lab, length, ended, staged, ev

            zi, zb = jnp.zeros((E,), jnp.int32), jnp.zeros((E,), bool)
            # what the frames leave, [L_pad, E, ...], for the ordering below
            rec = jax.eval_shape(advance, (slots, zi, zi, zb, ev), jnp.int32(0))[1]
            staged = jax.tree.map(lambda x: jnp.zeros((n_chunks * chunk,) + x.shape, x.dtype), rec)
            _, _, _, _, _, staged, ev = jax.lax.while_loop(
                chunk_cond, chunk_body, (jnp.int32(0), slots, zi, zi, zb, staged, ev))

            # the protocol's order: episode by episode, frame by frame ([E, L_pad] flattened)
            order = lambda x: jnp.swapaxes(x, 0, 1).reshape((E * x.shape[0],) + x.shape[2:])
            live, obs, action, rnd_input, label, done, alarm, nonfinite, nonfinite_obs, oob, inc = \
                jax.tree.map(order, staged)
            t = jnp.tile(steps_at, E)
            episode = jnp.repeat(first + g, n_chunks * chunk)
            lab = label & live
            kept = live & (added + _before(lab) < quota) & (stats.frames + _before(live) < step_cap)
            buf, n_added, _ = buffer_lib.add(buf, obs, action, rnd_input, lab & kept,
                                             quota - added, episode, t)
            count = lambda x: jnp.sum((kept & x).astype(jnp.int32))
            counters = jax.tree.map(lambda a, b: a + jnp.sum(jnp.where(kept, b, 0)), counters, inc)
            n_frames = count(jnp.ones_like(kept))
            stats = stats.replace(
                frames=stats.frames + n_frames,
                steps=stats.steps + n_frames,
                episodes_started=stats.episodes_started + count(t == 0),
                episodes_finished=stats.episodes_finished + count(done),
                episodes_cut=stats.episodes_cut + count((t + 1 >= L) & ~done),
                frame_reached=jnp.maximum(stats.frame_reached, jnp.max(jnp.where(kept, t + 1, 0))),
                alarm_frames=stats.alarm_frames + count(alarm),
                nonfinite_measures=stats.nonfinite_measures + count(nonfinite),
                nonfinite_obs=stats.nonfinite_obs + count(nonfinite_obs),
                labels_out_of_bounds=stats.labels_out_of_bounds + count(lab & oob))
            return w + 1, buf, counters, added + n_added, stats, ev

        def more(c):
            _, _, _, added, stats, ev = c
            return ((added < quota) & (stats.frames < step_cap)) | self._eval_live(ev)

        zero = jnp.zeros((), jnp.int32)
        w, buf, counters, added, stats, ev = jax.lax.while_loop(
            more, wave, (zero, buf, counters, zero, RoundStats.zeros(), self._eval_start(evaluation)))
        # ids of the episodes the round took: first, ..., first + episodes_started - 1
        carry = carry.replace(episode=jnp.full_like(carry.episode, first + stats.episodes_started - 1))
        return self._with_result((carry, buf, counters, stats.replace(labels=added)), ev)

    def _wave_stepper(self, method: str, hp, learner: Learner, beta, evaluation):
        """``step(slots, ev) -> (gated_step's triple of the E slots, ev)``: a frame of a
        wave's E one-env slots (each its own reset pool: no auto-reset), and with
        ``evaluation`` a step of the evaluation ``ev`` in the same env step."""
        if evaluation is None:
            frame = jax.vmap(lambda c: self.gated_step(method, hp, learner, beta, c, c.env_state))
            return lambda slots, ev: (frame(slots), ev)
        act_fn = evaluation[0]
        acts = jax.vmap(lambda c: self.gated_act(method, hp, learner, beta, c))
        lands = jax.vmap(lambda c, p, nxt: self.gated_land(method, hp, c, p, nxt, c.env_state))

        def step(slots, ev):
            action, pending = acts(slots)  # [E, 1, a]
            E, B = action.shape[:2]
            flat = lambda x: x.reshape((E * B,) + x.shape[2:])
            nxt, nxt_ev = self.step_joint(jax.tree.map(flat, slots.env_state), flat(action),
                                          ev.state, self.eval_act(act_fn, ev))
            nxt = jax.tree.map(lambda x: x.reshape((E, B) + x.shape[1:]), nxt)
            return lands(slots, pending, nxt), self.eval_land(ev, nxt_ev)
        return step

    def trace(self, method: str, hp, learner: Learner, beta, carry: RolloutCarry, n_chunks: int):
        """The frames of ``n_chunks * chunk_steps`` gated steps, for pictures: ``Frame`` of
        ``[n_chunks * chunk, B, ...]``. Changes nothing in a session."""
        def body(carry, _):
            k_reset, key = jax.random.split(carry.key)
            pool = self.reset_batch(k_reset, self.cfg.n_envs)
            carry = carry.replace(key=key)
            def frame_fn(c, _):
                c, frame, _ = self.gated_step(method, hp, learner, beta, c, pool)
                return c, frame
            return jax.lax.scan(frame_fn, carry, None, length=self.cfg.chunk_steps)

        _, frames = jax.lax.scan(body, carry, None, length=n_chunks)
        return jax.tree.map(lambda x: x.reshape((x.shape[0] * x.shape[1],) + x.shape[2:]), frames)

    # --- evaluation -----------------------------------------------------------------------
    def evaluate(self, act_fn: Callable, key: jax.Array) -> jax.Array:
        """Task performance of ``act_fn(state [E], key) -> action [E, a]`` alone on
        ``n_eval_episodes`` fresh episodes (``evaluate_counted``'s first value)."""
        return self.evaluate_counted(act_fn, key)[0]

    def evaluate_counted(self, act_fn: Callable, key: jax.Array):
        """``(task performance, non-finite episodes)`` of ``act_fn`` alone on
        ``n_eval_episodes`` fresh episodes (one each, at most ``eval_steps`` steps): the
        success rate, or the mean undiscounted return. An episode whose return is not
        finite (NaN physics, an infinite reward) is counted; it stays in a success rate as a
        failure and is left out of a mean return (NaN when no episode is finite)."""
        def body(ev, _):
            return self.eval_land(ev, self.step_batch(ev.state, self.eval_act(act_fn, ev))), None

        ev, _ = jax.lax.scan(body, self.eval_begin(key), None, length=self.cfg.eval_steps,
                             unroll=self.cfg.scan_unroll)
        return self.eval_result(ev)

    # An evaluation in parts, so that a collection round can step its envs with it
    # (``collect_round(..., evaluation=(act_fn, key))``): the same episodes, keys and
    # performance as ``evaluate_counted``.
    def eval_begin(self, key: jax.Array) -> Evaluation:
        """The evaluation's fresh episodes, from ``key`` as ``evaluate_counted`` draws them."""
        e = self.cfg.n_eval_episodes
        k_reset, key = jax.random.split(key)
        zeros = jnp.zeros((e,), jnp.float32)
        return Evaluation(self.reset_batch(k_reset, e), jnp.zeros((e,), bool), zeros, zeros,
                          jnp.zeros((), jnp.int32), jax.random.split(key, self.cfg.eval_steps))

    def eval_live(self, ev: Evaluation) -> jax.Array:
        """Whether the evaluation has steps left that can change its result."""
        return (ev.t < self.cfg.eval_steps) & ~jnp.all(ev.finished)

    def eval_act(self, act_fn: Callable, ev: Evaluation) -> jax.Array:
        """``act_fn``'s actions ``[e, a]`` for the evaluation's current step."""
        return act_fn(ev.state, ev.keys[jnp.minimum(ev.t, self.cfg.eval_steps - 1)])

    def eval_land(self, ev: Evaluation, nxt) -> Evaluation:
        """The evaluation after a step to ``nxt``; a step past ``eval_steps`` changes only the
        states (it happens when the evaluation shares a loop that runs longer)."""
        in_time = ev.t < self.cfg.eval_steps
        live = ~ev.finished & in_time
        ret = ev.ret + jnp.where(live, nxt.reward, 0.0)
        done = nxt.done > 0.5
        success = jnp.where(live & done, nxt.info["success"] if "success" in nxt.info else 0.0, ev.success)
        return ev._replace(state=nxt, finished=ev.finished | (in_time & done), ret=ret, success=success,
                           t=ev.t + 1)

    def eval_result(self, ev: Evaluation):
        """``(task performance, non-finite episodes)`` of a finished evaluation."""
        finite = jnp.isfinite(ev.ret)
        n_bad = jnp.sum((~finite).astype(jnp.int32))
        if self.cfg.task_metric == "success":
            return jnp.mean(jnp.where(jnp.isfinite(ev.success), ev.success, 0.0)), n_bad
        n_ok = jnp.sum(finite.astype(jnp.float32))
        mean = jnp.sum(jnp.where(finite, ev.ret, 0.0)) / jnp.maximum(n_ok, 1.0)
        return jnp.where(n_ok > 0, mean, jnp.nan), n_bad

    def policy_act_fn(self, learner: Learner, method: str, hp):
        def act(state, key):
            means = self.member_means(learner.policy_params, normalize.normalize(learner.stats, state.obs),
                                      method, hp)
            return self.space.act(self.policy_mean(means, method, hp))
        return act

    def expert_act_fn(self):
        def act(state, key):
            n = state.obs.shape[0]
            return self._expert(state, jax.random.split(key, n))
        return act
