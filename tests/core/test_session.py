"""The DAgger loop on the PointReach test env: dataset growth, metrics, seeds, tracing."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.toy import PointReach, make_expert
from rnd_dagger_jax import normalize, rnd, spaces
from rnd_dagger_jax.config import METHODS, HyperParams, SessionConfig
from rnd_dagger_jax.session import make_session, metrics_to_numpy, run_seeds, seed_keys

ENV = PointReach("box")
EXPERT = make_expert(ENV)
T, K, B, STEPS0 = 60, 2, 4, 10


def config(method, **kw):
    base = dict(method=method, action_space=spaces.Box(2), n_envs=B, samples_per_iteration=T,
                n_iterations=K, initial_steps=STEPS0, policy_hidden=(64, 64), ensemble_size=3,
                bc_updates=150, rnd_updates=150, n_eval_episodes=16, eval_steps=40,
                history_length=2, chunk_steps=8)
    base.update(kw)
    return SessionConfig(**base)


HP = HyperParams.create(min_expert_time=2, hg_risk_threshold=0.9)


@pytest.fixture(scope="module")
def results():
    out = {}
    for method in METHODS:
        session = make_session(ENV, EXPERT, config(method), HP)
        state, hist = run_seeds(session, HP, seed_keys(0, 2))
        out[method] = (session, state, metrics_to_numpy(hist))
    return out


@pytest.mark.parametrize("method", METHODS)
def test_dataset_size_grows_by_exactly_T(results, method):
    _, state, m = results[method]
    n0 = B * STEPS0
    sizes = m["dataset_size"]  # [K+1, seeds]
    if method == "bc":
        assert (sizes == n0).all()
        assert (m["env_steps"] == 0).all()
    elif method == "hg_dagger":
        # The simulated human may not need T frames before the step cap; never more than T.
        assert (np.diff(sizes, axis=0) <= T).all() and (sizes[0] == n0).all()
    else:
        assert sizes.tolist() == [[n0 + i * T] * 2 for i in range(K + 1)]
    assert (np.asarray(state.buffer.count) == sizes[-1]).all()


@pytest.mark.parametrize("method", METHODS)
def test_metric_invariants(results, method):
    _, _, m = results[method]
    for key in ("context_switches", "expert_frames", "total_expert_time", "watched_frames", "env_steps"):
        assert (np.diff(m[key], axis=0) >= 0).all(), key
        assert (m[key][0] == 0).all(), key  # iteration 0: the initial dataset costs nothing here
    assert (m["total_expert_time"] >= m["expert_frames"]).all()
    assert (m["watched_frames"] >= m["total_expert_time"]).all() or method == "rnd_dagger"
    assert (m["context_switches"] <= m["expert_frames"]).all()
    if method in ("dagger", "lazy_dagger", "ensemble_dagger"):
        assert (m["total_expert_time"] == m["env_steps"]).all()  # an action at every frame
    if method in ("rnd_dagger", "hg_dagger"):
        assert (m["total_expert_time"] == m["expert_frames"]).all()
    if method == "hg_dagger":
        assert (m["watched_frames"] == m["env_steps"]).all()
    if method == "rnd_dagger":
        assert (m["watched_frames"] == m["expert_frames"]).all()
    if method != "dagger" and method != "bc":
        # gated methods label exactly the frames the expert drove (until T is reached)
        assert (np.diff(m["dataset_size"], axis=0) <= np.diff(m["expert_frames"], axis=0)).all()
    assert np.isfinite(m["task_performance"]).all()
    assert ((m["task_performance"] >= 0) & (m["task_performance"] <= 1)).all()


def test_dagger_first_round_is_expert_driven(results):
    _, _, m = results["dagger"]
    # beta_1 = beta0^0 = 1: the expert drives every frame of the first collection round.
    assert (m["expert_frames"][1] == m["env_steps"][1]).all()
    # The gate starts every episode with the learner in control (the paper counts a switch
    # per episode when the expert always drives, Table 3), so at most one switch per
    # env at the start plus one per new episode.
    assert (m["context_switches"][1] <= B + m["episodes"][1]).all()
    assert (m["context_switches"][1] >= B).all()


def test_thresholds_equal_factor_times_heldout_mean(results):
    """The default rule: factor x the measure's mean over D's held-out slice."""
    from rnd_dagger_jax import buffer as buffer_lib
    session, state, m = results["rnd_dagger"]
    s0 = jax.tree.map(lambda x: x[0], state)
    cfg = session.cfg
    buf = s0.buffer
    held = np.asarray(buffer_lib.heldout(buf))
    assert 0 < held.sum() < int(buf.count)
    ro = session.rollout
    x = rnd.features(rnd.input_spec(cfg), s0.stats, rnd.inputs(buf)[held])
    err = rnd.error(ro.rnd_target, ro.rnd_predictor, s0.rnd, x)
    assert float(s0.thresholds.lam) == pytest.approx(float(HP.lambda_factor) * float(jnp.mean(err)), rel=1e-4)

    session, state, m = results["lazy_dagger"]
    s0 = jax.tree.map(lambda x: x[0], state)
    held = np.asarray(buffer_lib.heldout(s0.buffer))
    from rnd_dagger_jax import bc
    obs_n = normalize.normalize(s0.stats, s0.buffer.obs[held])
    pi = jnp.mean(bc.member_means(ro.policy_net, ro.space, s0.policy.params, obs_n), axis=0)
    disc = jnp.mean(jnp.sum((s0.buffer.action[held] - pi) ** 2, axis=-1))
    assert float(s0.thresholds.beta_h) == pytest.approx(1.5 * float(disc), rel=1e-4)
    assert float(s0.thresholds.beta_r) == pytest.approx(float(s0.thresholds.beta_h) / 2.0, rel=1e-6)


def test_single_seed_equals_its_vmapped_slice_and_seeds_differ():
    session = make_session(ENV, EXPERT, config("rnd_dagger", n_iterations=1), HP)
    keys = seed_keys(3, 2)
    _, hist = run_seeds(session, HP, keys)
    m = metrics_to_numpy(hist)
    _, single = jax.jit(session.run)(HP, keys[1])
    for k in ("dataset_size", "context_switches", "expert_frames", "task_performance"):
        np.testing.assert_allclose(m[k][:, 1], np.asarray(getattr(single, k)), rtol=1e-5, err_msg=k)
    assert not np.array_equal(m["expert_frames"][:, 0], m["expert_frames"][:, 1]) or \
        not np.array_equal(m["context_switches"][:, 0], m["context_switches"][:, 1])


def test_iteration_traced_once_over_k_iterations():
    session = make_session(ENV, EXPERT, config("lazy_dagger", n_iterations=3), HP)
    traces = {"n": 0}

    def counted(hp, s):
        traces["n"] += 1
        return session.iterate(hp, s)

    step = jax.jit(jax.vmap(counted, in_axes=(None, 0)))
    state, _ = jax.jit(jax.vmap(session.init, in_axes=(None, 0)))(HP, seed_keys(0, 2))
    for _ in range(3):
        state, m = step(HP, state)
    assert traces["n"] == 1
    assert np.asarray(m.dataset_size).tolist() == [B * STEPS0 + 3 * T] * 2


def test_hyperparameter_grid_vmaps_in_one_compile():
    session = make_session(ENV, EXPERT, config("rnd_dagger", n_iterations=1), HP)
    points = [HyperParams.create(lambda_factor=2.0, min_expert_time=0),
              HyperParams.create(lambda_factor=8.0, min_expert_time=0),
              HyperParams.create(lambda_factor=2.0, min_expert_time=10)]
    grid = jax.tree.map(lambda *x: jnp.stack(x), *points)
    run = jax.jit(jax.vmap(jax.vmap(session.run, in_axes=(None, 0)), in_axes=(0, None)))
    _, m = run(grid, seed_keys(0, 2))
    lam = np.asarray(m.thresholds.lam)  # [grid, seeds, K+1]
    np.testing.assert_allclose(lam[1, :, 0], 4.0 * lam[0, :, 0], rtol=1e-5)  # same D0, same RND
    # a minimal expert time: longer interventions (frames per take-over)
    cs = np.asarray(m.context_switches)[:, :, -1]
    ef = np.asarray(m.expert_frames)[:, :, -1]
    assert (ef[2] / cs[2] > ef[0] / cs[0]).all()


def test_nan_observations_are_reported_not_trained_on():
    class NaNEnv(PointReach):
        def step(self, state, action):
            s = super().step(state, action)
            bad = s.pipeline_state.t == 3
            return s.replace(obs=jnp.where(bad, jnp.nan, s.obs))

    env = NaNEnv("box")
    session = make_session(env, make_expert(env), config("dagger", n_iterations=1), HP)
    _, m = jax.jit(session.run)(HP, jax.random.key(0))
    assert int(m.rejected_nonfinite[-1]) > 0
    state, _ = jax.jit(session.run)(HP, jax.random.key(0))
    n = int(state.buffer.count)
    assert np.isfinite(np.asarray(state.buffer.obs[:n])).all()
    # D0 stops at its step cap short of the refused rows; iteration 1 still adds exactly T
    assert int(m.rejected_nonfinite[0]) > 0
    assert n == B * STEPS0 - int(m.rejected_nonfinite[0]) + T


def test_expert_reference_row():
    session = make_session(ENV, EXPERT, config("bc"), HP)
    assert float(jax.jit(session.evaluate_expert)(jax.random.key(0))) == 1.0


@pytest.mark.parametrize("action", ["keys", "keys_value"])
def test_discrete_action_spaces_run(action):
    env = PointReach(action)
    space = spaces.Keys(4) if action == "keys" else spaces.Composite((spaces.Keys(4), spaces.Box(1)))
    session = make_session(env, make_expert(env), config("ensemble_dagger", action_space=space, n_iterations=1), HP)
    _, m = jax.jit(session.run)(HP, jax.random.key(0))
    assert np.asarray(m.dataset_size).tolist() == [B * STEPS0, B * STEPS0 + T]
    assert float(m.task_performance[-1]) > 0.5


def test_all_methods_share_one_compiled_session():
    """SessionConfig.method = 'any': methods x seeds in one program, each lane its method."""
    session = make_session(ENV, EXPERT, config("any"), HyperParams.create(method="bc"))
    hps = [HyperParams.create(method=m, min_expert_time=2, hg_risk_threshold=0.9) for m in METHODS]
    grid = jax.tree.map(lambda *x: jnp.stack(x), *hps)
    run = jax.jit(jax.vmap(jax.vmap(session.run, in_axes=(None, 0)), in_axes=(0, None)))
    _, m = run(grid, seed_keys(0, 2))
    size = np.asarray(m.dataset_size)  # [methods, seeds, K+1]
    n0 = B * STEPS0
    for i, method in enumerate(METHODS):
        steps, ef, tet = (np.asarray(getattr(m, k))[i] for k in ("env_steps", "expert_frames", "total_expert_time"))
        if method == "bc":
            assert (size[i] == n0).all() and (steps == 0).all()
            # BC keeps its iteration-0 policy: its thresholds (functions of it) never change
            beta_h = np.asarray(m.thresholds.beta_h)[i]
            assert (beta_h == beta_h[:, :1]).all() and (beta_h > 0).all()
        elif method != "hg_dagger":
            assert size[i].tolist() == [[n0 + k * T for k in range(K + 1)]] * 2, method
        if method in ("dagger", "lazy_dagger", "ensemble_dagger"):
            assert (tet == steps).all(), method
        if method in ("rnd_dagger", "hg_dagger"):
            assert (tet == ef).all(), method


def test_bc_row_from_another_methods_initial_state_equals_running_bc():
    """session.bc_row: BC's K+1 iterations from RND-DAgger's initial state (K evaluations)
    are what a BC lane of the same program returns after init and K iterations."""
    cfg = config("any", ensemble_size=1, n_iterations=3)
    hp_bc = HyperParams.create(method="bc", min_expert_time=2)
    hp_rnd = HyperParams.create(method="rnd_dagger", min_expert_time=2, lambda_factor=3.0)
    grid = jax.tree.map(lambda *x: jnp.stack(x), hp_bc, hp_rnd)
    session = make_session(ENV, EXPERT, cfg, grid)
    keys = seed_keys(0, 3)
    _, lanes = jax.jit(jax.vmap(jax.vmap(session.run, in_axes=(None, 0)), in_axes=(0, None)))(grid, keys)
    s0, m0 = jax.jit(jax.vmap(session.init, in_axes=(None, 0)))(hp_rnd, keys)
    derived = jax.jit(jax.vmap(session.bc_row, in_axes=(None, 0, 0)))(hp_bc, s0, m0)  # [seeds, K+1]
    bc = jax.tree.map(lambda x: x[0], lanes)
    for name in ("iteration", "dataset_size", "context_switches", "expert_frames", "total_expert_time",
                 "watched_frames", "env_steps", "episodes", "rejected_nonfinite", "collection_steps"):
        np.testing.assert_array_equal(getattr(derived, name), getattr(bc, name), err_msg=name)
    np.testing.assert_allclose(derived.task_performance, bc.task_performance, rtol=0, atol=1e-6)
    # the thresholds to float32 rounding: the two programs batch their means over D apart
    # (beta_h differed by 1.02e-6 relative once the collection staged its rows, 2026-12-23)
    for name in ("lam", "beta_h", "beta_r", "chi", "tau"):
        np.testing.assert_allclose(getattr(derived.thresholds, name), getattr(bc.thresholds, name),
                                   rtol=1e-5, err_msg=name)
    # BC's thresholds use BC's factor (2.0), not RND-DAgger's 3.0, on the same data
    np.testing.assert_allclose(m0.thresholds.lam / derived.thresholds.lam[:, 0], 1.5, rtol=1e-5)
    perf = np.asarray(derived.task_performance)
    assert perf.shape == (3, 4) and len(np.unique(perf)) > 1  # fresh episodes each round


def test_a_bc_lane_with_method_branches_skips_the_refits_and_runs_bc_session():
    """Under ANY with ``method_branches`` (lanes mapped), BC's lane skips each round's refit
    (bc and rnd loss 0, as a BC session reports) and is BC's session: its policy stays the
    first fit and its metrics are the vmapped lanes' (which fit and discard)."""
    hp_bc = HyperParams.create(method="bc", min_expert_time=2)
    hp_rnd = HyperParams.create(method="rnd_dagger", min_expert_time=2)
    grid = jax.tree.map(lambda *x: jnp.stack(x), hp_bc, hp_rnd)
    keys = seed_keys(0, 2)
    out = {}
    for branches in (True, False):
        session = make_session(ENV, EXPERT, config("any", ensemble_size=1, method_branches=branches), grid)
        seeds = jax.vmap(session.run, in_axes=(None, 0))
        if branches:
            out[branches] = jax.jit(lambda g, k: jax.lax.map(lambda h: seeds(h, k), g))(grid, keys)
        else:
            out[branches] = jax.jit(jax.vmap(seeds, in_axes=(0, None)))(grid, keys)
    (s_map, m_map), (s_vmap, m_vmap) = out[True], out[False]
    bc = lambda tree: jax.tree.map(lambda x: x[0], tree)
    assert (np.asarray(bc(m_map).bc_loss)[:, 1:] == 0).all() and (np.asarray(bc(m_map).rnd_loss) == 0).all()
    assert (np.asarray(bc(m_vmap).bc_loss)[:, 1:] > 0).all()  # the vmapped lane fits, then discards
    for name in ("dataset_size", "task_performance", "env_steps", "episodes", "context_switches"):
        np.testing.assert_array_equal(getattr(bc(m_map), name), getattr(bc(m_vmap), name), err_msg=name)
    for a, b in zip(jax.tree.leaves(bc(s_map).policy.params), jax.tree.leaves(bc(s_vmap).policy.params)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)


