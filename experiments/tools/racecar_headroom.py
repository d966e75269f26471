"""Headroom of RaceCar: does behaviour cloning from a few oracle laps fall short of the oracle?

    python -m experiments.tools.racecar_headroom [--laps 5] [--episodes 256] [--seeds 3] [--steps 4000]
                                           [--picture results/racecar_headroom.png]

A throwaway BC (independent of the library on purpose): an MLP 2 x 256 (ReLU) with one
sigmoid per key trained with binary cross-entropy on normalised observations, on the
frames of ``--laps`` oracle laps from the start distribution; the policy presses a key when
its probability is > 0.5. Both the oracle and each BC policy are evaluated on
``--episodes`` episodes from ``env.reset``; prints success rates (and lap times).

``--picture``: a top-down picture of the first BC policy driving 16 cars for 1500 frames
with the oracle taking over whenever ``info["risk"] > 1`` (for at least 10 frames), as the
simulated human of HG-DAgger would: policy blue, expert red, dots at take-overs.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs.racecar import RaceCar, make_expert


def rollout(env, policy, key, n_episodes: int, perturbed: bool = False):
    """Run each of ``n_episodes`` cars to its first done. Returns (obs, actions, alive, success, length)."""
    keys = jax.random.split(key, n_episodes)
    reset = env.reset_perturbed if perturbed else env.reset
    state = jax.vmap(reset)(keys)

    def body(carry, _):
        st, alive = carry
        act = jax.vmap(policy)(st, keys)
        ns = jax.vmap(env.step)(st, act)
        keep = lambda n, o: jnp.where(alive.reshape((-1,) + (1,) * (n.ndim - 1)), n, o)  # noqa: E731
        ns = jax.tree.map(keep, ns, st)
        out = (st.obs, act, alive, ns.info["success"] * alive)
        return (ns, alive & (ns.done < 0.5)), out

    _, (obs, act, alive, succ) = jax.lax.scan(body, (state, jnp.ones(n_episodes, bool)), None,
                                              length=env.params.max_steps)
    return obs, act, alive, succ.sum(0), alive.sum(0)


def init_mlp(key, sizes):
    params = []
    for k, (m, n) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        params.append((jax.random.normal(k, (m, n)) * jnp.sqrt(2.0 / m), jnp.zeros(n)))
    return params


def mlp(params, x):
    for w, b in params[:-1]:
        x = jax.nn.relu(x @ w + b)
    w, b = params[-1]
    return x @ w + b


def train_bc(key, obs, act, steps: int, batch: int = 256, lr: float = 1e-3):
    mean, std = obs.mean(0), obs.std(0) + 1e-3
    params = init_mlp(key, [obs.shape[1], 256, 256, act.shape[1]])
    opt = optax.adam(lr)
    opt_state = opt.init(params)

    def loss_fn(p, x, y):
        return optax.sigmoid_binary_cross_entropy(mlp(p, (x - mean) / std), y).mean()

    @jax.jit
    def train(params, opt_state, key):
        def step(carry, k):
            p, s = carry
            i = jax.random.randint(k, (batch,), 0, obs.shape[0])
            loss, g = jax.value_and_grad(loss_fn)(p, obs[i], act[i])
            upd, s = opt.update(g, s, p)
            return (optax.apply_updates(p, upd), s), loss

        (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), jax.random.split(key, steps))
        return params, opt_state, losses

    params, _, losses = train(params, opt_state, jax.random.fold_in(key, 1))

    def policy(state, key):
        return (mlp(params, (state.obs - mean) / std) > 0.0).astype(jnp.float32)

    return policy, float(losses[-200:].mean())


def gated_session(env, policy, expert, key, n_cars: int = 16, frames: int = 1500, hold: int = 10):
    """Policy drives; the expert takes over for >= ``hold`` frames when risk > 1. Auto-resets."""
    keys = jax.random.split(key, n_cars)
    state = jax.vmap(env.reset)(keys)

    def body(carry, k):
        st, left = carry  # left: frames the expert still holds the wheel
        take = (st.info["risk"] > 1.0) | (left > 0)
        act = jnp.where(take[:, None], jax.vmap(expert)(st, keys), jax.vmap(policy)(st, keys))
        ns = jax.vmap(env.step)(st, act)
        left = jnp.where(take, jnp.maximum(left - 1, 0), 0)
        left = jnp.where((st.info["risk"] > 1.0) & (left == 0), hold - 1, left)
        fresh = jax.vmap(env.reset)(jax.random.split(k, n_cars))
        done = ns.done > 0.5
        out = (ns.info["pos"], take, done)
        ns = jax.tree.map(lambda a, b: jnp.where(done.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), fresh, ns)
        return (ns, jnp.where(done, 0, left)), out

    _, (pos, take, done) = jax.lax.scan(body, (state, jnp.zeros(n_cars, jnp.int32)), jax.random.split(key, frames))
    return pos, take, done


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=256)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--picture", default=None, help="PNG path of a gated session picture")
    args = ap.parse_args()
    env = RaceCar()
    expert = make_expert(env)
    print(f"jax {jax.__version__}, {jax.devices()[0].device_kind}")
    t0 = time.time()
    run = jax.jit(lambda pol, k, n, pert=False: rollout(env, pol, k, n, pert), static_argnums=(0, 2, 3))
    _, _, _, succ, length = run(expert, jax.random.key(123), args.episodes)
    succ, length = np.asarray(succ), np.asarray(length)
    print(f"oracle: success {succ.mean():.3f} on {args.episodes} episodes, lap {length[succ > 0].mean() / 10:.1f} s")
    _, _, _, succ_p, _ = run(expert, jax.random.key(124), args.episodes, True)
    print(f"oracle from perturbed states: success {np.asarray(succ_p).mean():.3f}")
    results = []
    for seed in range(args.seeds):
        obs, act, alive, s, _ = run(expert, jax.random.key(1000 + seed), args.laps)
        alive = np.asarray(alive)
        obs_d, act_d = np.asarray(obs)[alive], np.asarray(act)[alive]
        policy, loss = train_bc(jax.random.key(seed), jnp.asarray(obs_d), jnp.asarray(act_d), args.steps)
        _, _, _, succ_bc, len_bc = run(policy, jax.random.key(2000 + seed), args.episodes)
        succ_bc, len_bc = np.asarray(succ_bc), np.asarray(len_bc)
        lap = len_bc[succ_bc > 0].mean() / 10 if succ_bc.any() else float("nan")
        results.append(succ_bc.mean())
        if seed == 0 and args.picture:
            from envs.racecar import render_session

            out = jax.jit(lambda k: gated_session(env, policy, expert, k))(jax.random.key(7))
            pos, take, done = (np.asarray(x) for x in out)
            render_session(pos, take, done, args.picture, env=env,
                           title=f"BC ({args.laps} oracle laps) with the oracle taking over at risk > 1")
            print(f"picture: {args.picture} (expert share {take.mean():.3f})")
        print(f"seed {seed}: {len(obs_d)} frames from {int(np.asarray(s).sum())}/{args.laps} laps, "
              f"BC loss {loss:.3f}, BC success {succ_bc.mean():.3f}, lap {lap:.1f} s", flush=True)
    print(f"BC success mean {np.mean(results):.3f} (seeds {', '.join(f'{r:.3f}' for r in results)}); "
          f"{time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
