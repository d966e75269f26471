"""The RaceCar circuit, defined once in data, and its derived geometry (numpy, built once).

The circuit is a clockwise loop of straights joined by circular corners (the paper's
section 4: sharp 90-degree turns, a long straight whose last turn is hard at full speed,
speed bumps, a ramp that launches the car toward a pillar, red sloped side walls that
boost the car). Coordinates are metres, x east, y north; the car drives clockwise::

      V1 +----------- top straight (boost walls at its entrance) -----------+ V2
         |  [pillar]                                                         |
         |  [ramp]                                                           |
         |  start line                                                       |
      V0 +-- bottom straight (speed bumps) --+ V5                            |
                                              | chicane                      |
                                           V4 +--- (bumps) -----------------+ V3

Everything the physics, the raycasts, the checkpoints, the risk signal and the oracle need
is derived here, in float64 numpy, then stored as float32 arrays in a ``Track``:

* ``walls_a, walls_b``  [M, 2] solid segments (both side walls and the pillar's 4 sides);
* the coarse centreline polyline [C] that defines the track coordinate ``s`` (arc length)
  and ``d`` (lateral offset, positive to the left of the driving direction);
* ``K`` ordered checkpoints (lines across the track, the first one is the start line);
* surface features (bumps, ramp, boost strips) as oriented rectangles;
* a reference racing line (lateral offset and speed every metre of ``s``) used by the
  oracle and by the risk signal.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

# --- the circuit, in data ---------------------------------------------------------------
# Corner vertices of the centreline (clockwise) and the centreline radius of each corner.
VERTICES = ((0.0, 0.0), (0.0, 120.0), (170.0, 120.0), (170.0, -30.0), (115.0, -30.0), (115.0, 0.0))
RADII = (12.0, 8.0, 8.0, 22.0, 8.0, 8.0)
WIDTH = 13.0  # wall to wall
START = (0.0, 20.0)  # a point of the first straight (V0 -> V1): the start/finish line
N_CHECKPOINTS = 24

# Surface features, placed in track coordinates: ``s`` metres after the start line, lateral
# offset ``d`` (left of the driving direction), half length along the track, half width across.
BUMPS = (  # speed bumps across the whole track: (s, half_len, height)
    (433.0, 0.8, 0.12),  # short straight after the sweeping bottom-right corner
    (442.0, 0.8, 0.12),
    (508.0, 0.8, 0.12),  # bottom straight, the last one in the braking zone of the corner
    (528.0, 0.8, 0.12),
    (548.0, 0.8, 0.12),
    (568.0, 0.8, 0.12),
)
RAMP = (32.0, 4.0, 0.0, 1.75, 0.9)  # (s_centre, half_len, d, half_width, height at its end)
PILLAR = (65.0, 0.0, 1.25)  # (s, d, half side): a square pillar, in line with the ramp
BOOST_STRIPS = (  # red sloped side walls: (s_start, s_end, side +1 left / -1 right, width, height)
    (118.0, 158.0, +1.0, 2.5, 0.6),
    (118.0, 158.0, -1.0, 2.5, 0.6),
)

# Reference racing line: margins kept from the walls and from the ramp/pillar band.
LINE_WALL_MARGIN = 2.4  # car centre to wall (the car's radius is 1 m)
LINE_OBSTACLE_MARGIN = 1.6  # car centre to the ramp's / pillar's side
REF_GRIP = 11.0  # m/s^2, tyre grip of the default car
REF_LAT_FRACTION = 0.62  # fraction of the grip the reference speed profile uses in corners
REF_BRAKE = 6.0  # m/s^2, deceleration the reference profile plans with
REF_ACCEL = 6.0
REF_TOP_SPEED = 33.0
GRID_CELL = 5.0  # m
WALL_REACH = 7.0  # m a car can reach within one decision (v_cap * 0.1 s + radius + margin)
FAR = 1.0e5  # where the dummy padding segments lie


@dataclasses.dataclass(frozen=True)
class Track:
    """All derived geometry (float32 numpy arrays; shapes in comments)."""

    width: float
    length: float  # lap length along the centreline (m)
    walls_a: np.ndarray  # [M + 1, 2] segment starts (the last one a far dummy)
    walls_b: np.ndarray  # [M + 1, 2] segment ends
    n_side_walls: int  # walls_a[:n_side_walls] are side walls, then the pillar's 4 sides
    left_wall: np.ndarray  # [Lw, 2] closed polyline (for pictures)
    right_wall: np.ndarray  # [Rw, 2]
    pillar: np.ndarray  # [4, 2] corners
    cl_a: np.ndarray  # [C + 1, 2] coarse centreline segments (the last one a far dummy)
    cl_b: np.ndarray  # [C + 1, 2]
    cl_s0: np.ndarray  # [C + 1] arc length at each segment's start
    cp_point: np.ndarray  # [K, 2] checkpoint centres (cp 0 = start/finish line)
    cp_tangent: np.ndarray  # [K, 2] driving direction there
    cp_s: np.ndarray  # [K]
    bump_c: np.ndarray  # [NB, 2] centre
    bump_u: np.ndarray  # [NB, 2] unit axis along the track
    bump_half: np.ndarray  # [NB, 2] (half length, half width)
    bump_h: np.ndarray  # [NB]
    ramp_c: np.ndarray  # [NR, 2]
    ramp_u: np.ndarray  # [NR, 2]
    ramp_half: np.ndarray  # [NR, 2]
    ramp_h: np.ndarray  # [NR] height at the far end (rises linearly, then a drop)
    strip_c: np.ndarray  # [NS, 2]
    strip_u: np.ndarray  # [NS, 2]
    strip_half: np.ndarray  # [NS, 2]
    strip_h: np.ndarray  # [NS] height at the wall side
    strip_side: np.ndarray  # [NS] +1: rises toward the left of u, -1: toward the right
    ref_ds: float  # spacing of the reference arrays (m)
    ref_xy: np.ndarray  # [N, 2] centreline every ref_ds metres of s
    ref_tangent: np.ndarray  # [N, 2]
    line_d: np.ndarray  # [N] racing line lateral offset
    line_xy: np.ndarray  # [N, 2] racing line points
    line_speed: np.ndarray  # [N] reference speed profile on the racing line (m/s)
    start_point: np.ndarray  # [2]
    start_tangent: np.ndarray  # [2]
    bounds: np.ndarray  # [4] xmin, xmax, ymin, ymax of the walls
    # Broad phase: a grid of square cells; each cell lists the walls a car that starts a
    # decision in it can touch during that decision, and the centreline segments one of
    # which is the closest to any point of the cell (indices padded with a far dummy).
    grid_origin: np.ndarray  # [2]
    grid_cell: float
    grid_shape: tuple  # (nx, ny)
    cell_walls: np.ndarray  # [nx * ny, Kw] int32 indices into walls_a (M = the dummy)
    cell_centreline: np.ndarray  # [nx * ny, Kc] int32 indices into cl_a (C = the dummy)


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _unit(v):
    return v / np.linalg.norm(v)


def _left(t):
    return np.array([-t[1], t[0]])


def _pieces():
    """Centreline as a cyclic list of straights and arcs, starting at the start line.

    ('line', p0, p1) or ('arc', centre, radius, phi0, dphi) with dphi signed (+ = left turn).
    """
    v = np.array(VERTICES, float)
    n = len(v)
    arcs = []
    for i in range(n):
        d_in = _unit(v[i] - v[i - 1])
        d_out = _unit(v[(i + 1) % n] - v[i])
        turn = float(np.sign(_cross(d_in, d_out)))
        theta = math.acos(float(np.clip(d_in @ d_out, -1.0, 1.0)))
        r = RADII[i]
        tan_len = r * math.tan(theta / 2.0)
        a0 = v[i] - d_in * tan_len
        a1 = v[i] + d_out * tan_len
        centre = a0 + _left(d_in) * r * turn
        phi0 = math.atan2(*(a0 - centre)[::-1])
        arcs.append((a0, a1, ("arc", centre, r, phi0, turn * theta)))
    start = np.array(START, float)
    pieces = [("line", start, arcs[1][0])]
    for i in range(1, n + 1):
        a0, a1, arc = arcs[i % n]
        pieces.append(arc)
        nxt = arcs[(i + 1) % n][0] if i < n else start
        pieces.append(("line", a1, nxt))
    return pieces


def _piece_points(piece, offset: float, chord: float):
    """Points of a piece offset laterally by ``offset`` (left +), start included, end excluded."""
    if piece[0] == "line":
        _, p0, p1 = piece
        n = _left(_unit(p1 - p0))
        return [p0 + offset * n]
    _, centre, r, phi0, dphi = piece
    rho = r - np.sign(dphi) * offset  # left of a left turn is toward the centre
    k = max(2, int(math.ceil(abs(dphi) * rho / chord)))
    phis = phi0 + dphi * np.arange(k) / k
    return [centre + rho * np.array([math.cos(p), math.sin(p)]) for p in phis]


def _polyline(pieces, offset: float, chord: float) -> np.ndarray:
    pts = []
    for pc in pieces:
        pts.extend(_piece_points(pc, offset, chord))
    return np.array(pts)


class _Polyline:
    """Closed polyline with arc-length parameterisation (float64)."""

    def __init__(self, pts: np.ndarray):
        self.a = pts
        self.b = np.roll(pts, -1, axis=0)
        seg = self.b - self.a
        self.len = np.linalg.norm(seg, axis=1)
        self.t = seg / self.len[:, None]
        self.s0 = np.concatenate([[0.0], np.cumsum(self.len)[:-1]])
        self.length = float(self.len.sum())

    def at(self, s):
        s = np.mod(np.asarray(s, float), self.length)
        i = np.clip(np.searchsorted(self.s0, s, side="right") - 1, 0, len(self.a) - 1)
        p = self.a[i] + (s - self.s0[i])[..., None] * self.t[i]
        return p, self.t[i]


def _rect(p: _Polyline, s: float, d: float):
    c, t = p.at(s)
    return c + d * _left(t), t


def _box_qp(q_mat, q_vec, lo, hi, iters: int = 200):
    """argmin 0.5 x'Qx + q'x with lo <= x <= hi (Q positive definite): primal active sets."""
    n = len(q_vec)
    at_lo = np.zeros(n, bool)
    at_hi = np.zeros(n, bool)
    x = np.clip(np.zeros(n), lo, hi)
    for _ in range(iters):
        free = ~(at_lo | at_hi)
        x = np.where(at_lo, lo, np.where(at_hi, hi, x))
        rhs = -(q_vec[free] + q_mat[np.ix_(free, ~free)] @ x[~free])
        x[free] = np.linalg.solve(q_mat[np.ix_(free, free)], rhs)
        low, high = free & (x < lo - 1e-9), free & (x > hi + 1e-9)
        if low.any() or high.any():
            at_lo |= low
            at_hi |= high
            continue
        grad = q_mat @ x + q_vec
        release = (at_lo & (grad < -1e-9)) | (at_hi & (grad > 1e-9))
        if not release.any():
            return x
        at_lo &= ~release
        at_hi &= ~release
    raise RuntimeError("racing line: the active-set QP did not converge")


def _racing_line(cl: _Polyline, ds: float, ramp, pillar):
    """Lateral offsets of a minimum-curvature line inside the track bounds.

    Minimises sum_i |p[i-1] - 2 p[i] + p[i+1]|^2 over the offsets d (p = centre + d normal)
    with box bounds on d: a small convex quadratic programme, solved by active sets.
    """
    s_out = np.arange(0.0, cl.length, ds)
    # Optimise on a coarse grid (well conditioned, fast), then interpolate.
    n_coarse = int(cl.length // 3.0)
    s = np.arange(n_coarse) * cl.length / n_coarse
    c, t = cl.at(s)
    nrm = np.stack([-t[:, 1], t[:, 0]], axis=1)
    half = WIDTH / 2.0 - LINE_WALL_MARGIN
    lo = np.full(s.shape, -half)
    hi = np.full(s.shape, half)
    # Keep left of the ramp and the pillar: the band between them is out of bounds.
    rs, rhalf_len, rd, rhalf_w, _ = ramp
    ps, pd, phalf = pillar
    band = (s > rs - rhalf_len - 14.0) & (s < ps + phalf + 4.0)
    lo[band] = max(rd + rhalf_w, pd + phalf) + LINE_OBSTACLE_MARGIN

    # p = c + d * nrm, so the second differences are D2 c + A d with A = [D2 diag(nx); D2 diag(ny)].
    n = len(s)
    d2 = -2.0 * np.eye(n) + np.roll(np.eye(n), 1, axis=1) + np.roll(np.eye(n), -1, axis=1)
    a_mat = np.concatenate([d2 * nrm[:, 0][None, :], d2 * nrm[:, 1][None, :]])
    b_vec = np.concatenate([d2 @ c[:, 0], d2 @ c[:, 1]])
    x = _box_qp(a_mat.T @ a_mat + 1e-6 * np.eye(n), a_mat.T @ b_vec, lo, hi)
    d_out = np.interp(s_out, np.concatenate([s, [cl.length]]), np.concatenate([x, x[:1]]))
    c_out, t_out = cl.at(s_out)
    return s_out, c_out, t_out, d_out


def _curvature(p: np.ndarray) -> np.ndarray:
    """Unsigned curvature of a closed polyline, from circumscribed circles of neighbours."""
    a, b, cc = np.roll(p, 3, axis=0), p, np.roll(p, -3, axis=0)
    ab = np.linalg.norm(b - a, axis=1)
    bc = np.linalg.norm(cc - b, axis=1)
    ca = np.linalg.norm(a - cc, axis=1)
    area2 = np.abs(_cross(b - a, cc - a))
    return 2.0 * area2 / np.maximum(ab * bc * ca, 1e-9)


def _speed_profile(p: np.ndarray, ds: float) -> np.ndarray:
    kappa = _curvature(p)
    v = np.minimum(REF_TOP_SPEED, np.sqrt(REF_LAT_FRACTION * REF_GRIP / np.maximum(kappa, 1e-6)))
    seg = np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)
    for _ in range(3):  # cyclic: a few sweeps converge
        for i in range(len(v) - 1, -1, -1):  # braking: v_i^2 <= v_{i+1}^2 + 2 a ds
            j = (i + 1) % len(v)
            v[i] = min(v[i], math.sqrt(v[j] ** 2 + 2.0 * REF_BRAKE * seg[i]))
        for i in range(len(v)):  # accelerating
            j = (i - 1) % len(v)
            v[i] = min(v[i], math.sqrt(v[j] ** 2 + 2.0 * REF_ACCEL * seg[j]))
    return v


def _point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[P, S] distances from points p [P, 2] to segments (a, b) [S, 2]."""
    e = b - a
    rel = p[:, None, :] - a[None]
    t = np.clip(np.sum(rel * e[None], -1) / np.sum(e * e, -1)[None], 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * e[None], axis=-1)


