"""Planar geometry on fixed sets of segments (jnp, one point at a time; vmap for batches).

Segments are stored as structure-of-arrays (``ax, ay, ex, ey``: start and direction b - a,
each [M]) so that under ``vmap`` every operation is a plain elementwise loop over a
[B, M] array: XLA on CPU fuses those well, where a trailing axis of size 2 costs a
reduction each time. Every function is branch-free, vectorised over the segment axis.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Segments:
    """M segments a + t e, t in [0, 1] (shapes [M])."""

    ax: jax.Array
    ay: jax.Array
    ex: jax.Array
    ey: jax.Array
    inv_len2: jax.Array  # 1 / |e|^2

    @staticmethod
    def from_points(a, b) -> "Segments":
        a = jnp.asarray(a, jnp.float32)
        e = jnp.asarray(b, jnp.float32) - a
        return Segments(a[:, 0], a[:, 1], e[:, 0], e[:, 1], 1.0 / (e[:, 0] ** 2 + e[:, 1] ** 2))


def cross2(a: jax.Array, b: jax.Array) -> jax.Array:
    """z component of the cross product of [..., 2] vectors."""
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def closest_on_segments(px, py, seg: Segments):
    """Offsets (p - q) and distances from the closest points q of every segment to (px, py).

    Returns (ox [M], oy [M], dist [M]).
    """
    rx, ry = px - seg.ax, py - seg.ay
    t = jnp.clip((rx * seg.ex + ry * seg.ey) * seg.inv_len2, 0.0, 1.0)
    ox, oy = rx - t * seg.ex, ry - t * seg.ey
    return ox, oy, jnp.sqrt(ox * ox + oy * oy)


def raycast(px, py, dx, dy, seg: Segments, max_range: float) -> jax.Array:
    """Distance along each unit ray ``p + t (dx, dy)`` to the first segment hit.

    dx, dy: [R]. Returns [R] in [0, max_range]. Solves p + t d = a + u e for every
    (ray, segment) pair; a hit needs t >= 0 and 0 <= u <= 1, tested on signs so that the
    only division is the one of the hit distance (parallel pairs never hit).
    """
    rx, ry = seg.ax - px, seg.ay - py  # [M]
    dx, dy = dx[:, None], dy[:, None]  # [R, 1]
    denom = dx * seg.ey - dy * seg.ex  # [R, M]  cross(d, e)
    t_num = rx * seg.ey - ry * seg.ex  # [M]     cross(r, e)
    u_num = rx * dy - ry * dx  # [R, M]  cross(r, d)
    sgn = jnp.where(denom >= 0.0, 1.0, -1.0)
    den = denom * sgn
    tn, un = t_num * sgn, u_num * sgn
    hit = (den > 1e-9) & (tn >= 0.0) & (un >= 0.0) & (un <= den)
    t = jnp.where(hit, tn / jnp.where(hit, den, 1.0), max_range)
    return jnp.minimum(jnp.min(t, axis=-1), max_range)


def project_on_polyline(px, py, seg: Segments, s0: jax.Array):
    """Track coordinates of (px, py) on a closed polyline: (s, d, tangent x, tangent y).

    s is the arc length of the closest point, d the signed distance (positive to the left).
    """
    rx, ry = px - seg.ax, py - seg.ay
    t = jnp.clip((rx * seg.ex + ry * seg.ey) * seg.inv_len2, 0.0, 1.0)
    ox, oy = rx - t * seg.ex, ry - t * seg.ey
    i = jnp.argmin(ox * ox + oy * oy)
    inv_len = jnp.sqrt(seg.inv_len2[i])
    tx, ty = seg.ex[i] * inv_len, seg.ey[i] * inv_len
    s = s0[i] + t[i] / inv_len
    d = tx * ry[i] - ty * rx[i]
    return s, d, tx, ty


def rect_local(px, py, cx, cy, ux, uy):
    """Coordinates of (px, py) in oriented rectangles (centres c, unit axes u, each [F]).

    Returns (x along u [F], y along the left normal of u [F]).
    """
    rx, ry = px - cx, py - cy
    return rx * ux + ry * uy, ux * ry - uy * rx
