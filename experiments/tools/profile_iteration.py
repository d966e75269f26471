"""Where one benchmark round's time goes: collection, learning, evaluation.

    python -m experiments.tools.profile_iteration --env racecar --preset quick

Builds the benchmark's program for ``--methods`` (one ``method="any"`` session over methods
and ``--seeds`` seeds, as ``experiments.benchmark`` does), runs ``init``, then times, each
compiled on its own and run twice (the second run is the figure):
- ``iterate``: one whole round (collect T samples, refit BC and RND, thresholds, evaluate);
- ``collect``: the round's collection alone (each lane's quota as ``iterate`` sets it);
- ``evaluate``: the evaluation of the current learners alone.
Learning (BC, RND, thresholds) is what is left: ``iterate - collect - evaluate``.
"""

from __future__ import annotations

import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.runner import cli, presets
from rnd_dagger_jax import gates, seed_keys
from rnd_dagger_jax.config import ANY
from rnd_dagger_jax.session import learner_of

SINGLE = ("bc", "dagger", "lazy_dagger", "hg_dagger", "rnd_dagger")


def parse_args(argv):
    ap = cli.parser(__doc__, seeds=8)
    ap.add_argument("--methods", default=",".join(SINGLE))
    args = ap.parse_args(argv)
    cli.check_choice("--env", args.env, presets.ENVS + presets.TEST_ENVS)
    cli.check_choice("--preset", args.preset, presets.PRESETS)
    args.methods = args.methods.split(",")
    groups = presets.method_groups(args.methods)
    bad = [m for m in args.methods if m not in presets.METHODS or m == "expert"]
    if bad or len(groups) != 1:
        raise ValueError(f"--methods: {', '.join(bad) or ','.join(args.methods)} not allowed; allowed: "
                         f"any of {', '.join(SINGLE)}, or ensemble_dagger alone (one compiled program)")
    cli.check_positive("--seeds", args.seeds)
    cli.check_seed(args.seed)
    return args


def timed(f, *a):
    """``(output, first call s, second call s)``; the first call includes compilation."""
    t = time.perf_counter()
    jax.block_until_ready(f(*a))
    first = time.perf_counter() - t
    t = time.perf_counter()
    out = jax.block_until_ready(f(*a))
    return out, first, time.perf_counter() - t


def main(argv=None) -> int:
    return cli.main(parse_args, profile, argv)


def profile(args) -> int:
    cfg, hp, session = presets.method_session(args.env, args.methods, args.preset)
    ro = session.rollout

    def collect(hp_m, s):  # the collection of ``iterate``, alone
        beta = hp_m.beta0 ** s.iteration.astype(jnp.float32)
        quota = jnp.where(gates.prop(ANY, "collects", hp_m), cfg.samples_per_iteration, 0).astype(jnp.int32)
        return ro.collect(ANY, hp_m, learner_of(s), beta, s.carry, s.buffer, s.counters, quota, cfg.step_cap)[3].steps

    def evaluate(hp_m, s):
        return ro.evaluate(ro.policy_act_fn(learner_of(s), ANY, hp_m), s.key)

    both = lambda f: jax.jit(jax.vmap(jax.vmap(f, in_axes=(None, 0)), in_axes=(0, 0)))
    init = jax.jit(jax.vmap(jax.vmap(session.init, in_axes=(None, 0)), in_axes=(0, None)))
    (state, _), init_first, init_s = timed(init, hp, seed_keys(0, args.seeds, first=args.seed))
    rows = {"init (D0, first fit, evaluation)": (init_first, init_s)}
    _, *rows["iterate (one round)"] = timed(both(session.iterate), hp, state)
    steps, *rows["collect"] = timed(both(collect), hp, state)
    _, *rows["evaluate"] = timed(both(evaluate), hp, state)
    learn = rows["iterate (one round)"][1] - rows["collect"][1] - rows["evaluate"][1]

    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}; {args.env} preset {args.preset}, "
          f"methods {','.join(args.methods)}, {args.seeds} seeds; collection frames per lane "
          f"(method x seed, max): {int(np.max(steps))}")
    print("| phase | first call, compile included (s) | run (s) | share of the round |")
    print("|---|---:|---:|---:|")
    it = rows["iterate (one round)"][1]
    for name, (first, run) in rows.items():
        share = f"{run / it:.0%}" if name in ("collect", "evaluate", "iterate (one round)") else ""
        print(f"| {name} | {first:.1f} | {run:.2f} | {share} |")
    print(f"| learning (iterate - collect - evaluate) | | {learn:.2f} | {learn / it:.0%} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
