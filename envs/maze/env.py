"""Maze: goal-conditioned navigation in a fixed maze, the paper's 3D Maze in pure JAX.

A disc-shaped character walks on the floor of a maze of unit blocks (``layout.py``). It
spawns at a random free place, facing a random way, and must come within
``success_radius`` of a random goal at least ``min_goal_dist`` away along the shortest
path, before ``max_steps`` decisions.

Action ``[5]``: four movement keys (> 0.5 pressed): walk forward, walk backward, strafe
left, strafe right, and a rotation in [-1, 1] (counter-clockwise positive, scaled by
``turn_rate``). The turn is applied first, then the walk, relative to the new facing, at
``speed`` per step whatever the number of keys held (opposite keys cancel).

Observation ``[137]``: agent position (3), goal position (3), both ``(x / W, y / H, 0.5)``
(the floor is flat, so z is constant), then 131 raycasts: a fan of ``n_rays`` rays
spanning ``fov`` centred on the facing direction, each the distance to the first wall
divided by ``ray_range`` (1.0 = nothing in range). Heading is not observed, as in the
paper: the depth view tells it.

``info``: ``success`` (1.0 on the step that reaches the goal), ``risk`` (privileged, for
HG-DAgger's simulated human: progress along the shortest path reversing or stalling,
``max((d - d_best) / risk_regress, stalled_steps / risk_patience)``), ``pos`` ([2] world
position), ``path_dist`` (shortest-path distance to the goal block, world units).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs.maze import layout as layout_lib
from envs.maze.motion import move_disc, n_substeps
from envs.maze.planner import NavTables
from envs.maze.raycast import cast_rays
from envs.protocol import State, check_action_shape

ACTION_SIZE = 5  # forward, backward, strafe left, strafe right, rotation
POS_DIMS = 3
_GOAL_CANDIDATES = 16


@struct.dataclass
class MazeParams:
    """Everything that defines a Maze; static (hashable), it shapes the env's tables.

    Lengths are in blocks (the maze's unit). ``min_goal_dist`` is along the shortest path;
    goals are drawn by rejection among 16 uniform candidates, so a value that leaves few
    blocks far enough falls back to the farthest candidate.
    """

    layout: str = struct.field(pytree_node=False, default=layout_lib.MAZE_12X12)
    radius: float = struct.field(pytree_node=False, default=0.2)  # disc radius, blocks
    speed: float = struct.field(pytree_node=False, default=0.35)  # walk per step, blocks
    turn_rate: float = struct.field(pytree_node=False, default=math.radians(30.0))  # per step
    n_rays: int = struct.field(pytree_node=False, default=131)
    fov: float = struct.field(pytree_node=False, default=math.pi)  # span of the ray fan
    ray_range: float = struct.field(pytree_node=False, default=6.0)
    max_steps: int = struct.field(pytree_node=False, default=300)
    success_radius: float = struct.field(pytree_node=False, default=0.5)
    min_goal_dist: float = struct.field(pytree_node=False, default=4.0)  # along the path
    goal_jitter: float = struct.field(pytree_node=False, default=0.25)  # goal offset in its block
    nav_subdiv: int = struct.field(pytree_node=False, default=2)  # nav cells per block side
    risk_regress: float = struct.field(pytree_node=False, default=1.5)  # blocks lost
    risk_patience: int = struct.field(pytree_node=False, default=12)  # steps without progress

    def validate(self) -> None:
        if not 0.0 < self.radius < 0.5:
            raise ValueError(f"MazeParams.radius must be in (0, 0.5) blocks, got {self.radius}")
        if not 0.0 <= self.goal_jitter <= 0.5 - self.radius:
            raise ValueError(
                f"MazeParams.goal_jitter must be in [0, 0.5 - radius] = [0, {0.5 - self.radius}], "
                f"got {self.goal_jitter}"
            )
        if self.n_rays < 1 or self.max_steps < 1 or self.nav_subdiv < 1:
            raise ValueError("MazeParams: n_rays, max_steps and nav_subdiv must be >= 1")
        if self.speed <= 0 or self.ray_range <= 0 or self.success_radius <= 0:
            raise ValueError("MazeParams: speed, ray_range and success_radius must be > 0")


@struct.dataclass
class MazeState:
    """The Maze's own state (``State.pipeline_state``)."""

    pos: jax.Array  # [2] float32, world (blocks)
    facing: jax.Array  # [] float32, radians in [-pi, pi)
    goal: jax.Array  # [2] float32, world
    goal_id: jax.Array  # [] int32, index of the goal block in the nav tables
    t: jax.Array  # [] int32, decisions taken
    best_dist: jax.Array  # [] float32, least path distance reached so far
    stall: jax.Array  # [] int32, steps since best_dist last improved


def _wrap(angle: jax.Array) -> jax.Array:
    return (angle + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


class Maze:
    """Goal-conditioned navigation; Brax-style ``reset(key)`` / ``step(state, action)``.

    Attributes for goal-conditioned learners: ``goal_slice`` and ``achieved_slice`` are
    the observation slices of the goal and of the agent's position, in the same units,
    so that a goal can be replaced by a position reached later (hindsight relabelling).
    """

    goal_slice = slice(POS_DIMS, 2 * POS_DIMS)
    achieved_slice = slice(0, POS_DIMS)

    def __init__(self, params: MazeParams | None = None):
        params = MazeParams() if params is None else params
        params.validate()
        self.params = params
        walls = layout_lib.parse_layout(params.layout)
        self.walls_np = walls  # [W, H] bool, walls[x, y]
        self.walls = jnp.asarray(walls)
        self.size = np.array(walls.shape, np.float32)  # (W, H)
        self.nav = NavTables.build(walls, params.nav_subdiv, params.radius)
        self.goal_blocks = jnp.asarray(np.argwhere(~walls), jnp.int32)  # [G, 2] == nav's goal order
        self.substeps = n_substeps(params.speed, params.radius)
        n = params.n_rays
        rel = (np.arange(n) - (n - 1) / 2.0) * (params.fov / max(n - 1, 1)) if n > 1 else np.zeros(1)
        self.ray_offsets = jnp.asarray(rel, jnp.float32)  # [n_rays], relative to facing

    @property
    def observation_size(self) -> int:
        return 2 * POS_DIMS + self.params.n_rays

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    # -- pieces ----------------------------------------------------------------------

    def rays(self, pos: jax.Array, facing: jax.Array) -> jax.Array:
        """Normalised depth view [n_rays] in [0, 1] from ``pos: [2]``, ``facing: []``."""
        dist = cast_rays(self.walls, pos, facing + self.ray_offsets, self.params.ray_range)
        return dist / self.params.ray_range

    def normalise_pos(self, pos: jax.Array) -> jax.Array:
        """World [2] -> observation units [3] (x / W, y / H, 0.5)."""
        xy = pos / jnp.asarray(self.size)
        return jnp.concatenate([xy, jnp.full((1,), 0.5, jnp.float32)])

    def path_dist(self, goal_id: jax.Array, pos: jax.Array) -> jax.Array:
        return self.nav.distance(goal_id, self.nav.cell_of(pos))

    def _obs(self, s: MazeState) -> jax.Array:
        return jnp.concatenate(
            [self.normalise_pos(s.pos), self.normalise_pos(s.goal), self.rays(s.pos, s.facing)]
        ).astype(jnp.float32)

    def _risk(self, dist: jax.Array, s: MazeState) -> jax.Array:
        p = self.params
        regress = (dist - s.best_dist) / p.risk_regress
        stalled = s.stall.astype(jnp.float32) / p.risk_patience
        return jnp.maximum(jnp.maximum(regress, stalled), 0.0).astype(jnp.float32)

    def _info(self, s: MazeState, dist: jax.Array, success: jax.Array) -> dict:
        return {
            "success": success.astype(jnp.float32),
            "risk": self._risk(dist, s),
            "pos": s.pos.astype(jnp.float32),
            "path_dist": dist.astype(jnp.float32),
        }

    # -- protocol --------------------------------------------------------------------

    def reset(self, key: jax.Array) -> State:
        """Random free spawn and facing; random goal at least ``min_goal_dist`` away."""
        p = self.params
        k_spawn, k_off, k_face, k_goal, k_jit = jax.random.split(key, 5)
        n_goals = self.goal_blocks.shape[0]
        block = self.goal_blocks[jax.random.randint(k_spawn, (), 0, n_goals)]
        # anywhere in a free block at least radius from its sides is at least radius from every wall
        off = jax.random.uniform(k_off, (2,), minval=p.radius, maxval=1.0 - p.radius)
        pos = block.astype(jnp.float32) + off
        facing = jax.random.uniform(k_face, (), minval=-jnp.pi, maxval=jnp.pi)
        # goal: uniform over the blocks at least min_goal_dist away, by rejection among a
        # few uniform candidates (exact unless all of them are too close, which the
        # maze's size makes negligible; then the farthest candidate is taken)
        cell = self.nav.cell_of(pos)
        cand = jax.random.randint(k_goal, (_GOAL_CANDIDATES,), 0, n_goals)
        cand_dist = self.nav.distance(cand, cell)  # [K]
        far = cand_dist >= p.min_goal_dist
        pick = jnp.where(jnp.any(far), jnp.argmax(far), jnp.argmax(cand_dist))
        goal_id = cand[pick].astype(jnp.int32)
        dist = cand_dist[pick]
        jitter = jax.random.uniform(k_jit, (2,), minval=-p.goal_jitter, maxval=p.goal_jitter)
        goal = self.goal_blocks[goal_id].astype(jnp.float32) + 0.5 + jitter
        s = MazeState(
            pos=pos.astype(jnp.float32),
            facing=facing.astype(jnp.float32),
            goal=goal.astype(jnp.float32),
            goal_id=goal_id,
            t=jnp.int32(0),
            best_dist=dist.astype(jnp.float32),
            stall=jnp.int32(0),
        )
        zero = jnp.zeros((), jnp.float32)
        return State(
            pipeline_state=s,
            obs=self._obs(s),
            reward=zero,
            done=zero,
            metrics={},
            info=self._info(s, dist, zero),
        )

    def step(self, state: State, action: jax.Array) -> State:
        check_action_shape(action, ACTION_SIZE, "Maze")
        p = self.params
        s = state.pipeline_state
        action = jnp.asarray(action, jnp.float32)
        keys = (action[:4] > 0.5).astype(jnp.float32)
        turn = jnp.clip(jnp.nan_to_num(action[4]), -1.0, 1.0)
        facing = _wrap(s.facing + turn * p.turn_rate)
        fwd, side = keys[0] - keys[1], keys[2] - keys[3]
        norm = jnp.sqrt(fwd * fwd + side * side)
        scale = jnp.where(norm > 0, p.speed / jnp.maximum(norm, 1e-6), 0.0)
        c, sn = jnp.cos(facing), jnp.sin(facing)
        # strafe left is +90 degrees from the facing (counter-clockwise)
        delta = scale * jnp.stack([fwd * c - side * sn, fwd * sn + side * c])
        pos = move_disc(self.walls, s.pos, delta, p.radius, self.substeps)

        dist = self.path_dist(s.goal_id, pos)
        improved = dist < s.best_dist
        success = jnp.sum((pos - s.goal) ** 2) < p.success_radius**2
        t = s.t + 1
        done = success | (t >= p.max_steps)
        s = s.replace(
            pos=pos,
            facing=facing,
            t=t,
            best_dist=jnp.minimum(dist, s.best_dist),
            stall=jnp.where(improved, 0, s.stall + 1).astype(jnp.int32),
        )
        success = success.astype(jnp.float32)
        return state.replace(
            pipeline_state=s,
            obs=self._obs(s),
            reward=success,
            done=done.astype(jnp.float32),
            info=self._info(s, dist, success),
        )