def test_no_host_round_trip_inside_an_iteration():
    session = make_session(ENV, EXPERT, config("rnd_dagger", n_iterations=2), HP)
    init = jax.jit(jax.vmap(session.init, in_axes=(None, 0)))
    step = jax.jit(jax.vmap(session.iterate, in_axes=(None, 0)))
    state, _ = init(HP, seed_keys(0, 2))
    step.lower(HP, state).compile()
    with jax.transfer_guard("disallow"):
        state, m = step(HP, state)
        state, m = step(HP, state)
    assert np.asarray(m.dataset_size).tolist() == [B * STEPS0 + 2 * T] * 2


def test_trace_replays_the_next_collection_round_without_history():
    """``trace`` (for pictures) works with H = 0 (an empty RND window) and its frames are the
    ones the next collection round sees: same expert-driven frames until T is reached."""
    session = make_session(ENV, EXPERT, config("rnd_dagger", history_length=0, n_iterations=1), HP)
    state, _ = jax.jit(session.init)(HP, jax.random.key(0))
    frames = jax.jit(session.trace, static_argnums=2)(HP, state, 16)
    assert frames.pos.shape == (16 * 8, B, 2) and frames.rnd_input.shape == (16 * 8, B, 0)
    _, m = jax.jit(session.iterate)(HP, state)
    labelled = np.cumsum(np.asarray(frames.expert).sum(axis=1))
    steps = int(np.searchsorted(labelled, T)) + 1  # frames until T labels
    assert steps <= 128 and int(m.collection_steps) == steps
    assert int(m.expert_frames) == int(labelled[steps - 1])
    # the frames carry what the gate saw: an RND alarm hands the frame to the expert
    err, expert = np.asarray(frames.measures.rnd_error), np.asarray(frames.expert)
    alarm = err > float(state.thresholds.lam)
    assert alarm.any() and expert[alarm].all() and (~alarm & ~expert).any()
    assert not np.asarray(frames.measures.risk).any()  # RND-DAgger's session reads no risk
    success, done = np.asarray(frames.success), np.asarray(frames.done)
    assert success.any() and not (success & ~done).any()


