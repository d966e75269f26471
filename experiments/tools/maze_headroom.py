"""Headroom of the Maze: how far a plain GCBC from oracle episodes falls short of the oracle.

A throwaway goal-conditioned BC (the library has its own): MLP 2 x 256 on normalised
observations (goal included), BCE on the 4 keys + MSE on the rotation, trained on
``--episodes`` oracle episodes, evaluated on ``--eval`` fresh episodes, deterministically
(key pressed when its probability > 0.5). ``--relabel P`` replaces the goal of a fraction P
of the training samples by a position reached later in the same episode (hindsight).

    python -m experiments.tools.maze_headroom [--layout 12x12|8x8] --episodes 20 50 --eval 256 --seeds 2
"""

from __future__ import annotations

import argparse
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs.maze import Maze, make_expert
from envs.maze.env import MazeParams
from envs.maze.layout import LAYOUTS


def rollout(env, policy, key, n_episodes):
    """Run ``n_episodes`` episodes to their end; returns obs/actions/valid [T, B, ...] and success [B]."""
    keys = jax.random.split(key, n_episodes)
    state = jax.vmap(env.reset)(keys)
    n_steps = env.params.max_steps

    def body(carry, _):
        s, finished = carry
        a = jax.vmap(policy)(s)
        nxt = jax.vmap(env.step)(s, a)
        out = (s.obs, a, ~finished, nxt.info["success"] > 0)
        finished = finished | (nxt.done > 0)
        # freeze finished episodes (no auto-reset here)
        nxt = jax.tree.map(lambda n, o: jnp.where(finished.reshape((-1,) + (1,) * (n.ndim - 1)), o, n), nxt, s)
        return (nxt, finished), out

    (_, _), (obs, act, valid, succ) = jax.lax.scan(body, (state, jnp.zeros(n_episodes, bool)), None, n_steps)
    success = jnp.any(succ & valid, axis=0)
    return obs, act, valid, success


class MLP(nn.Module):
    hidden: tuple = (256, 256)

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(5)(x)


def relabel(env, obs, valid, key, frac):
    """Hindsight: goal <- achieved position of a later step of the same episode. obs: [T, B, D]."""
    t_len, n_ep, _ = obs.shape
    length = valid.sum(0)  # [B]
    k1, k2 = jax.random.split(key)
    t = jnp.arange(t_len)[:, None]
    u = jax.random.uniform(k1, (t_len, n_ep))
    later = t + 1 + jnp.floor(u * jnp.maximum(length[None] - t - 1, 0)).astype(jnp.int32)
    later = jnp.minimum(later, length[None] - 1)
    achieved = obs[later, jnp.arange(n_ep)[None], env.achieved_slice]  # [T, B, 3]
    use = jax.random.uniform(k2, (t_len, n_ep)) < frac
    goal = jnp.where(use[..., None], achieved, obs[..., env.goal_slice])
    return obs.at[..., env.goal_slice].set(goal)


def train_gcbc(obs, act, key, n_updates=4000, hidden=(256, 256), batch=256, lr=1e-3):
    mean = obs.mean(0)
    std = jnp.maximum(obs.std(0), 1e-3)
    model = MLP(hidden)
    k_init, k_train = jax.random.split(key)
    params = model.init(k_init, obs[:1])
    opt = optax.adam(lr)
    opt_state = opt.init(params)

    def loss_fn(p, x, a):
        out = model.apply(p, (x - mean) / std)
        bce = optax.sigmoid_binary_cross_entropy(out[:, :4], a[:, :4]).mean()
        mse = ((jnp.tanh(out[:, 4]) - a[:, 4]) ** 2).mean()
        return bce + mse

    def update(carry, k):
        p, s = carry
        i = jax.random.randint(k, (batch,), 0, obs.shape[0])
        loss, g = jax.value_and_grad(loss_fn)(p, obs[i], act[i])
        upd, s = opt.update(g, s, p)
        return (optax.apply_updates(p, upd), s), loss

    (params, _), losses = jax.lax.scan(update, (params, opt_state), jax.random.split(k_train, n_updates))
    return (params, mean, std, hidden), losses


def make_policy(trained):
    params, mean, std, hidden = trained

    def policy(state):
        out = MLP(hidden).apply(params, (state.obs - mean) / std)
        keys = (out[:4] > 0.0).astype(jnp.float32)
        return jnp.concatenate([keys, jnp.tanh(out[4:5])])

    return policy


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, nargs="+", default=[20, 50])
    ap.add_argument("--eval", type=int, default=256)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--relabel", type=float, nargs="+", default=[0.0])
    ap.add_argument("--updates", type=int, default=4000)
    ap.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    ap.add_argument("--layout", default="12x12", choices=sorted(LAYOUTS))
    args = ap.parse_args()
    env = Maze(MazeParams(layout=LAYOUTS[args.layout]))
    expert = make_expert(env)
    oracle = lambda s: expert(s, jax.random.key(0))  # noqa: E731
    roll = jax.jit(rollout, static_argnums=(0, 1, 3))
    print(f"jax {jax.__version__}, {jax.devices()[0].platform}")
    _, _, valid, succ = roll(env, oracle, jax.random.key(123), args.eval)
    print(f"oracle: success {float(succ.mean()):.3f} on {args.eval} episodes, "
          f"mean length {float(valid.sum(0).mean()):.1f} steps")
    for n_ep in args.episodes:
        for frac in args.relabel:
            rates = []
            for seed in range(args.seeds):
                t0 = time.time()
                k_data, k_rel, k_train, k_eval = jax.random.split(jax.random.key(seed), 4)
                obs, act, valid, _ = roll(env, oracle, k_data, n_ep)
                if frac > 0:
                    obs = relabel(env, obs, valid, k_rel, frac)
                flat_valid = np.asarray(valid).reshape(-1)
                x = jnp.asarray(np.asarray(obs).reshape(-1, obs.shape[-1])[flat_valid])
                y = jnp.asarray(np.asarray(act).reshape(-1, act.shape[-1])[flat_valid])
                trained, losses = jax.jit(train_gcbc, static_argnums=(3, 4))(x, y, k_train, args.updates, tuple(args.hidden))
                policy = make_policy(trained)
                _, _, _, s = roll(env, policy, k_eval, args.eval)
                rates.append(float(s.mean()))
                print(f"  GCBC {n_ep} episodes ({len(x)} samples), relabel {frac}: seed {seed} "
                      f"success {rates[-1]:.3f} final loss {float(losses[-100:].mean()):.3f} ({time.time() - t0:.0f}s)")
            print(f"GCBC {n_ep} episodes relabel {frac}: success {np.mean(rates):.3f} +- {np.std(rates):.3f}")


if __name__ == "__main__":
    main()
