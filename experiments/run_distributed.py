"""One RND-DAgger session, its seeds sharded over every device of one or several processes.

Single process (all local GPUs):   python -m experiments.run_distributed --env racecar
One process per host (or per GPU), the same command in each with its own --process-id:

    python -m experiments.run_distributed --coordinator HOST0:12345 --num-processes N \\
        --process-id I [--local-device-ids 0] --env racecar --seeds 256 --preset quick

Process 0 prints the final mean task performance, context switches and wall time
(experiments/DISTRIBUTED.md has the details and the CPU loopback test).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

from experiments.runner import presets

ENV_CHOICES = presets.ENVS + presets.TEST_ENVS


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--coordinator", default=None,
                   help="HOST:PORT of process 0 (leave out for a single process)")
    p.add_argument("--num-processes", type=int, default=1)
    p.add_argument("--process-id", type=int, default=0)
    p.add_argument("--local-device-ids", default=None,
                   help="comma-separated GPU ids this process uses (one process per GPU)")
    p.add_argument("--devices", type=int, default=None,
                   help="use the first N global devices (default: all)")
    p.add_argument("--env", default="racecar", choices=ENV_CHOICES)
    p.add_argument("--seeds", type=int, default=256)
    p.add_argument("--seed", type=int, default=0, help="base seed of seed_keys")
    p.add_argument("--preset", default="quick", choices=presets.PRESETS)
    p.add_argument("--json", type=pathlib.Path, default=None,
                   help="process 0 writes the final per-seed metrics here")
    args = p.parse_args(argv)
    if args.num_processes > 1 and args.coordinator is None:
        p.error("--num-processes > 1 needs --coordinator HOST:PORT")
    if args.seeds < 1:
        p.error(f"--seeds = {args.seeds} is invalid; allowed: >= 1")
    if args.preset not in presets.ENV_SPECS[args.env].presets:
        p.error(f"--preset {args.preset} is not defined for --env {args.env}; allowed: "
                + ", ".join(presets.ENV_SPECS[args.env].presets))
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    from rnd_dagger_jax import sharding

    if args.coordinator is not None:  # before anything else touches JAX
        ids = None if args.local_device_ids is None else [int(i) for i in args.local_device_ids.split(",")]
        sharding.initialize_distributed(args.coordinator, args.num_processes, args.process_id, ids)

    import jax
    import numpy as np

    from rnd_dagger_jax import HyperParams, SessionConfig, make_session, metrics_to_numpy, seed_keys

    main_process = sharding.is_main_process()
    say = (lambda *a: print(*a, flush=True)) if main_process else (lambda *a: None)
    static, dynamic = presets.method_settings(args.env, "rnd_dagger", args.preset)
    cfg = SessionConfig(method="rnd_dagger", **static)
    hp = HyperParams.create(**dynamic)
    env, expert = presets.ENV_SPECS[args.env].build()
    session = make_session(env, expert, cfg, hp)
    mesh = sharding.make_mesh(args.devices)
    shards = sharding.n_shards(mesh)
    say(f"{args.env} / {args.preset}: {args.seeds} seeds on {shards} devices "
        f"({jax.process_count()} processes, {jax.devices()[0].platform}); "
        f"padded to {-(-args.seeds // shards) * shards}")

    t0 = time.perf_counter()
    last = [t0]

    def progress(i, state, m):
        now = time.perf_counter()
        say(f"iteration {i}: {now - last[0]:.1f} s, task performance {np.mean(m.task_performance):.3f}, "
            f"context switches {np.mean(m.context_switches):.1f}")
        last[0] = now

    _, history = sharding.sharded_run_seeds(session, hp, seed_keys(args.seed, args.seeds), mesh,
                                            callback=progress, unpad_state=False)
    wall = time.perf_counter() - t0
    m = metrics_to_numpy(history)  # [K+1, seeds]
    perf, switches = m["task_performance"][-1], m["context_switches"][-1]
    say(f"final task performance {perf.mean():.4f} ± {perf.std():.4f} (mean ± std over seeds)")
    say(f"final context switches {switches.mean():.1f} ± {switches.std():.1f}")
    say(f"wall time {wall:.1f} s (compile included)")
    if main_process and args.json is not None:
        out = {"env": args.env, "preset": args.preset, "seeds": args.seeds, "devices": shards,
               "processes": jax.process_count(), "wall_time_s": wall,
               "metrics": {k: v.tolist() for k, v in m.items()}}
        args.json.write_text(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
