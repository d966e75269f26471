"""The DAgger loop: an initial dataset, then K iterations of collect / aggregate / retrain.

``make_session(env, expert, cfg)`` returns a ``Session`` of pure functions:

* ``init(hp, key) -> (state, metrics)``: expert-driven initial dataset D (N0 = B x
  initial_steps samples), BC (and RND) trained on it, thresholds, evaluation: iteration 0;
* ``iterate(hp, state) -> (state, metrics)``: one iteration of Algorithms 1-3: collect until
  T labelled samples are aggregated into D (whole episodes from fresh resets, the same
  protocol for every method: ``rollout``), retrain BC (and the RND predictor), recompute the
  thresholds as factor x mean(measure over D's held-out slice, ``thresholds``), evaluate the
  policy alone;
* ``run(hp, key) -> (state, metrics [K+1])``: the whole session as one ``lax.scan``;
* ``evaluate_expert(key)``: the expert-only reference row;
* ``bc_row(hp, s0, m0)``: BC's whole session from another method's initial state;
* ``init_lanes(hps, key, over)``: ``init`` of several methods' lanes of one seed, their D0
  and first fit computed once;
* ``halves``: ``init``, ``iterate``, ``init_lanes`` and ``iterate_rows`` cut after their fit
  (``RoundHalves``): each returns ``(state, Fitted)``, and ``finish(hp, state, fitted)`` is
  the evaluation (with ``cfg.eval_in_collection``, the next round's collection) that
  completes them. A program can so compile the evaluation once for both ``init`` and
  ``iterate``, where each otherwise holds a copy of it.

Every function is jittable and vmappable: seeds are ``vmap`` over keys, a grid is ``vmap``
over ``HyperParams``; ``run_seeds`` does both with a host loop that can checkpoint.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import Any, Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from rnd_dagger_jax import bc, gates, networks, normalize, rnd, spaces, thresholds
from rnd_dagger_jax import buffer as buffer_lib
from rnd_dagger_jax.config import (ANY, METHODS, HyperParams, SessionConfig, strong, validate_config,
                                   validate_hyperparams, validate_triggers)
from rnd_dagger_jax.rollout import Counters, Learner, Rollout, RolloutCarry, RoundStats


@struct.dataclass
class SessionState:
    iteration: jax.Array  # [] int32: collection rounds done
    key: jax.Array
    policy: bc.TrainState  # [N members]
    rnd: rnd.RNDState
    stats: normalize.ObsStats
    thresholds: thresholds.Thresholds
    buffer: buffer_lib.Buffer
    carry: RolloutCarry  # fresh resets: where the next round's episodes start
    counters: Counters
    # With ``cfg.eval_in_collection``: the round collected after the last fit (in the buffer
    # and counters already, fitted by the next ``iterate``, which reports it); else None.
    # ``carry`` is then the carry that round started from, with its last episode ids.
    collected: Optional[RoundStats] = None


@struct.dataclass
class IterationMetrics:
    """Per seed, after an iteration; counts are cumulative over the session."""

    iteration: jax.Array
    dataset_size: jax.Array
    task_performance: jax.Array
    context_switches: jax.Array
    expert_frames: jax.Array
    total_expert_time: jax.Array
    watched_frames: jax.Array
    env_steps: jax.Array
    episodes: jax.Array
    rejected_nonfinite: jax.Array
    collection_steps: jax.Array  # frames of this iteration's collection (per env)
    # this round's collection (RoundStats; zeros for iteration 0 and methods that do not collect)
    labels_added: jax.Array  # T unless the step cap stopped the round first
    round_frames: jax.Array
    episodes_started: jax.Array
    episodes_finished: jax.Array
    episodes_cut: jax.Array  # episodes stopped at SessionConfig.episode_limit before their end
    frame_reached: jax.Array
    alarm_frames: jax.Array
    nonfinite_measures: jax.Array
    nonfinite_obs: jax.Array  # collection frames whose observation was not finite
    labels_out_of_bounds: jax.Array  # labels outside the action space (D0's for iteration 0)
    nonfinite_returns: jax.Array  # evaluation episodes whose return was not finite
    bc_loss: jax.Array
    rnd_loss: jax.Array
    thresholds: thresholds.Thresholds


def iteration_metrics(s, perf, r: RoundStats, bc_loss, rnd_loss) -> IterationMetrics:
    """An iteration's metrics from a state with ``iteration``, ``buffer``, ``counters`` and
    ``thresholds`` (a ``SessionState``, the host-side gate's ``HostState``), ``perf`` =
    ``(task performance, non-finite evaluation returns)`` and the round's ``RoundStats``."""
    c = s.counters
    return IterationMetrics(
        iteration=s.iteration, dataset_size=s.buffer.count, task_performance=perf[0],
        context_switches=c.context_switches, expert_frames=c.expert_frames,
        total_expert_time=c.total_expert_time, watched_frames=c.watched_frames,
        env_steps=c.env_steps, episodes=c.episodes, rejected_nonfinite=c.rejected_nonfinite,
        collection_steps=r.steps, labels_added=r.labels, round_frames=r.frames,
        episodes_started=r.episodes_started, episodes_finished=r.episodes_finished,
        episodes_cut=r.episodes_cut, frame_reached=r.frame_reached, alarm_frames=r.alarm_frames,
        nonfinite_measures=r.nonfinite_measures, nonfinite_obs=r.nonfinite_obs,
        labels_out_of_bounds=r.labels_out_of_bounds, nonfinite_returns=perf[1],
        bc_loss=bc_loss, rnd_loss=rnd_loss, thresholds=s.thresholds,
    )


@struct.dataclass
class Fitted:
    """What ``finish`` reads besides the state, once a fit has run: the round that was
    fitted (D0's for iteration 0), the fit's losses and the evaluation's key."""

    round: RoundStats
    bc_loss: jax.Array
    rnd_loss: jax.Array
    k_eval: jax.Array


class RoundHalves(NamedTuple):
    """``Session``'s functions cut after their fit: ``init(hp, key)``, ``iterate(hp, s)``,
    ``init_lanes(hps, key, over)`` and ``iterate_rows(hps, s, methods)`` return ``(state,
    Fitted)``; ``finish(hp, s, fitted) -> (state, metrics)`` completes one lane (vmap or map
    it for lanes). ``Session.init(hp, key)`` is ``finish(hp, *init(hp, key))``, and so for
    the others: the same values, as the session computes them itself."""

    init: Callable
    iterate: Callable
    finish: Callable
    init_lanes: Callable
    iterate_rows: Callable


class LearnerParts(NamedTuple):
    """What a learner is before any data: what ``learn`` fits (fields of ``SessionState``)."""

    policy: bc.TrainState
    rnd: rnd.RNDState
    stats: normalize.ObsStats
    thresholds: thresholds.Thresholds
    buffer: buffer_lib.Buffer


class FitParts(NamedTuple):
    """``Session.fit_parts``: what ``learn`` fits on, and its two fits as functions."""

    stats: normalize.ObsStats
    start: bc.TrainState  # the policy members the BC fit starts from
    fit_bc: Callable  # (members, first=0) -> (fitted members, loss [N]): members first.. of the N
    fit_rnd: Callable  # () -> (RNDState, loss)


class Session(NamedTuple):
    cfg: SessionConfig
    init: Callable
    iterate: Callable
    run: Callable
    evaluate_expert: Callable
    trace: Callable
    rollout: Rollout
    bc_row: Callable
    learn: Callable  # (hp, state, key, first=False) -> (state, bc_loss, rnd_loss)
    new_learner: Callable  # (hp, k_policy, k_rnd) -> LearnerParts before any data
    init_lanes: Callable  # (hps [M], key, over) -> init of M lanes of one seed, D0 and first fit shared
    fit_parts: Callable  # (hp, state, key, first=False) -> FitParts: learn's fits, unrun (profiling)
    iterate_rows: Callable  # (hps [M], state [M], methods) -> iterate of M lanes, each fit over its readers
    halves: RoundHalves  # the functions above cut after their fit, and the evaluation that ends them


def validate(cfg: SessionConfig, hp: Optional[HyperParams], env, expert) -> int:
    """All checks that can be made before compiling. Returns the observation size."""
    validate_config(cfg)
    if hp is not None:
        validate_hyperparams(hp, any_method=cfg.method == ANY, any_methods=cfg.any_methods)
        validate_triggers(hp, cfg.method, cfg.zero_factor)
    state = jax.eval_shape(env.reset, jax.random.key(0))
    if state.obs.ndim != 1:
        raise ValueError(f"env.reset(key).obs has shape {state.obs.shape}; expected a flat [obs_dim] vector")
    obs_dim = int(state.obs.shape[0])
    if cfg.obs_size is not None and cfg.obs_size != obs_dim:
        raise ValueError(
            f"SessionConfig.obs_size = {cfg.obs_size} does not match the env's observation "
            f"size {obs_dim}; allowed: {obs_dim} or None"
        )
    size = cfg.action_space.size
    env_size = getattr(env, "action_size", size)
    if env_size != size:
        raise ValueError(
            f"SessionConfig.action_space has size {size} but env.action_size is {env_size}"
        )
    validate_action_space(cfg.action_space, env)
    a = jax.eval_shape(expert, state, jax.random.key(0))
    if tuple(a.shape) != (size,):
        raise ValueError(
            f"expert(state, key) returned an action of shape {tuple(a.shape)}; expected "
            f"({size},) for action_space {cfg.action_space}"
        )
    if cfg.method == "hg_dagger" and "risk" not in state.info:
        raise ValueError("method 'hg_dagger' needs the env to provide state.info['risk']")
    if cfg.goal_slice is not None and max(cfg.goal_slice[1], cfg.achieved_slice[1]) > obs_dim:
        raise ValueError(
            f"SessionConfig.goal_slice = {cfg.goal_slice!r} / achieved_slice = {cfg.achieved_slice!r} "
            f"reach past the observation size {obs_dim}")
    rnd.validate_input(cfg, obs_dim)
    if cfg.task_metric == "success" and "success" not in state.info:
        raise ValueError(
            "SessionConfig.task_metric = 'success' needs state.info['success'] from the env; "
            "allowed for this env: 'return'"
        )
    return obs_dim


def validate_action_space(space: spaces.ActionSpace, env) -> None:
    """Refuse a space that contradicts what the env declares (``envs.protocol``:
    ``discrete_actions``, ``action_low``/``action_high``)."""
    parts = spaces.parts_of(space)
    discrete = getattr(env, "discrete_actions", None)
    name = type(env).__name__
    if discrete is True and any(isinstance(p, spaces.Box) for p in parts):
        raise ValueError(
            f"SessionConfig.action_space = {space!r} has continuous (Box) parts but {name} has "
            f"discrete actions; allowed: {spaces.for_env(env)!r} (spaces.for_env(env))")
    if discrete is False and any(isinstance(p, spaces.Keys) for p in parts):
        raise ValueError(
            f"SessionConfig.action_space = {space!r} has key (Keys) parts but {name} has "
            f"continuous actions; allowed: {spaces.for_env(env)!r} (spaces.for_env(env))")
    if isinstance(space, spaces.Box) and (hasattr(env, "action_low") or hasattr(env, "action_high")):
        want = spaces.for_env(env)
        if space.bounds()[0].tolist() != want.bounds()[0].tolist() or \
                space.bounds()[1].tolist() != want.bounds()[1].tolist():
            raise ValueError(
                f"SessionConfig.action_space = {space!r} does not have {name}'s action bounds "
                f"low = {want.low}, high = {want.high}; allowed: {want!r} (spaces.for_env(env))")


def learner_of(s: SessionState) -> Learner:
    """What a rollout frame needs of a session state's learner."""
    return Learner(s.policy.params, s.rnd, s.stats, s.thresholds)


def make_session(env, expert: Callable, cfg: SessionConfig, hp: Optional[HyperParams] = None) -> Session:
    """Build the session's pure functions. ``hp``, if given, is validated now too."""
    obs_dim = validate(cfg, hp, env, expert)
    space = cfg.action_space
    method = cfg.method
    trains_rnd = gates.computes_rnd(cfg)
    policy_net = networks.policy_network(cfg.policy_hidden, space.out_size)
    rnd_target, rnd_predictor = networks.rnd_networks(cfg.rnd_hidden, cfg.rnd_layers, cfg.rnd_out)
    ro = Rollout(env, expert, cfg, policy_net, rnd_target, rnd_predictor)
    rnd_spec = rnd.input_spec(cfg)
    rnd_in = rnd.input_width(rnd_spec, obs_dim, cfg.history_length + 1)

    zero_off = cfg.zero_factor == "off"

    heldout = cfg.threshold_rows == "heldout"

    def calibration_rows(buf):
        """The rows whose measures set the thresholds (SessionConfig.threshold_rows)."""
        return buffer_lib.heldout(buf) if heldout else buffer_lib.valid(buf)

    def fit_rows(buf):
        """The rows the policy and the RND predictor train on (None: every valid row)."""
        return buffer_lib.training_rows(buf, buffer_lib.heldout(buf)) if heldout else None

    def dataset_means(hp, policy_params, rnd_state, stats, buf) -> thresholds.DatasetMeans:
        valid = calibration_rows(buf)
        means = ro.member_means(policy_params, normalize.normalize(stats, buf.obs), method, hp)
        disc = spaces.discrepancy(buf.action, ro.policy_mean(means, method, hp))
        doubt = spaces.doubt(means)
        if trains_rnd:
            err = ro.rnd_error(rnd_state, rnd.features(rnd_spec, stats, rnd.inputs(buf)), method, hp)
        else:
            err = jnp.zeros_like(disc)
        m = lambda v: thresholds.masked_mean(v, valid)
        return thresholds.DatasetMeans(rnd_error=m(err), discrepancy=m(disc), doubt=m(doubt))

    def reads(hp):
        """``(ensemble, rnd)``: whether a lane of ``hp``'s method keeps the fit of every
        policy member and of the RND predictor. With ``method_branches`` only a method
        that reads them does (the others keep member 0's fit, the members past it and the
        RND predictor as they were); without, every lane fits everything."""
        if not cfg.method_branches:
            return True, trains_rnd
        return (gates.prop(method, "uses_ensemble_doubt", hp),
                gates.prop(method, "uses_rnd", hp) if trains_rnd else False)

    def fit_parts(hp: HyperParams, s, key: jax.Array, first: bool = False) -> FitParts:
        """The pieces of ``learn``'s fit on the aggregated D, unrun: the observation
        statistics, the policy the fit starts from, and the BC and RND predictor fits as
        functions (``FitParts``). ``first``: the fit on D0 (``bc_updates_initial`` /
        ``rnd_updates_initial`` steps)."""
        bc_updates = (cfg.bc_updates_initial or cfg.bc_updates) if first else cfg.bc_updates
        rnd_updates = (cfg.rnd_updates_initial or cfg.rnd_updates) if first else cfg.rnd_updates
        k_init, k_bc, k_rnd = jax.random.split(key, 3)
        stats = normalize.compute_stats(s.buffer.obs, s.buffer.count)
        policy = s.policy
        if cfg.bc_from_scratch:
            policy = bc.init_members(policy_net, k_init, obs_dim, cfg.n_members, hp.bc_lr)
        relabel = None
        if cfg.goal_slice is not None:
            relabel = (cfg.goal_slice, cfg.achieved_slice, hp.hindsight_prob)
        rows = fit_rows(s.buffer)
        fit_bc = lambda p, first=0: bc.train(policy_net, space, p, s.buffer, stats, k_bc, bc_updates,
                                             cfg.bc_batch_size, relabel, rows, key_members=cfg.n_members,
                                             first_member=first)
        fit_rnd = lambda: rnd.train(rnd_target, rnd_predictor, s.rnd, s.buffer,
                                    stats, k_rnd, rnd_updates, cfg.rnd_batch_size, rnd_spec, rows)
        return FitParts(stats, policy, fit_bc, fit_rnd)

    def fit(hp: HyperParams, s, key: jax.Array, first: bool, every_member, with_rnd):
        """The fits of ``learn`` on the aggregated D: ``(stats, policy, bc loss [N], rnd,
        rnd loss, the policy the fit started from)``. ``every_member`` (a traced bool, or
        True) fits all N policy members, else member 0 alone (its minibatches as in the N
        fit; the others as they were, the loss member 0's); ``with_rnd`` likewise for the
        RND predictor."""
        stats, policy, fit_bc, fit_rnd = fit_parts(hp, s, key, first)

        def first_member(p):
            p0, loss0 = fit_bc(jax.tree.map(lambda x: x[:1], p))
            return (jax.tree.map(lambda full, x: full.at[:1].set(x), p, p0),
                    jnp.broadcast_to(loss0, (cfg.n_members,)))
        no_rnd = lambda: (s.rnd, jnp.zeros((), jnp.float32))
        fitted_policy, bc_loss = (fit_bc(policy) if every_member is True
                                  else jax.lax.cond(every_member, fit_bc, first_member, policy))
        rnd_state, rnd_loss = (fit_rnd() if with_rnd is True else no_rnd() if with_rnd is False
                               else jax.lax.cond(with_rnd, fit_rnd, no_rnd))
        return stats, fitted_policy, bc_loss, rnd_state, rnd_loss, policy

    def fitted(hp: HyperParams, s, fit_out):
        """``s`` with a fit's outputs and the thresholds ``hp`` sets on them:
        ``(state, bc loss, rnd loss)``, as ``learn`` returns."""
        stats, policy, bc_loss, rnd_state, rnd_loss, _ = fit_out
        th = thresholds.compute(hp, dataset_means(hp, policy.params, rnd_state, stats, s.buffer), zero_off)
        s = s.replace(policy=policy, rnd=rnd_state, stats=stats, thresholds=th)
        return s, jnp.mean(bc_loss), rnd_loss

    def learn(hp: HyperParams, s, key: jax.Array, first: bool = False):
        """Aggregated D -> observation statistics, BC, RND predictor, thresholds.
        ``first``: the fit on D0, with ``bc_updates_initial`` / ``rnd_updates_initial`` steps.
        ``s`` is any state with ``LearnerParts``' fields (a ``SessionState``, the host-side
        gate's ``HostState``); returns ``(s with them refitted, bc loss, rnd loss)``. Each
        lane fits what its method reads (``reads``)."""
        return fitted(hp, s, fit(hp, s, key, first, *reads(hp)))

    def kept(hp: HyperParams, s, fit_out):
        """What ``learn`` would have given a lane of ``hp``'s method from a fit of every
        member and the RND predictor (``fit_out``) of the state ``s`` before it (``reads``)."""
        stats, policy, bc_loss, rnd_state, rnd_loss, start = fit_out
        ensemble, with_rnd = reads(hp)
        if ensemble is not True:
            first = jax.tree.map(lambda before, full: before.at[:1].set(full[:1]), start, policy)
            policy = select_tree(ensemble, policy, first)
            bc_loss = jnp.where(ensemble, bc_loss, bc_loss[0])
        if not isinstance(with_rnd, bool):  # a traced choice; a static one is the fit's already
            rnd_state = select_tree(with_rnd, rnd_state, s.rnd)
            rnd_loss = jnp.where(with_rnd, rnd_loss, 0.0)
        return stats, policy, bc_loss, rnd_state, rnd_loss, start

    def new_learner(hp: HyperParams, k_policy: jax.Array, k_rnd: jax.Array) -> LearnerParts:
        """The learner before any data: fresh policy members and RND, identity statistics,
        zero thresholds, an empty buffer of ``cfg.buffer_capacity`` rows."""
        zero = jnp.zeros((), jnp.float32)
        return LearnerParts(
            policy=bc.init_members(policy_net, k_policy, obs_dim, cfg.n_members, hp.bc_lr),
            rnd=rnd.init(rnd_target, rnd_predictor, k_rnd, rnd_in, hp.rnd_lr),
            stats=normalize.identity_stats(obs_dim),
            thresholds=thresholds.Thresholds(zero, zero, zero, zero, zero),
            buffer=buffer_lib.init(cfg.buffer_capacity, obs_dim, space.size, ro.rnd_width(obs_dim)),
        )

    def initial_dataset(hp: HyperParams, key: jax.Array):
        """A fresh learner and D0: ``(state, D0's RoundStats, learn key, evaluation key)``."""
        k_carry, k_pol, k_rnd, k_learn, k_eval, k_d0, key = jax.random.split(key, 7)
        s = SessionState(
            iteration=jnp.zeros((), jnp.int32),
            key=key,
            **new_learner(hp, k_pol, k_rnd)._asdict(),
            carry=ro.init_carry(k_carry, first_episode=1 << 24),  # D0's episodes come first
            counters=Counters.zeros(),
        )
        # The initial dataset: the expert drives its own envs (whole episodes from reset);
        # its cost is not part of the session's counts, but rows it refused (NaN) are.
        d0_carry = ro.init_carry(k_d0, cfg.initial_envs or cfg.n_envs)
        _, buf, d0, d0_round = ro.collect("expert", hp, learner_of(s), 1.0, d0_carry, s.buffer,
                                          s.counters, cfg.initial_size, cfg.initial_steps,
                                          max_quota=cfg.initial_size)
        s = s.replace(buffer=buf, counters=s.counters.replace(rejected_nonfinite=d0.rejected_nonfinite))
        return s, d0_round, k_learn, k_eval

    # cfg.eval_in_collection: each fit's evaluation runs in the next round's collection
    # (``evaluated``); a method that never collects has no collection to run it in
    in_collection = cfg.eval_in_collection and (method == ANY or gates.prop(method, "collects", None))

    def evaluated(hp: HyperParams, s, k_eval, metrics):
        """``s`` after its fit, evaluated: ``(state, metrics(perf))``. With
        ``in_collection`` the evaluation runs in the next round's collection (round
        ``s.iteration + 1``, none after round K: a quota of 0), which ``s`` then holds
        (``SessionState.collected``); ``metrics`` is taken of ``s`` before it."""
        act = ro.policy_act_fn(learner_of(s), method, hp)
        if not in_collection:
            return s, metrics(s, ro.evaluate_counted(act, k_eval))
        nxt = s.iteration + 1
        # DAgger's mixing: collection round i = 1, 2, ... drives with beta0^(i-1)
        beta = hp.beta0 ** s.iteration.astype(jnp.float32)
        quota = jnp.where(gates.prop(method, "collects", hp) & (nxt <= cfg.n_iterations),
                          cfg.samples_per_iteration, 0).astype(jnp.int32)
        carry, buf, counters, r, perf = ro.collect_round(
            method, hp, learner_of(s), beta, s.carry, s.buffer, s.counters, quota, cfg.step_cap,
            evaluation=(act, k_eval), max_quota=cfg.samples_per_iteration)
        m = metrics(s, perf)
        return s.replace(buffer=buf, counters=counters, carry=s.carry.replace(episode=carry.episode),
                         collected=r), m

    def finish(hp: HyperParams, s, f: Fitted):
        """A fitted state evaluated (``evaluated``), its metrics those of ``f``'s round."""
        return evaluated(hp, s, f.k_eval, lambda s, perf: iteration_metrics(s, perf, f.round, f.bc_loss, f.rnd_loss))

    def first_fitted(learned, d0_round, k_eval):
        """The state after the fit on D0 and its ``Fitted``. With ``in_collection`` the
        state holds a (zero) collected round already, as every later fitted state does, so
        that one ``finish`` serves both."""
        s, bc_loss, rnd_loss = learned
        if in_collection:
            s = s.replace(collected=RoundStats.zeros())
        return s, Fitted(d0_round.of_initial_dataset(), bc_loss, rnd_loss, k_eval)

    def init_fitted(hp: HyperParams, key: jax.Array):
        s, d0_round, k_learn, k_eval = initial_dataset(hp, key)
        return first_fitted(learn(hp, s, k_learn, first=True), d0_round, k_eval)

    def init(hp: HyperParams, key: jax.Array):
        return finish(hp, *init_fitted(hp, key))

    def over_lanes(f, over: str):
        """``f(hp, *rest)`` of one lane, over lanes (a leading ``[M]`` axis) by ``vmap`` or
        ``map`` (``lax.map``)."""
        return jax.vmap(f) if over == "vmap" else lambda *a: jax.lax.map(lambda x: f(*x), a)

    def init_lanes_fitted(hps: HyperParams, key: jax.Array, over: str = "vmap"):
        """``init_lanes`` cut after the fit: ``(state [M], Fitted [M])``."""
        hp0 = jax.tree.map(lambda x: x[0], hps)
        s, d0_round, k_learn, k_eval = initial_dataset(hp0, key)
        fit_out = fit(hp0, s, k_learn, True, True, trains_rnd)
        return over_lanes(lambda hp: first_fitted(fitted(hp, s, kept(hp, s, fit_out)), d0_round, k_eval), over)(hps)

    def init_lanes(hps: HyperParams, key: jax.Array, over: str = "vmap"):
        """``init`` of several lanes of one seed (``hps`` with a leading ``[M]`` axis; every
        lane's ``bc_lr``, ``rnd_lr`` and ``hindsight_prob`` equal: ``shares_first_fit``):
        their D0 and first fit depend on the seed alone, so they are computed once (every
        member and the RND predictor), and each lane keeps what ``learn`` would have given
        it, then sets its thresholds and is evaluated, ``over`` the lanes by ``vmap`` or
        ``map`` (``lax.map``). Equal to ``vmap(init, (0, None))`` on every field (the fitted
        parameters to float32 rounding: the fit's batch differs)."""
        return over_lanes(finish, over)(hps, *init_lanes_fitted(hps, key, over))

    def begin_round(hp: HyperParams, s: SessionState):
        """``iterate`` up to its fit: the round's T labels aggregated into D (collected now,
        or by the last evaluation with ``in_collection``). Returns ``(state, RoundStats, the
        carry the round ran from (None for a method that never collects), (learn key,
        evaluation key, next round's key))``."""
        k_learn, k_eval, k_next, key = jax.random.split(s.key, 4)
        s = s.replace(key=key)
        r, carry = RoundStats.zeros(), None
        collects = gates.prop(method, "collects", hp)
        if method == ANY or collects:
            if in_collection:  # the round was collected by the last evaluation (``evaluated``)
                carry, r = s.carry, s.collected
            else:
                # DAgger's mixing: collection round i = 1, 2, ... drives with beta0^(i-1).
                beta = hp.beta0 ** s.iteration.astype(jnp.float32)
                quota = jnp.where(collects, cfg.samples_per_iteration, 0).astype(jnp.int32)
                carry, buf, counters, r = ro.collect_round(
                    method, hp, learner_of(s), beta, s.carry, s.buffer, s.counters, quota, cfg.step_cap,
                    max_quota=cfg.samples_per_iteration)
                s = s.replace(buffer=buf, counters=counters)
        return s, r, carry, (k_learn, k_eval, k_next)

    def end_fit(s: SessionState, r, carry, keys, bc_loss, rnd_loss):
        """``iterate`` after its fit, up to the evaluation: the next round's fresh resets,
        the iteration counted. Returns ``(state, Fitted)``."""
        if carry is not None:  # the next round starts from fresh resets; episode ids keep growing
            s = s.replace(carry=ro.init_carry(keys[2], first_episode=jnp.max(carry.episode) + 1))
        return s.replace(iteration=s.iteration + 1), Fitted(r, bc_loss, rnd_loss, keys[1])

    def iterate_fitted(hp: HyperParams, s: SessionState):
        s, r, carry, keys = begin_round(hp, s)
        bc_loss = rnd_loss = jnp.zeros((), jnp.float32)
        if carry is not None:
            collects = gates.prop(method, "collects", hp)
            # under ANY, BC's lanes keep the policy of iteration 0, as BC does (with
            # method_branches they skip the refit: bc and rnd loss 0, as a BC session's)
            if cfg.method_branches:
                zero = jnp.zeros((), jnp.float32)
                s, bc_loss, rnd_loss = jax.lax.cond(collects, lambda s: learn(hp, s, keys[0]),
                                                    lambda s: (s, zero, zero), s)
            else:
                learned, bc_loss, rnd_loss = learn(hp, s, keys[0])
                s = select_tree(collects, learned, s)
        return end_fit(s, r, carry, keys, bc_loss, rnd_loss)

    def iterate(hp: HyperParams, s: SessionState):
        return finish(hp, *iterate_fitted(hp, s))

    def iterate_rows(hps: HyperParams, s: SessionState, methods):
        """``iterate`` of one seed's lanes of ``methods`` (static names, row i of
        ``methods[i]``; ``hps`` and ``s`` with a leading ``[M]`` axis; a ``method="any"``
        session), vmapped, each fit batched over the rows that read it (``reads``): the
        policy's first member over the rows that collect, its other members over
        Ensemble-DAgger's rows, the RND predictor over RND-DAgger's. The same sessions as
        ``iterate`` with ``method_branches`` mapped over the rows (to float32 rounding: the
        fits' batches differ), where a vmapped ``iterate`` fits every member and the
        predictor in every lane."""
        return jax.vmap(finish)(hps, *iterate_rows_fitted(hps, s, methods))

    def iterate_rows_fitted(hps: HyperParams, s: SessionState, methods):
        """``iterate_rows`` cut after the fits: ``(state [M], Fitted [M])``."""
        if method != ANY:
            raise ValueError(f"iterate_rows: the session's method is {method!r}; allowed: {ANY!r}")
        unknown = [m for m in methods if m not in gates.METHOD_PROPERTIES]
        if unknown or len(methods) != jax.tree.leaves(hps)[0].shape[0]:
            raise ValueError(f"iterate_rows: methods {list(methods)} must name each of the "
                             f"{jax.tree.leaves(hps)[0].shape[0]} rows; allowed: {', '.join(METHODS)}")
        s, r, carry, keys = jax.vmap(begin_round)(hps, s)
        prop = lambda m, name: getattr(gates.METHOD_PROPERTIES[m], name)
        refit = [i for i, m in enumerate(methods) if prop(m, "collects")]
        members = [i for i in refit if prop(methods[i], "uses_ensemble_doubt")] if cfg.n_members > 1 else []
        predictor = [i for i in refit if prop(methods[i], "uses_rnd")] if trains_rnd else []
        rows = lambda tree, idx: (tree if list(idx) == list(range(len(methods)))  # every row: no gather
                                  else jax.tree.map(lambda x: x[np.asarray(idx)], tree))

        def fit_members(first, stop):
            def one(hp, s, key):
                parts = fit_parts(hp, s, key)
                return parts.fit_bc(jax.tree.map(lambda x: x[first:stop], parts.start), first)
            return jax.vmap(one)
        parts = jax.vmap(lambda hp, s, key: fit_parts(hp, s, key)[:2])(hps, s, keys[0])
        stats, policy = parts
        bc_loss = jnp.zeros((len(methods), cfg.n_members), jnp.float32)
        rnd_state, rnd_loss = s.rnd, jnp.zeros((len(methods),), jnp.float32)
        at = lambda idx, lo=None, hi=None: (np.asarray(idx), slice(lo, hi))
        if refit:
            p0, loss0 = fit_members(0, 1)(*rows((hps, s, keys[0]), refit))
            policy = jax.tree.map(lambda full, x: full.at[at(refit, 0, 1)].set(x), policy, p0)
            bc_loss = bc_loss.at[np.asarray(refit)].set(jnp.broadcast_to(loss0, (len(refit), cfg.n_members)))
        if members:
            pm, loss_m = fit_members(1, cfg.n_members)(*rows((hps, s, keys[0]), members))
            policy = jax.tree.map(lambda full, x: full.at[at(members, 1)].set(x), policy, pm)
            bc_loss = bc_loss.at[at(members, 1)].set(loss_m)
        if predictor:
            fitted_rnd, loss_r = jax.vmap(lambda hp, s, key: fit_parts(hp, s, key).fit_rnd())(
                *rows((hps, s, keys[0]), predictor))
            rnd_state = jax.tree.map(lambda full, x: full.at[np.asarray(predictor)].set(x), rnd_state, fitted_rnd)
            rnd_loss = rnd_loss.at[np.asarray(predictor)].set(loss_r)
        learned, bc_mean, rnd_loss = jax.vmap(lambda hp, s, *out: fitted(hp, s, out))(
            hps, s, stats, policy, bc_loss, rnd_state, rnd_loss, policy)
        # rows that never collect (BC) keep their state, as ``iterate`` keeps it
        keep = np.asarray([i in refit for i in range(len(methods))])
        s = jax.tree.map(lambda a, b: jnp.where(keep.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), learned, s)
        zero = jnp.zeros_like(rnd_loss)
        return jax.vmap(end_fit)(s, r, carry, keys, jnp.where(keep, bc_mean, zero), jnp.where(keep, rnd_loss, zero))

    def run(hp: HyperParams, key: jax.Array):
        s, m0 = init(hp, key)
        s, ms = jax.lax.scan(lambda s, _: iterate(hp, s), s, None, length=cfg.n_iterations)
        return s, jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), m0, ms)

    def bc_row(hp: HyperParams, s0: SessionState, m0: IterationMetrics):
        """Method BC's whole session (metrics ``[K+1]``) from the initial state ``s0`` and
        metrics ``m0`` of a method that fits its first policy as BC does (same ``bc_lr``,
        ``rnd_lr``, ``hindsight_prob``). BC never collects or refits, and a session's keys
        do not depend on its method, so BC's iteration i is the iteration-0 policy evaluated
        on round i's episodes: K evaluations instead of K rounds. ``hp`` is BC's (its
        thresholds are recomputed with it); equal to ``init`` then K ``iterate`` of BC. ``s0``
        may hold round 1 already (``cfg.eval_in_collection``): D0 is the buffer's first
        ``m0.dataset_size`` rows, and the counts are ``m0``'s."""
        c = m0
        s0 = s0.replace(buffer=s0.buffer.replace(count=m0.dataset_size),
                        counters=Counters(c.context_switches, c.expert_frames, c.total_expert_time,
                                          c.watched_frames, c.env_steps, c.episodes, c.rejected_nonfinite))
        means = dataset_means(hp, s0.policy.params, s0.rnd, s0.stats, s0.buffer)
        s0 = s0.replace(thresholds=thresholds.compute(hp, means, zero_off))

        def round_key(key, _):
            _, k_eval, _, key = jax.random.split(key, 4)  # as ``iterate`` splits it
            return key, k_eval

        _, eval_keys = jax.lax.scan(round_key, s0.key, None, length=cfg.n_iterations)
        act = ro.policy_act_fn(learner_of(s0), method, hp)
        perf = jax.vmap(lambda k: ro.evaluate_counted(act, k))(eval_keys)
        rounds = jax.vmap(lambda i, p, q: iteration_metrics(s0.replace(iteration=i), (p, q), RoundStats.zeros(),
                                                     m0.bc_loss, m0.rnd_loss))(
            jnp.arange(1, cfg.n_iterations + 1, dtype=jnp.int32), *perf)
        first = m0.replace(thresholds=s0.thresholds)
        return jax.tree.map(lambda a, b: jnp.concatenate([a[None], b]), first, rounds)

    def evaluate_expert(key: jax.Array):
        return ro.evaluate(ro.expert_act_fn(), key)

    def trace(hp: HyperParams, s: SessionState, n_chunks: int):
        """Frames of a gated rollout from the session's current state (for pictures)."""
        beta = hp.beta0 ** s.iteration.astype(jnp.float32)
        return ro.trace(method, hp, learner_of(s), beta, s.carry, n_chunks)

    return Session(cfg, init, iterate, run, evaluate_expert, trace, ro, bc_row, learn, new_learner,
                   init_lanes, fit_parts, iterate_rows,
                   RoundHalves(init_fitted, iterate_fitted, finish, init_lanes_fitted, iterate_rows_fitted))


