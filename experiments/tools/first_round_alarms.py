"""Is RND-DAgger's first-round alarm rate an artefact of the threshold? One check per reading.

    python -m experiments.tools.first_round_alarms --env halfcheetah --preset paper --seeds 2

For each ``--rows`` reading of the threshold rule (``heldout``: the mean RND error over D's
held-out slice, the default; ``train``: over the rows the predictor was fitted on, the
paper's letter), this fits the preset's first policy and RND predictor on D0 (``init``),
then reports, as the mean over seeds:

- ``lambda``: the threshold (Table 4's factor x the mean);
- ``expert alarm``: the fraction of frames of fresh expert-driven episodes (in distribution
  by construction: D0 is such frames) whose RND error exceeds lambda, over the preset's
  collection envs and ``--frames`` frames;
- ``round-1 alarm``: the alarm rate of the first collection round (RND-DAgger's gate, the
  learner driving), with its labels and frames.

A threshold that a fit on D0 has shrunk makes the expert's own fresh episodes alarm.
"""

from __future__ import annotations

import sys
import time

import jax
import numpy as np

from experiments.runner import cli, presets
from rnd_dagger_jax import HyperParams, SessionConfig, make_session, seed_keys
from rnd_dagger_jax.config import THRESHOLD_ROWS
from rnd_dagger_jax.session import learner_of


def parse_args(argv):
    ap = cli.parser(__doc__, seeds=2)
    ap.add_argument("--rows", default="heldout,train", help="threshold readings to compare")
    ap.add_argument("--frames", type=int, default=1000, help="expert-driven frames per env")
    args = ap.parse_args(argv)
    cli.check_choice("--env", args.env, presets.ENVS + presets.TEST_ENVS)
    cli.check_choice("--preset", args.preset, presets.PRESETS)
    args.rows = [r for r in args.rows.split(",") if r]
    for r in args.rows or [""]:
        cli.check_choice("--rows", r, THRESHOLD_ROWS)
    cli.check_positive("--seeds", args.seeds)
    cli.check_positive("--frames", args.frames)
    cli.check_seed(args.seed)
    return args


def main(argv=None) -> int:
    return cli.main(parse_args, check, argv)


def check(args) -> int:
    static, dynamic = presets.method_settings(args.env, "rnd_dagger", args.preset)
    env, expert = presets.ENV_SPECS[args.env].build()
    hp = HyperParams.create(**dynamic)
    keys = seed_keys(0, args.seeds, first=args.seed)
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}; {args.env} preset {args.preset}, "
          f"RND-DAgger, {args.seeds} seeds from {args.seed}")
    print("| threshold rows | lambda | expert alarm | round-1 alarm | round-1 labels / frames | seconds |")
    print("|---|---:|---:|---:|---:|---:|")
    for rows in args.rows:
        cfg = SessionConfig(method="rnd_dagger", **{**static, "n_iterations": 1, "threshold_rows": rows})
        session = make_session(env, expert, cfg, hp)
        ro = session.rollout
        chunks = max(1, args.frames // cfg.chunk_steps)

        def expert_frames(s):
            return ro.trace("expert", hp, learner_of(s), 1.0, s.carry, chunks).measures.rnd_error

        t = time.perf_counter()
        s, _ = jax.jit(jax.vmap(session.init, in_axes=(None, 0)))(hp, keys)
        err = np.asarray(jax.jit(jax.vmap(expert_frames))(s))  # [seeds, frames, B]
        lam = np.asarray(s.thresholds.lam)
        _, m = jax.jit(jax.vmap(session.iterate, in_axes=(None, 0)))(hp, s)
        m = jax.tree.map(np.asarray, m)
        secs = time.perf_counter() - t
        expert_alarm = float(np.mean(err > lam[:, None, None]))
        alarm = float(np.mean(m.alarm_frames / np.maximum(m.round_frames, 1)))
        print(f"| {rows} | {lam.mean():.3g} | {expert_alarm:.3f} | {alarm:.3f} | "
              f"{m.labels_added.mean():.0f} / {m.round_frames.mean():.0f} | {secs:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
