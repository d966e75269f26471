"""The RaceCar oracle: a scripted driver that presses keys (it reads the privileged state).

* Steering: pure pursuit of a point ``lookahead`` metres ahead on the reference racing line
  (``track.line_xy``), turned into the steering input it wants, then into the key (left,
  right or none) whose ramp brings the steering input closest to it after one decision.
* Speed: the racing line's curvature-based speed profile (braking planned before the
  90-degree turns), read a little ahead; throttle below it, brake well above it.
* Recovery: when the target is far off the nose (after a spin or a crash) it slows to a
  turning speed; with its nose against a wall it reverses, steering the other way, until
  it has room.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp

from envs.protocol import State
from envs.racecar.env import OBS_RAYS, RAY_ANGLES_DEG, RaceCar


@dataclass(frozen=True)
class OracleParams:
    lookahead_min: float = 7.0  # m
    lookahead_time: float = 0.45  # s of the current speed added to the lookahead
    lookahead_max: float = 22.0
    speed_preview: float = 0.5  # s: the speed target is read this far ahead
    speed_scale: float = 1.0  # times the reference speed profile
    throttle_below: float = 0.3  # m/s under the target: throttle
    brake_above: float = 1.5  # m/s over the target: brake
    turn_speed: float = 6.0  # m/s when the target is more than turn_angle off the nose
    turn_angle: float = 1.0  # rad
    wall_front: float = 2.4  # m (from the car's centre): nose against a wall
    reverse_room: float = 6.0  # m of room in front before it stops reversing
    reverse_angle: float = 0.5  # rad: it reverses only when this far off the target


def make_expert(env: RaceCar, oracle: OracleParams = OracleParams()):
    """``expert(state, key) -> [4]`` key presses (0/1 floats) for one car; vmap for batches."""
    p = env.params
    g = env.arrays
    line_xy = jnp.asarray(env.track.line_xy)
    n_line = line_xy.shape[0]
    front_ray = RAY_ANGLES_DEG.index(0.0)

    def expert(state: State, key: jax.Array) -> jax.Array:
        del key  # deterministic
        car = state.pipeline_state
        c, s_ = jnp.cos(car.yaw), jnp.sin(car.yaw)
        u = car.vel[0] * c + car.vel[1] * s_
        speed_fwd = jnp.maximum(u, 0.0)

        # Pure pursuit.
        look = jnp.clip(oracle.lookahead_min + oracle.lookahead_time * speed_fwd,
                        oracle.lookahead_min, oracle.lookahead_max)
        i = jnp.floor((car.s + look) / g.ref_ds).astype(jnp.int32) % n_line
        rx, ry = line_xy[i, 0] - car.pos[0], line_xy[i, 1] - car.pos[1]
        dist = jnp.sqrt(rx * rx + ry * ry + 1e-6)
        alpha = jnp.arctan2(c * ry - s_ * rx, c * rx + s_ * ry)
        delta_want = jnp.arctan(2.0 * p.wheelbase * jnp.sin(alpha) / dist)
        delta_max = p.steer_max / (1.0 + (u / p.steer_speed) ** 2)
        steer_want = delta_want / delta_max
        step = p.steer_rate * p.decision_dt
        back_step = p.steer_return * p.decision_dt
        options = jnp.stack([
            jnp.minimum(car.steer + step, 1.0),  # left
            car.steer - jnp.clip(car.steer, -back_step, back_step),  # none
            jnp.maximum(car.steer - step, -1.0),  # right
        ])
        choice = jnp.argmin(jnp.abs(options - steer_want))
        left_key = choice == 0
        right_key = choice == 2

        # Speed.
        v_ref = env.reference_speed(car.s + jnp.maximum(speed_fwd * oracle.speed_preview, 2.0))
        v_target = oracle.speed_scale * v_ref
        v_target = jnp.where(jnp.abs(alpha) > oracle.turn_angle, jnp.minimum(v_target, oracle.turn_speed),
                             v_target)
        fwd_key = u < v_target - oracle.throttle_below
        brake_key = u > v_target + oracle.brake_above

        # Recovery: nose against a wall -> reverse, steering the other way.
        front = state.obs[OBS_RAYS + front_ray] * p.ray_range  # the observation's own raycast
        blocked = (front < oracle.wall_front) & (jnp.abs(alpha) > oracle.reverse_angle)
        reversing = (u < -0.5) & ((front < oracle.reverse_room) & (jnp.abs(alpha) > oracle.reverse_angle))
        rev = blocked | reversing
        fwd_key = jnp.where(rev, False, fwd_key)
        brake_key = jnp.where(rev, True, brake_key)
        left_r = alpha < 0.0
        left_key = jnp.where(rev, left_r, left_key)
        right_key = jnp.where(rev, ~left_r, right_key)
        return jnp.stack([fwd_key, brake_key, left_key, right_key]).astype(jnp.float32)

    return expert
