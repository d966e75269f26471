"""Car physics of RaceCar: a 2.5D arcade vehicle with limited grip, sub-stepped at 60 Hz.

Planar motion: the heading follows a speed-dependent steering angle through a yaw-rate
response; tyre friction removes the sideways velocity up to a grip budget shared with the
engine and the brakes (a friction circle), so the car slides when it asks too much; past a
critical slip angle the rear lets go and the yaw runs away (a spin-out). Vertical motion:
the body follows the ground, except off the ramp's lip where it flies ballistically (no
grip, no steering) and lands with a loss of speed. Speed bumps shake the car (drag, less
grip) without launching it; the ramp and the red sloped side walls push it forward.
Walls and the pillar are solid: the car (a disc) is pushed out of them, loses its normal
velocity (with some restitution), some of its tangential speed, and gets a yaw kick.

All functions here work on one car; ``vmap`` them for a batch.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
from flax import struct

from envs.racecar import geometry as geo
from envs.racecar.track import Track


@struct.dataclass
class RaceCarParams:
    """Every constant of the game (SI units). ``substeps`` is static (a loop count)."""

    # timing
    decision_dt: float = 0.1  # one action every 6 frames of 1/60 s (the paper's 60 fps)
    substeps: int = struct.field(pytree_node=False, default=6)
    # The substeps as a ``lax.fori_loop`` (True: one compiled substep) or unrolled (False);
    # None: the loop on a CPU backend, unrolled on others. Unrolled, XLA's CPU backend fuses
    # the whole substep chain into each of the observation's entries and recomputes it there
    # (RaceCar's gated rollout 1.5-2.3x slower, its compile about 2x longer); on a GPU the
    # loop's six trips launch each substep's kernels six times (the gated rollout at 2,560
    # envs 1.78x slower on one H200) (BENCHMARKS.md, "RaceCar's substeps").
    substep_loop: Optional[bool] = struct.field(pytree_node=False, default=None)
    max_steps: int = 600  # time limit of a lap, in decisions (60 s)
    stuck_steps: int = 80  # no checkpoint for this many decisions (8 s): stuck, the episode ends
    # car
    radius: float = 1.0  # collision disc
    wheelbase: float = 2.6
    engine_accel: float = 9.0  # m/s^2 at rest, fading linearly to 0 at top_speed
    top_speed: float = 34.0
    brake_accel: float = 14.0
    reverse_accel: float = 5.0
    reverse_speed: float = 8.0
    rolling: float = 0.3  # m/s^2 rolling resistance
    drag: float = 0.0015  # 1/m, air drag a = drag |v|^2
    grip: float = 11.0  # m/s^2, tyre friction budget (friction circle radius)
    steer_max: float = 0.55  # rad, steering angle at rest
    steer_speed: float = 13.0  # m/s: steering angle = steer_max / (1 + (u / steer_speed)^2)
    steer_rate: float = 3.5  # 1/s: the steering input ramps at this rate while a key is held
    steer_return: float = 6.0  # 1/s: ... and back to centre at this rate when none is
    yaw_gain: float = 9.0  # 1/s: the yaw rate follows the steering geometry at this rate
    slip_crit: float = 0.22  # rad: slip angle past which the rear lets go
    spin_gain: float = 14.0  # 1/s^2 per rad of slip past slip_crit (at >= 10 m/s)
    air_yaw_damp: float = 0.5  # 1/s
    air_roll_decay: float = 0.8  # the roll kept over one decision in flight
    max_yaw_rate: float = 15.0  # rad/s
    v_cap: float = 50.0  # m/s: hard cap (keeps one sub-step's move below the car's radius)
    # surface
    gravity: float = 9.81
    bump_grip: float = 0.35  # grip factor on a bump
    bump_drag: float = 0.12  # 1/m: a = bump_drag u^2 on a bump
    landing_loss: float = 0.25  # fraction of planar speed lost per 10 m/s of vertical impact
    strip_boost: float = 7.0  # m/s^2 on the red sloped side walls
    ramp_boost: float = 8.0  # m/s^2 on the ramp
    boost_speed: float = 44.0  # no boost above this speed
    # walls
    wall_restitution: float = 0.25
    wall_friction: float = 0.5  # tangential speed lost per unit of normal impulse
    wall_spin: float = 0.12  # rad/s of yaw per m/s of normal impulse
    # episode start
    start_lateral: float = 4.0  # m: uniform lateral offset on the start line
    start_heading: float = 0.08  # rad: uniform heading noise
    perturb_heading: float = 0.6  # rad: heading noise of reset_perturbed
    perturb_speed: float = 1.0  # fraction of the reference speed, at most, of reset_perturbed
    # observation
    ray_range: float = 60.0
    # risk (the simulated HG-DAgger human): each term is 1.0 at its threshold
    risk_heading: float = 1.05  # rad of heading error against the track direction (60 deg)
    risk_clearance: float = 0.35  # m between the car's side and a wall
    risk_speed_factor: float = 1.3  # times the reference speed ahead ...
    risk_speed_margin: float = 3.0  # ... plus this (m/s)
    risk_stall_steps: int = 50  # decisions without a checkpoint


@struct.dataclass
class Rects:
    """F oriented rectangles (shapes [F]): centre c, unit axis u, half length/width, height."""

    cx: jax.Array
    cy: jax.Array
    ux: jax.Array
    uy: jax.Array
    half_len: jax.Array
    half_wid: jax.Array
    height: jax.Array
    side: jax.Array  # strips: +1 rises toward the left of u, -1 toward the right

    @staticmethod
    def make(c, u, half, height, side=None) -> "Rects":
        f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        side = jnp.ones(len(height)) if side is None else side
        return Rects(f(c[:, 0]), f(c[:, 1]), f(u[:, 0]), f(u[:, 1]), f(half[:, 0]), f(half[:, 1]),
                     f(height), f(side))


@struct.dataclass
class TrackArrays:
    """The track's geometry as jnp arrays (closed over as constants by jit)."""

    walls: geo.Segments  # [M] side walls and the pillar
    centreline: geo.Segments  # [C]
    cl_s0: jax.Array  # [C] arc length at each centreline segment's start
    cp_x: jax.Array  # [K] checkpoint centres and driving directions
    cp_y: jax.Array
    cp_tx: jax.Array
    cp_ty: jax.Array
    bumps: Rects
    ramps: Rects
    strips: Rects
    line_speed: jax.Array  # [N] reference speed every ref_ds metres
    cell_walls: jax.Array  # [cells, Kw] int32 broad phase (see Track)
    cell_centreline: jax.Array  # [cells, Kc] int32
    grid_x0: float = struct.field(pytree_node=False, default=0.0)
    grid_y0: float = struct.field(pytree_node=False, default=0.0)
    grid_cell: float = struct.field(pytree_node=False, default=5.0)
    grid_nx: int = struct.field(pytree_node=False, default=1)
    grid_ny: int = struct.field(pytree_node=False, default=1)
    half_width: float = struct.field(pytree_node=False, default=6.5)
    length: float = struct.field(pytree_node=False, default=600.0)
    ref_ds: float = struct.field(pytree_node=False, default=1.0)

    @staticmethod
    def from_track(tr: Track) -> "TrackArrays":
        f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        return TrackArrays(
            walls=geo.Segments.from_points(tr.walls_a, tr.walls_b),
            centreline=geo.Segments.from_points(tr.cl_a, tr.cl_b),
            cl_s0=f(tr.cl_s0),
            cp_x=f(tr.cp_point[:, 0]), cp_y=f(tr.cp_point[:, 1]),
            cp_tx=f(tr.cp_tangent[:, 0]), cp_ty=f(tr.cp_tangent[:, 1]),
            bumps=Rects.make(tr.bump_c, tr.bump_u, tr.bump_half, tr.bump_h),
            ramps=Rects.make(tr.ramp_c, tr.ramp_u, tr.ramp_half, tr.ramp_h),
            strips=Rects.make(tr.strip_c, tr.strip_u, tr.strip_half, tr.strip_h, tr.strip_side),
            line_speed=f(tr.line_speed),
            cell_walls=jnp.asarray(tr.cell_walls, jnp.int32),
            cell_centreline=jnp.asarray(tr.cell_centreline, jnp.int32),
            grid_x0=float(tr.grid_origin[0]), grid_y0=float(tr.grid_origin[1]),
            grid_cell=float(tr.grid_cell), grid_nx=int(tr.grid_shape[0]), grid_ny=int(tr.grid_shape[1]),
            half_width=tr.width / 2.0, length=float(tr.length), ref_ds=float(tr.ref_ds),
        )


