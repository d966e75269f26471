"""Env steps per second of RaceCar (no resets inside the timed scan).

    python -m experiments.tools.bench_racecar [--batches 1,64,1024,16384] [--steps 200] [--repeats 3]
                                        [--oracle]

Each measurement jits ``lax.scan`` over ``--steps`` vmapped ``env.step`` calls with random key
presses (drawn once beforehand; the cars start from ``reset_perturbed``, spread over the
track), compiles it once, then times ``--repeats`` runs and reports the best. With
``--oracle`` a second column times the env driven by the oracle (expert + step per frame).
Prints one markdown table row per batch size, after the jax version and device.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from envs.racecar import RaceCar, make_expert


def make_run(env: RaceCar, batch: int, steps: int, oracle: bool = False):
    """jit(run)(state, actions [steps, batch, 4]) -> (state, checksum)."""
    expert = make_expert(env)
    key = jax.random.key(0)  # the oracle ignores its key

    def run(state, actions):
        def body(st, action):
            if oracle:
                action = jax.vmap(expert, in_axes=(0, None))(st, key)
            st = jax.vmap(env.step)(st, action)
            return st, st.reward.sum()

        state, r = jax.lax.scan(body, state, actions)
        return state, r.sum()

    return jax.jit(run)


def measure(env: RaceCar, batch: int, steps: int, repeats: int, oracle: bool = False) -> float:
    keys = jax.random.split(jax.random.key(0), batch)
    state = jax.jit(jax.vmap(env.reset_perturbed))(keys)
    press = jnp.asarray([0.7, 0.15, 0.3, 0.3])  # forward most of the time, some steering
    # Keys drawn once, outside the timed runs, so that only the env (and oracle) are timed.
    actions = (jax.random.uniform(jax.random.key(1), (steps, batch, 4)) < press).astype(jnp.float32)
    run = make_run(env, batch, steps, oracle)
    out = run(state, actions)
    jax.block_until_ready(out)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = run(out[0], actions)
        jax.block_until_ready(out)
        best = min(best, time.perf_counter() - t0)
    return batch * steps / best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="1,64,1024,16384")
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--oracle", action="store_true", help="also time env + oracle")
    args = ap.parse_args()
    env = RaceCar()
    dev = jax.devices()[0]
    print(f"jax {jax.__version__}, device {dev.platform}: {dev.device_kind}, {args.steps} steps", flush=True)
    print("| batch | env steps/s (random keys) |" + (" env + oracle steps/s |" if args.oracle else ""))
    print("|---:|---:|" + ("---:|" if args.oracle else ""), flush=True)
    for b in [int(x) for x in args.batches.split(",")]:
        row = f"| {b} | {measure(env, b, args.steps, args.repeats):,.0f} |"
        if args.oracle:
            row += f" {measure(env, b, args.steps, args.repeats, oracle=True):,.0f} |"
        print(row, flush=True)


if __name__ == "__main__":
    main()
