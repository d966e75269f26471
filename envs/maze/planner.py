"""The NavMesh-style oracle: shortest-path distance fields on a fine navigation grid.

The navigation grid splits every block into ``subdiv x subdiv`` cells; a cell is walkable
when its centre is at least the agent's radius from every wall. Moves go to the 8
neighbours (cost 1 or sqrt 2 cells), diagonals only when both orthogonal cells are
walkable, so that a path never cuts a wall corner. ``distance_field`` is the shortest-path
distance from every cell to a seed set, by wavefront relaxation in a ``lax.while_loop``
(Bellman-Ford on the grid: each sweep relaxes every cell from its 8 neighbours; it stops
when a sweep changes nothing, which is the exact shortest path).

The env keeps one field per goal block (``goal_fields``), computed once when the env is
built; the oracle then needs only a few table look-ups per step: it follows the steepest
descent of the goal's field for ``lookahead`` cells, turns toward that waypoint and presses
the movement keys that move toward it.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

# The 8 moves (di, dj) on the navigation grid and their lengths in cells.
MOVES = np.array([(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)], np.int32)
MOVE_COST = np.array([1.0, 1.0, 1.0, 1.0] + [math.sqrt(2.0)] * 4, np.float32)


def nav_free_mask(walls: np.ndarray, subdiv: int, radius: float) -> np.ndarray:
    """Walkable navigation cells: ``[W*subdiv, H*subdiv] bool``.

    A cell is walkable when its centre is at least ``radius`` from every wall block.
    """
    width, height = walls.shape
    n_x, n_y = width * subdiv, height * subdiv
    cx = (np.arange(n_x) + 0.5) / subdiv
    cy = (np.arange(n_y) + 0.5) / subdiv
    px, py = np.meshgrid(cx, cy, indexing="ij")  # [n_x, n_y]
    free = np.ones((n_x, n_y), bool)
    reach = int(math.ceil(radius)) + 1
    bx = np.floor(px).astype(int)
    by = np.floor(py).astype(int)
    for di in range(-reach, reach + 1):
        for dj in range(-reach, reach + 1):
            wi = np.clip(bx + di, 0, width - 1)
            wj = np.clip(by + dj, 0, height - 1)
            solid = walls[wi, wj]
            # distance from the cell centre to block [wi, wi+1] x [wj, wj+1]
            ddx = np.maximum(np.maximum(wi - px, px - (wi + 1)), 0.0)
            ddy = np.maximum(np.maximum(wj - py, py - (wj + 1)), 0.0)
            free &= ~(solid & (np.hypot(ddx, ddy) < radius))
    return free


def move_masks(free: np.ndarray) -> np.ndarray:
    """``allowed[k, i, j]``: the move ``MOVES[k]`` from cell (i, j) stays on walkable cells.

    free: [n_x, n_y] bool. Returns [8, n_x, n_y] bool. Diagonals need both orthogonal
    cells walkable (no corner cutting). Symmetric: a move is allowed iff its reverse is.
    """
    n_x, n_y = free.shape
    padded = np.pad(free, 1, constant_values=False)

    def at(di, dj):  # free[i + di, j + dj], False off the grid
        return padded[1 + di : 1 + di + n_x, 1 + dj : 1 + dj + n_y]

    allowed = np.zeros((len(MOVES), n_x, n_y), bool)
    for k, (di, dj) in enumerate(MOVES):
        ok = free & at(di, dj)
        if di != 0 and dj != 0:
            ok &= at(di, 0) & at(0, dj)
        allowed[k] = ok
    return allowed


def _shift(d: jax.Array, di: int, dj: int) -> jax.Array:
    """``out[i, j] = d[i + di, j + dj]``, +inf off the grid."""
    n_x, n_y = d.shape
    padded = jnp.pad(d, 1, constant_values=jnp.inf)
    return jax.lax.dynamic_slice(padded, (1 + di, 1 + dj), (n_x, n_y))


def distance_field(allowed: jax.Array, seed: jax.Array, max_sweeps: int | None = None) -> jax.Array:
    """Shortest-path distance (in cells) from every cell to the seeds, by wavefront relaxation.

    allowed: [8, n_x, n_y] bool from ``move_masks``; seed: [n_x, n_y] float32 start
    distances (+inf where not a seed). Returns [n_x, n_y] float32, +inf where unreachable.
    """
    n_x, n_y = seed.shape
    limit = n_x * n_y if max_sweeps is None else max_sweeps
    cost = jnp.asarray(MOVE_COST)
    moves = [tuple(int(v) for v in m) for m in MOVES]

    def sweep(d):
        cand = [jnp.where(allowed[k], _shift(d, di, dj) + cost[k], jnp.inf) for k, (di, dj) in enumerate(moves)]
        return jnp.minimum(d, jnp.min(jnp.stack(cand), axis=0))

    def cond(carry):
        _, changed, n = carry
        return changed & (n < limit)

    def body(carry):
        d, _, n = carry
        new = sweep(d)
        return new, jnp.any(new < d), n + 1

    d0 = seed.astype(jnp.float32)
    d, _, _ = jax.lax.while_loop(cond, body, (d0, jnp.bool_(True), jnp.int32(0)))
    return d


def block_seeds(walls: np.ndarray, subdiv: int, free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Seeds of the goal fields: one per free block, at its centre.

    Returns ``goal_blocks: [G, 2] int32`` (block indices, free blocks in x-major order) and
    ``seeds: [G, n_x, n_y] float32``: for the walkable cells inside the goal block, the
    distance in cells from their centre to the block centre; +inf elsewhere.
    """
    goal_blocks = np.argwhere(~walls).astype(np.int32)  # [G, 2]
    n_x, n_y = free.shape
    seeds = np.full((len(goal_blocks), n_x, n_y), np.inf, np.float32)
    offs = (np.arange(subdiv) + 0.5) - subdiv / 2.0  # cell centre - block centre, in cells
    ox, oy = np.meshgrid(offs, offs, indexing="ij")
    local = np.hypot(ox, oy).astype(np.float32)
    for g, (bi, bj) in enumerate(goal_blocks):
        sl = (g, slice(bi * subdiv, (bi + 1) * subdiv), slice(bj * subdiv, (bj + 1) * subdiv))
        seeds[sl] = np.where(free[sl[1], sl[2]], local, np.inf)
    return goal_blocks, seeds


