"""The fair collection protocol and the threshold rule's readings: fresh resets every round,
whole episodes, per-round statistics, held-out thresholds, zero factors, non-finite
measures and returns, seeds."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from envs.toy import PointReach, make_expert
from rnd_dagger_jax import buffer as buffer_lib
from rnd_dagger_jax import gates, spaces, thresholds
from rnd_dagger_jax.config import HyperParams, SessionConfig, validate_triggers
from rnd_dagger_jax.session import make_session, metrics_to_numpy, run_seeds, seed_keys

ENV = PointReach("box")
EXPERT = make_expert(ENV)


# --- gates: alarms and non-finite measures -------------------------------------------------

def test_gate_records_its_alarm_and_a_nonfinite_measure_hands_over():
    g = gates.init_gate((4,))
    err = jnp.array([0.1, 2.0, jnp.nan, jnp.inf])
    g, expert = gates.rnd_dagger_gate(g, err, jnp.float32(1.0), jnp.int32(0))
    assert expert.tolist() == [False, True, True, True]
    assert g.alarm.tolist() == [False, True, True, True]
    assert g.nonfinite.tolist() == [False, False, True, True]
    # a NaN threshold is not finite either; +inf (a criterion turned off) is
    g, expert = gates.lazy_dagger_gate(gates.init_gate((2,)), jnp.array([0.5, 0.5]),
                                       jnp.float32(jnp.nan), jnp.float32(0.1), jnp.int32(0))
    assert expert.tolist() == [True, True] and g.nonfinite.tolist() == [True, True]
    g, expert = gates.ensemble_dagger_gate(gates.init_gate((2,)), jnp.array([5.0, 0.0]), jnp.array([0.1, 3.0]),
                                           jnp.float32(jnp.inf), jnp.float32(1.0), jnp.int32(0))
    assert expert.tolist() == [False, True] and not g.nonfinite.any()


def test_dagger_gate_has_no_alarm():
    g, expert = gates.dagger_gate(gates.init_gate((64,)), jax.random.key(0), jnp.float32(0.5))
    assert expert.any() and not g.alarm.any() and not g.nonfinite.any()


# --- thresholds: zero factors -------------------------------------------------------------

def test_zero_factor_turns_its_criterion_off_or_gives_zero():
    hp = HyperParams.create(lambda_factor=2.0, ensemble_chi_factor=0.0, ensemble_tau_factor=1.5,
                            lazy_beta_h_factor=0.0, lazy_divider=2.0)
    means = thresholds.DatasetMeans(rnd_error=jnp.float32(0.5), discrepancy=jnp.float32(0.2),
                                    doubt=jnp.float32(0.1))
    off = thresholds.compute(hp, means)
    assert float(off.lam) == 1.0 and float(off.tau) == pytest.approx(0.3)
    assert np.isinf(float(off.chi)) and np.isinf(float(off.beta_h)) and np.isinf(float(off.beta_r))
    literal = thresholds.compute(hp, means, zero_off=False)
    assert float(literal.chi) == 0.0 and float(literal.beta_h) == 0.0 and float(literal.beta_r) == 0.0


def test_a_method_with_every_trigger_off_is_refused():
    hp = HyperParams.create(lazy_beta_h_factor=0.0)
    with pytest.raises(ValueError) as e:
        validate_triggers(hp, "lazy_dagger")
    assert str(e.value) == (
        "HyperParams.lazy_beta_h_factor = 0 turns every trigger of 'lazy_dagger' off under "
        "SessionConfig.zero_factor = 'off' (it would never hand the expert control); allowed: a "
        "factor > 0 for lazy_beta_h_factor, or zero_factor = 'literal' (threshold 0)")
    validate_triggers(hp, "lazy_dagger", "literal")  # the literal reading runs
    validate_triggers(hp, "rnd_dagger")  # not Lazy-DAgger's lane
    # under method = 'any', only the lanes of that method count
    stacked = jax.tree.map(lambda *x: jnp.stack(x),
                           HyperParams.create(method="lazy_dagger", lazy_beta_h_factor=1.0),
                           HyperParams.create(method="ensemble_dagger", ensemble_chi_factor=0.0,
                                              ensemble_tau_factor=0.0, lazy_beta_h_factor=0.0))
    with pytest.raises(ValueError, match=r"^HyperParams.ensemble_chi_factor = 0, HyperParams."
                                         r"ensemble_tau_factor = 0 turns every trigger of 'ensemble_dagger'"):
        validate_triggers(stacked, "any")
    cfg = SessionConfig(method="lazy_dagger", action_space=spaces.Box(2), n_envs=2,
                        samples_per_iteration=20, n_iterations=1, initial_steps=5)
    with pytest.raises(ValueError, match="turns every trigger of 'lazy_dagger' off"):
        make_session(ENV, EXPERT, cfg, hp)


@pytest.mark.parametrize("field,value,allowed", [("zero_factor", "zero", "off, literal"),
                                                 ("threshold_rows", "all", "heldout, train")])
def test_protocol_fields_are_validated(field, value, allowed):
    cfg = SessionConfig(method="rnd_dagger", action_space=spaces.Box(2), **{field: value})
    with pytest.raises(ValueError) as e:
        make_session(ENV, EXPERT, cfg)
    assert str(e.value) == f"SessionConfig.{field} = {value!r} is invalid; allowed: {allowed}"


# --- the held-out slice -------------------------------------------------------------------

def test_heldout_slice_is_blocks_of_frames_and_stays_out_of_the_fits():
    n = 200
    buf = buffer_lib.init(256, 1, 1, 0)
    t = jnp.arange(n) % 100
    episode = jnp.arange(n) // 100  # two episodes of 100 frames
    buf, added, _ = buffer_lib.add(buf, jnp.arange(n, dtype=jnp.float32)[:, None], jnp.zeros((n, 1)),
                                   jnp.zeros((n, 0)), jnp.ones(n, bool), jnp.int32(n), episode, t)
    held = np.asarray(buffer_lib.heldout(buf))
    blk = buffer_lib.HOLDOUT_BLOCK
    # episode 0: frames 0..19 (block 0); episode 1: block 9 is at t >= 180, past its end: none
    assert held[:n].nonzero()[0].tolist() == list(range(blk)) and not held[n:].any()
    rows = buffer_lib.training_rows(buf, buffer_lib.heldout(buf))
    assert int(rows.n) == n - blk
    idx = np.asarray(buffer_lib.sample_indices(jax.random.key(0), buf, 4096, rows))
    assert idx.min() >= blk and idx.max() < n and len(set(idx.tolist())) > 150


# --- sessions: fresh resets, whole episodes, round statistics ------------------------------

def config(method, **kw):
    base = dict(method=method, action_space=spaces.Box(2), n_envs=1, samples_per_iteration=80,
                n_iterations=2, initial_steps=40, initial_envs=2, policy_hidden=(32, 32),
                bc_updates=100, rnd_updates=100, n_eval_episodes=8, eval_steps=40, chunk_steps=8,
                max_steps_per_iteration=800)
    base.update(kw)
    return SessionConfig(**base)


@pytest.fixture(scope="module")
def dagger_run():
    hp = HyperParams.create(beta0=0.5)
    session = make_session(ENV, EXPERT, config("dagger"), hp)
    state, hist = run_seeds(session, hp, seed_keys(0, 2))
    return state, metrics_to_numpy(hist)


def test_dagger_rounds_start_fresh_and_label_whole_episodes(dagger_run):
    state, m = dagger_run
    rounds = slice(1, None)
    # exactly T labels a round; DAgger labels every frame it visits
    assert (m["labels_added"][rounds] == 80).all() and (m["round_frames"][rounds] == 80).all()
    assert (m["collection_steps"][rounds] == 80).all()  # B = 1
    # episodes of at most 40 frames: every round finishes at least two, from frame 0
    assert (m["episodes_finished"][rounds] >= 2).all()
    assert (m["episodes_started"][rounds] >= m["episodes_finished"][rounds]).all()
    assert (m["frame_reached"][rounds] <= 40).all()
    assert (m["labels_added"][0] == 0).all() and (m["alarm_frames"] == 0).all()  # DAgger has no trigger
    # the next round's envs are fresh resets: frame 0, ids above every id in D
    assert (np.asarray(state.carry.t) == 0).all()
    assert (np.asarray(state.carry.episode).min(axis=-1)
            > np.max(np.asarray(state.buffer.episode), axis=-1)).all()


def test_each_round_starts_from_frame_zero(dagger_run):
    """Every round's first labelled row is frame 0 of a new episode (no episode carried over)."""
    state, _ = dagger_run
    buf = jax.tree.map(lambda x: np.asarray(x[0]), state.buffer)
    n0 = 2 * 40
    for r in range(2):
        rows = slice(n0 + 80 * r, n0 + 80 * (r + 1))
        assert buf.t[rows][0] == 0
        # episodes are not shared between rounds
        if r:
            prev = set(buf.episode[n0 + 80 * (r - 1): n0 + 80 * r].tolist())
            assert not prev & set(buf.episode[rows].tolist())