def test_first_fit_has_its_own_update_count():
    """bc_updates_initial / rnd_updates_initial set the steps of the fit on D0 only: the
    iteration-0 losses equal those of a session whose every fit has that many steps."""
    hp = HyperParams.create()
    runs = {}
    for name, kw in {"long": dict(bc_updates=120, rnd_updates=120),
                     "first_long": dict(bc_updates=3, rnd_updates=3, bc_updates_initial=120,
                                        rnd_updates_initial=120)}.items():
        session = make_session(ENV, EXPERT, config("rnd_dagger", n_iterations=1, **kw), hp)
        _, hist = run_seeds(session, hp, seed_keys(3, 1))
        runs[name] = metrics_to_numpy(hist)
    for key in ("bc_loss", "rnd_loss", "task_performance"):
        np.testing.assert_array_equal(runs["long"][key][0], runs["first_long"][key][0])
    # the second fit has 3 steps, not 120: its (tail-averaged) losses differ
    assert not np.array_equal(runs["long"]["bc_loss"][1], runs["first_long"]["bc_loss"][1])


def test_fit_parts_are_the_fits_learn_runs(results):
    """``Session.fit_parts`` (what the profiler times) is ``learn``'s own fit: run on the
    same state and key, its BC and RND fits give the parameters and losses ``learn`` sets,
    and the statistics it computes are the ones ``learn`` keeps."""
    session, state, _ = results["rnd_dagger"]
    s = jax.tree.map(lambda x: x[0], state)
    key = jax.random.key(7)
    learned, bc_loss, rnd_loss = jax.jit(lambda s: session.learn(HP, s, key))(s)
    parts = jax.jit(lambda s: (lambda f: (f.stats, f.fit_bc(f.start), f.fit_rnd()))(
        session.fit_parts(HP, s, key)))(s)
    stats, (policy, bc_losses), (rnd_state, rnd_loss_parts) = parts
    same = lambda a, b: jax.tree.map(np.testing.assert_array_equal, a, b)
    same(stats, learned.stats)
    same(policy.params, learned.policy.params)
    same(rnd_state.predictor.params, learned.rnd.predictor.params)
    np.testing.assert_array_equal(np.mean(bc_losses), bc_loss)
    np.testing.assert_array_equal(rnd_loss_parts, rnd_loss)
    assert not np.array_equal(policy.params["params"]["Dense_0"]["kernel"],
                              s.policy.params["params"]["Dense_0"]["kernel"])  # it did train


