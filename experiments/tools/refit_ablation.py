"""Warm-started fits against refits from scratch, on one env's preset.

    python -m experiments.tools.refit_ablation --env racecar --preset quick --methods dagger,hg_dagger,rnd_dagger

The preset's own learner continues from the last fit each round (``bc_from_scratch=False``,
``bc_updates`` steps a round). The ablation refits the policy from a fresh init every round
for ``bc_updates_initial`` steps (the first fit's length), all else equal. Both run as one
compiled ``SessionConfig(method="any")`` program over methods and ``--seeds`` seeds; prints
the mean task performance per round for each method and learner.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import jax
import numpy as np

from experiments.runner import presets
from rnd_dagger_jax import make_session, seed_keys


def run(env_name, methods, preset, seeds, scratch: bool, first_seed: int = 0):
    cfg, hp, _ = presets.method_batch(env_name, methods, preset)
    if scratch:
        cfg = dataclasses.replace(cfg, bc_from_scratch=True, bc_updates=cfg.bc_updates_initial or cfg.bc_updates)
    env, expert = presets.ENV_SPECS[env_name].build()
    session = make_session(env, expert, cfg, hp)
    over_seeds = jax.vmap(session.run, in_axes=(None, 0))
    run_all = jax.jit(jax.vmap(over_seeds, in_axes=(0, None)))
    t = time.perf_counter()
    _, m = run_all(hp, seed_keys(0, seeds, first=first_seed))
    perf = np.asarray(jax.block_until_ready(m.task_performance))  # [methods, seeds, rounds]
    return perf, time.perf_counter() - t, cfg


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="racecar", choices=presets.ENVS)
    ap.add_argument("--preset", default="quick", choices=("quick", "paper"))
    ap.add_argument("--methods", default="dagger,hg_dagger,rnd_dagger")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    args = ap.parse_args(argv)
    methods = args.methods.split(",")
    if args.seeds < 1:
        raise SystemExit(f"--seeds: {args.seeds} not allowed; allowed: an int >= 1")
    bad = [m for m in methods if m not in presets.METHODS or m in ("expert", "ensemble_dagger")]
    if bad:
        raise SystemExit(f"--methods: {bad} not allowed; allowed: bc, dagger, lazy_dagger, hg_dagger, rnd_dagger")
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}; env {args.env}, preset {args.preset}, "
          f"{args.seeds} seeds")
    for scratch in (False, True):
        perf, secs, cfg = run(args.env, methods, args.preset, args.seeds, scratch, args.seed)
        learner = (f"refit from scratch, {cfg.bc_updates} steps a round" if scratch
                   else f"warm start, {cfg.bc_updates} steps a round")
        print(f"{learner} ({secs:.0f} s, compile included):")
        for j, m in enumerate(methods):
            rounds = " ".join(f"{x:.2f}" for x in perf[j].mean(axis=0))
            print(f"  {m:12s} mean success per round: {rounds}  (last: {perf[j, :, -1].mean():.3f} "
                  f"± {perf[j, :, -1].std():.3f})", flush=True)


if __name__ == "__main__":
    main()
