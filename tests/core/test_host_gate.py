"""The host-side gate: the vectorised gate's decisions frame by frame, its rounds, its
checks, and save / load."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.toy import PointReach, make_expert
from rnd_dagger_jax import spaces
from rnd_dagger_jax.config import HyperParams, SessionConfig
from rnd_dagger_jax.host_gate import ExternalEnv, HostGate, external_session
from rnd_dagger_jax.session import make_session

ENV = PointReach("box")
EXPERT = make_expert(ENV)
T, K, B, STEPS0 = 40, 2, 4, 10


def config(method, **kw):
    base = dict(method=method, action_space=spaces.Box(2), n_envs=B, samples_per_iteration=T,
                n_iterations=K, initial_steps=STEPS0, policy_hidden=(32, 32), ensemble_size=3,
                bc_updates=100, rnd_updates=100, n_eval_episodes=8, eval_steps=40,
                history_length=2, chunk_steps=8)
    base.update(kw)
    return SessionConfig(**base)


HP = HyperParams.create(min_expert_time=2, hg_risk_threshold=0.9, lambda_factor=1.5)


def frames_and_state(method, hp=HP):
    session = make_session(ENV, EXPERT, config(method), hp)
    s, _ = jax.jit(session.init)(hp, jax.random.key(3))
    frames = jax.device_get(jax.jit(session.trace, static_argnums=2)(hp, s, 6))  # 48 frames x B envs
    return session, s, frames


@pytest.mark.parametrize("method", ["rnd_dagger", "lazy_dagger", "ensemble_dagger", "hg_dagger"])
def test_host_gate_makes_the_vectorised_gates_decisions(method):
    session, s, frames = frames_and_state(method)
    expert_frames = 0
    for b in range(B):
        gate = HostGate.from_learner(session, HP, s, jax.random.key(0), person=False)
        for i in range(frames.obs.shape[0]):
            kw = {}
            if method in ("lazy_dagger", "ensemble_dagger"):
                kw["expert_action"] = frames.action[i, b]
            if method == "hg_dagger":
                kw["risk"] = frames.measures.risk[i, b]
            d = gate.observe(frames.obs[i, b], first=bool(frames.t[i, b] == 0), **kw)
            assert d.expert_drives == bool(frames.expert[i, b]), (method, b, i)
            assert d.alarm == bool(frames.alarm[i, b])
            field = {"rnd_dagger": "rnd_error", "lazy_dagger": "discrepancy",
                     "ensemble_dagger": "doubt", "hg_dagger": "risk"}[method]
            np.testing.assert_allclose(d.measure, getattr(frames.measures, field)[i, b], rtol=2e-5, atol=1e-7)
            if d.label:
                gate.record(frames.obs[i, b], frames.action[i, b])
            if frames.done[i, b]:
                gate.end_episode()
            expert_frames += d.expert_drives
        prev = np.concatenate([[False], frames.expert[:-1, b]]) & (frames.t[:, b] > 0)
        assert int(gate.state.counters.context_switches) == int(np.sum(frames.expert[:, b] & ~prev))
    # the comparison is not vacuous: both the expert and the learner drove some frames
    assert 0 < expert_frames < B * frames.obs.shape[0]


def run_rounds(gate, env=ENV, expert=EXPERT, rounds=1, key=jax.random.key(5), person_key=None):
    """Drive ``gate`` with the JAX env one frame at a time, as a host loop would."""
    step = jax.jit(env.step)
    reset = jax.jit(env.reset)
    act = jax.jit(expert)
    out = []
    for _ in range(rounds):
        key, k = jax.random.split(key)
        state, first, n = reset(k), True, 0
        while not gate.quota_filled:
            a_exp = np.asarray(act(state, k))
            kw = {}
            if gate.method == "hg_dagger" and not gate.initial:
                kw["intervene"] = person_key(n)
            if gate.method in ("lazy_dagger", "ensemble_dagger"):
                kw["expert_action"] = a_exp
            d = gate.observe(np.asarray(state.obs), first=first, **kw)
            if d.label:
                gate.record(np.asarray(state.obs), a_exp)
            state = step(state, jnp.asarray(a_exp if d.expert_drives else d.action))
            first = bool(state.done > 0.5)
            n += 1
            if first:
                gate.end_episode()
                key, k = jax.random.split(key)
                state = reset(k)
        out.append(gate.end_round(task_performance=0.5))
    return out


def test_rounds_fill_their_quotas_and_count_like_a_session():
    session = make_session(ENV, EXPERT, config("rnd_dagger"), HP)
    gate = HostGate(session, HP, jax.random.key(1))
    assert gate.initial and gate.quota == B * STEPS0
    (m0,) = run_rounds(gate)
    assert int(m0.dataset_size) == B * STEPS0 and int(m0.iteration) == 0
    assert int(m0.context_switches) == 0 and int(m0.env_steps) == 0  # D0 is not counted
    assert not gate.initial and gate.quota == T and float(gate.state.thresholds.lam) > 0
    m1, m2 = run_rounds(gate, rounds=2)
    assert [int(m.dataset_size) for m in (m1, m2)] == [B * STEPS0 + T, B * STEPS0 + 2 * T]
    assert [int(m.labels_added) for m in (m1, m2)] == [T, T]
    assert int(m2.iteration) == 2 and gate.finished
    # RND-DAgger labels exactly the frames the expert drove
    assert int(m2.expert_frames) == 2 * T == int(m2.total_expert_time)
    assert int(m2.env_steps) >= int(m2.expert_frames) and int(m2.context_switches) >= 1
    assert float(m2.task_performance) == 0.5
    with pytest.raises(ValueError, match=r"the session is over \(2 rounds closed"):
        gate.observe(np.zeros(4))


def test_a_person_holds_control_exactly_while_the_key_is_held():
    session = make_session(ENV, EXPERT, config("hg_dagger"), HP)
    gate = HostGate(session, HP, jax.random.key(1))
    run_rounds(gate)
    held = lambda n: (n // 7) % 2 == 1  # the person takes over for 7 frames in 14
    decisions = []
    state = ENV.reset(jax.random.key(9))
    for n in range(30):
        d = gate.observe(np.asarray(state.obs), first=n == 0, intervene=held(n))
        decisions.append(d.expert_drives)
        if d.label:
            gate.record(np.asarray(state.obs), np.zeros(2))
    assert decisions == [held(n) for n in range(30)]
    assert int(gate.state.counters.context_switches) == 2
    assert int(gate.state.counters.watched_frames) == 30  # HG-DAgger: the person watches all


def test_dagger_labels_every_frame_and_its_mixing_starts_at_one():
    hp = HyperParams.create(beta0=0.5)
    session = make_session(ENV, EXPERT, config("dagger"), hp)
    gate = HostGate(session, hp, jax.random.key(1))
    run_rounds(gate)
    (m1,) = run_rounds(gate)
    # round 1 drives with beta0^0 = 1: the expert drives every frame, all labelled
    assert int(m1.expert_frames) == int(m1.env_steps) == T == int(m1.labels_added)


def test_misuse_gets_errors_that_say_what_to_do():
    session = make_session(ENV, EXPERT, config("lazy_dagger"), HP)
    gate = HostGate(session, HP, jax.random.key(1))
    with pytest.raises(ValueError, match=r"record: no frame observed"):
        gate.record(np.zeros(4), np.zeros(2))
    with pytest.raises(ValueError, match=r"observe: obs has shape \(3,\); expected \(4,\)"):
        gate.observe(np.zeros(3))
    with pytest.raises(ValueError, match="end_round: the round has no labels yet"):
        gate.end_round()
    d = gate.observe(np.zeros(4), first=True)
    assert d.expert_drives and d.label  # D0: the expert drives
    with pytest.raises(ValueError, match="record: obs is not the observation of the last observe"):
        gate.record(np.ones(4), np.zeros(2))
    with pytest.raises(ValueError, match=r"previous frame asked for a label .* not recorded"):
        gate.observe(np.zeros(4))
    gate.record(np.zeros(4), np.zeros(2))
    with pytest.raises(ValueError, match="record: the last observed frame is already recorded"):
        gate.record(np.zeros(4), np.zeros(2))
    with pytest.raises(ValueError, match="intervene / risk are HG-DAgger's"):
        gate.observe(np.zeros(4), intervene=True)
    with pytest.raises(ValueError, match="HostGate: method 'bc' never collects"):
        HostGate(make_session(ENV, EXPERT, config("bc"), HP), HP, jax.random.key(1))
    with pytest.raises(ValueError, match="HostGate: key must be one typed PRNG key"):
        HostGate(session, HP, jax.random.PRNGKey(1))
    with pytest.raises(ValueError, match=r"HostGate: HyperParams.min_expert_time has shape \(2,\)"):
        HostGate(session, HP.replace(min_expert_time=jnp.array([1, 2])), jax.random.key(1))


def test_lazy_dagger_needs_the_experts_action_after_d0():
    session = make_session(ENV, EXPERT, config("lazy_dagger"), HP)
    gate = HostGate(session, HP, jax.random.key(1))
    run_rounds(gate)
    with pytest.raises(ValueError, match="method 'lazy_dagger' needs expert_action"):
        gate.observe(np.zeros(4), first=True)


def test_a_short_round_and_refused_labels_are_reported():
    session = make_session(ENV, EXPERT, config("dagger"), HyperParams.create(beta0=1.0))
    gate = HostGate(session, HyperParams.create(beta0=1.0), jax.random.key(1))
    run_rounds(gate)
    obs = np.zeros(4, np.float32)
    for i in range(5):
        gate.observe(obs + i, first=i == 0)
        assert gate.record(obs + i, np.array([np.nan, 0.0]) if i == 2 else np.array([0.1, 2.0])) == (i != 2)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        m = gate.end_round()
    msgs = [str(x.message) for x in w]
    assert int(m.labels_added) == 4 and int(m.rejected_nonfinite) == 1
    assert int(m.labels_out_of_bounds) == 4  # the second entry, 2.0, lies outside Box(2)'s [-1, 1]
    assert f"round 1: closed with 4/{T} labels (the quota was not filled)" in msgs
    assert any("labels outside the action space" in x for x in msgs)
    # a collection round may close with no label (a person who never took over): D is refitted as it is
    with pytest.warns(RuntimeWarning, match=f"round 2: closed with 0/{T} labels"):
        m2 = gate.end_round()
    assert int(m2.dataset_size) == int(m.dataset_size) and int(m2.labels_added) == 0 and gate.finished


def test_save_and_load_restore_everything(tmp_path):
    session = make_session(ENV, EXPERT, config("rnd_dagger"), HP)
    gate = HostGate(session, HP, jax.random.key(1))
    run_rounds(gate)
    obs = np.asarray(ENV.reset(jax.random.key(2)).obs)
    if gate.observe(obs, first=True).label:
        gate.record(obs, np.zeros(2))
    path = gate.save(tmp_path / "gate.npz")
    other = HostGate(session, HP, jax.random.key(7)).load(path)
    for a, b in zip(jax.tree.leaves(gate.state), jax.tree.leaves(other.state)):
        a = jax.random.key_data(a) if jax.dtypes.issubdtype(a.dtype, jax.dtypes.prng_key) else a
        b = jax.random.key_data(b) if jax.dtypes.issubdtype(b.dtype, jax.dtypes.prng_key) else b
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # both go on with the same decisions
    for i in range(1, 4):
        da, db = gate.observe(obs + 0.01 * i), other.observe(obs + 0.01 * i)
        assert (da.expert_drives, da.measure, da.threshold) == (db.expert_drives, db.measure, db.threshold)
        np.testing.assert_array_equal(da.action, db.action)
        for g in (gate, other):
            if da.label:
                g.record(obs + 0.01 * i, np.zeros(2))
    assert gate.dataset_size == other.dataset_size
    wrong = HostGate(session, HP.replace(lambda_factor=jnp.float32(3.0)), jax.random.key(1))
    with pytest.raises(ValueError, match=r"load: .* was saved with hyperparams = "):
        wrong.load(path)


def test_an_external_env_session_runs_from_shapes_alone():
    cfg = config("rnd_dagger", n_envs=1)
    session = external_session(cfg, obs_size=4)
    gate = HostGate(session, HP, jax.random.key(1))
    with pytest.raises(NotImplementedError, match="stepped by its host"):
        ExternalEnv(4, 2).step(None, None)
    with pytest.raises(ValueError, match=r"ExternalEnv: obs_size = 0 is invalid; allowed: an int >= 1"):
        ExternalEnv(0, 2)
    run_rounds(gate)
    assert gate.dataset_size == cfg.initial_size and not gate.initial
    np.testing.assert_array_equal(gate.act(np.zeros(4)).shape, (2,))


def test_an_episode_ended_with_a_label_pending_drops_it_and_goes_on():
    gate = HostGate(external_session(config("rnd_dagger", n_envs=1), obs_size=4), HP, jax.random.key(1))
    assert gate.observe(np.zeros(4), first=True).label  # D0: every frame asks for a label
    with pytest.warns(RuntimeWarning, match="end_episode: the last frame's label was not recorded; it is dropped"):
        assert gate.end_episode() is True
    gate.observe(np.ones(4))  # the gate takes frames again (a new episode)
    gate.record(np.ones(4), np.zeros(2))
    assert gate.end_episode() is False
    assert gate.round_labels == 1 and int(gate.state.episode) == 1


def test_a_closed_round_leaves_arrays_so_observe_compiles_once_and_load_accepts_it(tmp_path):
    session = make_session(ENV, EXPERT, config("rnd_dagger"), HP)
    gate = HostGate(session, HP, jax.random.key(1))
    run_rounds(gate)  # D0, fitted: end_round has replaced the state
    assert all(hasattr(x, "shape") for x in jax.tree.leaves(gate.state))
    n = gate._observe._cache_size()
    obs = np.asarray(ENV.reset(jax.random.key(2)).obs)
    d = gate.observe(obs, first=True)
    if d.label:
        gate.record(obs, np.zeros(2))
    gate.observe(obs + 0.01)
    assert gate._observe._cache_size() == n + 1  # the collection phase's one program
    path = gate.save(tmp_path / "g.npz")
    HostGate(session, HP, jax.random.key(2)).load(path)


def _device_flags(gate):
    s = jax.device_get(gate.state)
    return (bool(s.initial_done), int(s.iteration), int(s.round.labels), bool(s.observed),
            bool(s.last_label), bool(s.last_recorded))


def _host_flags(gate):
    h = gate._host
    return (h.initial_done, h.iteration, h.labels, h.observed, h.last_label, h.last_recorded)


def test_the_hosts_copy_of_the_flags_follows_every_call_and_an_assigned_state():
    """The frame-by-frame checks read a host copy of the state's flags (one transfer a
    frame): after every call, and after ``state`` is assigned (play's undo), it equals the
    device state, and the checks it drives still refuse what they refused."""
    gate = HostGate(external_session(config("rnd_dagger", n_envs=1), obs_size=4), HP, jax.random.key(1))
    rng = np.random.default_rng(0)
    first, undo = True, None
    for i in range(gate.cfg.initial_size + 30):
        obs = rng.normal(size=4).astype(np.float32)
        d = gate.observe(obs, first=first)
        assert _host_flags(gate) == _device_flags(gate), i
        np.testing.assert_array_equal(gate._host.last_obs, np.asarray(gate.state.last_obs))
        if d.label and undo is None and not gate.initial:
            # a labelled frame of a collection round, before its record (which donates the
            # dataset: a state kept across it is a host copy)
            undo = (jax.device_get(gate.state), obs)
        if d.label:
            gate.record(obs, np.zeros(2))
            assert _host_flags(gate) == _device_flags(gate), i
        first = i % 7 == 6
        if first:
            gate.end_episode()
            assert _host_flags(gate) == _device_flags(gate), i
        if gate.quota_filled:
            gate.end_round()
            assert _host_flags(gate) == _device_flags(gate), i
            first = True
    assert undo is not None and gate.iteration == 0 and not gate.initial
    labels = gate.round_labels
    gate.state = jax.tree.map(jnp.asarray, undo[0])  # back to a frame that asked for a label not yet recorded
    assert _host_flags(gate) == _device_flags(gate) and gate.round_labels < labels
    with pytest.raises(ValueError, match="observe: the previous frame asked for a label"):
        gate.observe(np.zeros(4))
    with pytest.raises(ValueError, match="record: obs is not the observation of the last observe"):
        gate.record(np.zeros(4), np.zeros(2))
    assert gate.record(undo[1], np.zeros(2)) and gate.round_labels == _device_flags(gate)[2]


def test_record_writes_the_dataset_in_place_so_a_label_costs_the_same_at_any_size():
    """``record`` donates the dataset: the old arrays are consumed (no copy per label), and a
    state read before the call no longer holds them."""
    gate = HostGate(external_session(config("rnd_dagger", n_envs=1), obs_size=4), HP, jax.random.key(1))
    before = gate.state
    assert gate.observe(np.ones(4), first=True).label
    gate.record(np.ones(4), np.zeros(2))
    assert before.buffer.obs.is_deleted() and not gate.state.buffer.obs.is_deleted()
    assert not before.policy.params["params"]["Dense_0"]["kernel"].is_deleted()  # the learner is not donated
    assert gate.dataset_size == 1 and np.asarray(gate.state.buffer.obs)[0].tolist() == [1.0] * 4