@pytest.mark.parametrize("branches", [True, False])
def test_init_lanes_shares_d0_and_the_first_fit_and_equals_init_per_lane(branches):
    """``Session.init_lanes``: one seed's lanes of several methods (Ensemble-DAgger's N
    members, RND-DAgger's predictor) computed from one D0 and one first fit give what
    ``init`` gives each lane: counts, D0 and evaluations exactly, the fitted parameters to
    float32 rounding (the batch of the fit differs), with hindsight relabelling on (each
    member draws its own goals), with and without ``method_branches``."""
    from rnd_dagger_jax.session import shares_first_fit
    methods = ("dagger", "rnd_dagger", "ensemble_dagger", "lazy_dagger")
    cfg = config("any", method_branches=branches, goal_slice=(0, 2), achieved_slice=(2, 4),
                 bc_updates=60, rnd_updates=60)
    hps = jax.tree.map(lambda *x: jnp.stack(x), *[HyperParams.create(method=m, min_expert_time=2,
                                                                   hindsight_prob=0.5) for m in methods])
    assert shares_first_fit(hps)
    assert not shares_first_fit(hps.replace(bc_lr=hps.bc_lr.at[1].set(1e-4)))
    session = make_session(ENV, EXPERT, cfg, hps)
    keys = seed_keys(0, 2)
    per_lane = jax.jit(jax.vmap(jax.vmap(session.init, in_axes=(None, 0)), in_axes=(0, None)))(hps, keys)
    over = "map" if branches else "vmap"
    shared = jax.jit(jax.vmap(lambda h, k: session.init_lanes(h, k, over), in_axes=(None, 0)))(hps, keys)
    shared = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), shared)  # [seeds, methods] -> [methods, seeds]
    (s_a, m_a), (s_b, m_b) = per_lane, shared
    for name in ("dataset_size", "task_performance", "rejected_nonfinite", "episodes", "env_steps"):
        np.testing.assert_array_equal(getattr(m_b, name), getattr(m_a, name), err_msg=name)
    for a, b in zip(jax.tree.leaves((s_a.buffer, s_a.counters, s_a.carry.t)),
                    jax.tree.leaves((s_b.buffer, s_b.counters, s_b.carry.t))):
        np.testing.assert_array_equal(b, a)
    for a, b in zip(jax.tree.leaves((s_a.policy.params, s_a.rnd.predictor.params, s_a.stats)),
                    jax.tree.leaves((s_b.policy.params, s_b.rnd.predictor.params, s_b.stats))):
        np.testing.assert_allclose(b, a, rtol=1e-4, atol=1e-6)
    for name in ("lam", "beta_h", "beta_r", "chi", "tau"):
        np.testing.assert_allclose(getattr(m_b.thresholds, name), getattr(m_a.thresholds, name),
                                   rtol=1e-4, atol=1e-7, err_msg=name)
    np.testing.assert_allclose(m_b.bc_loss, m_a.bc_loss, rtol=1e-5)
    np.testing.assert_allclose(m_b.rnd_loss, m_a.rnd_loss, rtol=1e-5)
    # what each lane kept: with branches, only Ensemble-DAgger (lane 2) trained members past
    # 0 and only RND-DAgger (lane 1) its predictor, the others keeping their initial ones;
    # without, every lane holds the same fit
    member1 = np.asarray(jax.tree.leaves(s_b.policy.params)[0])[:, :, 1]  # [methods, seeds, ...]
    predictor = np.asarray(jax.tree.leaves(s_b.rnd.predictor.params)[0])
    same = lambda x, i, j: np.array_equal(x[i], x[j])
    assert same(member1, 0, 3) and same(predictor, 0, 3)
    assert (same(member1, 0, 2), same(predictor, 0, 1)) == ((False, False) if branches else (True, True))