@functools.lru_cache(maxsize=8)
def _goal_fields_cached(walls_bytes: bytes, shape: tuple[int, int], subdiv: int, radius: float):
    walls = np.frombuffer(walls_bytes, dtype=bool).reshape(shape)
    free = nav_free_mask(walls, subdiv, radius)
    allowed = move_masks(free)
    goal_blocks, seeds = block_seeds(walls, subdiv, free)
    fields = jax.jit(jax.vmap(distance_field, in_axes=(None, 0)))(jnp.asarray(allowed), jnp.asarray(seeds))
    fields = np.asarray(fields) / subdiv  # cells -> world units
    return free, allowed, goal_blocks, fields.astype(np.float32)


def goal_fields(walls: np.ndarray, subdiv: int, radius: float):
    """Navigation grid and the distance field of every goal block (cached per map).

    Returns ``free [n_x, n_y] bool``, ``allowed [8, n_x, n_y] bool``,
    ``goal_blocks [G, 2] int32`` and ``fields [G, n_x, n_y] float32`` (world units,
    +inf on unwalkable cells).
    """
    walls = np.ascontiguousarray(walls, dtype=bool)
    return _goal_fields_cached(walls.tobytes(), walls.shape, int(subdiv), float(radius))


def next_hops(fields: np.ndarray, allowed: np.ndarray, costs: np.ndarray) -> np.ndarray:
    """Steepest-descent successor of every cell, for every goal field.

    fields: [G, n_x, n_y] float32; allowed: [8, n_x, n_y] bool; costs: [8] move lengths in
    the fields' units. The successor of a cell is
    its allowed neighbour of least ``distance + move length`` (a next cell on a shortest
    path) when that neighbour is strictly closer to the goal, else the cell itself (goal
    block, unwalkable or unreachable cells). Returns flat cell indices [G, n_x * n_y] int32.
    """
    n_goals, n_x, n_y = fields.shape
    n_cells = n_x * n_y
    flat = fields.reshape(n_goals, n_cells)
    idx = np.arange(n_cells)
    best_val = np.full((n_goals, n_cells), np.inf, np.float32)
    best_nb = np.broadcast_to(idx, (n_goals, n_cells)).copy()
    for k, (di, dj) in enumerate(MOVES):
        nb = idx + di * n_y + dj
        ok = allowed[k].reshape(-1)
        d_nb = np.where(ok, flat[:, np.where(ok, nb, idx)], np.inf)  # [G, n_cells]
        val = d_nb + costs[k]
        take = (d_nb < flat) & (val < best_val)
        best_val = np.where(take, val, best_val)
        best_nb = np.where(take, nb, best_nb)
    return best_nb.astype(np.int32)


