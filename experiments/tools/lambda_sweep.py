"""RND-DAgger's threshold factor swept in one compiled program (a vmapped grid).

    python -m experiments.tools.lambda_sweep --env racecar --preset quick --factors 2,3,4,6 --seeds 16

lambda = factor x the mean RND error on D (the appendix's rule; Table 4 gives 2.0 on all
three envs). Every factor runs RND-DAgger with the preset's other settings, all factors
and seeds vmapped in one program (``SessionConfig(method="any")``). Prints, per factor, the
task performance, context switches and total expert time after the last round (mean ± std
over seeds).
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.runner import cli, presets
from rnd_dagger_jax import HyperParams, SessionConfig, make_session, seed_keys

def parse_args(argv):
    ap = cli.parser(__doc__, seeds=16, seed=1000)
    ap.add_argument("--factors", default="2,3,4,6")
    args = ap.parse_args(argv)
    cli.check_choice("--env", args.env, presets.ENVS + presets.TEST_ENVS)
    cli.check_choice("--preset", args.preset, presets.PRESETS)
    try:
        args.factors = [float(f) for f in args.factors.split(",")]
    except ValueError:
        args.factors = []
    if not args.factors or min(args.factors) <= 0:
        raise ValueError("--factors: allowed values are comma-separated numbers > 0")
    cli.check_positive("--seeds", args.seeds)
    cli.check_seed(args.seed)
    return args


def main(argv=None) -> int:
    return cli.main(parse_args, sweep, argv)


def sweep(args) -> int:
    static, dynamic = presets.env_settings(args.env, ["rnd_dagger"], args.preset)
    cfg = SessionConfig(method="any", **static)
    hps = [HyperParams.create(method="rnd_dagger", **{**dynamic["rnd_dagger"], "lambda_factor": f})
           for f in args.factors]
    hp = jax.tree.map(lambda *x: jnp.stack(x), *hps)
    env, expert = presets.ENV_SPECS[args.env].build()
    session = make_session(env, expert, cfg, hp)
    run = jax.jit(jax.vmap(jax.vmap(session.run, in_axes=(None, 0)), in_axes=(0, None)))
    t = time.perf_counter()
    _, m = run(hp, seed_keys(0, args.seeds, first=args.seed))
    m = jax.tree.map(np.asarray, jax.block_until_ready(m))  # [factors, seeds, rounds]
    secs = time.perf_counter() - t
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}; {args.env} preset {args.preset}, "
          f"RND-DAgger, {args.seeds} seeds from {args.seed}, {secs:.0f} s (compile included)")
    print("| lambda factor | task performance per round (mean) | last round | context switches | total expert time |")
    print("|---:|---|---:|---:|---:|")
    for j, f in enumerate(args.factors):
        perf = m.task_performance[j]
        sw, et = m.context_switches[j, :, -1], m.total_expert_time[j, :, -1]
        rounds = " ".join(f"{x:.2f}" for x in perf.mean(axis=0))
        print(f"| {f:g} | {rounds} | {perf[:, -1].mean():.3f} ± {perf[:, -1].std():.3f} | "
              f"{sw.mean():.0f} ± {sw.std():.0f} | {et.mean():.0f} ± {et.std():.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