def test_a_short_quota_is_reported():
    """A step cap of 8 frames cannot give T = 80 labels: the round stops short and
    labels_added says so."""
    hp = HyperParams.create(hg_risk_threshold=0.9)
    session = make_session(ENV, EXPERT, config("rnd_dagger", max_steps_per_iteration=8,
                                               n_iterations=1), hp)
    _, hist = run_seeds(session, hp, seed_keys(0, 1))
    m = metrics_to_numpy(hist)
    assert int(m["collection_steps"][1, 0]) == 8 and int(m["labels_added"][1, 0]) < 80
    assert int(m["dataset_size"][1, 0]) == 80 + int(m["labels_added"][1, 0])
    assert int(m["alarm_frames"][1, 0]) >= int(m["labels_added"][1, 0])  # W = 0: expert frames alarm


@struct.dataclass
class _S:
    x: jax.Array
    t: jax.Array
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    info: dict


class NaNReturns:
    """Episodes of 5 steps; every other reset gives a NaN reward."""

    observation_size, action_size = 1, 1

    def reset(self, key):
        bad = jax.random.bernoulli(key, 0.5)
        x = jnp.where(bad, 1.0, 0.0)
        return _S(x, jnp.int32(0), x[None], jnp.float32(0), jnp.float32(0), {})

    def step(self, s, a):
        t = s.t + 1
        r = jnp.where(s.x > 0.5, jnp.nan, 1.0)
        return _S(s.x, t, s.obs, r.astype(jnp.float32), (t >= 5).astype(jnp.float32), {})


