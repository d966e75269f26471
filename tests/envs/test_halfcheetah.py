"""HalfCheetah on MJX (envs/halfcheetah): protocol, vectorisation, risk, expert, picture.

MJX compiles slowly on the CPU: every jitted function here is built once per module.
"""

import json
import os

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("brax")
pytest.importorskip("mujoco.mjx")

from envs.halfcheetah import (  # noqa: E402
    CHECKPOINT_DIR,
    SOLVER_OPTIONS,
    HalfCheetah,
    load_config,
    load_expert,
    load_policy,
    make_expert,
    render_session,
    risk_from_pose,
    save_expert,
    takeover_points,
)
from envs.halfcheetah.env import RISK_HEIGHT_RANGE, RISK_PITCH_RANGE  # noqa: E402

SEEDS, ENVS = 2, 3
ROLLOUT = 100  # expert rollout length of the progress test (the checkpoint records it)


@pytest.fixture(scope="module")
def env():
    return HalfCheetah()


@pytest.fixture(scope="module")
def nested_reset(env):
    keys = jax.random.split(jax.random.key(0), SEEDS * ENVS).reshape(SEEDS, ENVS)
    return jax.jit(jax.vmap(jax.vmap(env.reset)))(keys)


def test_reset_protocol(env, nested_reset):
    s = nested_reset
    assert env.observation_size == 17 and env.action_size == 6
    assert s.obs.shape == (SEEDS, ENVS, 17) and s.obs.dtype == jnp.float32
    assert s.reward.shape == s.done.shape == (SEEDS, ENVS)
    assert s.info["pos"].shape == (SEEDS, ENVS, 2) and s.info["pos"].dtype == jnp.float32
    for k in ("success", "risk", "truncation"):
        assert s.info[k].shape == (SEEDS, ENVS) and s.info[k].dtype == jnp.float32, k
    assert s.info["steps"].dtype == jnp.int32
    np.testing.assert_array_equal(np.asarray(s.done), 0.0)
    np.testing.assert_array_equal(np.asarray(s.info["success"]), 0.0)
    # start pose: torso near x = 0 at height ~0.7 m, well inside the expert's range
    pos = np.asarray(s.info["pos"])
    assert np.all(np.abs(pos[..., 0]) < 0.2) and np.all(np.abs(pos[..., 1] - 0.7) < 0.2)
    assert np.all(np.asarray(s.info["risk"]) < 1.0)
    assert env.solver_options == SOLVER_OPTIONS


def test_seeds_x_envs_vmap_traces_once_matches_flat(env, nested_reset):
    @jax.jit
    @chex.assert_max_traces(n=1)
    def nested_step(state, action):
        return jax.vmap(jax.vmap(env.step))(state, action)

    flat_step = jax.jit(jax.vmap(env.step))
    actions = jax.random.uniform(jax.random.key(1), (2, SEEDS, ENVS, 6), minval=-1, maxval=1)
    s = nested_reset
    flat = jax.tree.map(lambda a: a.reshape((SEEDS * ENVS,) + a.shape[2:]), s)
    for a in actions:
        s = nested_step(s, a)
        flat = flat_step(flat, a.reshape(SEEDS * ENVS, 6))
    chex.assert_tree_all_finite((s.obs, s.reward, s.info))
    np.testing.assert_allclose(np.asarray(s.obs).reshape(-1, 17), np.asarray(flat.obs), atol=1e-4)
    np.testing.assert_allclose(np.asarray(s.reward).reshape(-1), np.asarray(flat.reward), atol=1e-4)
    np.testing.assert_array_equal(np.asarray(s.info["steps"]), 2)
    # the state moved and different envs differ
    assert not np.allclose(np.asarray(s.obs), np.asarray(nested_reset.obs))
    assert np.std(np.asarray(s.obs)[..., 8:]) > 0.01


def test_time_limit_sets_done_and_truncation_without_reset():
    short = HalfCheetah(episode_length=3)
    # a batch of one: the unbatched MJX step compiles twice as slowly on the CPU
    step = jax.jit(jax.vmap(short.step))
    s = jax.jit(jax.vmap(short.reset))(jax.random.split(jax.random.key(2), 1))
    dones, truncs, xs = [], [], []
    for _ in range(4):
        s = step(s, jnp.ones((1, 6), jnp.float32))
        dones.append(float(s.done[0]))
        truncs.append(float(s.info["truncation"][0]))
        xs.append(np.asarray(s.pipeline_state.q[0]))
    assert dones == [0.0, 0.0, 1.0, 1.0]  # done from the limit on; no auto-reset
    assert truncs == dones
    assert int(s.info["steps"][0]) == 4
    assert not np.allclose(xs[3], xs[2])  # still stepping the same episode


