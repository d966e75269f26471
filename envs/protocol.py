"""The functional environment protocol every env of this project speaks.

It is Brax's: ``env.reset(key) -> State`` and ``env.step(state, action) -> State``,
both pure, jittable and vmappable, with

* ``state.obs``     ``[obs_dim]`` float32 observation,
* ``state.reward``  ``[]`` float32 reward of the last transition,
* ``state.done``    ``[]`` float32, 1.0 on the step that ends the episode,
* ``state.info``    dict of ``[]`` arrays the env wants to expose; the library reads
  ``info["success"]`` (1.0 when the episode ended in success, success-rate envs) and
  ``info["risk"]`` (a privileged danger signal for the simulated HG-DAgger human,
  normalised so that ``risk > 1`` is "a human would take over"),
* ``state.metrics`` dict of ``[]`` arrays for logging.

An env never resets itself after ``done``: the rollout of the library does it, so that an
env's state is never replaced behind the learner's back. Actions are flat float32 vectors
``[action_size]``: key presses are 0.0/1.0 entries, continuous parts are in [-1, 1].

An expert is a pure function ``expert(state, key) -> action`` of the (possibly privileged)
env state.

Brax envs (``brax.envs.Env``) satisfy this protocol unchanged. ``GymnaxAdapter`` wraps a
gymnax-style env (``reset(key, params)``, ``step(key, state, action, params)``).
This module depends on jax and flax only: envs never import the library.
"""

from __future__ import annotations

from typing import Any, Callable, Protocol

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class State:
    """Env state of the project's own envs (field names as in ``brax.envs.base.State``)."""

    pipeline_state: Any  # the env's own physics / game state
    obs: jax.Array  # [obs_dim]
    reward: jax.Array  # []
    done: jax.Array  # []
    metrics: dict = struct.field(default_factory=dict)
    info: dict = struct.field(default_factory=dict)


class Env(Protocol):
    """What the library needs of an environment."""

    @property
    def observation_size(self) -> int: ...

    @property
    def action_size(self) -> int: ...

    def reset(self, key: jax.Array) -> Any: ...

    def step(self, state: Any, action: jax.Array) -> Any: ...


Expert = Callable[[Any, jax.Array], jax.Array]


def check_action_shape(action: jax.Array, action_size: int, env_name: str) -> None:
    """Raise a clear error, at trace time, for an action of the wrong shape."""
    if tuple(action.shape) != (action_size,):
        raise ValueError(
            f"{env_name}.step: action has shape {tuple(action.shape)}, expected "
            f"({action_size},) (one env; vmap for a batch)"
        )


@struct.dataclass
class _GymnaxState:
    env_state: Any
    key: jax.Array


class GymnaxAdapter:
    """Expose a gymnax-style env through the Brax-style protocol.

    gymnax: ``obs, s = env.reset(key, params)`` and
    ``obs, s, reward, done, info = env.step(key, s, action, params)``. The key that gymnax
    wants at every step is carried in the state, split at each step. gymnax envs auto-reset
    inside ``step``; the adapter keeps that behaviour off by stepping with
    ``env.step_env`` when the env has it (gymnax's non-resetting step), so that the
    library's rollout does the reset as for every other env.
    """

    def __init__(self, env: Any, params: Any = None, action_size: int | None = None):
        self._env = env
        self._params = env.default_params if params is None else params
        obs_shape = env.observation_space(self._params).shape
        self._obs_size = int(jnp.prod(jnp.array(obs_shape))) if obs_shape else 1
        if action_size is None:
            shape = env.action_space(self._params).shape
            action_size = int(shape[0]) if shape else 1
        self._action_size = action_size

    @property
    def observation_size(self) -> int:
        return self._obs_size

    @property
    def action_size(self) -> int:
        return self._action_size

    def reset(self, key: jax.Array) -> State:
        key, sub = jax.random.split(key)
        obs, env_state = self._env.reset(sub, self._params)
        zero = jnp.zeros((), jnp.float32)
        return State(
            pipeline_state=_GymnaxState(env_state, key),
            obs=jnp.reshape(obs, (-1,)).astype(jnp.float32),
            reward=zero,
            done=zero,
            metrics={},
            info={"success": zero, "risk": zero},
        )

    def step(self, state: State, action: jax.Array) -> State:
        inner = state.pipeline_state
        key, sub = jax.random.split(inner.key)
        step = getattr(self._env, "step_env", None) or self._env.step
        obs, env_state, reward, done, info = step(sub, inner.env_state, action, self._params)
        success = jnp.asarray(info.get("success", 0.0), jnp.float32) if isinstance(info, dict) else 0.0
        return state.replace(
            pipeline_state=_GymnaxState(env_state, key),
            obs=jnp.reshape(obs, (-1,)).astype(jnp.float32),
            reward=jnp.asarray(reward, jnp.float32),
            done=jnp.asarray(done, jnp.float32),
            info={**state.info, "success": jnp.asarray(success, jnp.float32)},
        )