def test_nonfinite_returns_are_counted_and_kept_out_of_the_mean():
    env = NaNReturns()
    expert = lambda s, k: jnp.zeros((1,))
    cfg = SessionConfig(method="bc", action_space=spaces.Box(1), n_envs=2, samples_per_iteration=10,
                        n_iterations=1, initial_steps=5, policy_hidden=(8,), bc_updates=5,
                        n_eval_episodes=64, eval_steps=5, task_metric="return")
    session = make_session(env, expert, cfg)
    perf, bad = jax.jit(lambda k: session.rollout.evaluate_counted(session.rollout.expert_act_fn(), k))(
        jax.random.key(0))
    assert 10 < int(bad) < 54 and float(perf) == 5.0


def test_seed_keys_first_seed():
    a = np.asarray(jax.random.key_data(seed_keys(0, 8)))
    b = np.asarray(jax.random.key_data(seed_keys(0, 4, first=4)))
    np.testing.assert_array_equal(a[4:], b)
    held = np.asarray(jax.random.key_data(seed_keys(0, 8, first=1000)))
    assert not (held[:, None] == a[None]).all(-1).any()
    with pytest.raises(ValueError, match=r"^seed_keys: first = -1 is invalid; allowed: an int >= 0$"):
        seed_keys(0, 2, first=-1)


# --- episodes in turn, computed side by side (SessionConfig.wave_width) -------------------

def wave_run(width, method="rnd_dagger"):
    hp = HyperParams.create(method=method, lambda_factor=1.0)
    cfg = config(method, wave_width=width, episode_limit=40, n_iterations=1)
    state, hist = run_seeds(make_session(ENV, EXPERT, cfg, hp), hp, seed_keys(0, 1))
    return jax.tree.map(lambda x: np.asarray(x[0]), state.buffer), metrics_to_numpy(hist)