def test_wrong_action_shape_raises(env, nested_reset):
    state = jax.tree.map(lambda a: a[0, 0], nested_reset)
    with pytest.raises(ValueError, match=r"HalfCheetah.step: action has shape \(5,\), expected \(6,\)"):
        jax.eval_shape(env.step, state, jnp.zeros((5,)))


def test_risk_is_one_on_the_edges_of_the_expert_range():
    (plo, phi), (hlo, hhi) = RISK_PITCH_RANGE, RISK_HEIGHT_RANGE
    mid_p, mid_h = 0.5 * (plo + phi), 0.5 * (hlo + hhi)
    assert float(risk_from_pose(mid_p, mid_h)) == pytest.approx(0.0, abs=1e-6)
    assert float(risk_from_pose(phi, mid_h)) == pytest.approx(1.0, rel=1e-5)
    assert float(risk_from_pose(mid_p, hlo)) == pytest.approx(1.0, rel=1e-5)
    assert float(risk_from_pose(jnp.pi, mid_h)) > 1.5  # on its back
    assert float(risk_from_pose(mid_p, hhi + 0.5)) > 1.5  # thrown up
    # the larger of the two distances counts
    assert float(risk_from_pose(phi, hhi)) == pytest.approx(1.0, rel=1e-5)


# ------------------------------------------------------------------------- shipped expert


@pytest.fixture(scope="module")
def expert_config():
    return load_config()


def test_shipped_checkpoint_is_small_and_describes_itself(expert_config):
    for name in ("expert.msgpack", "expert.json"):
        assert os.path.getsize(os.path.join(CHECKPOINT_DIR, name)) < 2_000_000
    ev = expert_config["eval"]
    assert ev["episodes"] >= 32 and ev["deterministic"] and ev["episode_length"] == 1000
    assert ev["return_mean"] >= 5000.0
    assert expert_config["env"]["solver_options"] == SOLVER_OPTIONS


def test_expert_action_shape_and_range(env, nested_reset):
    expert = make_expert(env)
    one = jax.tree.map(lambda a: a[0, 0], nested_reset)
    a = jax.jit(expert)(one, jax.random.key(0))
    assert a.shape == (6,) and a.dtype == jnp.float32
    batch = jax.jit(jax.vmap(jax.vmap(expert, in_axes=(0, None)), in_axes=(0, None)))(nested_reset, jax.random.key(0))
    assert batch.shape == (SEEDS, ENVS, 6)
    assert bool(jnp.all(jnp.abs(batch) <= 1.0)) and bool(jnp.all(jnp.isfinite(batch)))
    # it acts: not a constant, not all zero
    assert float(jnp.std(batch)) > 0.05


def test_expert_forward_progress_matches_record(env, expert_config):
    expert = load_expert()
    n = 4

    @jax.jit
    def rollout(key):
        state = jax.vmap(env.reset)(jax.random.split(key, n))

        def body(s, _):
            a = jax.vmap(expert, in_axes=(0, None))(s, key)
            s = jax.vmap(env.step)(s, a)
            return s, s.reward

        s, r = jax.lax.scan(body, state, None, ROLLOUT)
        return r.sum(0), s.info["pos"][:, 0], s.info["risk"]

    ret, x, risk = (np.asarray(v) for v in rollout(jax.random.key(11)))
    ev = expert_config["eval"]
    recorded = ev[f"return_first_{ROLLOUT}_mean"]
    # the recorded 100-step return is consistent with the recorded 1000-step return
    assert 0.4 * ev["return_mean"] * ROLLOUT / 1000 < recorded < 1.2 * ev["return_mean"] * ROLLOUT / 1000
    print(f"CPU {ROLLOUT}-step return {ret.mean():.1f} (recorded on the GPU: {recorded:.1f})")
    assert abs(ret.mean() - recorded) < 0.25 * recorded, (ret, recorded)
    assert np.all(x > 0.3 * ev[f"x_first_{ROLLOUT}_mean"])  # every env ran forward
    assert np.all(risk < 1.0)


def test_make_expert_refuses_other_solver_options():
    other = HalfCheetah.__new__(HalfCheetah)  # only solver_options is read: no MJX build
    other.solver_options = {"iterations": 1, "ls_iterations": 4}
    with pytest.raises(ValueError, match="trained with MJX solver options"):
        make_expert(other)


