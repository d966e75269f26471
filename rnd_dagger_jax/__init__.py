"""rnd-dagger-jax: active imitation learning (RND-DAgger and its baselines) in JAX."""

from rnd_dagger_jax import grid, spaces
from rnd_dagger_jax.config import METHODS, HyperParams, SessionConfig
from rnd_dagger_jax.session import (
    IterationMetrics,
    Session,
    SessionState,
    make_session,
    metrics_to_numpy,
    run_seeds,
    seed_keys,
)

__all__ = [
    "METHODS", "HyperParams", "SessionConfig", "IterationMetrics", "Session", "SessionState",
    "make_session", "metrics_to_numpy", "run_seeds", "seed_keys", "spaces", "grid",
]