@struct.dataclass
class CarState:
    """The physical state of one car plus its lap bookkeeping (shapes in comments)."""

    pos: jax.Array  # [2] m
    vel: jax.Array  # [2] m/s, world frame
    z: jax.Array  # [] m, height of the body above the flat ground (ramp / flight)
    vz: jax.Array  # [] m/s
    z_soft: jax.Array  # [] m, extra height of bumps and side slopes under the car
    yaw: jax.Array  # [] rad
    yaw_rate: jax.Array  # [] rad/s
    steer: jax.Array  # [] steering input in [-1, 1] (+ = left)
    roll: jax.Array  # [] rad
    pitch: jax.Array  # [] rad
    roll_rate: jax.Array  # [] rad/s over the last decision
    pitch_rate: jax.Array  # [] rad/s
    airborne: jax.Array  # [] float32 1.0 in flight
    next_cp: jax.Array  # [] int32 index of the next checkpoint to cross (0: the finish line)
    t: jax.Array  # [] int32 decisions since the episode's start
    t_since_cp: jax.Array  # [] int32 decisions since the last checkpoint
    s: jax.Array  # [] m, track coordinate (arc length of the closest centreline point)
    d: jax.Array  # [] m, lateral offset (left +)
    clearance: jax.Array  # [] m between the car's disc and the nearest wall
    wall_hits: jax.Array  # [] int32 sub-steps in contact with a wall, this episode