@pytest.fixture(scope="module")
def waves():
    return {w: wave_run(w) for w in (1, 8)}


def test_waves_give_the_same_round_at_any_width(waves):
    """E = 1 (episodes one after another) and E = 8 (computed 8 at a time, the frames past
    the round's end dropped): the same counts and the same rows, to float rounding."""
    (b1, m1), (b8, m8) = waves[1], waves[8]
    for k in ("labels_added", "round_frames", "collection_steps", "episodes_started", "episodes_finished",
              "frame_reached", "alarm_frames", "context_switches", "total_expert_time", "dataset_size"):
        np.testing.assert_array_equal(m1[k], m8[k], err_msg=k)
    assert int(m1["labels_added"][1, 0]) == 80 and int(m1["episodes_started"][1, 0]) > 8  # several waves
    n = int(b1.count)
    assert n == int(b8.count) == 80 + 80
    np.testing.assert_array_equal(b1.episode[:n], b8.episode[:n])
    np.testing.assert_array_equal(b1.t[:n], b8.t[:n])
    np.testing.assert_allclose(b1.obs[:n], b8.obs[:n], atol=1e-5)
    np.testing.assert_allclose(b1.action[:n], b8.action[:n], atol=1e-5)


@pytest.mark.parametrize("waves_on", [True, False])
def test_scan_unroll_runs_the_same_session(waves_on, waves, dagger_run):
    """``SessionConfig.scan_unroll`` (the collection's chunk scan and the evaluation's,
    unrolled): the same frames in fewer loop trips, so the same rows, counts and task
    performance as the fixtures' sessions without it, with episodes side by side
    (RND-DAgger) and one env after another (DAgger), 8-frame chunks unrolled 3 (not a
    divisor)."""
    if waves_on:
        method, hp, kw, n_seeds = "rnd_dagger", HyperParams.create(method="rnd_dagger", lambda_factor=1.0), \
            dict(wave_width=8, episode_limit=40, n_iterations=1), 1
        b1, m1 = waves[8]
    else:
        method, hp, kw, n_seeds = "dagger", HyperParams.create(beta0=0.5), {}, 2
        state1, m1 = dagger_run
        b1 = jax.tree.map(lambda x: np.asarray(x[0]), state1.buffer)
    state, hist = run_seeds(make_session(ENV, EXPERT, config(method, scan_unroll=3, **kw), hp), hp,
                            seed_keys(0, n_seeds))
    b, m = jax.tree.map(lambda x: np.asarray(x[0]), state.buffer), metrics_to_numpy(hist)
    assert int(m1["labels_added"][1, 0]) == 80
    for k in ("labels_added", "round_frames", "collection_steps", "episodes_started", "context_switches",
              "total_expert_time", "dataset_size", "task_performance"):
        np.testing.assert_array_equal(m1[k], m[k], err_msg=k)
    n = int(b1.count)
    assert n == int(b.count) and n >= 160
    np.testing.assert_array_equal(b1.episode[:n], b.episode[:n])
    np.testing.assert_allclose(b1.obs[:n], b.obs[:n], atol=1e-6)


def test_waves_take_episodes_in_turn(waves):
    """The round's rows come episode after episode (ids increasing from the round's first,
    frames increasing within each), and its frames are the episodes' frames up to the
    quota: every episode but the last finished."""
    buf, m = waves[8]
    rows = slice(80, 160)
    ep, t = buf.episode[rows], buf.t[rows]
    assert (np.diff(ep) >= 0).all() and ((np.diff(t) > 0) | (np.diff(ep) > 0)).all()
    assert int(m["episodes_started"][1, 0]) - int(m["episodes_finished"][1, 0]) in (0, 1)
    assert int(m["frame_reached"][1, 0]) <= 40


@pytest.mark.parametrize("kw,message", [
    (dict(n_envs=2, episode_limit=40), "SessionConfig.n_envs = 2 is invalid with wave_width = 4; "
                                       "allowed: 1 (episodes run one after another)"),
    (dict(n_envs=1), "SessionConfig.episode_limit = None is invalid with wave_width = 4; allowed: "
                     "an int > 0 (the env's time limit)"),
])
def test_wave_config_is_validated(kw, message):
    cfg = config("dagger", wave_width=4, **kw)
    with pytest.raises(ValueError) as e:
        make_session(ENV, EXPERT, cfg)
    assert str(e.value) == message


