"""HalfCheetah on MuJoCo MJX (Brax's ``halfcheetah``) behind the project's env protocol.

* Brax's own ``halfcheetah`` model and reward (forward speed minus 0.1 |a|^2), backend
  ``mjx``, 5 physics steps of 0.01 s per env step.
* MJX solver options chosen once for speed and used for training and evaluating the
  expert: ``iterations=4, ls_iterations=6`` (the model ships with 4 and 50). See
  ``SOLVER_OPTIONS`` and BENCHMARKS.md for what this buys.
* Episodes are 1000 steps; the time limit sets ``done = 1`` and
  ``info["truncation"] = 1`` on the last step. The env never resets itself.
* ``info["risk"]``: a privileged danger signal for the simulated HG-DAgger human, from
  torso pitch and height: ``risk <= 1`` inside the range the shipped expert visits, so
  ``risk > 1`` means the body is somewhere the expert never takes it (about to flip, or
  collapsed / bouncing).
* ``info["success"]`` is always 0 (HalfCheetah has no success; task performance is the
  undiscounted return). ``info["pos"] = (torso x, torso z)``.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp

from envs.protocol import State, check_action_shape

EPISODE_LENGTH = 1000
OBSERVATION_SIZE = 17
ACTION_SIZE = 6

# MJX Newton solver: 4 iterations, 6 line-search iterations (model default: 4 and 50).
# Fewer solver iterations are faster but wrong here. 64 envs, 300 steps of random
# actions (CPU, ``experiments/tools/bench_halfcheetah.py --stability``): with 4/50 and 4/6 alike
# the highest torso reached 0.99 m and 25% of the envs flipped; with 2/4, 1.31 m and 34%;
# with 1/4 (any line search), 27 m, 55%, and one torso spun 57 rad: energy blows up.
# 4/6 is 3.2x faster than 4/50 on an H100 at batch 4096 (BENCHMARKS.md).
SOLVER_OPTIONS = {"iterations": 4, "ls_iterations": 6}

# Range of the torso pitch (rad, joint ``rooty``) and height (m, joint ``rootz``, 0 at
# the start pose) that the shipped expert visits: [min, max] over its 64 evaluation
# episodes (pitch -0.47..0.77, height -0.25..0.28, checkpoint/expert.json), widened by
# 25% of the range on each side. ``risk`` is the larger of the two normalised distances
# from the middle of the ranges, 1.0 on their edges.
RISK_PITCH_RANGE = (-0.78, 1.08)
RISK_HEIGHT_RANGE = (-0.38, 0.41)


@functools.lru_cache(maxsize=None)
def _brax_env(solver_iterations: int, ls_iterations: int):
    # brax is imported here so that ``import envs.halfcheetah`` works without it.
    from brax import envs as brax_envs

    env = brax_envs.get_environment("halfcheetah", backend="mjx")
    env.sys = env.sys.tree_replace(
        {"opt.iterations": solver_iterations, "opt.ls_iterations": ls_iterations}
    )
    return env


def risk_from_pose(
    pitch: jax.Array,
    height: jax.Array,
    pitch_range: tuple[float, float] = RISK_PITCH_RANGE,
    height_range: tuple[float, float] = RISK_HEIGHT_RANGE,
) -> jax.Array:
    """``max(|pitch - mid_p| / half_p, |height - mid_h| / half_h)``: ``[]`` float32."""

    def dist(x, lo_hi):
        lo, hi = lo_hi
        return jnp.abs(x - 0.5 * (lo + hi)) / (0.5 * (hi - lo))

    return jnp.maximum(dist(pitch, pitch_range), dist(height, height_range)).astype(jnp.float32)


class HalfCheetah:
    """Brax ``halfcheetah`` on MJX: observation 17, action 6 in [-1, 1], 1000-step episodes.

    ``state.pipeline_state`` is Brax's MJX pipeline state (``q``, ``qd``, ``x``, ...);
    ``state.info`` holds ``success``, ``risk``, ``pos`` ``[2]``, ``truncation`` and the
    int32 step counter ``steps``; ``state.metrics`` Brax's reward terms.
    """

    def __init__(
        self,
        episode_length: int = EPISODE_LENGTH,
        solver_iterations: int = SOLVER_OPTIONS["iterations"],
        ls_iterations: int = SOLVER_OPTIONS["ls_iterations"],
        risk_pitch_range: tuple[float, float] = RISK_PITCH_RANGE,
        risk_height_range: tuple[float, float] = RISK_HEIGHT_RANGE,
    ):
        if episode_length < 1:
            raise ValueError(f"HalfCheetah: episode_length must be >= 1, got {episode_length}")
        self.episode_length = int(episode_length)
        self.solver_options = {"iterations": int(solver_iterations), "ls_iterations": int(ls_iterations)}
        self.risk_pitch_range = tuple(float(v) for v in risk_pitch_range)
        self.risk_height_range = tuple(float(v) for v in risk_height_range)
        self._env = _brax_env(int(solver_iterations), int(ls_iterations))

    @property
    def observation_size(self) -> int:
        return OBSERVATION_SIZE

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def dt(self) -> float:
        return float(self._env.dt)

    @property
    def brax_env(self) -> Any:
        """The wrapped Brax env (with this wrapper's solver options)."""
        return self._env

    def risk(self, pipeline_state: Any) -> jax.Array:
        """Privileged danger signal of a pipeline state: ``[]`` float32, > 1 = take over."""
        q = pipeline_state.q
        return risk_from_pose(q[2], q[1], self.risk_pitch_range, self.risk_height_range)

    def _info(self, pipeline_state, steps, done):
        torso = pipeline_state.x.pos[0]
        return {
            "success": jnp.zeros((), jnp.float32),
            "risk": self.risk(pipeline_state),
            "pos": jnp.stack([torso[0], torso[2]]).astype(jnp.float32),
            "truncation": done,
            "steps": steps,
        }

    def reset(self, key: jax.Array) -> State:
        bs = self._env.reset(key)
        zero = jnp.zeros((), jnp.float32)
        return State(
            pipeline_state=bs.pipeline_state,
            obs=bs.obs.astype(jnp.float32),
            reward=zero,
            done=zero,
            metrics=dict(bs.metrics),
            info=self._info(bs.pipeline_state, jnp.zeros((), jnp.int32), zero),
        )

    def step(self, state: State, action: jax.Array) -> State:
        check_action_shape(action, ACTION_SIZE, "HalfCheetah")
        from brax.envs.base import State as BraxState

        action = jnp.clip(action.astype(jnp.float32), -1.0, 1.0)
        bs = BraxState(
            pipeline_state=state.pipeline_state,
            obs=state.obs,
            reward=state.reward,
            done=state.done,
            metrics=dict(state.metrics),
        )
        bs = self._env.step(bs, action)
        steps = state.info["steps"] + 1
        done = (steps >= self.episode_length).astype(jnp.float32)
        return State(
            pipeline_state=bs.pipeline_state,
            obs=bs.obs.astype(jnp.float32),
            reward=bs.reward.astype(jnp.float32),
            done=done,
            metrics=dict(bs.metrics),
            info=self._info(bs.pipeline_state, steps, done),
        )
