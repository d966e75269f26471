"""Raycasts on a grid of unit wall blocks (grid traversal, as in Amanatides and Woo).

A ray from ``pos`` along ``(cos a, sin a)`` visits the blocks it crosses one boundary at a
time; the first solid block gives the hit distance. The number of boundary crossings
within ``max_range`` is bounded, so the traversal is a fixed, unrolled number of steps
with no data-dependent control flow (jit- and vmap-friendly).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def n_traversal_steps(max_range: float) -> int:
    """Boundary crossings a ray of length ``max_range`` can make: at most ceil(R) + 1 per axis."""
    return 2 * (int(math.ceil(max_range)) + 1)


def cast_rays(walls: jax.Array, pos: jax.Array, angles: jax.Array, max_range: float) -> jax.Array:
    """Distance to the first wall along each ray, clipped to ``max_range``.

    walls: [W, H] bool (``walls[x, y]``, the border solid); pos: [2] outside every wall;
    angles: [R] world angles. Returns [R] float32 in [0, max_range].
    """
    width, height = walls.shape
    flat = walls.reshape(-1)
    dx, dy = jnp.cos(angles), jnp.sin(angles)  # [R]
    ix0 = jnp.floor(pos[0]).astype(jnp.int32)
    iy0 = jnp.floor(pos[1]).astype(jnp.int32)
    fx, fy = pos[0] - ix0, pos[1] - iy0
    step_x = jnp.where(dx > 0, 1, -1).astype(jnp.int32)
    step_y = jnp.where(dy > 0, 1, -1).astype(jnp.int32)
    big = jnp.float32(1e9)  # a ray parallel to an axis never crosses that axis' lines
    adx, ady = jnp.abs(dx), jnp.abs(dy)
    inv_x = jnp.where(adx > 1e-9, 1.0 / jnp.maximum(adx, 1e-9), big)
    inv_y = jnp.where(ady > 1e-9, 1.0 / jnp.maximum(ady, 1e-9), big)
    t_x = jnp.where(dx > 0, 1.0 - fx, fx) * inv_x  # [R] ray length to the next vertical line
    t_y = jnp.where(dy > 0, 1.0 - fy, fy) * inv_y
    ix = jnp.broadcast_to(ix0, angles.shape)
    iy = jnp.broadcast_to(iy0, angles.shape)
    dist = jnp.full(angles.shape, max_range, jnp.float32)
    for _ in range(n_traversal_steps(max_range)):
        cross_x = t_x < t_y
        t = jnp.where(cross_x, t_x, t_y)
        ix = jnp.where(cross_x, ix + step_x, ix)
        iy = jnp.where(cross_x, iy, iy + step_y)
        t_x = jnp.where(cross_x, t_x + inv_x, t_x)
        t_y = jnp.where(cross_x, t_y, t_y + inv_y)
        cx = jnp.clip(ix, 0, width - 1)
        cy = jnp.clip(iy, 0, height - 1)
        solid = flat[cx * height + cy]
        dist = jnp.where(solid, jnp.minimum(dist, t), dist)
    return jnp.minimum(dist, max_range).astype(jnp.float32)
