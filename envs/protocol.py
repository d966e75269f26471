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

Optional attributes of the env, read by the library where present:

* ``action_low``, ``action_high``: bounds of a continuous action (floats or ``[action_size]``);
  absent: [-1, 1], Brax's convention;
* ``discrete_actions``: ``True`` when actions are key presses (one 0.0/1.0 entry per choice),
  ``False`` when continuous. ``rnd_dagger_jax.spaces.for_env(env)`` builds the matching
  space, and ``make_session`` refuses a space that contradicts these.

A method that needs a signal the env does not provide is refused by ``make_session``:
``task_metric = "success"`` needs ``info["success"]``, ``hg_dagger`` needs ``info["risk"]``.

An env never resets itself after ``done``: the rollout of the library does it, so that an
env's state is never replaced behind the learner's back. Actions are flat float32 vectors
``[action_size]``: key presses are 0.0/1.0 entries, continuous parts within the bounds.

An expert is a pure function ``expert(state, key) -> action`` of the (possibly privileged)
env state.

Brax envs (``brax.envs.Env``) satisfy this protocol unchanged. ``GymnaxAdapter`` wraps a
gymnax env (``reset(key, params)``, ``step(key, state, action, params)``; gymnax 1.x and
the older API whose ``step_env`` applied the time limit itself); ``GymnaxAdapter.expert``
turns an expert written for the gymnax env itself (``f(env_state, key) -> gymnax action``)
into a protocol expert.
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
    env_state: Any  # the gymnax env's own state
    key: jax.Array


def _strong(tree: Any) -> Any:
    """Every array leaf with its own dtype made strong: gymnax's reset returns weak-typed
    leaves (Python scalars), which would become strong after a step and make a compiled
    program trace again."""
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.result_type(x)), tree)


def _like(tree: Any, ref: Any) -> Any:
    """``tree``'s leaves cast to the dtypes of ``ref``'s (strong)."""
    return jax.tree.map(lambda x, r: jnp.asarray(x, jnp.result_type(r)), tree, ref)


