"""HalfCheetah (Brax ``halfcheetah``, MJX backend) and its shipped PPO expert.

``HalfCheetah()`` speaks the project's env protocol; ``make_expert(env)`` /
``load_expert(path)`` give the pure expert ``expert(state, key) -> action``;
``render_session`` draws torso x against time. brax / mujoco-mjx are imported when the
env is built, not on import.
"""

from envs.halfcheetah.env import (
    ACTION_SIZE,
    EPISODE_LENGTH,
    OBSERVATION_SIZE,
    SOLVER_OPTIONS,
    HalfCheetah,
    risk_from_pose,
)
from envs.halfcheetah.expert import (
    CHECKPOINT_DIR,
    load_config,
    load_expert,
    load_policy,
    make_expert,
    save_expert,
)
from envs.halfcheetah.render import render_session, takeover_points

__all__ = [
    "ACTION_SIZE",
    "CHECKPOINT_DIR",
    "EPISODE_LENGTH",
    "OBSERVATION_SIZE",
    "SOLVER_OPTIONS",
    "HalfCheetah",
    "load_config",
    "load_expert",
    "load_policy",
    "make_expert",
    "render_session",
    "risk_from_pose",
    "save_expert",
    "takeover_points",
]
