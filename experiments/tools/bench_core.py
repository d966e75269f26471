"""Core benchmark on the PointReach test env.

1. One whole RND-DAgger session for 8 seeds in one ``jit(vmap(run))`` against the same 8
   seeds run one after another through the single-seed ``jit(run)`` in the same process
   (compilation excluded from both; first calls reported apart), for a small
   (64x64) and the paper-size (256x256) policy.
2. The gated collection rollout (policy, expert, RND measure, gate, history window, auto-reset,
   buffer writes) against a plain policy rollout of the same number of frames (policy and
   auto-reset only), with a 256x256 policy (``experiments.tools.bench_gated_rollout``).

    python -m experiments.tools.bench_core [--seeds 8] [--out results/bench_core.json]
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax

from envs.toy import PointReach, make_expert
from experiments.tools.bench_gated_rollout import best_time as timed, measure
from rnd_dagger_jax import spaces
from rnd_dagger_jax.config import HyperParams, SessionConfig
from rnd_dagger_jax.session import make_session, seed_keys


def bench_seeds(n_seeds: int, policy_hidden) -> dict:
    """Seeds vmapped (``run_seeds``: one compiled vmapped init and iteration) against the
    same seeds one after another through the single-seed compiled init and iteration."""
    env = PointReach("box")
    cfg = SessionConfig(method="rnd_dagger", action_space=spaces.Box(2), n_envs=16,
                        samples_per_iteration=400, n_iterations=4, initial_steps=20,
                        policy_hidden=policy_hidden, bc_updates=300, rnd_updates=300,
                        n_eval_episodes=64, eval_steps=40, history_length=2)
    hp = HyperParams.create(min_expert_time=5)
    session = make_session(env, make_expert(env), cfg, hp)
    keys = seed_keys(0, n_seeds)
    init1, iter1 = jax.jit(session.init), jax.jit(session.iterate)
    initv = jax.jit(jax.vmap(session.init, in_axes=(None, 0)))
    iterv = jax.jit(jax.vmap(session.iterate, in_axes=(None, 0)))

    def loop(init, it, key):
        s, m = init(hp, key)
        for _ in range(cfg.n_iterations):
            s, m = it(hp, s)
        return m

    t = time.perf_counter()
    jax.block_until_ready(loop(init1, iter1, keys[0]))
    compile_single = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(loop(initv, iterv, keys))
    compile_vmapped = time.perf_counter() - t
    one = timed(loop, init1, iter1, keys[0], repeats=2)
    seq = timed(lambda: [loop(init1, iter1, k) for k in keys], repeats=1)
    vm = timed(loop, initv, iterv, keys, repeats=2)
    return {"seeds": n_seeds, "policy_hidden": list(policy_hidden), "one_seed_s": one,
            "sequential_s": seq, "vmapped_s": vm, "vmapped_over_one_seed": vm / one,
            "sequential_over_vmapped": seq / vm,
            "first_call_single_s": compile_single, "first_call_vmapped_s": compile_vmapped}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--out", default=None, help="write the results as JSON here")
    args = p.parse_args()
    if args.seeds <= 0:
        p.error(f"--seeds = {args.seeds}: allowed values are ints >= 1")
    dev = jax.devices()[0]
    info = {"jax_version": jax.__version__, "device": f"{dev.platform}: {dev.device_kind}",
            "cpu_count": __import__("os").cpu_count(), "python": platform.python_version()}
    print(f"jax {info['jax_version']} on {info['device']} ({info['cpu_count']} CPU cores)")
    seeds = [bench_seeds(args.seeds, h) for h in ((64, 64), (256, 256))]
    for r in seeds:
        print(f"session, policy {r['policy_hidden']}, {args.seeds} seeds: one seed {r['one_seed_s']:.2f} s, "
              f"{args.seeds} sequential {r['sequential_s']:.2f} s, vmapped {r['vmapped_s']:.2f} s "
              f"-> vmapped / one seed = {r['vmapped_over_one_seed']:.2f}x, sequential / vmapped = "
              f"{r['sequential_over_vmapped']:.2f}x (first calls, compile included: single "
              f"{r['first_call_single_s']:.1f} s, vmapped {r['first_call_vmapped_s']:.1f} s)")
    rollouts = [measure("pointreach", b, 512, policy_hidden=(256, 256)) for b in (16, 256)]
    for r in rollouts:
        print(f"rollout B={r['n_envs']} x {r['frames']} frames: gated / plain policy time = "
              f"{r['gated_over_plain_time']:.2f}x ({r['gated_steps_per_s']:.3g} vs "
              f"{r['plain_steps_per_s']:.3g} env steps/s; raw env.step {r['raw_steps_per_s']:.3g})")
    result = {**info, "session": seeds, "rollout": rollouts}
    if args.out:
        import pathlib
        pathlib.Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.out).write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