def _broad_phase(walls_a, walls_b, cl_a, cl_b, bounds):
    """Per-cell candidate lists (see Track), padded to the longest list with the dummy index."""
    cell = GRID_CELL
    origin = np.array([bounds[0] - cell, bounds[2] - cell])
    nx = int(math.ceil((bounds[1] - bounds[0]) / cell)) + 2
    ny = int(math.ceil((bounds[3] - bounds[2]) / cell)) + 2
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    centres = origin + (np.stack([ix.ravel(), iy.ravel()], -1) + 0.5) * cell  # [nx * ny, 2]
    half_diag = cell * math.sqrt(0.5)
    dw = _point_segment_distance(centres, walls_a, walls_b)
    near_w = dw <= half_diag + WALL_REACH
    dc = _point_segment_distance(centres, cl_a, cl_b)
    near_c = dc <= dc.min(axis=1, keepdims=True) + 2.0 * half_diag + 0.1
    # A cell with no point of the track in it (the car never is there): its nearest only.
    off_track = dc.min(axis=1) > WIDTH / 2.0 + half_diag
    near_c[off_track] = dc[off_track] <= dc[off_track].min(axis=1, keepdims=True)

    def pad(mask, dummy):
        k = int(mask.sum(1).max())
        out = np.full((mask.shape[0], k), dummy, np.int32)
        for i, row in enumerate(mask):
            idx = np.flatnonzero(row)
            out[i, : len(idx)] = idx
        return out

    return origin, cell, (nx, ny), pad(near_w, len(walls_a)), pad(near_c, len(cl_a))