SHARED_FIT_FIELDS = ("bc_lr", "rnd_lr", "hindsight_prob")


def shares_first_fit(hps: HyperParams) -> bool:
    """Whether the lanes of ``hps`` (a leading ``[M]`` axis) fit their first policy alike
    (equal ``SHARED_FIT_FIELDS``), so ``Session.init_lanes`` may compute it once."""
    values = [np.asarray(getattr(hps, f)) for f in SHARED_FIT_FIELDS]
    return all(bool((v == v[:1]).all()) for v in values)


def select_tree(pred, on_true, on_false):
    """``on_true`` where the scalar ``pred`` holds (a Python bool short-circuits)."""
    if isinstance(pred, bool):
        return on_true if pred else on_false
    return jax.tree.map(lambda a, b: jnp.where(pred, a, b), on_true, on_false)


def seed_keys(seed: int, n_seeds: int, first: int = 0) -> jax.Array:
    """Typed keys ``[n_seeds]`` of seeds ``first, ..., first + n_seeds - 1`` (each seed
    ``i``'s key is ``fold_in(key(seed), i)``: it does not depend on ``n_seeds``, and
    ``first = 1000`` gives seeds disjoint from the default 0-7, for tuning)."""
    for name, v, least in (("seed", seed, 0), ("n_seeds", n_seeds, 1), ("first", first, 0)):
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < least:
            raise ValueError(f"seed_keys: {name} = {v!r} is invalid; allowed: an int >= {least}")
    return jax.vmap(lambda i: jax.random.fold_in(jax.random.key(seed), i))(
        first + jnp.arange(n_seeds, dtype=jnp.int32))


