"""Observation statistics computed from the valid part of the dataset.

``compute_stats`` floors every std at ``STD_FLOOR`` (an absolute 1e-3: constant features stay
finite). ``floored`` applies a floor relative to the spread of the other features: with
the absolute floor alone a nearly constant feature (RaceCar's roll and pitch cosines, std
0.002-0.005 where the median feature's std is 0.12) reaches the +-10 clip on a bump that is
small in the env's own units, and such features can dominate a distance on the
standardised input (the RND error).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

STD_FLOOR = 1e-3
CLIP = 10.0
FLOORS = ("absolute", "relative")


@struct.dataclass
class ObsStats:
    mean: jax.Array  # [d]
    std: jax.Array  # [d]


def identity_stats(dim: int) -> ObsStats:
    return ObsStats(jnp.zeros((dim,), jnp.float32), jnp.ones((dim,), jnp.float32))


def compute_stats(x: jax.Array, count: jax.Array) -> ObsStats:
    """Mean and std of the first ``count`` rows of ``x [C, d]`` (the rest is unused capacity)."""
    valid = (jnp.arange(x.shape[0]) < count)[:, None]
    n = jnp.maximum(count, 1).astype(jnp.float32)
    mean = jnp.sum(jnp.where(valid, x, 0.0), axis=0) / n
    var = jnp.sum(jnp.where(valid, jnp.square(x - mean), 0.0), axis=0) / n
    return ObsStats(mean, jnp.maximum(jnp.sqrt(var), STD_FLOOR))


def normalize(stats: ObsStats, x: jax.Array) -> jax.Array:
    """``[..., d]`` standardised and clipped to +-10 (far-away states stay far, but finite)."""
    return jnp.clip((x - stats.mean) / stats.std, -CLIP, CLIP)


def floored(stats: ObsStats, rule: str = "relative", ratio: float = 0.1) -> ObsStats:
    """``stats`` with each std floored by ``rule``: ``"absolute"``, the ``STD_FLOOR`` of
    ``compute_stats`` alone (unchanged); ``"relative"``, at ``ratio`` x the median std over
    the features too, so that no feature is scaled up more than ``1 / ratio`` times the
    typical one (a feature with a std of at least that floor is unchanged)."""
    if rule == "absolute":
        return stats
    if rule != "relative":
        raise ValueError(f"std floor rule {rule!r}; allowed: " + ", ".join(FLOORS))
    floor = jnp.maximum(ratio * jnp.median(stats.std), STD_FLOOR)
    return ObsStats(stats.mean, jnp.maximum(stats.std, floor))
