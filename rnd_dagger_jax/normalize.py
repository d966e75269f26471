"""Observation statistics computed from the valid part of the dataset."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

STD_FLOOR = 1e-3
CLIP = 10.0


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


def tile(stats: ObsStats, times: int) -> ObsStats:
    """Statistics for ``times`` stacked observations (the RND history window)."""
    return ObsStats(jnp.tile(stats.mean, times), jnp.tile(stats.std, times))
