"""Other people's envs: a gymnax-style env through the adapter, a Brax env unchanged."""

import types

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import struct

from envs.protocol import GymnaxAdapter
from rnd_dagger_jax import HyperParams, SessionConfig, make_session, spaces


@struct.dataclass
class CartState:
    x: jax.Array
    t: jax.Array


class GymnaxLine:
    """gymnax-style: reset(key, params), step_env(key, state, action, params)."""

    default_params = {"limit": 20}

    def observation_space(self, params):
        return types.SimpleNamespace(shape=(1,))

    def action_space(self, params):
        return types.SimpleNamespace(shape=(1,))

    def reset(self, key, params):
        x = jax.random.uniform(key, (), minval=-1.0, maxval=1.0)
        return x[None], CartState(x, jnp.int32(0))

    def step_env(self, key, state, action, params):
        x = state.x + 0.1 * jnp.clip(action[0], -1, 1) + 0.001 * jax.random.normal(key)
        t = state.t + 1
        ok = jnp.abs(x) < 0.05
        done = ok | (t >= params["limit"])
        return x[None], CartState(x, t), -jnp.abs(x), done, {"success": ok.astype(jnp.float32)}


def test_gymnax_adapter_runs_a_session():
    env = GymnaxAdapter(GymnaxLine())
    expert = lambda s, k: jnp.clip(-s.pipeline_state.env_state.x / 0.1, -1, 1)[None]
    cfg = SessionConfig(method="dagger", action_space=spaces.Box(1), n_envs=4,
                        samples_per_iteration=40, n_iterations=1, initial_steps=10,
                        policy_hidden=(32,), bc_updates=200, eval_steps=20, n_eval_episodes=16)
    hp = HyperParams.create()
    session = make_session(env, expert, cfg, hp)
    _, m = jax.jit(session.run)(hp, jax.random.key(0))
    assert np.asarray(m.dataset_size).tolist() == [40, 80]
    assert float(session.evaluate_expert(jax.random.key(1))) == 1.0
    # the adapter's step splits the carried key: two steps from one state differ in noise
    s = env.reset(jax.random.key(0))
    s1, s2 = env.step(s, jnp.zeros(1)), env.step(env.step(s, jnp.zeros(1)), jnp.zeros(1))
    assert float(s1.obs[0]) != float(s2.obs[0])


def test_brax_env_works_unchanged():
    brax_envs = pytest.importorskip("brax.envs")
    env = brax_envs.get_environment("inverted_pendulum", backend="positional")
    state = jax.jit(env.reset)(jax.random.key(0))
    assert state.obs.shape == (env.observation_size,)
    expert = lambda s, k: jnp.zeros((env.action_size,))
    cfg = SessionConfig(method="lazy_dagger", action_space=spaces.Box(env.action_size), n_envs=2,
                        samples_per_iteration=8, n_iterations=1, initial_steps=4,
                        policy_hidden=(16,), bc_updates=5, eval_steps=5, n_eval_episodes=2,
                        task_metric="return")
    session = make_session(env, expert, cfg, HyperParams.create())
    assert session.cfg.buffer_capacity == 16
