"""Maze throughput: env steps per second and the oracle's cost per step, per batch size.

Each measurement is one jitted ``lax.scan`` of ``--steps`` vmapped steps, timed after a
warm-up call, best of ``--repeats``:

* ``env``: ``Maze.step`` with fixed pseudo-random actions (a 64-entry table indexed by
  step and env, so that no action array of [T, B, 5] has to sit in memory);
* ``env+oracle``: the oracle computes every action from the state, then the env steps;
* ``oracle``: the oracle alone on a batch of states that it nudges every iteration (no
  env step), per batched step and per env;
* ``reset``: ``Maze.reset`` of the whole batch (a library that auto-resets with
  ``jnp.where`` pays it every step).

    python experiments/tools/bench_maze.py --batches 1 64 1024
    python experiments/tools/bench_maze.py --batches 1024 16384 131072 --json $OUT/maze.json   # GPU
"""

from __future__ import annotations

import argparse
import json
import os
import platform

import jax
import jax.numpy as jnp

from envs.maze import Maze, make_expert
from experiments.runner.timing import best_time


def bench(env, expert, batch, steps, repeats):
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), batch))
    table = jax.random.uniform(jax.random.key(1), (64, env.action_size), minval=-1.0, maxval=1.0)
    table = table.at[:, :4].set((table[:, :4] > 0.0).astype(jnp.float32))
    rows = jnp.arange(batch)

    @jax.jit
    def env_only(s):
        def body(s, t):
            a = table[(rows + t * 7) % 64]
            s = jax.vmap(env.step)(s, a)
            return s, None

        s, _ = jax.lax.scan(body, s, jnp.arange(steps))
        return s.obs.sum()

    @jax.jit
    def with_oracle(s):
        def body(s, t):
            a = jax.vmap(expert, in_axes=(0, None))(s, jax.random.key(0))
            s = jax.vmap(env.step)(s, a)
            return s, None

        s, _ = jax.lax.scan(body, s, jnp.arange(steps))
        return s.obs.sum()

    @jax.jit
    def oracle_only(s):
        # the oracle on a state that moves a little every iteration (so that nothing is
        # loop-invariant), without stepping the env
        def body(s, t):
            a = jax.vmap(expert, in_axes=(0, None))(s, jax.random.key(0))
            ps = s.pipeline_state
            ps = ps.replace(pos=ps.pos + 1e-4 * (a[:, :2] - 0.5), facing=ps.facing + 1e-3 * a[:, 4])
            return s.replace(pipeline_state=ps), None

        s, _ = jax.lax.scan(body, s, jnp.arange(steps))
        return s.pipeline_state.pos.sum()

    @jax.jit
    def resets(key):
        def body(acc, k):
            st = jax.vmap(env.reset)(jax.random.split(k, batch))
            return acc + st.obs.sum(), None

        acc, _ = jax.lax.scan(body, jnp.float32(0.0), jax.random.split(key, steps))
        return acc

    t_env = best_time(env_only, state, repeats=repeats)
    t_orc = best_time(with_oracle, state, repeats=repeats)
    t_rst = best_time(resets, jax.random.key(2), repeats=repeats)
    t_alone = best_time(oracle_only, state, repeats=repeats)
    oracle_step = t_alone / steps
    return {
        "batch": batch,
        "env_steps_per_s": batch * steps / t_env,
        "env_oracle_steps_per_s": batch * steps / t_orc,
        "oracle_us_per_batched_step": oracle_step * 1e6,
        "oracle_ns_per_env_step": oracle_step / batch * 1e9,
        "env_us_per_batched_step": t_env / steps * 1e6,
        "reset_us_per_batched_reset": t_rst / steps * 1e6,
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", type=str, default=None)
    args = ap.parse_args()
    env = Maze()
    expert = make_expert(env)
    dev = jax.devices()[0]
    machine = {
        "jax": jax.__version__,
        "device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}",
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "rays": env.params.n_rays,
        "steps": args.steps,
    }
    print(json.dumps(machine))
    results = []
    for batch in args.batches:
        r = bench(env, expert, batch, args.steps, args.repeats)
        results.append(r)
        print(json.dumps({k: round(v, 2) if isinstance(v, float) else v for k, v in r.items()}), flush=True)
    print()
    print(f"Maze, {env.params.n_rays} rays, {machine['device']}, jax {machine['jax']}, {machine['cpus']} CPUs")
    print("| batch | env steps/s | env+oracle steps/s | oracle us / batched step | oracle ns / env step | reset us / batch |")
    print("|---:|---:|---:|---:|---:|---:|")
    for r in results:
        print(
            f"| {r['batch']} | {r['env_steps_per_s']:,.0f} | {r['env_oracle_steps_per_s']:,.0f} | "
            f"{r['oracle_us_per_batched_step']:.1f} | {r['oracle_ns_per_env_step']:.1f} | "
            f"{r['reset_us_per_batched_reset']:.1f} |"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": machine, "results": results}, f, indent=1)


if __name__ == "__main__":
    main()
