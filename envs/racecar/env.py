"""RaceCar: complete one lap of the circuit, through its checkpoints in order, in time.

Protocol (``envs.protocol``): ``reset(key) -> State``, ``step(state, action) -> State``,
pure and jittable; vmap for batches. The env never resets itself after ``done``.

* Action [4]: keys forward, backward, left, right; a key is pressed when > 0.5, several at
  once as on a keyboard (forward + backward cancel, left + right cancel).
* Observation [22], normalised: position (3), linear velocity (3), angular velocity (roll,
  pitch, yaw rates) (3), cos/sin of roll, pitch, yaw (6), 7 raycasts in a forward fan (7),
  each as a fraction of ``ray_range``.
* Decisions at 10 Hz, ``substeps`` physics frames each.
* Episode: starts on the start line (random lateral offset, small heading noise); one lap
  through ``K`` ordered checkpoints. Success (``info["success"] = 1`` on the final step):
  the finish line is crossed after all the others, within ``max_steps``. It also ends,
  failed, after ``max_steps`` or ``stuck_steps`` decisions without a new checkpoint.
* Reward: 1 / K per checkpoint crossed (a full lap sums to 1).
* ``info["risk"]``: the simulated human's alarm, max of heading error against the track,
  closeness to a wall, speed above the reference speed ahead, and time without progress,
  each normalised to 1.0 at its threshold.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from envs.protocol import State, check_action_shape
from envs.racecar import geometry as geo
from envs.racecar.physics import (CarState, RaceCarParams, TrackArrays, attitude, nearby_walls, substep,
                                  surface, track_coordinates, wall_distances)
from envs.racecar.track import Track, build_track

RAY_ANGLES_DEG = (-75.0, -45.0, -20.0, 0.0, 20.0, 45.0, 75.0)
OBS_SIZE = 22
OBS_RAYS = 15  # obs[15:22] are the raycasts
ACTION_SIZE = 4


class RaceCar:
    """The RaceCar game. ``RaceCar(params)``; ``env.track`` holds the numpy geometry."""

    def __init__(self, params: RaceCarParams = RaceCarParams(), track: Track | None = None):
        self.params = params
        self.track = build_track() if track is None else track
        self.arrays = TrackArrays.from_track(self.track)
        self._ray_angles = jnp.asarray(np.deg2rad(RAY_ANGLES_DEG), jnp.float32)
        b = self.track.bounds
        self._pos_centre = jnp.asarray([(b[0] + b[1]) / 2.0, (b[2] + b[3]) / 2.0], jnp.float32)
        self._pos_scale = jnp.asarray([(b[1] - b[0]) / 2.0, (b[3] - b[2]) / 2.0], jnp.float32)
        self._ref_tangent = jnp.asarray(self.track.ref_tangent, jnp.float32)

    @property
    def observation_size(self) -> int:
        return OBS_SIZE

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    # --- observation, risk -------------------------------------------------------------
    def raycasts(self, pos: jax.Array, yaw: jax.Array) -> jax.Array:
        """[7] distances (m) to the walls/pillar along the fan of rays."""
        ang = yaw + self._ray_angles
        return geo.raycast(pos[0], pos[1], jnp.cos(ang), jnp.sin(ang), self.arrays.walls,
                           self.params.ray_range)

    def _obs(self, car: CarState) -> jax.Array:
        rays = self.raycasts(car.pos, car.yaw) / self.params.ray_range
        pos = (car.pos - self._pos_centre) / self._pos_scale
        rot = jnp.stack([jnp.cos(car.roll), jnp.sin(car.roll), jnp.cos(car.pitch), jnp.sin(car.pitch),
                         jnp.cos(car.yaw), jnp.sin(car.yaw)])
        obs = jnp.concatenate([
            pos, (car.z + car.z_soft)[None],
            car.vel / 30.0, (car.vz / 5.0)[None],
            jnp.stack([car.roll_rate / 4.0, car.pitch_rate / 4.0, car.yaw_rate / 3.0]),
            rot, rays,
        ])
        return obs.astype(jnp.float32)

    def reference_speed(self, s: jax.Array) -> jax.Array:
        """Reference (racing line) speed at track coordinate ``s`` (m/s)."""
        g = self.arrays
        n = g.line_speed.shape[0]
        i = jnp.floor(s / g.ref_ds).astype(jnp.int32) % n
        return g.line_speed[i]

    def _tangent(self, s: jax.Array):
        """Unit driving direction of the centreline at track coordinate ``s``."""
        n = self._ref_tangent.shape[0]
        t = self._ref_tangent[jnp.floor(s / self.arrays.ref_ds).astype(jnp.int32) % n]
        return t[0], t[1]

    def risk(self, car: CarState) -> jax.Array:
        """[] The simulated human's alarm: > 1.0 means "a human would take over now".

        The max of four terms, each 1.0 at its threshold (``RaceCarParams.risk_*``): heading
        error against the track direction, closeness of the car's side to a wall, forward
        speed above the reference speed 12 m ahead, decisions without a new checkpoint.
        """
        p = self.params
        tx, ty = self._tangent(car.s)
        c, s_ = jnp.cos(car.yaw), jnp.sin(car.yaw)
        err = jnp.abs(jnp.arctan2(tx * s_ - ty * c, tx * c + ty * s_))
        u = car.vel[0] * c + car.vel[1] * s_
        v_ref = self.reference_speed(car.s + 12.0)
        terms = jnp.stack([
            err / p.risk_heading,
            p.risk_clearance / jnp.maximum(car.clearance, 1e-3),
            u / (p.risk_speed_factor * v_ref + p.risk_speed_margin),
            car.t_since_cp / p.risk_stall_steps,
        ])
        return jnp.max(terms).astype(jnp.float32)

    def _info(self, car: CarState, success) -> dict:
        return {
            "success": jnp.asarray(success, jnp.float32),
            "risk": self.risk(car),
            "pos": car.pos.astype(jnp.float32),
        }

    def _metrics(self, car: CarState, n_cp: jax.Array) -> dict:
        return {
            "speed": jnp.sqrt(jnp.sum(car.vel * car.vel)).astype(jnp.float32),
            "checkpoints": n_cp.astype(jnp.float32),
            "wall_hits": car.wall_hits.astype(jnp.float32),
        }

    # --- reset -------------------------------------------------------------------------
    def _car(self, pos, yaw, vel, next_cp) -> CarState:
        g = self.arrays
        f32 = jnp.float32
        zero = jnp.zeros((), f32)
        s, d, _, _ = track_coordinates(pos[0], pos[1], g)
        h_l, (glx, gly), h_s, (gsx, gsy), *_ = surface(pos[0], pos[1], g)
        c, s_ = jnp.cos(yaw), jnp.sin(yaw)
        gx, gy = glx + gsx, gly + gsy
        _, _, dist = wall_distances(pos[0], pos[1], g.walls)
        return CarState(
            pos=pos.astype(f32), vel=vel.astype(f32), z=h_l.astype(f32),
            vz=(glx * vel[0] + gly * vel[1]).astype(f32), z_soft=h_s.astype(f32), yaw=yaw.astype(f32),
            yaw_rate=zero, steer=zero, roll=jnp.arctan(gy * c - gx * s_).astype(f32),
            pitch=jnp.arctan(gx * c + gy * s_).astype(f32), roll_rate=zero, pitch_rate=zero,
            airborne=zero, next_cp=jnp.asarray(next_cp, jnp.int32), t=jnp.zeros((), jnp.int32),
            t_since_cp=jnp.zeros((), jnp.int32), s=s.astype(f32), d=d.astype(f32),
            clearance=(jnp.min(dist) - self.params.radius).astype(f32),
            wall_hits=jnp.zeros((), jnp.int32),
        )

    def _state(self, car: CarState) -> State:
        zero = jnp.zeros((), jnp.float32)
        return State(car, self._obs(car), zero, zero, self._metrics(car, jnp.zeros((), jnp.int32)),
                     self._info(car, zero))

    def reset(self, key: jax.Array) -> State:
        """A car at rest on the start line: uniform lateral offset, small heading noise."""
        p = self.params
        k1, k2 = jax.random.split(key)
        t0 = self.track.start_tangent
        left = jnp.asarray([-t0[1], t0[0]], jnp.float32)
        off = jax.random.uniform(k1, (), minval=-p.start_lateral, maxval=p.start_lateral)
        pos = jnp.asarray(self.track.start_point) + off * left
        yaw = math.atan2(float(t0[1]), float(t0[0])) + jax.random.uniform(
            k2, (), minval=-p.start_heading, maxval=p.start_heading)
        return self._state(self._car(pos, yaw, jnp.zeros(2, jnp.float32), 1))

    def reset_perturbed(self, key: jax.Array, n_tries: int = 8) -> State:
        """A random pose and speed anywhere on the track (off the racing line), lap to finish.

        Track coordinate uniform on the lap, lateral offset uniform within the walls, heading
        = track direction + U(-perturb_heading, perturb_heading), speed along the heading
        U(0, perturb_speed) times the reference speed there. The lap ends at the finish
        line: the next checkpoint is the first one ahead. Poses that touch a wall or the
        pillar are redrawn (the first of ``n_tries`` that is clear).
        """
        p = self.params
        g = self.arrays
        tr = self.track
        ks = jax.random.split(key, 4)
        s = jax.random.uniform(ks[0], (n_tries,), minval=0.0, maxval=g.length)
        lim = g.half_width - p.radius - 0.3
        d = jax.random.uniform(ks[1], (n_tries,), minval=-lim, maxval=lim)
        ref_xy = jnp.asarray(tr.ref_xy)
        ref_t = jnp.asarray(tr.ref_tangent)
        i = jnp.floor(s / g.ref_ds).astype(jnp.int32) % ref_xy.shape[0]
        frac = (s - i * g.ref_ds)[:, None]
        t = ref_t[i]
        left = jnp.stack([-t[:, 1], t[:, 0]], axis=-1)
        pos = ref_xy[i] + frac * t + d[:, None] * left  # [n_tries, 2]
        clear = jax.vmap(lambda q: jnp.min(wall_distances(q[0], q[1], g.walls)[2]))(pos) > p.radius + 0.2
        j = jnp.argmax(clear)
        pos, t, s = pos[j], t[j], s[j]
        yaw = jnp.arctan2(t[1], t[0]) + jax.random.uniform(
            ks[2], (), minval=-p.perturb_heading, maxval=p.perturb_heading)
        speed = jax.random.uniform(ks[3], (), maxval=p.perturb_speed) * self.reference_speed(s)
        vel = speed * jnp.stack([jnp.cos(yaw), jnp.sin(yaw)])
        cp_s = jnp.asarray(tr.cp_s)
        ahead = cp_s > s
        next_cp = jnp.where(jnp.any(ahead), jnp.argmax(ahead), 0)
        return self._state(self._car(pos, yaw, vel, next_cp))

    # --- step --------------------------------------------------------------------------
    def step(self, state: State, action: jax.Array) -> State:
        check_action_shape(action, ACTION_SIZE, "RaceCar")
        p = self.params
        g = self.arrays
        keys = action > 0.5
        car0: CarState = state.pipeline_state
        car = car0
        walls = nearby_walls(car0.pos[0], car0.pos[1], g)  # [Kw], for the whole decision
        crossed_n = jnp.zeros((), jnp.int32)
        finished = jnp.zeros((), bool)
        c, s_ = jnp.cos(car0.yaw), jnp.sin(car0.yaw)
        def frame(_, x):
            car, c, s_, crossed_n, finished = x
            car, c, s_, crossed, fin = substep(car, c, s_, keys, p, g, walls)
            return car, c, s_, crossed_n + crossed.astype(jnp.int32), finished | fin
        x = (car, c, s_, crossed_n, finished)
        loop = p.substep_loop if p.substep_loop is not None else jax.default_backend() == "cpu"
        if loop:
            x = jax.lax.fori_loop(0, p.substeps, frame, x)
        else:
            for i in range(p.substeps):
                x = frame(i, x)
        car, c, s_, crossed_n, finished = x
        yaw = jnp.arctan2(s_, c)  # wrapped to [-pi, pi]
        car = car.replace(yaw=yaw.astype(jnp.float32))
        roll, pitch = attitude(car, g, car0.roll, p)
        s, d, _, _ = track_coordinates(car.pos[0], car.pos[1], g)
        # Exact when under ~1 m (all walls that near are in the broad phase's list).
        _, _, dist = wall_distances(car.pos[0], car.pos[1], walls)
        t = car0.t + 1
        t_since = jnp.where(crossed_n > 0, 0, car0.t_since_cp + 1)
        car = car.replace(
            roll=roll, pitch=pitch,
            # Roll and pitch lie in (-pi/2, pi/2): their differences need no wrapping.
            roll_rate=((roll - car0.roll) / p.decision_dt).astype(jnp.float32),
            pitch_rate=((pitch - car0.pitch) / p.decision_dt).astype(jnp.float32),
            t=t, t_since_cp=t_since.astype(jnp.int32), s=s.astype(jnp.float32), d=d.astype(jnp.float32),
            clearance=(jnp.min(dist) - p.radius).astype(jnp.float32),
        )
        done = finished | (t >= p.max_steps) | (t_since >= p.stuck_steps)
        n_cp = state.metrics["checkpoints"] + crossed_n.astype(jnp.float32)
        reward = crossed_n.astype(jnp.float32) / g.cp_x.shape[0]
        return State(car, self._obs(car), reward, done.astype(jnp.float32), self._metrics(car, n_cp),
                     self._info(car, finished))