def check_keys(keys, caller: str = "run_seeds") -> None:
    """Refuse keys that are not a non-empty 1-D array of typed PRNG keys."""
    if not (hasattr(keys, "dtype") and jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key)):
        raise ValueError(f"{caller}: keys must be typed PRNG keys (jax.random.key / seed_keys), got "
                         f"dtype {getattr(keys, 'dtype', type(keys).__name__)}")
    if keys.ndim != 1 or keys.shape[0] == 0:
        raise ValueError(f"{caller}: keys have shape {tuple(keys.shape)}; allowed: [S] with S >= 1 "
                         "(seed_keys(seed, n_seeds))")


def check_point(hp: HyperParams, caller: str = "run_seeds") -> None:
    """Refuse a HyperParams with any leading (batch) axis: one point of scalars only. A
    grid is an explicit call whose axes are checked (``grid.run_grid``), never a shape that
    happens to broadcast (against the envs, say)."""
    for f in dataclasses.fields(HyperParams):
        shape = tuple(np.shape(getattr(hp, f.name)))
        if shape != ():
            raise ValueError(
                f"{caller}: HyperParams.{f.name} has shape {shape}; allowed: a scalar (one point). "
                "For a grid of points, call rnd_dagger_jax.grid.run_grid(session, grid.stack(points), keys)")


