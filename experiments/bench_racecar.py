"""Env steps per second of RaceCar (random keys, no resets inside the timed scan).

    python -m experiments.bench_racecar [--batches 1,64,1024,16384] [--steps 200] [--repeats 3]

Each measurement jits ``lax.scan`` over ``--steps`` vmapped ``env.step`` calls with random key
presses (drawn inside the scan), compiles it once, then times ``--repeats`` runs and reports
the best. Prints one markdown table row per batch size with the jax version and device.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

from envs.racecar import RaceCar


def make_run(env: RaceCar, batch: int, steps: int):
    def run(state, key):
        def body(carry, _):
            st, k = carry
            k, sub = jax.random.split(k)
            action = (jax.random.uniform(sub, (batch, 4)) < jnp.asarray([0.7, 0.15, 0.3, 0.3])).astype(jnp.float32)
            st = jax.vmap(env.step)(st, action)
            return (st, k), st.reward.sum()

        (state, key), r = jax.lax.scan(body, (state, key), None, length=steps)
        return state, r.sum()

    return jax.jit(run)


def measure(env: RaceCar, batch: int, steps: int, repeats: int) -> float:
    keys = jax.random.split(jax.random.key(0), batch)
    state = jax.jit(jax.vmap(env.reset_perturbed))(keys)
    run = make_run(env, batch, steps)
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
    args = ap.parse_args()
    env = RaceCar()
    dev = jax.devices()[0]
    print(f"jax {jax.__version__}, device {dev.platform}: {dev.device_kind}")
    print("| batch | steps/s |")
    print("|---:|---:|")
    for b in [int(x) for x in args.batches.split(",")]:
        sps = measure(env, b, args.steps, args.repeats)
        print(f"| {b} | {sps:,.0f} |", flush=True)


if __name__ == "__main__":
    main()
