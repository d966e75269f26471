"""RND's input: the std floor, the feature transform, its validation, and that collection,
thresholds and training all see the same transformed input."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.toy import PointReach, make_expert
from rnd_dagger_jax import buffer as buffer_lib
from rnd_dagger_jax import normalize, rnd, spaces
from rnd_dagger_jax.config import HyperParams, SessionConfig
from rnd_dagger_jax.session import make_session

ENV = PointReach("box")
EXPERT = make_expert(ENV)


def test_relative_floor_tames_a_nearly_constant_feature_and_keeps_the_others():
    # four features of std 0.2, 0.1, 0.3 and a nearly constant one of std 0.002
    rows = np.array([[0.2, 0.1, 0.3, 1.002], [-0.2, -0.1, -0.3, 0.998]], np.float32)
    st = normalize.compute_stats(jnp.asarray(rows), jnp.int32(2))
    np.testing.assert_allclose(st.std, [0.2, 0.1, 0.3, 0.002], rtol=1e-3)
    bump = jnp.array([0.0, 0.0, 0.0, 1.02])  # a bump of 0.02 on the constant feature
    old = normalize.normalize(normalize.floored(st, "absolute"), bump)
    assert float(old[3]) == pytest.approx(10.0)  # 10 stds: clipped
    new_st = normalize.floored(st, "relative", 0.1)
    # floor = 0.1 x median(0.2, 0.1, 0.3, 0.002) = 0.1 x 0.15 = 0.015
    np.testing.assert_allclose(new_st.std, [0.2, 0.1, 0.3, 0.015], rtol=1e-3)
    assert float(normalize.normalize(new_st, bump)[3]) == pytest.approx(0.02 / 0.015, rel=1e-3)
    x = jnp.array([0.4, -0.3, 0.6, 1.0])
    np.testing.assert_array_equal(normalize.normalize(new_st, x)[:3], normalize.normalize(st, x)[:3])
    # a constant feature (std 0) stays at 0 on the data
    st0 = normalize.ObsStats(jnp.array([0.5, 0.0]), jnp.array([normalize.STD_FLOOR, 1.0]))
    assert float(normalize.normalize(normalize.floored(st0, "relative"), jnp.array([0.5, 2.0]))[0]) == 0.0


def test_features_raw_is_the_standardised_window():
    st = normalize.ObsStats(jnp.array([1.0, 2.0, 3.0]), jnp.array([2.0, 0.5, 1.0]))
    x = jax.random.normal(jax.random.key(0), (7, 3 * 3))  # 7 windows of 3 frames
    out = rnd.features(rnd.InputSpec(floor="absolute"), st, x)
    expect = normalize.normalize(normalize.ObsStats(jnp.tile(st.mean, 3), jnp.tile(st.std, 3)), x)  # the old rule
    np.testing.assert_allclose(out, expect, rtol=1e-6)
    assert rnd.input_width(rnd.InputSpec(), 3, 3) == 9


def test_features_groups_pooling_weights_and_goal_relative_per_frame():
    d = 8
    st = normalize.ObsStats(jnp.zeros((d,)), jnp.ones((d,)))
    # groups: width 2, width 4 pooled into 2 bins, plus goal-relative (width 2)
    spec = rnd.InputSpec(floor="absolute", groups=((0, 2, 0), (2, 6, 2)),
                         goal_slice=(6, 8), achieved_slice=(0, 2))
    assert rnd.frame_width(spec, d) == 6 and rnd.input_width(spec, d, 2) == 12
    frame0 = jnp.arange(d, dtype=jnp.float32)
    frame1 = -frame0
    out = rnd.features(spec, st, jnp.concatenate([frame0, frame1])[None])  # [1, 2 frames x 8]
    assert out.shape == (1, 12)
    w = math.sqrt(6 / (3 * 2))  # every group 2 wide after pooling: total 6, 3 groups
    goal = (frame0[6:8] - frame0[0:2]) / math.sqrt(2.0)  # the std of a difference of two
    f0 = np.concatenate([frame0[0:2], [2.5, 4.5], goal]) * w
    np.testing.assert_allclose(out[0, :6], np.clip(f0, -10 * w, 10 * w), rtol=1e-6)
    np.testing.assert_allclose(out[0, 6:], -np.clip(f0, -10 * w, 10 * w), rtol=1e-6)
    # unequal widths: each group's total variance is W / G whatever its width
    spec2 = rnd.InputSpec(floor="absolute", groups=((0, 1, 0), (1, 8, 0)))
    x = jax.random.normal(jax.random.key(1), (4000, d))
    f = np.asarray(rnd.features(spec2, st, x))
    np.testing.assert_allclose([f[:, :1].var(0).sum(), f[:, 1:].var(0).sum()], [4.0, 4.0], rtol=0.1)


def cfg(**kw):
    base = dict(method="rnd_dagger", action_space=spaces.Box(2), n_envs=4, samples_per_iteration=20,
                n_iterations=1, initial_steps=10, policy_hidden=(16,), bc_updates=20,
                rnd_updates=30, rnd_batch_size=32, n_eval_episodes=2, eval_steps=10,
                history_length=2, chunk_steps=4)
    base.update(kw)
    return SessionConfig(**base)


def error_of(config):
    with pytest.raises(ValueError) as e:
        make_session(ENV, EXPERT, config)
    return str(e.value)


def test_bad_input_specs_are_named():
    allowed = ("None or a non-empty tuple of (start, stop, bins) int triples with 0 <= start < stop "
               "<= 4 (the observation size) and 0 <= bins <= stop - start")
    assert error_of(cfg(rnd_groups=((0, 5, 0),))) == (
        f"SessionConfig.rnd_groups = ((0, 5, 0),) is invalid at (0, 5, 0); allowed: {allowed}")
    assert error_of(cfg(rnd_groups=((0, 2, 3),))) == (
        f"SessionConfig.rnd_groups = ((0, 2, 3),) is invalid at (0, 2, 3); allowed: {allowed}")
    assert error_of(cfg(rnd_groups=((0, 2),))) == (
        f"SessionConfig.rnd_groups = ((0, 2),) is invalid at (0, 2); allowed: {allowed}")
    assert error_of(cfg(rnd_groups=())) == f"SessionConfig.rnd_groups = () is invalid; allowed: {allowed}"
    assert error_of(cfg(rnd_std_floor="median")) == (
        "SessionConfig.rnd_std_floor = 'median' is invalid; allowed: absolute, relative")
    assert error_of(cfg(rnd_std_floor_ratio=0.0)) == (
        "SessionConfig.rnd_std_floor_ratio = 0.0 is invalid; allowed: a number with 0 < ratio <= 1")
    assert error_of(cfg(rnd_goal_relative=True)) == (
        "SessionConfig.rnd_goal_relative = True needs goal_slice and achieved_slice; "
        "allowed without them: False")


def by_hand(stats, x, ratio=0.1):
    """The RND input of ``x [M, 3 x 4]`` for groups ((0, 2, 0), (2, 4, 1)) + goal-relative
    (goal (2, 4), achieved (0, 2)), written out in numpy."""
    mean, std = np.asarray(stats.mean), np.asarray(stats.std)
    std = np.maximum(std, max(ratio * np.median(std), 1e-3))
    out = []
    for f in np.split(np.asarray(x), 3, axis=1):
        z = np.clip((f - mean) / std, -10, 10)
        goal = np.clip((f[:, 2:4] - f[:, 0:2]) / np.sqrt(std[2:4] ** 2 + std[0:2] ** 2), -10, 10)
        # widths 2, 1, 2: total 5, 3 groups
        out += [z[:, 0:2] * np.sqrt(5 / 6), z[:, 2:4].mean(1, keepdims=True) * np.sqrt(5 / 3),
                goal * np.sqrt(5 / 6)]
    return np.concatenate(out, axis=1)


def test_collection_thresholds_and_training_see_the_same_input():
    config = cfg(rnd_groups=((0, 2, 0), (2, 4, 1)), rnd_goal_relative=True,
                 goal_slice=(2, 4), achieved_slice=(0, 2))
    hp = HyperParams.create()
    session = make_session(ENV, EXPERT, config, hp)
    ro = session.rollout
    s, _ = jax.jit(session.init)(hp, jax.random.key(0))
    assert s.rnd.predictor.params["params"]["Dense_0"]["kernel"].shape[0] == 15  # 3 frames x 5
    buf, n = s.buffer, int(s.buffer.count)
    err = lambda st, x: rnd.error(ro.rnd_target, ro.rnd_predictor, st, jnp.asarray(x, jnp.float32))
    # thresholds: lambda = factor x mean RND error over D's held-out slice, on the hand-made input
    held = np.asarray(buffer_lib.heldout(buf))
    assert 0 < held.sum() < n
    mean_err = float(jnp.mean(err(s.rnd, by_hand(s.stats, np.asarray(buf.rnd_input)[held]))))
    assert float(s.thresholds.lam) == pytest.approx(float(hp.lambda_factor) * mean_err, rel=1e-4)
    # collection: the error a frame's gate saw
    frames = jax.jit(lambda s: session.trace(hp, s, 2))(s)
    x = frames.rnd_input.reshape(-1, 12)
    np.testing.assert_allclose(frames.measures.rnd_error.reshape(-1), err(s.rnd, by_hand(s.stats, x)),
                               rtol=1e-4, atol=1e-7)
    # training: one step of rnd.train is one train_step on the hand-made minibatch
    spec = rnd.input_spec(config)
    key = jax.random.key(3)
    trained, _ = rnd.train(ro.rnd_target, ro.rnd_predictor, s.rnd, buf, s.stats, key, 1, 32, spec)
    idx = buffer_lib.sample_indices(jax.random.split(key, 1)[0], buf, 32)
    manual, _ = rnd.train_step(ro.rnd_target, ro.rnd_predictor, s.rnd,
                               jnp.asarray(by_hand(s.stats, buf.rnd_input[idx]), jnp.float32))
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6),
                 trained.predictor.params, manual.predictor.params)


def test_history_zero_reads_the_observation():
    config = cfg(history_length=0, rnd_groups=((0, 2, 0),))
    session = make_session(ENV, EXPERT, config)
    s, _ = jax.eval_shape(session.init, HyperParams.create(), jax.random.key(0))
    assert s.rnd.predictor.params["params"]["Dense_0"]["kernel"].shape[0] == 2
    assert s.buffer.rnd_input.shape[1] == 0  # the window is the observation