# ----------------------------------------------------------------------- checkpoint files


def _random_checkpoint(path, hidden=(8, 8)):
    rng = np.random.default_rng(0)
    sizes = [17, *hidden, 12]
    layers = [(rng.normal(size=(a, b)).astype(np.float32) * 0.3, rng.normal(size=(b,)).astype(np.float32))
              for a, b in zip(sizes[:-1], sizes[1:])]
    mean, var = rng.normal(size=17).astype(np.float32), rng.uniform(0.5, 2, size=17).astype(np.float32)
    cfg = {"hidden": list(hidden), "activation": "swish", "obs_size": 17, "action_size": 6,
           "obs_clip": 10.0, "var_eps": 1e-6}
    save_expert(str(path), layers, mean, var, cfg)
    return layers, mean, var


def test_checkpoint_roundtrip_computes_the_saved_mlp(tmp_path):
    layers, mean, var = _random_checkpoint(tmp_path)
    policy, cfg = load_policy(str(tmp_path))
    obs = np.random.default_rng(1).normal(size=(5, 17)).astype(np.float32)
    x = np.clip((obs - mean) / np.sqrt(var + 1e-6), -10, 10)
    for i, (k, b) in enumerate(layers):
        x = x @ k + b
        if i < len(layers) - 1:
            x = x / (1 + np.exp(-x))  # swish
    np.testing.assert_allclose(np.asarray(policy(jnp.asarray(obs))), np.tanh(x[:, :6]), rtol=1e-4, atol=1e-5)
    assert cfg["format"] == 1


def test_missing_checkpoint_names_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "expert.msgpack")):
        load_expert(str(tmp_path))
    _random_checkpoint(tmp_path)
    os.remove(tmp_path / "expert.json")
    with pytest.raises(FileNotFoundError, match=str(tmp_path / "expert.json")):
        load_expert(str(tmp_path))


def test_corrupt_checkpoint_names_the_file(tmp_path):
    _random_checkpoint(tmp_path)
    params = tmp_path / "expert.msgpack"
    blob = params.read_bytes()
    params.write_bytes(blob[: len(blob) // 2])  # truncated
    with pytest.raises(ValueError, match=f"corrupt: {params}"):
        load_expert(str(tmp_path))
    params.write_bytes(b"\x00not a msgpack file at all\xff" * 3)
    with pytest.raises(ValueError, match=f"corrupt: {params}"):
        load_expert(str(tmp_path))
    (tmp_path / "expert.json").write_text("{ not json")
    with pytest.raises(ValueError, match=f"corrupt: {tmp_path / 'expert.json'}"):
        load_expert(str(tmp_path))


def test_checkpoint_with_wrong_shapes_is_refused(tmp_path):
    _random_checkpoint(tmp_path)
    cfg = json.loads((tmp_path / "expert.json").read_text())
    cfg["hidden"] = [8, 9]
    (tmp_path / "expert.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match=r"corrupt: .*expert.msgpack \(layer 1"):
        load_expert(str(tmp_path))


# --------------------------------------------------------------------------------- picture


def test_takeover_points():
    ec = np.array([[0, 1], [1, 1], [1, 0], [0, 1], [1, 1]], bool)
    done = np.array([[0, 0], [0, 0], [1, 0], [0, 0], [0, 0]], bool)
    t, b = takeover_points(ec, done)
    # env 0: takes over at t=1 and t=4 (t=3 is a new episode's first frame, learner)
    # env 1: t=0 is an episode start (not a takeover), t=3 is one
    assert sorted(zip(t.tolist(), b.tolist())) == [(1, 0), (3, 1), (4, 0)]


def test_render_session_writes_png(tmp_path):
    T, B = 60, 3
    t = np.arange(T)[:, None]
    x = np.where(t < 40, 0.1 * t, 0.1 * (t - 40)) * np.array([1.0, 0.8, 1.2])
    pos = np.stack([x, np.full_like(x, 0.7)], -1)
    ec = np.zeros((T, B), bool)
    ec[10:20, 0] = ec[30:35, 2] = True
    done = np.zeros((T, B), bool)
    done[39] = True
    path = tmp_path / "hc.png"
    assert render_session(pos, ec, done, str(path), title="test") == str(path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 5000
    with pytest.raises(ValueError, match="pos must be"):
        render_session(pos[..., 0], ec, done, str(path))
