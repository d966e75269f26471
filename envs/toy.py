"""PointReach: a small 2D test environment with an oracle, for the library's own tests.

A point starts on a ring around the origin and must reach the goal disc at the origin
before a time limit. Three action spaces exercise the library's three kinds:

* ``"box"``:        velocity command ``[2]`` in [-1, 1];
* ``"keys"``:       four keys ``[+x, -x, +y, -y]``, several at once (diagonals);
* ``"keys_value"``: the four keys plus a speed value in [-1, 1].

Observation ``[4]``: position and the previous velocity. ``info["risk"]`` is the distance
from the origin relative to the spawn ring (> 1 once the point wanders outside it).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from envs.protocol import State, check_action_shape

ACTION_SIZES = {"box": 2, "keys": 4, "keys_value": 5}


@struct.dataclass
class PointReachParams:
    spawn_radius: float = 0.8
    spawn_angle: float = 1.0  # spawn on an arc of +- this many radians around angle 0
    goal_radius: float = 0.08
    speed: float = 0.08
    drag: float = 0.5  # fraction of the previous velocity kept (some inertia)
    max_steps: int = 40


@struct.dataclass
class PointState:
    pos: jax.Array  # [2]
    vel: jax.Array  # [2]
    t: jax.Array  # [] int32


class PointReach:
    def __init__(self, action: str = "box", params: PointReachParams = PointReachParams()):
        if action not in ACTION_SIZES:
            raise ValueError(f"PointReach action = {action!r}; allowed: {', '.join(ACTION_SIZES)}")
        self.action = action
        self.params = params

    @property
    def observation_size(self) -> int:
        return 4

    @property
    def action_size(self) -> int:
        return ACTION_SIZES[self.action]

    def _obs(self, s: PointState) -> jax.Array:
        return jnp.concatenate([s.pos, s.vel / self.params.speed]).astype(jnp.float32)

    def _info(self, s: PointState, success) -> dict:
        return {
            "success": jnp.asarray(success, jnp.float32),
            "risk": jnp.linalg.norm(s.pos) / (self.params.spawn_radius * 1.25),
            "pos": s.pos.astype(jnp.float32),
        }

    def reset(self, key: jax.Array) -> State:
        p = self.params
        angle = jax.random.uniform(key, (), minval=-p.spawn_angle, maxval=p.spawn_angle)
        pos = p.spawn_radius * jnp.stack([jnp.cos(angle), jnp.sin(angle)])
        s = PointState(pos.astype(jnp.float32), jnp.zeros(2, jnp.float32), jnp.zeros((), jnp.int32))
        zero = jnp.zeros((), jnp.float32)
        return State(s, self._obs(s), zero, zero, {}, self._info(s, 0.0))

    def velocity_command(self, action: jax.Array) -> jax.Array:
        """``[action_size] -> [2]`` velocity in units of ``speed``."""
        if self.action == "box":
            return jnp.clip(action, -1.0, 1.0)
        keys = (action[:4] > 0.5).astype(jnp.float32)
        v = jnp.stack([keys[0] - keys[1], keys[2] - keys[3]])
        if self.action == "keys_value":
            v = v * (0.75 + 0.25 * jnp.clip(action[4], -1.0, 1.0))
        return v

    def step(self, state: State, action: jax.Array) -> State:
        check_action_shape(action, self.action_size, "PointReach")
        p = self.params
        s = state.pipeline_state
        vel = p.drag * s.vel + (1.0 - p.drag) * p.speed * self.velocity_command(action)
        pos = s.pos + vel
        t = s.t + 1
        success = jnp.linalg.norm(pos) < p.goal_radius
        done = success | (t >= p.max_steps)
        ns = PointState(pos.astype(jnp.float32), vel.astype(jnp.float32), t)
        reward = -jnp.linalg.norm(pos)
        return State(ns, self._obs(ns), reward.astype(jnp.float32), done.astype(jnp.float32),
                     {}, self._info(ns, success))


def make_expert(env: PointReach):
    """The oracle: head for the origin (it reads the privileged position)."""

    def expert(state: State, key: jax.Array) -> jax.Array:
        pos = state.pipeline_state.pos
        direction = jnp.clip(-pos / (2.0 * env.params.speed), -1.0, 1.0)
        if env.action == "box":
            return direction
        keys = jnp.stack([direction[0] > 0.3, direction[0] < -0.3,
                          direction[1] > 0.3, direction[1] < -0.3]).astype(jnp.float32)
        if env.action == "keys":
            return keys
        return jnp.concatenate([keys, jnp.ones((1,), jnp.float32)])

    return expert
