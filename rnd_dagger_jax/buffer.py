"""The aggregated dataset D: preallocated rows and a valid count, so shapes never change.

Capacity is the initial dataset plus K x T. Rows enter through ``add``, which checks
finiteness: a row with a NaN or an infinity is rejected and counted, never trained on.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Buffer:
    obs: jax.Array  # [C, obs_dim]   raw observations
    action: jax.Array  # [C, action_dim] expert labels
    rnd_input: jax.Array  # [C, (H+1)*obs_dim] stacked history, [C, 0] when H == 0
    episode: jax.Array  # [C] int32 id of the episode the row comes from (hindsight goals)
    t: jax.Array  # [C] int32 frame of the row within its episode
    count: jax.Array  # [] int32, rows [0, count) are valid

    @property
    def capacity(self) -> int:
        return self.obs.shape[0]


def init(capacity: int, obs_dim: int, action_dim: int, rnd_dim: int) -> Buffer:
    return Buffer(
        obs=jnp.zeros((capacity, obs_dim), jnp.float32),
        action=jnp.zeros((capacity, action_dim), jnp.float32),
        rnd_input=jnp.zeros((capacity, rnd_dim), jnp.float32),
        episode=jnp.zeros((capacity,), jnp.int32),
        t=jnp.zeros((capacity,), jnp.int32),
        count=jnp.zeros((), jnp.int32),
    )


def finite_rows(*arrays: jax.Array) -> jax.Array:
    """``[M]`` True where every entry of the row, in every array ``[M, ...]``, is finite."""
    ok = jnp.ones(arrays[0].shape[:1], bool)
    for a in arrays:
        ok &= jnp.all(jnp.isfinite(a.reshape(a.shape[0], -1)), axis=1)
    return ok


def add(
    buf: Buffer,
    obs: jax.Array,
    action: jax.Array,
    rnd_input: jax.Array,
    mask: jax.Array,
    limit: jax.Array,
    episode: jax.Array | None = None,
    t: jax.Array | None = None,
) -> tuple[Buffer, jax.Array, jax.Array]:
    """Append the rows of ``[M, ...]`` where ``mask [M]``, in order, at most ``limit`` of them.

    Returns ``(buffer, n_added, n_rejected)`` where ``n_rejected`` counts masked rows that
    were not finite. Rows past the limit or the capacity are dropped (scatter mode "drop").
    """
    finite = finite_rows(obs, action, rnd_input)
    keep = mask & finite
    rank = jnp.cumsum(keep.astype(jnp.int32)) - 1
    accept = keep & (rank < limit) & (buf.count + rank < buf.capacity)
    idx = jnp.where(accept, buf.count + rank, buf.capacity)
    n_added = jnp.sum(accept.astype(jnp.int32))
    zeros = jnp.zeros(mask.shape, jnp.int32)
    buf = buf.replace(
        episode=buf.episode.at[idx].set(zeros if episode is None else episode, mode="drop"),
        t=buf.t.at[idx].set(zeros if t is None else t, mode="drop"),
        obs=buf.obs.at[idx].set(obs, mode="drop"),
        action=buf.action.at[idx].set(action, mode="drop"),
        rnd_input=buf.rnd_input.at[idx].set(rnd_input, mode="drop"),
        count=buf.count + n_added,
    )
    return buf, n_added, jnp.sum((mask & ~finite).astype(jnp.int32))


def valid(buf: Buffer) -> jax.Array:
    """``[C]`` bool, the rows in use."""
    return jnp.arange(buf.capacity) < buf.count


# The held-out slice of D (``thresholds``, ``threshold_rows = "heldout"``): blocks of
# HOLDOUT_BLOCK consecutive frames of an episode, one block in HOLDOUT_EVERY, staggered
# over episodes (10% of the rows). Blocks rather than single rows, so that a held-out
# frame's neighbours (and its historic window) are mostly held out too.
HOLDOUT_BLOCK = 20
HOLDOUT_EVERY = 10


def heldout(buf: Buffer) -> jax.Array:
    """``[C]`` bool: valid rows of the held-out slice. Every episode's frames
    ``t < HOLDOUT_BLOCK`` are held out for episode ids that are multiples of HOLDOUT_EVERY,
    so the slice is never empty once episode 0 has a row."""
    block = buf.t // HOLDOUT_BLOCK + buf.episode
    return valid(buf) & (block % HOLDOUT_EVERY == 0)


class Rows(NamedTuple):
    """The rows a fit samples from: ``order [C]`` puts them first, ``n`` of them."""

    order: jax.Array
    n: jax.Array


def training_rows(buf: Buffer, exclude: Optional[jax.Array] = None) -> Rows:
    """The valid rows not in ``exclude [C]`` (all valid rows when None)."""
    use = valid(buf) if exclude is None else valid(buf) & ~exclude
    order = jnp.argsort(~use, stable=True).astype(jnp.int32)
    return Rows(order, jnp.sum(use.astype(jnp.int32)))


def sample_indices(key: jax.Array, buf: Buffer, batch: int, rows: Optional[Rows] = None) -> jax.Array:
    """``[batch]`` uniform indices into the valid rows (into ``rows`` when given)."""
    if rows is None:
        return jax.random.randint(key, (batch,), 0, jnp.maximum(buf.count, 1))
    return rows.order[jax.random.randint(key, (batch,), 0, jnp.maximum(rows.n, 1))]


def episode_order(buf: Buffer):
    """For hindsight goals: ``(order, position, end)`` where ``order [C]`` sorts the valid rows
    by (episode, frame) (unused rows last), ``position [C]`` is each row's place in that order
    and ``end [C]`` the last place of the row's episode in it. A row's later frames of the
    same episode are the rows ``order[position[i] + 1 : end[position[i]] + 1]``."""
    big = jnp.iinfo(jnp.int32).max
    ep = jnp.where(valid(buf), buf.episode, big)
    order = jnp.lexsort((buf.t, ep))
    sorted_ep = ep[order]
    end = jnp.searchsorted(sorted_ep, sorted_ep, side="right") - 1
    position = jnp.zeros_like(order).at[order].set(jnp.arange(order.shape[0], dtype=order.dtype))
    return order, position, end
