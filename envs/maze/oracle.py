"""The Maze's oracle expert: follow the shortest path like a NavMesh agent.

From the agent's navigation cell the oracle walks ``lookahead`` cells down the goal's
distance field (``NavTables.descend``) and takes that cell's centre as its waypoint (the
goal itself once the agent or the waypoint is in the goal block). It turns toward the
waypoint as fast as it may and presses the keys of the one of 8 directions (forward,
backward, strafes and their diagonals) nearest to the waypoint's bearing after the turn,
so it mostly walks forward and strafes only while it is still turning. It reads the
privileged state only, so its label is good from any free state, on or off the path.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from envs.protocol import State

# a key is pressed when the bearing is within 67.5 degrees of its direction: 8 sectors
_KEY_COS = math.cos(math.radians(67.5))


def oracle_action(env, s, lookahead: int) -> jax.Array:
    """Oracle action [5] for the Maze state ``s`` (a ``MazeState``)."""
    nav, p = env.nav, env.params
    way = nav.descend(s.goal_id, nav.cell_of(s.pos), lookahead)
    target = nav.cell_centre(way)
    goal_block = env.goal_blocks[s.goal_id]
    near = jnp.all(jnp.floor(s.pos).astype(jnp.int32) == goal_block) | jnp.all(
        jnp.floor(target).astype(jnp.int32) == goal_block
    )
    target = jnp.where(near, s.goal, target)
    vec = target - s.pos
    bearing = jnp.arctan2(vec[1], vec[0]) - s.facing
    bearing = (bearing + jnp.pi) % (2.0 * jnp.pi) - jnp.pi
    turn = jnp.clip(bearing / p.turn_rate, -1.0, 1.0)
    rest = bearing - turn * p.turn_rate  # bearing once this step's turn is done
    c, sn = jnp.cos(rest), jnp.sin(rest)
    keys = jnp.stack([c > _KEY_COS, c < -_KEY_COS, sn > _KEY_COS, sn < -_KEY_COS]).astype(jnp.float32)
    return jnp.concatenate([keys, turn[None]]).astype(jnp.float32)


def make_expert(env, lookahead: int = 3):
    """The oracle as ``expert(state, key) -> action [5]`` (deterministic; key unused)."""

    def expert(state: State, key: jax.Array) -> jax.Array:
        del key
        return oracle_action(env, state.pipeline_state, lookahead)

    return expert
