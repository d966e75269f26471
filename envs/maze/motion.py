"""The agent's motion: a disc that slides along the wall blocks.

A move is cut into sub-steps shorter than the radius, so that the disc's centre can never
enter a wall block. After each sub-step the disc is pushed out of the (at most 8) wall
blocks around the block holding its centre: a face neighbour clamps one coordinate (the
disc slides along that face), a diagonal neighbour whose two face neighbours are free
pushes the centre radially away from the shared corner (it slides around the corner).
With a radius below half a block, these pushes never undo each other, so one pass leaves
the disc at least ``radius`` from every wall.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def n_substeps(max_move: float, radius: float) -> int:
    """Sub-steps that keep each one shorter than ``0.9 * radius``."""
    return max(1, int(math.ceil(max_move / (0.9 * radius))))


def push_out(walls: jax.Array, pos: jax.Array, radius: float) -> jax.Array:
    """Push a disc centre ``pos: [2]`` (outside all walls) to ``radius`` from every wall.

    walls: [W, H] bool, border solid; requires ``radius < 0.5``. Returns [2].
    """
    width, height = walls.shape
    flat = walls.reshape(-1)
    cell = jnp.floor(pos).astype(jnp.int32)
    cell = jnp.clip(cell, 1, jnp.array([width - 2, height - 2]))
    i, j = cell[0], cell[1]

    def solid(di, dj):
        return flat[(i + di) * height + (j + dj)]

    u, v = pos[0] - i, pos[1] - j
    u = jnp.where(solid(-1, 0), jnp.maximum(u, radius), u)
    u = jnp.where(solid(1, 0), jnp.minimum(u, 1.0 - radius), u)
    v = jnp.where(solid(0, -1), jnp.maximum(v, radius), v)
    v = jnp.where(solid(0, 1), jnp.minimum(v, 1.0 - radius), v)
    for di, dj in ((-1, -1), (1, -1), (-1, 1), (1, 1)):
        cu, cv = float(di > 0), float(dj > 0)  # the shared corner, block-local
        du, dv = u - cu, v - cv
        d = jnp.sqrt(du * du + dv * dv)
        hit = solid(di, dj) & (d < radius)
        scale = radius / jnp.maximum(d, 1e-6)
        u = jnp.where(hit, cu + du * scale, u)
        v = jnp.where(hit, cv + dv * scale, v)
    return jnp.stack([i + u, j + v])


def move_disc(walls: jax.Array, pos: jax.Array, delta: jax.Array, radius: float, substeps: int) -> jax.Array:
    """Move a disc by ``delta: [2]`` from ``pos: [2]``, sliding along walls. Returns [2]."""
    step = delta / substeps
    for _ in range(substeps):
        pos = push_out(walls, pos + step, radius)
    return pos