def test_waves_count_episodes_cut_at_the_episode_limit(waves):
    """An ``episode_limit`` shorter than the env's episodes stops them there: each such
    episode is counted in ``episodes_cut`` (not as finished) and warned about; at the env's
    own limit (40) none is."""
    assert int(waves[8][1]["episodes_cut"].sum()) == 0
    hp = HyperParams.create(method="dagger")
    cfg = config("dagger", wave_width=4, episode_limit=4, n_iterations=1)
    with pytest.warns(RuntimeWarning, match=r"round 1: 20 episodes cut at SessionConfig.episode_limit = 4 "
                                         r"frames before the env ended them \(episodes_cut, in 1 of 1 seeds\)"):
        _, hist = run_seeds(make_session(ENV, EXPERT, cfg, hp), hp, seed_keys(0, 1))
    m = metrics_to_numpy(hist)
    assert int(m["labels_added"][1, 0]) == 80 and int(m["episodes_started"][1, 0]) == 20
    assert int(m["episodes_cut"][1, 0]) == 20 and int(m["episodes_finished"][1, 0]) == 0
    assert int(m["frame_reached"][1, 0]) == 4


# --- the evaluation in the next round's collection (SessionConfig.eval_in_collection) -------

LANES = ("bc", "dagger", "rnd_dagger")


def leaves(tree) -> dict:
    return {jax.tree_util.keystr(p): np.asarray(v) for p, v in jax.tree_util.tree_leaves_with_path(tree)}


def lane_hps():
    return jax.tree.map(lambda *x: jnp.stack(x), *[
        HyperParams.create(method=m, lambda_factor=1.0, beta0=0.5) for m in LANES])


@pytest.mark.parametrize("waves", [False, True], ids=["envs-auto-reset", "waves"])
def test_evaluation_in_collection_gives_the_same_sessions(waves):
    """Each fit's evaluation stepped in the next round's collection loop: every metric of
    every round, D and BC's derived row equal (counts exactly, floats to rounding) to the evaluation
    apart, for lanes that collect (DAgger, RND-DAgger) and one that does not (BC; with waves
    also its row derived from DAgger's initial state, ``bc_row``); the state
    after ``init`` holds round 1 already, which ``iterate`` then fits and reports."""
    kw = dict(wave_width=8, episode_limit=40) if waves else {}
    hps, key = lane_hps(), jax.random.key(3)
    out = {}
    for merged in (False, True):
        cfg = config("any", any_methods=LANES, ensemble_size=1, n_iterations=2, bc_updates=50,
                     rnd_updates=50, eval_in_collection=merged, **kw)
        session = make_session(ENV, EXPERT, cfg)
        s0, m0 = jax.jit(jax.vmap(session.init, in_axes=(0, None)))(hps, key)
        lane = lambda tree, j: jax.tree.map(lambda x: x[j], tree)
        bc_row = jax.jit(session.bc_row)(lane(hps, 0), lane(s0, 1), lane(m0, 1)) if waves else m0
        step = jax.jit(jax.vmap(session.iterate))
        state, hist = s0, [m0]
        for _ in range(cfg.n_iterations):
            state, m = step(hps, state)
            hist.append(m)
        hist = jax.tree.map(lambda *x: jnp.stack(x, 1), *hist)  # [lanes, K+1]
        out[merged] = (state, leaves(hist), leaves(bc_row), s0, m0)
    (s_a, m_a, bc_a, _, _), (s_b, m_b, bc_b, s0, m0) = out[False], out[True]
    assert m_a.keys() == m_b.keys()
    for k in m_a:  # counts exactly; losses, thresholds and returns to float rounding (XLA's fusion)
        same = np.testing.assert_array_equal if m_a[k].dtype.kind in "iub" else \
            lambda x, y, err_msg: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6, err_msg=err_msg)
        same(m_a[k], m_b[k], err_msg=k)
        same(bc_a[k], bc_b[k], err_msg=f"bc_row {k}")
    if waves:  # BC's row (derived from DAgger's initial state) against BC's lane
        np.testing.assert_array_equal(m_a[".task_performance"][0], bc_a[".task_performance"])
    n = np.asarray(s_a.buffer.count)
    np.testing.assert_array_equal(n, np.asarray(s_b.buffer.count))
    np.testing.assert_allclose(np.asarray(s_a.buffer.obs), np.asarray(s_b.buffer.obs), rtol=1e-5, atol=1e-6)
    assert s_a.collected is None and m_a[".labels_added"][1:, 1:].min() == 80  # every round full
    # after init: iteration 0 reported on D0 (80 rows), round 1 held for the collecting lanes
    assert np.asarray(m0.dataset_size).tolist() == [80, 80, 80]
    assert np.asarray(s0.buffer.count).tolist() == [80, 160, 160]
    assert np.asarray(s0.collected.labels).tolist() == [0, 80, 80]
    # after round K nothing more is collected (the last evaluation's quota is 0)
    assert np.asarray(s_b.collected.labels).tolist() == [0, 0, 0]