class GymnaxAdapter:
    """Expose a gymnax env through the Brax-style protocol.

    gymnax: ``obs, s = env.reset(key, params)``; the transition is ``env.step_env(key, s,
    action, params) -> (obs, s, reward, terminated, info)``, which does not reset. gymnax 1.x
    applies the time limit in ``step`` (``truncated = env.is_truncated(s, params)``), which
    also auto-resets; the adapter steps with ``step_env`` and ends the episode on
    ``terminated | is_truncated`` itself, so that the library's rollout does the reset as for
    every other env. An older env whose ``step_env`` folds the time limit into ``done`` (no
    ``is_truncated``) works as before; an env with only ``step`` is stepped with it (5 or 6
    return values). The key that gymnax wants at every step is carried in the state, split
    at each step.

    Actions: a gymnax ``Box`` keeps its shape's size and its bounds (``action_low``,
    ``action_high``); a ``Discrete(n)`` becomes ``n`` keys (``discrete_actions``): the
    library's action is a 0/1 vector and the env gets its argmax (``Keys(n)``, an expert
    returns a one-hot). ``rnd_dagger_jax.spaces.for_env(adapter)`` gives the space.

    ``state.info`` holds ``success`` and ``risk`` only when the env's ``step_env`` info has
    them (so that ``task_metric = "success"`` or ``hg_dagger`` on an env without them is an
    error, not a silent 0). Leaves of the env's state are cast to strong dtypes.

    The expert sees the protocol ``State``; the gymnax env's own state is
    ``GymnaxAdapter.env_state(state)``, and ``adapter.expert(f)`` wraps an expert of the
    gymnax env itself, ``f(env_state, key) -> action`` (an int for ``Discrete``).
    """

    def __init__(self, env: Any, params: Any = None, action_size: int | None = None):
        self._env = env
        self._params = env.default_params if params is None else params
        obs_shape = env.observation_space(self._params).shape
        self._obs_size = int(jnp.prod(jnp.array(obs_shape))) if obs_shape else 1
        space = env.action_space(self._params)
        n = getattr(space, "n", getattr(space, "num_categories", None))
        self.discrete_actions = n is not None and not hasattr(space, "low")
        if self.discrete_actions:
            shape = (int(n),)
            self._env_action_shape = ()
        else:
            self._env_action_shape = tuple(getattr(space, "shape", ()) or ())
            shape = self._env_action_shape or (1,)
        if action_size is None:
            action_size = int(jnp.prod(jnp.array(shape)))
        self._action_size = action_size
        if not self.discrete_actions and hasattr(space, "low"):
            b = lambda v: tuple(float(x) for x in jnp.broadcast_to(jnp.asarray(v, jnp.float32), (action_size,)))
            self.action_low, self.action_high = b(space.low), b(space.high)
        # which signals the env's step reports: only those go into state.info
        k = jax.random.key(0)
        info = jax.eval_shape(lambda k: self._transition(k, self._env.reset(k, self._params)[1],
                                                         jnp.zeros((action_size,)))[4], k)
        self._signals = tuple(s for s in ("success", "risk") if isinstance(info, dict) and s in info)

    @property
    def observation_size(self) -> int:
        return self._obs_size

    @property
    def action_size(self) -> int:
        return self._action_size

    @staticmethod
    def env_state(state: State) -> Any:
        """The gymnax env's own state inside the adapter's ``State``."""
        return state.pipeline_state.env_state

    def env_action(self, action: jax.Array) -> jax.Array:
        """The library's flat float32 action -> the gymnax env's action (argmax index for
        ``Discrete``, the space's shape for ``Box``)."""
        if self.discrete_actions:
            return jnp.argmax(action).astype(jnp.int32)
        return jnp.reshape(action, self._env_action_shape) if self._env_action_shape else action[0]

    def expert(self, fn: Callable[[Any, jax.Array], Any]) -> Expert:
        """A protocol expert from ``fn(env_state, key) -> gymnax action`` (an int index for
        ``Discrete``: made one-hot; an array of the Box's shape: flattened)."""
        def expert(state: State, key: jax.Array) -> jax.Array:
            a = fn(self.env_state(state), key)
            if self.discrete_actions:
                return jax.nn.one_hot(a, self._action_size, dtype=jnp.float32)
            return jnp.reshape(jnp.asarray(a, jnp.float32), (self._action_size,))
        return expert

    def _transition(self, key, env_state, action):
        """``(obs, env_state, reward, done, info)`` of one step, without auto-reset."""
        env, a = self._env, self.env_action(action)
        if hasattr(env, "step_env"):
            obs, nxt, reward, done, info = env.step_env(key, env_state, a, self._params)
            if hasattr(env, "is_truncated"):  # gymnax 1.x: the time limit is not in step_env
                done = jnp.logical_or(done, env.is_truncated(nxt, self._params))
            return obs, nxt, reward, done, info
        out = env.step(key, env_state, a, self._params)
        if len(out) == 6:  # gymnax 1.x step: auto-resets; keep the finished episode's obs
            obs, nxt, reward, terminated, truncated, info = out
            obs = info.get("final_observation", obs) if isinstance(info, dict) else obs
            return obs, nxt, reward, jnp.logical_or(terminated, truncated), info
        return out

    def reset(self, key: jax.Array) -> State:
        key, sub = jax.random.split(key)
        obs, env_state = self._env.reset(sub, self._params)
        zero = jnp.zeros((), jnp.float32)
        return State(
            pipeline_state=_GymnaxState(_strong(env_state), key),
            obs=jnp.reshape(obs, (-1,)).astype(jnp.float32),
            reward=zero,
            done=zero,
            metrics={},
            info={s: zero for s in self._signals},
        )

    def step(self, state: State, action: jax.Array) -> State:
        inner = state.pipeline_state
        key, sub = jax.random.split(inner.key)
        obs, env_state, reward, done, info = self._transition(sub, inner.env_state, action)
        signals = {s: jnp.asarray(info[s], jnp.float32) for s in self._signals}
        return state.replace(
            pipeline_state=_GymnaxState(_like(env_state, inner.env_state), key),
            obs=jnp.reshape(obs, (-1,)).astype(jnp.float32),
            reward=jnp.asarray(reward, jnp.float32).reshape(()),
            done=jnp.asarray(done, jnp.float32).reshape(()),
            info={**state.info, **signals},
        )
