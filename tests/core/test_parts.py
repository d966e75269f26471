"""Spaces, buffer, BC and RND on their own."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.toy import PointReach, make_expert
from rnd_dagger_jax import bc, networks, normalize, rnd, spaces
from rnd_dagger_jax import buffer as buffer_lib


def test_box_space():
    s = spaces.Box(2)
    out = jnp.array([0.0, 100.0])
    np.testing.assert_allclose(s.mean_action(out), [0.0, 1.0], atol=1e-6)
    assert float(s.loss(out, jnp.array([0.5, 1.0]))) == pytest.approx(0.25, abs=1e-5)
    assert float(spaces.discrepancy(jnp.array([1.0, 1.0]), jnp.array([0.0, -1.0]))) == 5.0


def test_keys_space_several_pressed():
    s = spaces.Keys(4)
    out = jnp.array([5.0, -5.0, 3.0, 0.1])
    assert s.act(s.mean_action(out)).tolist() == [1.0, 0.0, 1.0, 1.0]
    loss = float(s.loss(jnp.zeros(4), jnp.array([1.0, 0.0, 1.0, 0.0])))
    assert loss == pytest.approx(4 * np.log(2.0), rel=1e-5)


def test_composite_space_and_doubt():
    s = spaces.Composite((spaces.Keys(4), spaces.Box(1)))
    assert (s.size, s.out_size) == (5, 5)
    out = jnp.array([5.0, -5.0, -5.0, -5.0, 0.0])
    assert s.act(s.mean_action(out)).tolist() == [1.0, 0.0, 0.0, 0.0, 0.0]
    means = jnp.array([[1.0, 0.0], [0.0, 0.0]])  # two members
    assert float(spaces.doubt(means)) == pytest.approx(0.25)
    assert float(spaces.doubt(means[:1])) == 0.0


def test_buffer_appends_in_order_with_limit_and_rejects_nonfinite():
    buf = buffer_lib.init(6, 2, 1, 0)
    obs = jnp.arange(10.0).reshape(5, 2).at[1, 0].set(jnp.nan)
    act = jnp.arange(5.0)[:, None]
    mask = jnp.array([True, True, False, True, True])
    buf, n, rej = buffer_lib.add(buf, obs, act, jnp.zeros((5, 0)), mask, jnp.int32(2))
    assert (int(n), int(rej), int(buf.count)) == (2, 1, 2)
    assert buf.action[:2, 0].tolist() == [0.0, 3.0]  # row 1 (NaN) refused, row 2 unmasked
    buf, n, _ = buffer_lib.add(buf, obs, act, jnp.zeros((5, 0)), mask, jnp.int32(100))
    assert int(buf.count) == 5 and int(n) == 3
    buf, n, _ = buffer_lib.add(buf, obs, act, jnp.zeros((5, 0)), mask, jnp.int32(100))
    assert int(buf.count) == 6 and int(n) == 1  # capacity reached: the rest is dropped


def test_normalisation_uses_valid_rows_only():
    x = jnp.array([[1.0], [3.0], [100.0]])
    st = normalize.compute_stats(x, jnp.int32(2))
    assert float(st.mean[0]) == 2.0 and float(st.std[0]) == 1.0


def expert_dataset(n_envs=64, steps=30):
    env = PointReach("box")
    expert = make_expert(env)
    keys = jax.random.split(jax.random.key(0), n_envs)
    s = jax.vmap(env.reset)(keys)
    obs, acts = [], []
    for _ in range(steps):
        a = jax.vmap(expert)(s, keys)
        obs.append(s.obs), acts.append(a)
        s = jax.vmap(env.step)(s, a)
    return jnp.concatenate(obs), jnp.concatenate(acts)


def test_bc_recovers_the_expert():
    obs, acts = expert_dataset()
    n = obs.shape[0]
    buf = buffer_lib.init(n, 4, 2, 0)
    buf, _, _ = buffer_lib.add(buf, obs, acts, jnp.zeros((n, 0)), jnp.ones(n, bool), jnp.int32(n))
    stats = normalize.compute_stats(buf.obs, buf.count)
    net = networks.policy_network((64, 64), 2)
    space = spaces.Box(2)
    state = bc.init_members(net, jax.random.key(1), 4, 1, 3e-3)
    state, loss = jax.jit(lambda s: bc.train(net, space, s, buf, stats, jax.random.key(2), 800, 128))(state)
    pred = bc.act(net, space, state.params, normalize.normalize(stats, obs))
    assert float(jnp.mean(jnp.sum((pred - acts) ** 2, -1))) < 0.02
    assert float(loss[0]) < 0.02


def test_bc_train_step_vmaps_over_seeds():
    net, space = networks.policy_network((16,), 2), spaces.Box(2)
    x, y = jnp.ones((8, 4)), jnp.zeros((8, 2))
    def one(key):
        st = bc.init_members(net, key, 4, 1, 1e-2)
        p = jax.tree.map(lambda a: a[0], st.params)
        o = jax.tree.map(lambda a: a[0], st.opt_state)
        return bc.train_step(net, space, p, o, x, y)[2]
    losses = jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(0), 3))
    assert losses.shape == (3,) and len(set(np.asarray(losses).tolist())) == 3


def test_rnd_scores_far_states_above_the_training_distribution():
    obs, _ = expert_dataset()
    n = obs.shape[0]
    buf = buffer_lib.init(n, 4, 2, 0)
    buf, _, _ = buffer_lib.add(buf, obs, jnp.zeros((n, 2)), jnp.zeros((n, 0)), jnp.ones(n, bool), jnp.int32(n))
    stats = normalize.compute_stats(buf.obs, buf.count)
    target, pred = networks.rnd_networks(32, 0, 64)
    st = rnd.init(target, pred, jax.random.key(0), 4, 1e-3)
    st, _ = jax.jit(lambda s: rnd.train(target, pred, s, buf, stats, jax.random.key(1), 1500, 256))(st)
    inside = rnd.error(target, pred, st, rnd.features(rnd.InputSpec(), stats, obs))
    start = obs[jnp.linalg.norm(obs[:, :2], axis=1) > 0.5]
    far = start.at[:, :2].set(-start[:, :2])  # the far side of the ring: never visited
    outside = rnd.error(target, pred, st, rnd.features(rnd.InputSpec(), stats, far))
    assert float(jnp.mean(outside)) > 5.0 * float(jnp.mean(inside))
    assert float(jnp.quantile(outside, 0.5)) > float(jnp.quantile(inside, 0.95))


def test_history_window():
    h = rnd.history_init(jnp.array([[1.0], [2.0]]), 2)
    assert h[:, :, 0].tolist() == [[1, 1, 1], [2, 2, 2]]
    h = rnd.history_push(h, jnp.array([[5.0], [6.0]]), jnp.array([False, True]))
    assert h[:, :, 0].tolist() == [[1, 1, 5], [6, 6, 6]]
    assert rnd.history_flat(h).shape == (2, 3)


def test_hindsight_goals_come_from_later_frames_of_the_same_episode():
    # two episodes interleaved in the buffer; obs = [achieved x, goal x]
    buf = buffer_lib.init(8, 2, 1, 0)
    ep = jnp.array([7, 3, 7, 3, 7, 3])
    t = jnp.array([0, 0, 1, 1, 2, 2])
    x = jnp.array([10.0, 20.0, 11.0, 21.0, 12.0, 22.0])
    obs = jnp.stack([x, jnp.full(6, -1.0)], axis=1)
    buf, _, _ = buffer_lib.add(buf, obs, jnp.zeros((6, 1)), jnp.zeros((6, 0)), jnp.ones(6, bool),
                               jnp.int32(6), ep, t)
    order, position, end = buffer_lib.episode_order(buf)
    idx = jnp.tile(jnp.arange(6), 200)
    out = bc.hindsight_goals(jax.random.key(0), buf, idx, order, position, end, (1, 2), (0, 1), 1.0)
    goal, own = np.asarray(out[:, 1]), np.asarray(x[idx])
    same_episode = np.floor(goal / 10) == np.floor(own / 10)
    assert same_episode.all() and (goal >= own).all()
    assert set(np.unique(goal[np.asarray(idx) == 0])) == {10.0, 11.0, 12.0}  # any later frame
    assert set(np.unique(goal[np.asarray(idx) == 4])) == {12.0}  # the last frame: itself
    out0 = bc.hindsight_goals(jax.random.key(0), buf, idx, order, position, end, (1, 2), (0, 1), 0.0)
    assert (np.asarray(out0[:, 1]) == -1.0).all()