def round_warnings(i: int, cfg: SessionConfig, hp: HyperParams, m: IterationMetrics,
                   host: bool = False) -> list:
    """Host-side messages for what went wrong in round ``i`` (``m``: its metrics,
    ``[S]`` leaves, already computed): a quota not filled at the step cap, labels refused
    as non-finite, labels out of the action space, non-finite observations, measures or
    evaluation returns. Empty when the round is clean. ``host``: the round was closed by a
    host-side loop (``host_gate.HostGate``), which has no step cap: the message says so."""
    out = []
    n = int(np.shape(m.labels_added)[0])
    method = cfg.method if cfg.method != ANY else METHODS[int(hp.method)]
    if i > 0 and method != "bc":
        t = cfg.samples_per_iteration
        labels = np.asarray(m.labels_added)
        short = labels < t
        if short.any():
            lo, hi = int(labels[short].min()), int(labels[short].max())
            got = f"{lo}" if lo == hi else f"{lo}-{hi}"
            if host:
                out.append(f"round {i}: closed with {got}/{t} labels (the quota was not filled)")
            else:
                out.append(f"round {i}: {int(short.sum())} of {n} seeds stopped at the step cap "
                           f"({cfg.step_cap} steps per env, SessionConfig.max_steps_per_iteration) with "
                           f"{got}/{t} labels")
    for field, what in (("labels_out_of_bounds", "labels outside the action space "
                                                 f"{cfg.action_space!r} (the policy cannot reach them)"),
                        ("nonfinite_obs", "frames with a non-finite observation"),
                        ("nonfinite_measures", "frames with a non-finite gate measure (the expert drove)"),
                        ("nonfinite_returns", "evaluation episodes with a non-finite return"),
                        ("episodes_cut", f"episodes cut at SessionConfig.episode_limit = {cfg.episode_limit} "
                                         "frames before the env ended them")):
        v = np.asarray(getattr(m, field))
        if v.any():
            out.append(f"round {i}: {int(v.sum())} {what} ({field}, in {int((v > 0).sum())} of {n} seeds)")
    return out


