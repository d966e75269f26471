"""The floors against the batch: a bare env step and a bare SGD loop at several lane counts.

    python -m experiments.tools.floor_curves --env halfcheetah --preset paper \\
        --lanes 8,56,224,896 [--env-steps 200] [--sgd-steps 500] \\
        [--precision default,float32,bfloat16] [--out FILE.json]

A lane is one session (a grid point x seed, or a method x seed in the benchmark). For each
``--lanes`` value L, with the preset's sizes:
- env: ``--env-steps`` bare batched steps (``floors.bare_steps``: the env's solver options,
  zero actions) at the batch L lanes collect at (L x the wave's E episodes, or L x B envs),
  timed once compiled: milliseconds per sequential step and env steps per second;
- SGD, at each ``--precision`` (``jax.default_matmul_precision``; ``default`` is the backend's,
  TF32 on recent NVIDIA GPUs): ``--sgd-steps`` Adam steps of L x members policy MLPs at BC's
  batch (``floors.bare_fit``): milliseconds per step and TFLOP/s of the matmuls
  (``floors.sgd_step_flops``), and what they imply for a whole session's BC
  (``bc_updates_initial + K x bc_updates`` steps; the first fit is ``bc_updates`` when the
  preset sets none): seconds for L sessions and sessions per
  second, the BC floor of a grid chunk of L lanes.

The tool tells where a GPU stops getting wider for free (the lane count past which a
step's time grows with the batch), which sizes the grid's chunks and says what the grid
targets ask of the hardware. Nothing of the session runs: the figures are floors.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import jax
import numpy as np

from experiments.runner import cli, presets
from experiments.tools.floors import action_shape, bare_fit, bare_steps, sgd_step_flops

PRECISIONS = ("default", "float32", "tensorfloat32", "bfloat16")


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])  # no seeds: nothing is drawn
    ap.add_argument("--env", default="racecar")
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--method", default="rnd_dagger", help="whose sizes (members, BC) the lanes take")
    ap.add_argument("--lanes", default="8,56,224,896")
    ap.add_argument("--env-steps", type=int, default=200)
    ap.add_argument("--sgd-steps", type=int, default=500)
    ap.add_argument("--precision", default="default")
    ap.add_argument("--what", default="env,sgd", help="env, sgd or both (env,sgd)")
    ap.add_argument("--out", type=pathlib.Path, default=None, help="also write the rows as JSON")
    args = ap.parse_args(argv)
    cli.check_choice("--env", args.env, presets.ENVS + presets.TEST_ENVS)
    cli.check_choice("--preset", args.preset, presets.PRESETS)
    cli.check_choice("--method", args.method, tuple(m for m in presets.METHODS if m != "expert"))
    args.lanes = int_list("--lanes", args.lanes)
    cli.check_positive("--env-steps", args.env_steps)
    cli.check_positive("--sgd-steps", args.sgd_steps)
    args.precision = args.precision.split(",")
    for p in args.precision:
        cli.check_choice("--precision", p, PRECISIONS)
    args.what = args.what.split(",")
    for w in args.what:
        cli.check_choice("--what", w, ("env", "sgd"))
    return args


def int_list(flag: str, text: str) -> list:
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"{flag} {text!r}: allowed: comma-separated integers >= 1") from None
    if not values or min(values) < 1:
        raise ValueError(f"{flag} {text!r}: allowed: comma-separated integers >= 1")
    return values


def main(argv=None) -> int:
    return cli.main(parse_args, curves, argv)


def curves(args) -> int:
    from rnd_dagger_jax import networks
    cfg, hp, session = presets.method_session(args.env, [args.method], args.preset)
    ro = session.rollout
    per_lane = cfg.wave_width or cfg.n_envs
    out_size = cfg.action_space.out_size
    obs_dim = int(np.prod(ro.reset_batch(jax.random.key(0), 1).obs.shape[1:]))
    a_shape = action_shape(ro)
    policy = networks.policy_network(cfg.policy_hidden, out_size)
    lr = float(np.max(np.asarray(hp.bc_lr)))
    session_steps = (cfg.bc_updates_initial or cfg.bc_updates) + cfg.n_iterations * cfg.bc_updates
    flops = sgd_step_flops(obs_dim, cfg.policy_hidden, out_size, cfg.bc_batch_size) * cfg.n_members
    device = jax.devices()[0].device_kind
    print(f"jax {jax.__version__} on {device}; {args.env} preset {args.preset}, {args.method}'s sizes: "
          f"{per_lane} env(s) a lane collecting, BC {tuple(cfg.policy_hidden)} x {cfg.n_members} "
          f"member(s) at batch {cfg.bc_batch_size}, {session_steps} BC steps a session "
          f"({flops / 1e6:.1f} MFLOP a lane's step)")
    rows = []
    if "env" in args.what:
        print(f"\n| lanes | env batch | ms per step ({args.env_steps} steps) | env steps/s |")
        print("|---:|---:|---:|---:|")
        for lanes in args.lanes:
            s = bare_steps(ro, lanes * per_lane, args.env_steps, a_shape)
            row = {"what": "env", "lanes": lanes, "batch": lanes * per_lane, "steps": args.env_steps,
                   "seconds": s, "ms_per_step": 1e3 * s / args.env_steps,
                   "env_steps_per_s": lanes * per_lane * args.env_steps / s}
            rows.append(row)
            print(f"| {lanes} | {row['batch']} | {row['ms_per_step']:.3f} | {row['env_steps_per_s']:,.0f} |")
    if "sgd" in args.what:
        print(f"\n| lanes | precision | ms per step ({args.sgd_steps} steps) | TFLOP/s | "
              "a session's BC for all lanes (s) | sessions/s (BC floor) |")
        print("|---:|---|---:|---:|---:|---:|")
        for precision in args.precision:
            for lanes in args.lanes:
                s = bare_fit(policy, obs_dim, out_size, lanes * cfg.n_members, lr, args.sgd_steps,
                             cfg.bc_batch_size, None if precision == "default" else precision)
                per_step = s / args.sgd_steps
                row = {"what": "sgd", "lanes": lanes, "precision": precision, "steps": args.sgd_steps,
                       "seconds": s, "ms_per_step": 1e3 * per_step,
                       "tflops": lanes * flops / per_step / 1e12,
                       "session_bc_s": per_step * session_steps,
                       "sessions_per_s": lanes / (per_step * session_steps)}
                rows.append(row)
                print(f"| {lanes} | {precision} | {row['ms_per_step']:.3f} | {row['tflops']:.2f} | "
                      f"{row['session_bc_s']:.1f} | {row['sessions_per_s']:.3g} |")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"env": args.env, "preset": args.preset, "method": args.method,
                                        "device": device, "jax_version": jax.__version__,
                                        "session_bc_steps": session_steps,
                                        "flops_per_lane_step": flops, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