def surface(px, py, g: TrackArrays):
    """Ground under the point (px, py): heights, gradients and what the car is on.

    Returns (h_launch, (gx, gy) launch gradient, h_soft, (gx, gy) soft gradient, on_bump,
    on_ramp, on_strip) where the ``launch`` part (the ramp) can throw the car in the air
    and the ``soft`` part (bumps, sloped side walls) only tilts and shakes it.
    """
    # Ramp: rises linearly along its axis, ends with a vertical drop.
    r = g.ramps
    x, y = geo.rect_local(px, py, r.cx, r.cy, r.ux, r.uy)  # [NR]
    on_r = (jnp.abs(x) <= r.half_len) & (jnp.abs(y) <= r.half_wid)
    slope = jnp.where(on_r, r.height / (2.0 * r.half_len), 0.0)
    h_launch = jnp.sum(slope * (x + r.half_len))
    gl = (jnp.sum(slope * r.ux), jnp.sum(slope * r.uy))
    b = g.bumps
    x, y = geo.rect_local(px, py, b.cx, b.cy, b.ux, b.uy)
    on_b = (jnp.abs(x) <= b.half_len) & (jnp.abs(y) <= b.half_wid)
    # Bumps: a smooth hump h (1 - q^2)^2, q the position across it in [-1, 1].
    q = x / b.half_len
    amp = jnp.where(on_b, b.height, 0.0)
    one_q2 = 1.0 - q * q
    dh = -4.0 * amp * q * one_q2 / b.half_len
    h_soft = jnp.sum(amp * one_q2 * one_q2)
    gsx, gsy = jnp.sum(dh * b.ux), jnp.sum(dh * b.uy)
    # Side strips: rise linearly toward the wall (along +- the left normal of their axis).
    st = g.strips
    x, y = geo.rect_local(px, py, st.cx, st.cy, st.ux, st.uy)
    on_s = (jnp.abs(x) <= st.half_len) & (jnp.abs(y) <= st.half_wid)
    s_slope = jnp.where(on_s, st.height / (2.0 * st.half_wid), 0.0)
    h_soft = h_soft + jnp.sum(s_slope * (st.side * y + st.half_wid))
    gsx = gsx + jnp.sum(-s_slope * st.side * st.uy)
    gsy = gsy + jnp.sum(s_slope * st.side * st.ux)
    return h_launch, gl, h_soft, (gsx, gsy), jnp.any(on_b), jnp.any(on_r), jnp.any(on_s)