@struct.dataclass
class NavTables:
    """The oracle's look-up tables, as device arrays (static for the whole env).

    ``fields`` is flat, ``[G * n_x * n_y]``, so that one env's look-up is a single gather
    ``fields[goal * n_cells + cell]`` rather than a copy of its goal's whole field.
    """

    fields: jax.Array  # [G * n_cells] float32, world units, +inf on unwalkable cells
    next_hop: jax.Array  # [G * n_cells] int32, next cell on a shortest path (itself at the goal)
    allowed: jax.Array  # [n_cells, 8] bool, move k from cell c stays walkable
    offsets: jax.Array  # [8] int32, flat index offset of move k
    costs: jax.Array  # [8] float32, world length of move k
    n_y: int = struct.field(pytree_node=False)
    subdiv: int = struct.field(pytree_node=False)

    @property
    def n_cells(self) -> int:
        return self.allowed.shape[0]

    @classmethod
    def build(cls, walls: np.ndarray, subdiv: int, radius: float) -> "NavTables":
        free, allowed, _, fields = goal_fields(walls, subdiv, radius)
        n_x, n_y = free.shape
        offsets = MOVES[:, 0] * n_y + MOVES[:, 1]
        return cls(
            fields=jnp.asarray(fields.reshape(-1)),
            next_hop=jnp.asarray(next_hops(fields, allowed, MOVE_COST / subdiv).reshape(-1)),
            allowed=jnp.asarray(allowed.reshape(len(MOVES), -1).T),
            offsets=jnp.asarray(offsets, jnp.int32),
            costs=jnp.asarray(MOVE_COST / subdiv),
            n_y=int(n_y),
            subdiv=int(subdiv),
        )

    def cell_of(self, pos: jax.Array) -> jax.Array:
        """Flat navigation cell holding ``pos: [2]`` (world units) -> [] int32."""
        ij = jnp.floor(pos * self.subdiv).astype(jnp.int32)
        return ij[0] * self.n_y + ij[1]

    def cell_centre(self, cell: jax.Array) -> jax.Array:
        """World position [2] of the centre of flat cell ``cell: []``."""
        ij = jnp.stack([cell // self.n_y, cell % self.n_y]).astype(jnp.float32)
        return (ij + 0.5) / self.subdiv

    def distance(self, goal: jax.Array, cell: jax.Array) -> jax.Array:
        """Shortest-path distance (world units) from flat ``cell`` to goal block ``goal``."""
        return self.fields[goal * self.n_cells + cell]

    def descend(self, goal: jax.Array, cell: jax.Array, n_steps: int) -> jax.Array:
        """Follow the steepest descent of goal ``goal``'s field for ``n_steps`` moves.

        One gather per move in the precomputed next-hop table (``next_hops``). Returns the
        flat cell [] int32 reached.
        """
        base = goal * self.n_cells
        for _ in range(n_steps):
            cell = self.next_hop[base + cell].astype(jnp.int32)
        return cell
