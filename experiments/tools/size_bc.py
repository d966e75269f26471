"""BC from an env's initial dataset (the quick preset's D0), for sizing the presets' policy.

    python -m experiments.tools.size_bc --env racecar --grid 128x128:2000:256:1e-3,256x256:4000:256:1e-3

Each grid point is ``WIDTHS:STEPS:BATCH:LR``. For each: one compiled ``jit(vmap(init))`` of a
BC session over ``--seeds`` seeds (D0, the first fit, evaluation), run twice (the second
time, with other seeds, is the one timed). Prints the success per seed, its mean and the
members' final BC loss.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from experiments.runner import presets
from rnd_dagger_jax import HyperParams, SessionConfig, make_session, seed_keys


def parse_point(text: str):
    try:
        widths, steps, batch, lr = text.split(":")
        return tuple(int(w) for w in widths.split("x")), int(steps), int(batch), float(lr)
    except ValueError:
        raise SystemExit(f"--grid: bad point {text!r}; allowed: WIDTHS:STEPS:BATCH:LR, e.g. 256x256:4000:256:1e-3")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="racecar", choices=presets.ENVS)
    ap.add_argument("--grid", default="128x128:2000:256:1e-3,256x256:2000:256:1e-3,256x256:4000:256:1e-3")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--seed", type=int, default=1000, help="first seed (default 1000: not the benchmark's)")
    ap.add_argument("--eval-episodes", type=int, default=64)
    args = ap.parse_args()
    env, expert = presets.ENV_SPECS[args.env].build()
    static, dynamic = presets.method_settings(args.env, "bc", "quick")
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}; env {args.env}")
    for hidden, steps, batch, lr in map(parse_point, args.grid.split(",")):
        cfg = SessionConfig(method="bc", **{**static, "policy_hidden": hidden, "bc_updates": steps,
                                            "bc_updates_initial": steps, "bc_from_scratch": True, "bc_batch_size": batch,
                                            "n_eval_episodes": args.eval_episodes, "ensemble_size": 1})
        hp = HyperParams.create(**{**dynamic, "bc_lr": lr})
        init = jax.jit(jax.vmap(make_session(env, expert, cfg, hp).init, in_axes=(None, 0)))
        jax.block_until_ready(init(hp, seed_keys(0, args.seeds, first=args.seed)))
        t = time.perf_counter()
        _, m = init(hp, seed_keys(1, args.seeds, first=args.seed))
        perf = np.asarray(jax.block_until_ready(m.task_performance))
        print(f"{'x'.join(map(str, hidden))} steps {steps} batch {batch} lr {lr:g}: success "
              f"{' / '.join(f'{p:.3f}' for p in perf)} (mean {perf.mean():.2f}), BC loss "
              f"{np.asarray(m.bc_loss).mean():.2f}, {time.perf_counter() - t:.1f} s", flush=True)


if __name__ == "__main__":
    main()