def wall_distances(px, py, walls: geo.Segments):
    """(ox, oy, dist), each [M]: offsets and distances from each wall segment to the point."""
    return geo.closest_on_segments(px, py, walls)


def cell_of(px, py, g: TrackArrays) -> jax.Array:
    """[] int32 index of the broad-phase cell holding (px, py) (clamped to the grid)."""
    ix = jnp.clip(jnp.floor((px - g.grid_x0) / g.grid_cell).astype(jnp.int32), 0, g.grid_nx - 1)
    iy = jnp.clip(jnp.floor((py - g.grid_y0) / g.grid_cell).astype(jnp.int32), 0, g.grid_ny - 1)
    return ix * g.grid_ny + iy


def take(seg: geo.Segments, idx: jax.Array) -> geo.Segments:
    """The segments ``idx`` [K] of ``seg``."""
    return jax.tree.map(lambda a: a[idx], seg)


def nearby_walls(px, py, g: TrackArrays) -> geo.Segments:
    """[Kw] walls a car at (px, py) can touch within one decision (the broad phase)."""
    return take(g.walls, g.cell_walls[cell_of(px, py, g)])


def track_coordinates(px, py, g: TrackArrays):
    """(s, d, tx, ty) of (px, py): arc length, lateral offset (left +), unit direction."""
    idx = g.cell_centreline[cell_of(px, py, g)]
    return geo.project_on_polyline(px, py, take(g.centreline, idx), g.cl_s0[idx])


def _rotate(c, s, angle):
    """(cos, sin) of (heading + angle) from those of heading, for |angle| <= 0.25 rad.

    A Taylor series (error < 1e-8 there): two multiplications instead of two trig calls.
    """
    a2 = angle * angle
    ca = 1.0 - a2 * (0.5 - a2 * (1.0 / 24.0))
    sa = angle * (1.0 - a2 * (1.0 / 6.0 - a2 * (1.0 / 120.0)))
    return c * ca - s * sa, s * ca + c * sa


