"""Behavioural cloning: pure optax train steps for a policy or an ensemble of policies.

The policy takes normalised observations. An ensemble is a stack of ``N`` parameter sets
(leading axis) trained on independently drawn minibatches; a single policy is ``N = 1``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from rnd_dagger_jax import buffer as buffer_lib
from rnd_dagger_jax import normalize


@struct.dataclass
class TrainState:
    params: dict  # [N, ...] for an ensemble
    opt_state: optax.OptState


def optimizer(learning_rate) -> optax.GradientTransformation:
    """Adam with clipping; the learning rate lives in the optimizer state (vmappable)."""
    return optax.chain(
        optax.clip_by_global_norm(1.0),
        optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate),
    )


def init_members(net, key: jax.Array, obs_dim: int, n: int, learning_rate) -> TrainState:
    keys = jax.random.split(key, n)
    params = jax.vmap(lambda k: net.init(k, jnp.zeros((obs_dim,), jnp.float32)))(keys)
    opt_state = jax.vmap(lambda p: optimizer(learning_rate).init(p))(params)
    return TrainState(params, opt_state)


def loss_fn(net, space, params, obs_n: jax.Array, actions: jax.Array) -> jax.Array:
    """Mean BC loss of one policy on ``obs_n [M, d]``, ``actions [M, a]``."""
    return jnp.mean(space.loss(net.apply(params, obs_n), actions))


def train_step(net, space, params, opt_state, obs_n: jax.Array, actions: jax.Array):
    """One gradient step of one policy. Pure: ``(params, opt_state, batch) -> (..., loss)``."""
    loss, grads = jax.value_and_grad(lambda p: loss_fn(net, space, p, obs_n, actions))(params)
    updates, opt_state = optimizer(0.0).update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state, loss


def hindsight_goals(key, buf: buffer_lib.Buffer, idx: jax.Array, order, position, end,
                    goal_slice, achieved_slice, prob) -> jax.Array:
    """GCBC's hindsight relabelling (Ding et al. 2019): with probability ``prob`` the goal
    part of ``obs[idx]`` is replaced by the position reached at a uniformly drawn later frame
    of the same episode (or the same frame). Returns the observations ``[..., d]``."""
    k_pick, k_use = jax.random.split(key)
    p = position[idx]
    later = jax.random.randint(k_pick, idx.shape, p, end[p] + 1)
    achieved = buf.obs[order[later]][..., achieved_slice[0]:achieved_slice[1]]
    obs = buf.obs[idx]
    use = jax.random.bernoulli(k_use, prob, idx.shape)[..., None]
    goal = jnp.where(use, achieved, obs[..., goal_slice[0]:goal_slice[1]])
    return obs.at[..., goal_slice[0]:goal_slice[1]].set(goal)


def train(
    net, space, state: TrainState, buf: buffer_lib.Buffer, stats: normalize.ObsStats,
    key: jax.Array, n_updates: int, batch_size: int, relabel=None,
    rows: buffer_lib.Rows | None = None, key_members: int | None = None, first_member: int = 0,
) -> tuple[TrainState, jax.Array]:
    """``n_updates`` steps of every member on minibatches of the valid rows (of ``rows``,
    ``buffer.training_rows``, when given: the held-out slice stays out of the fit).

    ``relabel = (goal_slice, achieved_slice, prob)`` turns on hindsight goal relabelling
    (slices as ``(start, stop)`` pairs). Returns the new state and the members' loss ``[N]``
    averaged over the last 10% of steps.

    ``key_members``: the minibatch keys are drawn for that many members and N of them used,
    from ``first_member`` on (static), so members ``first_member .. first_member + N - 1`` of
    a larger ensemble train exactly as they would in it (their hindsight relabelling too: each
    member draws its own).
    """
    if first_member < 0:
        raise ValueError(f"first_member {first_member}: allowed: 0 or more")
    n = jax.tree.leaves(state.params)[0].shape[0]
    n_keys = max(first_member + n, key_members or 0)
    mine = lambda k: jax.random.split(k, n_keys)[first_member:first_member + n]
    if relabel is not None:
        order, position, end = buffer_lib.episode_order(buf)

    def update(carry, k):
        params, opt_state = carry
        k_idx, k_rel = jax.random.split(k)
        idx = jax.vmap(lambda kk: buffer_lib.sample_indices(kk, buf, batch_size, rows))(mine(k_idx))  # [N, batch]
        if relabel is None:
            obs = buf.obs[idx]
        else:
            obs = jax.vmap(lambda kk, i: hindsight_goals(kk, buf, i, order, position, end, *relabel))(
                mine(k_rel), idx)
        obs_n = normalize.normalize(stats, obs)
        params, opt_state, loss = jax.vmap(
            lambda p, o, x, a: train_step(net, space, p, o, x, a)
        )(params, opt_state, obs_n, buf.action[idx])
        return (params, opt_state), loss

    (params, opt_state), losses = jax.lax.scan(
        update, (state.params, state.opt_state), jax.random.split(key, n_updates)
    )
    tail = max(1, n_updates // 10)
    return TrainState(params, opt_state), jnp.mean(losses[-tail:], axis=0)


def member_means(net, space, params, obs_n: jax.Array) -> jax.Array:
    """Expected action of every member: ``obs_n [..., d] -> [N, ..., a]``."""
    return jax.vmap(lambda p: space.mean_action(net.apply(p, obs_n)))(params)


def act(net, space, params, obs_n: jax.Array) -> jax.Array:
    """Deterministic action of the (ensemble-mean) policy: ``[..., d] -> [..., a]``."""
    return space.act(jnp.mean(member_means(net, space, params, obs_n), axis=0))