def run_seeds(session: Session, hp: HyperParams, keys: jax.Array,
              callback: Optional[Callable[[int, Any, Any], None]] = None,
              state: Any = None, start_iteration: int = 0):
    """All seeds vmapped in one compiled init and one compiled iteration (donated state).

    ``hp`` is one point (scalar leaves; a grid is ``grid.run_grid``), checked with the
    session's method; ``keys`` is ``[S]`` typed keys (``seed_keys``). The host loop between
    iterations only calls ``callback(i, state, metrics)`` (progress bars, checkpoints) and
    warns (``warnings.warn``, one message per problem: ``round_warnings``) when a round fell
    short of its quota at the step cap, refused labels, or saw non-finite values. Pass
    ``state``/``start_iteration`` to resume. Returns the final state and the list of
    per-iteration metrics (``[n_seeds]`` leaves).
    """
    cfg = session.cfg
    check_keys(keys)
    checked = isinstance(hp, HyperParams) and isinstance(cfg, SessionConfig)  # else a duck-typed session
    if checked:
        check_point(hp)
        validate_hyperparams(hp, any_method=cfg.method == ANY, any_methods=cfg.any_methods)
        validate_triggers(hp, cfg.method, cfg.zero_factor)
        hp = strong(hp)
    init = jax.jit(jax.vmap(session.init, in_axes=(None, 0)))
    step = jax.jit(jax.vmap(session.iterate, in_axes=(None, 0)), donate_argnums=(1,))
    history = []
    rejected = 0

    def report(i, m):
        nonlocal rejected
        if not (checked and isinstance(m, IterationMetrics)):
            return
        msgs = round_warnings(i, cfg, hp, m)
        total = int(np.asarray(m.rejected_nonfinite).sum())  # cumulative over the session
        if total > rejected:
            msgs.append(f"round {i}: {total - rejected} labels refused as non-finite (NaN/inf "
                        "observation or expert action; rejected_nonfinite)")
        rejected = total
        for msg in msgs:
            warnings.warn(msg, RuntimeWarning, stacklevel=3)

    if state is None:
        state, m = init(hp, keys)
        history.append(m)
        report(0, m)
        if callback is not None:
            callback(0, state, m)
        start_iteration = 0
    elif isinstance(state, SessionState):
        rejected = int(np.asarray(state.counters.rejected_nonfinite).sum())
    for i in range(start_iteration, cfg.n_iterations):
        state, m = step(hp, state)
        history.append(m)
        report(i + 1, m)
        if callback is not None:
            callback(i + 1, state, m)
    return state, history


def metrics_to_numpy(history) -> dict:
    """Stack per-iteration metrics into numpy arrays ``[iterations, seeds]``."""
    stacked = jax.tree.map(lambda *xs: np.stack([np.asarray(x) for x in xs]), *history)
    out = {k: v for k, v in vars(stacked).items() if k != "thresholds"}
    out.update({f"threshold_{k}": v for k, v in vars(stacked.thresholds).items()})
    return out
