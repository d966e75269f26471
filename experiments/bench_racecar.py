"""Env steps per second of RaceCar (no resets inside the timed scan).

    python -m experiments.bench_racecar [--batches 1,64,1024,16384] [--steps 200] [--repeats 3]
                                        [--oracle]

Each measurement jits ``lax.scan`` over ``--steps`` vmapped ``env.step`` calls with random key
presses (drawn inside the scan; the cars start from ``reset_perturbed``, spread over the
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
    expert = make_expert(env)

    def run(state, key):
        def body(carry, _):
            st, k = carry
            k, sub = jax.random.split(k)
            if oracle:
                action = jax.vmap(expert)(st, jax.random.split(sub, batch))
            else:
                press = jnp.asarray([0.7, 0.15, 0.3, 0.3])  # forward most of the time
                action = (jax.random.uniform(sub, (batch, 4)) < press).astype(jnp.float32)
            st = jax.vmap(env.step)(st, action)
            return (st, k), st.reward.sum()

        (state, key), r = jax.lax.scan(body, (state, key), None, length=steps)
        return state, r.sum()

    return jax.jit(run)


def measure(env: RaceCar, batch: int, steps: int, repeats: int, oracle: bool = False) -> float:
    keys = jax.random.split(jax.random.key(0), batch)
    state = jax.jit(jax.vmap(env.reset_perturbed))(keys)
    run = make_run(env, batch, steps, oracle)
    out = run(state, jax.random.key(1))
    jax.block_until_ready(out)
    best = float("inf")
    for i in range(repeats):
        t0 = time.perf_counter()
        out = run(out[0], jax.random.key(2 + i))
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