def test_evaluation_in_collection_is_validated():
    with pytest.raises(ValueError) as e:
        make_session(ENV, EXPERT, config("dagger", eval_in_collection=1))
    assert str(e.value) == "SessionConfig.eval_in_collection = 1 is invalid; allowed: True or False"


def test_a_quota_above_max_quota_is_refused_before_anything_runs():
    from rnd_dagger_jax.session import learner_of

    env = PointReach("box")
    hp = HyperParams.create(beta0=0.5)
    session = make_session(env, make_expert(env), config("dagger", n_envs=2), hp)
    s = jax.jit(session.init)(hp, jax.random.key(0))[0]
    collect = lambda quota, max_quota: session.rollout.collect(
        "dagger", hp, learner_of(s), 0.5, s.carry, s.buffer, s.counters, quota, 400, max_quota=max_quota)
    with pytest.raises(ValueError, match=r"^collect: quota 81 exceeds max_quota = 80, the staging "
                                         r"buffer's rows; allowed: a quota of at most max_quota"):
        collect(81, 80)
    with pytest.raises(ValueError, match=r"^collect: max_quota = -1; allowed: an int >= 0"):
        collect(0, -1)
    # a traced quota passes (the session bounds its own): its rows, all 80, come back
    out = jax.jit(lambda q: collect(q, 80))(jnp.int32(80))
    assert int(out[1].count - s.buffer.count) == 80


@pytest.mark.parametrize("room", [None, 50])
def test_a_staged_round_adds_the_rows_a_direct_one_does(room):
    """``Rollout.collect(max_quota=...)`` (the session's rounds and D0) stages the round's rows
    and appends them to D once after the loop, where the loop no longer carries D: the same
    buffer, counters and round as rows added to D chunk by chunk, where frames carry NaN
    observations (refused) and where D has room for only part of the quota (``room`` rows)."""
    from rnd_dagger_jax.session import learner_of

    class NaNEnv(PointReach):
        def step(self, state, action):
            s = super().step(state, action)
            return s.replace(obs=jnp.where(s.pipeline_state.t == 3, jnp.nan, s.obs))

    env = NaNEnv("box")
    hp = HyperParams.create(beta0=0.5)
    session = make_session(env, make_expert(env), config("dagger", n_envs=2), hp)
    s = jax.jit(session.init)(hp, jax.random.key(0))[0]
    buf = s.buffer if room is None else s.buffer.replace(count=jnp.int32(s.buffer.capacity - room))
    run = lambda max_quota: jax.jit(lambda b: session.rollout.collect(
        "dagger", hp, learner_of(s), 0.5, s.carry, b, s.counters, 80, 400, max_quota=max_quota))(buf)
    direct, staged = run(None), run(80)
    raw = lambda x: jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x
    for a, b in zip(jax.tree.leaves(direct), jax.tree.leaves(staged)):
        np.testing.assert_array_equal(np.asarray(raw(a)), np.asarray(raw(b)))
    d_buf, stats = direct[1], direct[3]
    assert int(stats.nonfinite_obs) > 0
    added = int(d_buf.count - buf.count)
    assert added == (80 if room is None else room) and int(stats.labels) == added