def test_iterate_rows_fits_what_each_method_reads_and_equals_the_mapped_branches():
    """``Session.iterate_rows`` (the methods vmapped, each fit batched over the rows that read
    it) gives the sessions of ``iterate`` with ``method_branches`` mapped over the rows, on
    every field (the fitted parameters and losses to float32 rounding: the fits' batches
    differ), with hindsight relabelling on and BC as a lane: BC keeps its state, only
    Ensemble-DAgger fits members past 0, only RND-DAgger its predictor."""
    methods = ("bc", "dagger", "ensemble_dagger", "rnd_dagger", "lazy_dagger")
    hps = jax.tree.map(lambda *x: jnp.stack(x), *[HyperParams.create(method=m, min_expert_time=2,
                                                                   hindsight_prob=0.5) for m in methods])
    # the policy carried over rounds, so a member left unfitted keeps its parameters
    kw = dict(goal_slice=(0, 2), achieved_slice=(2, 4), bc_updates=40, rnd_updates=40, bc_from_scratch=False)
    mapped = make_session(ENV, EXPERT, config("any", method_branches=True, **kw), hps)
    rows = make_session(ENV, EXPERT, config("any", method_branches=False, **kw), hps)
    keys = seed_keys(0, 2)
    s0, _ = jax.jit(jax.vmap(jax.vmap(mapped.init, in_axes=(None, 0)), in_axes=(0, None)))(hps, keys)
    over_seeds = jax.vmap(mapped.iterate, in_axes=(None, 0))
    step_map = jax.jit(lambda h, s: jax.lax.map(lambda a: over_seeds(*a), (h, s)))
    step_rows = jax.jit(lambda h, s: jax.vmap(lambda s: rows.iterate_rows(h, s, methods), in_axes=1, out_axes=1)(s))
    (s_a, m_a), (s_b, m_b) = step_map(hps, s0), step_rows(hps, s0)
    exact = (m_a.dataset_size, m_a.env_steps, m_a.episodes, m_a.iteration, s_a.buffer.count, s_a.counters)
    for a, b in zip(jax.tree.leaves(exact), jax.tree.leaves(
            (m_b.dataset_size, m_b.env_steps, m_b.episodes, m_b.iteration, s_b.buffer.count, s_b.counters))):
        np.testing.assert_array_equal(b, a)
    for a, b in zip(jax.tree.leaves((s_a.policy, s_a.rnd, s_a.stats, m_a.bc_loss, m_a.rnd_loss, m_a.task_performance)),
                    jax.tree.leaves((s_b.policy, s_b.rnd, s_b.stats, m_b.bc_loss, m_b.rnd_loss, m_b.task_performance))):
        np.testing.assert_allclose(b, a, rtol=2e-4, atol=2e-6)
    # the thresholds each method reads (the others are of measures the method never reads,
    # which the mapped branches set to 0 and the vmapped rows compute, as a vmapped iterate does)
    for row, names in ((2, ("chi", "tau")), (3, ("lam",)), (4, ("beta_h", "beta_r"))):
        for name in names:
            np.testing.assert_allclose(getattr(m_b.thresholds, name)[row], getattr(m_a.thresholds, name)[row],
                                       rtol=2e-4, err_msg=name)
            assert (np.asarray(getattr(m_a.thresholds, name)[row]) > 0).all(), name
    # what each row refitted: BC nothing (losses 0), members past 0 only Ensemble-DAgger's,
    # the predictor only RND-DAgger's
    kernel = lambda s: np.asarray(s.policy.params["params"]["Dense_0"]["kernel"])  # [M, seeds, N, ...]
    moved = ~np.isclose(kernel(s_b), kernel(s0)).all(axis=(-2, -1))  # [M, seeds, N]
    assert moved.all(axis=1).tolist() == [[False] * 3, [True, False, False], [True] * 3,
                                          [True, False, False], [True, False, False]]
    pred = lambda s: np.asarray(s.rnd.predictor.params["params"]["Dense_0"]["kernel"])
    assert (~np.isclose(pred(s_b), pred(s0)).all(axis=(-2, -1))).all(axis=1).tolist() == [
        False, False, False, True, False]
    assert (np.asarray(m_b.bc_loss)[0] == 0).all() and (np.asarray(m_b.rnd_loss)[[0, 1, 2, 4]] == 0).all()
    with pytest.raises(ValueError, match=r"iterate_rows: methods \['bc'\] must name each of the 5 rows"):
        rows.iterate_rows(hps, jax.tree.map(lambda x: x[:, 0], s0), ("bc",))