@functools.lru_cache(maxsize=1)
def build_track() -> Track:
    """Build the circuit's geometry (cached: one Track per process)."""
    pieces = _pieces()
    half = WIDTH / 2.0
    cl = _Polyline(_polyline(pieces, 0.0, 2.0))
    left = _polyline(pieces, +half, 4.0)
    right = _polyline(pieces, -half, 4.0)
    # Pillar: a square aligned with the track.
    ps, pd, ph = PILLAR
    pc, pt = _rect(cl, ps, pd)
    pn = _left(pt)
    pillar = np.array([pc + ph * (sx * pt + sy * pn) for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))])
    walls_a = np.concatenate([left, right, pillar])
    walls_b = np.concatenate([np.roll(left, -1, 0), np.roll(right, -1, 0), np.roll(pillar, -1, 0)])
    # Checkpoints every L / K metres, the first on the start line.
    cp_s = np.arange(N_CHECKPOINTS) * cl.length / N_CHECKPOINTS
    cp_point, cp_tangent = cl.at(cp_s)

    def rects(items):
        c, u, hw = [], [], []
        for s, d, hl, hwid in items:
            ci, ti = _rect(cl, s, d)
            c.append(ci), u.append(ti), hw.append((hl, hwid))
        return np.array(c), np.array(u), np.array(hw)

    bump_c, bump_u, bump_half = rects([(s, 0.0, hl, half + 1.0) for s, hl, _ in BUMPS])
    rs, rhl, rd, rhw, rh = RAMP
    ramp_c, ramp_u, ramp_half = rects([(rs, rd, rhl, rhw)])
    strip_items = []
    for s0, s1, side, w, _ in BOOST_STRIPS:
        strip_items.append(((s0 + s1) / 2.0, side * (half - w / 2.0), (s1 - s0) / 2.0, w / 2.0))
    strip_c, strip_u, strip_half = rects(strip_items)

    ref_ds = 1.0
    s, ref_xy, ref_t, line_d = _racing_line(cl, ref_ds, RAMP, PILLAR)
    line_xy = ref_xy + line_d[:, None] * np.stack([-ref_t[:, 1], ref_t[:, 0]], axis=1)
    line_speed = _speed_profile(line_xy, ref_ds)
    allw = np.concatenate([left, right])
    bounds = np.array([allw[:, 0].min(), allw[:, 0].max(), allw[:, 1].min(), allw[:, 1].max()])
    origin, cell, shape, cell_walls, cell_cl = _broad_phase(walls_a, walls_b, cl.a, cl.b, bounds)
    # The dummy segments (index M and C) lie far away: never touched, never hit, never closest.
    far = np.array([[FAR, FAR]])
    walls_a = np.concatenate([walls_a, far])
    walls_b = np.concatenate([walls_b, far + 1.0])
    cl_a = np.concatenate([cl.a, far])
    cl_b = np.concatenate([cl.b, far + 1.0])
    cl_s0 = np.concatenate([cl.s0, [0.0]])
    f32 = lambda x: np.asarray(x, np.float32)  # noqa: E731
    return Track(
        width=WIDTH,
        length=cl.length,
        walls_a=f32(walls_a),
        walls_b=f32(walls_b),
        n_side_walls=len(left) + len(right),
        left_wall=f32(left),
        right_wall=f32(right),
        pillar=f32(pillar),
        cl_a=f32(cl_a),
        cl_b=f32(cl_b),
        cl_s0=f32(cl_s0),
        cp_point=f32(cp_point),
        cp_tangent=f32(cp_tangent),
        cp_s=f32(cp_s),
        bump_c=f32(bump_c),
        bump_u=f32(bump_u),
        bump_half=f32(bump_half),
        bump_h=f32([h for _, _, h in BUMPS]),
        ramp_c=f32(ramp_c),
        ramp_u=f32(ramp_u),
        ramp_half=f32(ramp_half),
        ramp_h=f32([rh]),
        strip_c=f32(strip_c),
        strip_u=f32(strip_u),
        strip_half=f32(strip_half),
        strip_h=f32([h for *_, h in BOOST_STRIPS]),
        strip_side=f32([side for _, _, side, _, _ in BOOST_STRIPS]),
        ref_ds=ref_ds,
        ref_xy=f32(ref_xy),
        ref_tangent=f32(ref_t),
        line_d=f32(line_d),
        line_xy=f32(line_xy),
        line_speed=f32(line_speed),
        start_point=f32(START),
        start_tangent=f32(cl.t[0]),
        bounds=f32(bounds),
        grid_origin=f32(origin),
        grid_cell=float(cell),
        grid_shape=shape,
        cell_walls=cell_walls,
        cell_centreline=cell_cl,
    )
