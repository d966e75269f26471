"""Raw speed of the MJX HalfCheetah: ``jit(vmap(env.step))`` env steps per second.

    python -m experiments.tools.bench_halfcheetah                       # CPU: batch 64
    python -m experiments.tools.bench_halfcheetah --batches 128 4096    # GPU
    python -m experiments.tools.bench_halfcheetah --batches 4096 --solvers 4,50 4,6 1,4
    python -m experiments.tools.bench_halfcheetah --nested 8x512        # seeds x envs, nested vmap vs flat
    python -m experiments.tools.bench_halfcheetah --stability 4,50 4,6 2,4 1,4

Each measurement is a jitted ``lax.scan`` of ``--steps`` env steps (an env step is 5
physics steps) with uniform random actions, timed after one warm-up call; the best of
``--repeats`` runs is reported. ``--nested SxB`` times the same total batch stepped as
``vmap(vmap(step))`` over ``[S, B]`` and as one flat ``vmap`` over ``S * B``.
``--stability`` rolls out 64 envs for 300 steps of random actions per solver option and
prints how high the torso goes and how far it spins (the model's own options, 4 / 50,
are the reference).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from envs.halfcheetah import SOLVER_OPTIONS, HalfCheetah


def _solver(text: str) -> tuple[int, int]:
    it, ls = text.split(",")
    return int(it), int(ls)


def make_run(env: HalfCheetah, shape: tuple[int, ...], steps: int):
    """``run(state, key) -> state`` stepping a batch of ``shape`` envs ``steps`` times."""
    step = env.step
    for _ in shape:
        step = jax.vmap(step)

    def run(state, key):
        def body(state, k):
            a = jax.random.uniform(k, shape + (env.action_size,), minval=-1.0, maxval=1.0)
            return step(state, a), None

        state, _ = jax.lax.scan(body, state, jax.random.split(key, steps))
        return state

    return jax.jit(run)


def reset_batch(env: HalfCheetah, shape: tuple[int, ...], key):
    n = int(np.prod(shape))
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(key, n))
    return jax.tree.map(lambda a: jnp.reshape(a, shape + a.shape[1:]), state)


def time_steps(env: HalfCheetah, shape: tuple[int, ...], steps: int, repeats: int) -> dict:
    state = reset_batch(env, shape, jax.random.key(0))
    run = make_run(env, shape, steps)
    t0 = time.perf_counter()
    out = run(state, jax.random.key(1))
    jax.block_until_ready(out)
    first = time.perf_counter() - t0
    best = np.inf
    for r in range(repeats):
        t0 = time.perf_counter()
        out = run(state, jax.random.key(2 + r))
        jax.block_until_ready(out)
        best = min(best, time.perf_counter() - t0)
    batch = int(np.prod(shape))
    finite = bool(np.all(np.isfinite(np.asarray(out.obs))))
    return {
        "shape": list(shape),
        "batch": batch,
        "solver": env.solver_options,
        "steps": steps,
        "compile_and_first_run_s": round(first, 2),
        "ms_per_env_step": round(1e3 * best / steps, 3),
        "env_steps_per_s": round(batch * steps / best),
        "finite": finite,
    }


def stability(solver: tuple[int, int], n: int = 64, steps: int = 300) -> dict:
    env = HalfCheetah(solver_iterations=solver[0], ls_iterations=solver[1])
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), n))
    actions = jax.random.uniform(jax.random.key(1), (steps, n, env.action_size), minval=-1.0, maxval=1.0)

    def body(s, a):
        s = jax.vmap(env.step)(s, a)
        return s, (s.info["pos"][:, 1], s.pipeline_state.q[:, 2])

    _, (z, pitch) = jax.jit(lambda s: jax.lax.scan(body, s, actions))(state)
    zmax = np.asarray(z).max(0)
    pmax = np.abs(np.asarray(pitch)).max(0)
    return {
        "solver": env.solver_options,
        "torso_z_max_quantiles_50_90_100": np.round(np.quantile(zmax, [0.5, 0.9, 1.0]), 2).tolist(),
        "abs_pitch_max_quantiles_50_90_100": np.round(np.quantile(pmax, [0.5, 0.9, 1.0]), 2).tolist(),
        "flipped_envs_frac": float(np.mean(pmax > np.pi / 2)),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="*", default=None)
    ap.add_argument("--solvers", type=_solver, nargs="*", default=None,
                    help="iterations,ls_iterations pairs (default: the env's own)")
    ap.add_argument("--nested", default=None, help="SxB: seeds x envs, nested vmap vs flat")
    ap.add_argument("--stability", type=_solver, nargs="*", default=None)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None, help="append the results to this file (JSON lines)")
    args = ap.parse_args(argv)

    backend = jax.default_backend()
    batches = args.batches if args.batches is not None else ([64] if backend == "cpu" else [128, 4096])
    solvers = args.solvers or [(SOLVER_OPTIONS["iterations"], SOLVER_OPTIONS["ls_iterations"])]
    header = {"device": str(jax.devices()[0].device_kind), "backend": backend, "jax": jax.__version__}
    print(json.dumps(header), flush=True)
    results = []

    def emit(r):
        r = {**header, **r}
        results.append(r)
        print(json.dumps(r), flush=True)
        if args.json:
            with open(args.json, "a") as f:
                f.write(json.dumps(r) + "\n")

    for it, ls in solvers:
        env = HalfCheetah(solver_iterations=it, ls_iterations=ls)
        for b in batches:
            emit({"kind": "raw_step", **time_steps(env, (b,), args.steps, args.repeats)})
    if args.nested:
        s, b = (int(v) for v in args.nested.lower().split("x"))
        env = HalfCheetah()
        emit({"kind": "nested_vmap", **time_steps(env, (s, b), args.steps, args.repeats)})
        emit({"kind": "flat_vmap", **time_steps(env, (s * b,), args.steps, args.repeats)})
    for solver in args.stability or []:
        emit({"kind": "stability", **stability(solver)})
    return results


if __name__ == "__main__":
    main()
