"""HalfCheetah on Gymnasium's native MuJoCo (``HalfCheetah-v5``), stepped from Python, and
the shipped expert as a NumPy function of its observation.

The two envs agree in everything the expert reads and the return counts (checked against
``envs/halfcheetah/env.py`` and Brax's ``half_cheetah``):

* observation: ``qpos[1:]`` (torso height ``rootz``, pitch ``rooty``, six joint angles)
  then ``qvel`` (nine): 17 values, in the same order;
* action: six motor commands in [-1, 1], gears 120/90/60/120/60/30;
* time: 5 physics steps of 0.01 s per env step (dt = 0.05 s), 1000-step episodes
  (Gymnasium truncates there, the MJX env sets done);
* reward: forward velocity of the torso minus 0.1 |a|^2; reset noise U(-0.1, 0.1) on qpos
  and 0.1 N(0, 1) on qvel.

They differ in the physics: Gymnasium runs MuJoCo's C engine with its model's solver
options (Newton, 100 iterations, 50 line-search iterations) and every body geom colliding
with the floor; Brax's model collides only the head, thighs and feet (torso and shins have
``contype = 0``) and the MJX env runs 4 / 6 solver iterations. ``experiments.gym_halfcheetah``
measures what that does to the expert's return (README, "Games and robots outside JAX").

Gymnasium is imported when an env is made (``pip install -e ".[gym]"``); this module does
not import the library.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from envs.halfcheetah.env import RISK_HEIGHT_RANGE, RISK_PITCH_RANGE

GYM_ID = "HalfCheetah-v5"


def make(gym_id: str = GYM_ID, episode_length: Optional[int] = None, **kwargs):
    """``gymnasium.make(gym_id)`` (``max_episode_steps=episode_length`` where given)."""
    try:
        import gymnasium
    except ImportError as e:
        raise ImportError("Gymnasium is not installed; install the 'gym' extra: pip install -e \".[gym]\"") from e
    if episode_length is not None:
        kwargs["max_episode_steps"] = int(episode_length)
    return gymnasium.make(gym_id, **kwargs)


def expert(path: Optional[str] = None) -> Callable[[np.ndarray], np.ndarray]:
    """The shipped expert (``load_policy``, jitted) as ``expert(obs [17]) -> action [6]``
    in NumPy float32."""
    import jax
    import jax.numpy as jnp

    from envs.halfcheetah.expert import load_policy

    policy = jax.jit(load_policy(path)[0])
    return lambda obs: np.asarray(policy(jnp.asarray(obs, jnp.float32)))


def risk(obs: np.ndarray) -> float:
    """HG-DAgger's simulated human's danger signal (``env.risk_from_pose``) from the
    Gymnasium observation: ``obs[1]`` is the torso pitch, ``obs[0]`` its height."""
    def dist(x, lo_hi):
        lo, hi = lo_hi
        return abs(float(x) - 0.5 * (lo + hi)) / (0.5 * (hi - lo))

    return max(dist(obs[1], RISK_PITCH_RANGE), dist(obs[0], RISK_HEIGHT_RANGE))


def expert_returns(env, act: Callable, episodes: int, seed: int) -> np.ndarray:
    """Undiscounted returns of ``act`` over ``episodes`` episodes (seeds seed, seed+1, ...)."""
    out = []
    for n in range(episodes):
        obs, _ = env.reset(seed=seed + n)
        total, done = 0.0, False
        while not done:
            obs, r, terminated, truncated, _ = env.step(act(obs))
            total += float(r)
            done = terminated or truncated
        out.append(total)
    return np.asarray(out)


def mjx_expert_returns(episodes: int, seed: int, episode_length: int = 1000) -> np.ndarray:
    """The same expert's returns in the MJX env (``HalfCheetah``), all episodes in one
    ``vmap`` (reset keys ``split(key(seed), episodes)``)."""
    import jax
    import jax.numpy as jnp

    from envs.halfcheetah.env import HalfCheetah
    from envs.halfcheetah.expert import make_expert

    env = HalfCheetah(episode_length=episode_length)
    ex = make_expert(env)

    def episode(key):
        def body(carry, _):
            s, total = carry
            s = env.step(s, ex(s, key))
            return (s, total + s.reward), None

        (_, total), _ = jax.lax.scan(body, (env.reset(key), jnp.float32(0)), None, length=episode_length)
        return total

    keys = jax.random.split(jax.random.key(seed), episodes)
    return np.asarray(jax.jit(jax.vmap(episode))(keys))