def substep(car: CarState, c, s_, keys: jax.Array, prm: RaceCarParams, g: TrackArrays,
            walls: geo.Segments):
    """Advance one car by one physics frame. keys: [4] bool (forward, backward, left, right).

    (c, s_) = cos/sin of ``car.yaw``, carried along the sub-steps (``car.yaw`` itself is
    only wrapped to [-pi, pi] by ``finish_decision``). walls: the segments to collide
    with (all of them, or the broad phase's ``nearby_walls`` of the position at the start
    of the decision). Returns (car, c, s_, crossed a checkpoint [] bool, finished [] bool).
    Roll and pitch are left to ``finish_decision`` (they matter once per decision).
    """
    dt = prm.decision_dt / prm.substeps
    fwd = keys[0] & ~keys[1]
    back = keys[1] & ~keys[0]
    steer_key = keys[2].astype(jnp.float32) - keys[3].astype(jnp.float32)
    px, py = car.pos[0], car.pos[1]
    vx, vy = car.vel[0], car.vel[1]

    # Steering input ramps toward the key, or back to centre.
    rate = jnp.where(steer_key != 0.0, prm.steer_rate, prm.steer_return) * dt
    steer = car.steer + jnp.clip(steer_key - car.steer, -rate, rate)

    grounded = car.airborne < 0.5
    _, _, _, _, on_bump, on_ramp, on_strip = surface(px, py, g)
    u = vx * c + vy * s_

    grip = prm.grip * jnp.where(on_bump, prm.bump_grip, 1.0)
    engine = prm.engine_accel * jnp.clip(1.0 - u / prm.top_speed, 0.0, 1.0)
    reverse = -prm.reverse_accel * jnp.clip(1.0 + u / prm.reverse_speed, 0.0, 1.0)
    a_tyre = jnp.where(fwd, jnp.where(u >= -0.5, engine, prm.brake_accel),
                       jnp.where(back, jnp.where(u > 0.5, -prm.brake_accel, reverse), 0.0))
    a_tyre = jnp.clip(a_tyre, -grip, grip)
    boost = (jnp.where(on_strip, prm.strip_boost, 0.0) + jnp.where(on_ramp, prm.ramp_boost, 0.0)) * (
        (u > 0.0) & (u < prm.boost_speed))
    a_free = boost - prm.rolling * jnp.clip(u, -1.0, 1.0) - jnp.where(on_bump, prm.bump_drag * u * jnp.abs(u), 0.0)

    # Yaw: follow the steering geometry, plus the runaway of a sliding rear.
    delta = steer * prm.steer_max / (1.0 + (u / prm.steer_speed) ** 2)
    r_des = u * jnp.tan(delta) / prm.wheelbase
    w = vy * c - vx * s_  # lateral velocity (left +)
    slip = jnp.arctan2(w, jnp.abs(u) + 1.0)
    excess = jnp.sign(slip) * jnp.maximum(jnp.abs(slip) - prm.slip_crit, 0.0)
    speed = jnp.sqrt(vx * vx + vy * vy + 1e-12)
    spin = -prm.spin_gain * excess * jnp.clip(speed / 10.0, 0.0, 1.0)
    follow = 1.0 - jnp.exp(-prm.yaw_gain * dt)
    r_ground = car.yaw_rate + (r_des - car.yaw_rate) * follow + spin * dt
    r_air = car.yaw_rate * (1.0 - prm.air_yaw_damp * dt)
    yaw_rate = jnp.clip(jnp.where(grounded, r_ground, r_air), -prm.max_yaw_rate, prm.max_yaw_rate)
    yaw = car.yaw + yaw_rate * dt
    c, s_ = _rotate(c, s_, yaw_rate * dt)

    # Velocity in the new heading frame; tyres cancel the sideways part within their budget.
    u = vx * c + vy * s_
    w = vy * c - vx * s_
    lat_budget = jnp.sqrt(jnp.maximum(grip * grip - a_tyre * a_tyre, 0.0)) * dt
    w = jnp.where(grounded, w - jnp.clip(w, -lat_budget, lat_budget), w)
    u = u + jnp.where(grounded, a_tyre + a_free, 0.0) * dt
    vx, vy = u * c - w * s_, u * s_ + w * c
    speed = jnp.sqrt(vx * vx + vy * vy + 1e-12)
    scale = jnp.clip(1.0 - prm.drag * speed * dt, 0.0, 1.0)
    speed = speed * scale
    scale = scale * jnp.minimum(1.0, prm.v_cap / speed)
    vx, vy = vx * scale, vy * scale

    # Move, then push the disc out of the walls and the pillar.
    ox_, oy_ = px, py
    px, py = px + vx * dt, py + vy * dt
    ox, oy, dist = wall_distances(px, py, walls)
    pen = jnp.maximum(prm.radius - dist, 0.0)  # [M]
    wgt = pen * pen / jnp.maximum(dist, 1e-6)
    pen_sum = jnp.sum(pen)
    # Penetration-weighted normal: one contact gives pen * n; two collinear ones do not double.
    inv_sum = 1.0 / jnp.maximum(pen_sum, 1e-9)
    cx_, cy_ = jnp.sum(wgt * ox) * inv_sum, jnp.sum(wgt * oy) * inv_sum
    hit = pen_sum > 0.0
    px, py = px + cx_, py + cy_
    inv_c = 1.0 / jnp.sqrt(cx_ * cx_ + cy_ * cy_ + 1e-12)
    nx, ny = cx_ * inv_c, cy_ * inv_c
    vn = vx * nx + vy * ny
    impulse = jnp.where(hit, jnp.maximum(-vn, 0.0) * (1.0 + prm.wall_restitution), 0.0)
    vx, vy = vx + impulse * nx, vy + impulse * ny
    vn = vx * nx + vy * ny
    tx, ty = vx - vn * nx, vy - vn * ny
    vt = jnp.sqrt(tx * tx + ty * ty + 1e-12)
    keep = jnp.clip(1.0 - prm.wall_friction * impulse / vt, 0.0, 1.0)
    vx, vy = vn * nx + keep * tx, vn * ny + keep * ty
    front_hit = jnp.where(c * nx + s_ * ny < 0.0, 1.0, -1.0)
    yaw_rate = yaw_rate + prm.wall_spin * impulse * (c * ny - s_ * nx) * front_hit
    yaw_rate = jnp.clip(yaw_rate, -prm.max_yaw_rate, prm.max_yaw_rate)

    # Vertical: follow the ground, or fly off the ramp's lip.
    h_l, (glx, gly), h_s, _, _, _, _ = surface(px, py, g)
    z_ball = car.z + car.vz * dt - 0.5 * prm.gravity * dt * dt
    vz_ball = car.vz - prm.gravity * dt
    vz_ground = glx * vx + gly * vy
    flying = z_ball > h_l + 0.02
    landing = (~grounded) & (~flying)
    impact = jnp.maximum(vz_ground - vz_ball, 0.0)
    loss = jnp.where(landing, 1.0 - prm.landing_loss * jnp.clip(impact / 10.0, 0.0, 1.0), 1.0)
    vx, vy = vx * loss, vy * loss
    z = jnp.where(flying, z_ball, h_l)
    vz = jnp.where(flying, vz_ball, vz_ground)

    # Ordered checkpoints: only the next one counts, crossed forward within the track.
    k = car.next_cp
    cpx, cpy, ctx, cty = g.cp_x[k], g.cp_y[k], g.cp_tx[k], g.cp_ty[k]
    f0 = (ox_ - cpx) * ctx + (oy_ - cpy) * cty
    f1 = (px - cpx) * ctx + (py - cpy) * cty
    lateral_ok = jnp.abs(ctx * (py - cpy) - cty * (px - cpx)) <= g.half_width + 1.0
    crossed = (f0 < 0.0) & (f1 >= 0.0) & lateral_ok
    finished = crossed & (k == 0)
    next_cp = jnp.where(crossed, (k + 1) % g.cp_x.shape[0], k)

    f32 = jnp.float32
    car = car.replace(
        pos=jnp.stack([px, py]).astype(f32), vel=jnp.stack([vx, vy]).astype(f32), z=z.astype(f32),
        vz=vz.astype(f32), z_soft=jnp.where(flying, 0.0, h_s).astype(f32), yaw=yaw.astype(f32),
        yaw_rate=yaw_rate.astype(f32), steer=steer.astype(f32), airborne=flying.astype(f32),
        next_cp=next_cp.astype(jnp.int32), wall_hits=car.wall_hits + hit.astype(jnp.int32),
    )
    return car, c, s_, crossed, finished


def attitude(car: CarState, g: TrackArrays, roll_before: jax.Array, prm: RaceCarParams):
    """(roll, pitch) of the body: from the ground's slope, or in flight from the trajectory."""
    _, (glx, gly), _, (gsx, gsy), _, _, _ = surface(car.pos[0], car.pos[1], g)
    c, s_ = jnp.cos(car.yaw), jnp.sin(car.yaw)
    gx, gy = glx + gsx, gly + gsy
    flying = car.airborne > 0.5
    speed = jnp.sqrt(car.vel[0] ** 2 + car.vel[1] ** 2)
    pitch = jnp.where(flying, jnp.arctan2(car.vz, speed + 1.0), jnp.arctan(gx * c + gy * s_))
    roll = jnp.where(flying, roll_before * prm.air_roll_decay, jnp.arctan(gy * c - gx * s_))
    return roll.astype(jnp.float32), pitch.astype(jnp.float32)
