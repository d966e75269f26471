"""Tests of the pure-JAX PPO (rnd_dagger_jax/ppo.py) on tiny envs, on the CPU."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from envs.protocol import State
from rnd_dagger_jax import ppo


@struct.dataclass
class _TargetState:
    target: jax.Array  # [2]
    t: jax.Array  # [] int32


class TargetEnv:
    """Reach a random target: obs = target, reward = -|action - target|^2, 5 steps.

    The best return is 0; a random tanh-Gaussian policy scores about -1 per step.
    Episodes end by time limit (``info["truncation"] = 1``), like HalfCheetah.
    """

    observation_size = 2
    action_size = 2
    episode_length = 5

    def reset(self, key):
        target = jax.random.uniform(key, (2,), minval=-0.8, maxval=0.8)
        zero = jnp.zeros((), jnp.float32)
        return State(
            pipeline_state=_TargetState(target, jnp.zeros((), jnp.int32)),
            obs=target,
            reward=zero,
            done=zero,
            info={"truncation": zero},
        )

    def step(self, state, action):
        ps = state.pipeline_state
        t = ps.t + 1
        done = (t >= self.episode_length).astype(jnp.float32)
        reward = -jnp.sum(jnp.square(action - ps.target))
        return state.replace(
            pipeline_state=ps.replace(t=t), reward=reward, done=done, info={"truncation": done}
        )


SMALL = dict(
    total_timesteps=64 * 10 * 40,
    num_envs=64,
    num_steps=10,
    update_epochs=4,
    num_minibatches=4,
    gamma=0.9,
    lr=3e-3,
    policy_hidden=(32,),
    value_hidden=(32,),
)


@pytest.fixture(scope="module")
def trained():
    config = ppo.PPOConfig(**SMALL)
    train = jax.jit(ppo.make_train(config, TargetEnv()))
    params, metrics = train(jax.random.key(0))
    return config, params, metrics


def test_learns_target_task(trained):
    config, params, metrics = trained
    ret = np.asarray(metrics["episode_return"])
    assert ret.shape == (config.num_updates,)
    first, last = np.nanmean(ret[:3]), np.nanmean(ret[-3:])
    assert first < -2.5, first  # random policy: about -1 per step over 5 steps
    assert last > -0.5, last
    # The deterministic policy reaches the target on fresh observations.
    policy = ppo.make_policy(config, TargetEnv.action_size)
    targets = jax.random.uniform(jax.random.key(7), (256, 2), minval=-0.8, maxval=0.8)
    act = policy(params, targets, deterministic=True)
    assert float(jnp.mean(jnp.sum(jnp.square(act - targets), -1))) < 0.05


def test_shapes_and_finite(trained):
    config, params, metrics = trained
    for name in ("pg_loss", "value_loss", "entropy", "approx_kl", "clip_frac", "mean_scale", "episodes"):
        assert metrics[name].shape == (config.num_updates,), name
        assert np.all(np.isfinite(np.asarray(metrics[name]))), name
    # 64 envs x 10 steps, 5-step episodes: 128 episodes end in every update.
    np.testing.assert_array_equal(np.asarray(metrics["episodes"]), 128.0)
    assert params["obs_stats"].mean.shape == (2,)
    # every observation of every update was folded in, plus the first reset batch
    assert float(params["obs_stats"].count) == config.num_updates * config.batch_size + config.num_envs
    chex.assert_tree_all_finite(params)
    policy = ppo.make_policy(config, 2)
    a = policy(params, jnp.zeros((5, 2)), jax.random.key(1))
    assert a.shape == (5, 2) and bool(jnp.all(jnp.abs(a) < 1.0))


def test_vmap_over_keys_matches_single_chunked_run():
    config = ppo.PPOConfig(**{**SMALL, "total_timesteps": 64 * 10 * 4})
    train = ppo.make_train(config, TargetEnv())
    keys = jax.random.split(jax.random.key(3), 2)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def many(keys):
        return jax.vmap(train)(keys)

    params, metrics = many(keys)
    assert metrics["pg_loss"].shape == (2, config.num_updates)
    assert params["policy"]["params"]["Dense_0"]["kernel"].shape == (2, 2, 32)
    # the same seed alone, in two chunks of two updates: same run
    runner = jax.jit(train.init)(keys[1])
    updates = jax.jit(train.updates)
    runner, m1 = updates(runner, jnp.arange(2, dtype=jnp.int32))
    runner, m2 = updates(runner, jnp.arange(2, 4, dtype=jnp.int32))
    single_params = runner.params
    single_metrics = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), m1, m2)
    np.testing.assert_allclose(metrics["value_loss"][1], single_metrics["value_loss"], rtol=1e-4, atol=1e-6)
    chex.assert_trees_all_close(jax.tree.map(lambda a: a[1], params), single_params, rtol=1e-4, atol=1e-6)
    # different seeds give different runs
    assert not np.allclose(metrics["value_loss"][0], metrics["value_loss"][1])
    many(jax.random.split(jax.random.key(4), 2))  # no re-trace


def _gae_loop(value, next_value, reward, done, terminal, gamma, lam):
    T = len(value)
    adv = np.zeros_like(value)
    acc = 0.0
    for t in reversed(range(T)):
        delta = reward[t] + gamma * (1 - terminal[t]) * next_value[t] - value[t]
        acc = delta + gamma * lam * (1 - done[t]) * acc
        adv[t] = acc
    return adv


def test_gae_matches_loop_with_truncation_and_termination():
    rng = np.random.default_rng(0)
    T = 9
    value, next_value, reward = (rng.normal(size=(T, 1)).astype(np.float32) for _ in range(3))
    done = np.zeros((T, 1), np.float32)
    terminal = np.zeros((T, 1), np.float32)
    done[2] = 1.0  # truncated: bootstraps on next_value[2]
    done[6] = terminal[6] = 1.0  # terminated: no bootstrap
    adv, ret = ppo.compute_gae(*map(jnp.asarray, (value, next_value, reward, done, terminal)), 0.9, 0.8)
    want = _gae_loop(value[:, 0], next_value[:, 0], reward[:, 0], done[:, 0], terminal[:, 0], 0.9, 0.8)
    np.testing.assert_allclose(np.asarray(adv[:, 0]), want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(ret), np.asarray(adv) + value, rtol=1e-6)
    # truncated step: delta bootstraps; terminal step: advantage is r - V
    np.testing.assert_allclose(float(adv[6, 0]), reward[6, 0] - value[6, 0], rtol=1e-6)
    np.testing.assert_allclose(float(adv[2, 0]), reward[2, 0] + 0.9 * next_value[2, 0] - value[2, 0], rtol=1e-5)


def test_running_stats_match_numpy():
    rng = np.random.default_rng(1)
    chunks = [rng.normal(3.0, 2.0, size=(n, 3)).astype(np.float32) for n in (7, 50, 13)]
    stats = ppo.RunningStats.create(3)
    for c in chunks:
        stats = ppo.update_stats(stats, jnp.asarray(c))
    allx = np.concatenate(chunks)
    np.testing.assert_allclose(np.asarray(stats.mean), allx.mean(0), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(stats.var), allx.var(0), rtol=1e-4)
    assert float(stats.count) == 70.0
    z = ppo.normalize(stats, jnp.asarray(allx))
    np.testing.assert_allclose(np.asarray(z).mean(0), 0.0, atol=1e-4)


def test_tanh_entropy_matches_monte_carlo():
    mean = jnp.array([0.3, -1.0])
    scale = jnp.array([0.5, 0.2])
    keys = jax.random.split(jax.random.key(0), 20000)
    est = jax.vmap(lambda k: ppo.tanh_gaussian_entropy(mean, scale, k))(keys).mean()
    # reference: -E[log p(tanh u)] = -E[log N(u) - log(1 - tanh(u)^2)]
    u = mean + scale * jax.random.normal(jax.random.key(1), (20000, 2))
    ref = -jnp.mean(ppo.gaussian_log_prob(u, mean, scale) - jnp.sum(jnp.log(1 - jnp.tanh(u) ** 2), -1))
    np.testing.assert_allclose(float(est), float(ref), atol=0.03)


def test_config_errors():
    with pytest.raises(ValueError, match="not divisible by num_minibatches"):
        ppo.PPOConfig(num_envs=3, num_steps=5, num_minibatches=4)
    with pytest.raises(ValueError, match="less than one update"):
        ppo.PPOConfig(total_timesteps=10, num_envs=4, num_steps=5, num_minibatches=1)
    with pytest.raises(ValueError, match="activation"):
        ppo.PPOConfig(activation="gelu")
