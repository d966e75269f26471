"""Does RND-DAgger's alarm fire where the learner fails? A check of the OOD measure.

    python -m experiments.tools.gate_diagnostic --env racecar --preset quick --seeds 8

RND-DAgger asks for the expert only where the RND error on the history window exceeds
lambda. Its dataset can fix only the failures that such an alarm precedes. This runs the
preset's session for ``--methods`` (one compiled ``method="any"`` program, the seeds
vmapped), then lets each learner (after round 0 and after the last round) drive alone
(no expert) on the preset's collection envs for ``--frames`` frames, with every measure
computed on every frame, and reports per learner, as the mean over seeds:

- ``alarm``: the fraction of frames with RND error > lambda (the learner's own lambda);
- ``fail``: failed episodes per 1,000 frames (an episode that ended without success);
- ``fail recall``: the fraction of failed episodes with an alarm among their last
  ``--before`` frames (what RND-DAgger could have handed to the expert);
- ``onset recall``: the fraction of risk onsets (a frame with risk > 1 after one at or
  under 1, in the same episode) with an alarm among the ``--before`` frames up to it: an
  early warning, before the simulated human of HG-DAgger would react;
- ``risk recall``: P(alarm | risk > 1), the frames that human would take over;
  ``calm alarm``: P(alarm | risk <= 1); ``precision``: P(risk > 1 | alarm);
- ``AUC``: how well the RND error ranks risky frames above calm ones (0.5: not at all);

and against oracle disagreement (the learner's deterministic action differs from the
oracle's on the frame: a key pressed differently, or a continuous part off by more than
``--box-tol``), what RND-DAgger's labels are for:

- ``disagree``: the fraction of frames where they disagree; ``dis. recall``:
  P(alarm | disagree); ``dis. precision``: P(disagree | alarm);
- ``dis. AUC``: how well the RND error ranks disagreeing frames above agreeing ones;
- ``disc. rho``: Spearman rank correlation of the RND error with the discrepancy
  ``||a_oracle - pi(s)||^2`` (threshold-free).

The RND input is the preset's unless ``--rnd-floor``, ``--rnd-floor-ratio``, ``--rnd-groups``
or ``--rnd-goal-relative`` set it (``SessionConfig.rnd_*``), e.g. Maze's position, goal,
rays pooled into 8 and the goal-relative position:

    python -m experiments.tools.gate_diagnostic --env maze --methods rnd_dagger \
        --rnd-groups 0:2,3:5,6:137/8 --rnd-goal-relative on
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.runner import cli, presets
from rnd_dagger_jax import bc, make_session, normalize, seed_keys, spaces
from rnd_dagger_jax.config import ANY, METHODS
from rnd_dagger_jax.session import learner_of

ENVS = ("racecar", "maze")  # the envs with a risk signal (HG-DAgger's simulated human)
LEARNING = ("dagger", "lazy_dagger", "hg_dagger", "rnd_dagger")


def parse_args(argv):
    ap = cli.parser(__doc__, seeds=8)
    ap.add_argument("--methods", default="rnd_dagger,hg_dagger,dagger")
    ap.add_argument("--frames", type=int, default=2000, help="frames each learner drives alone")
    ap.add_argument("--before", type=int, default=40, help="frames before a failure that count")
    ap.add_argument("--out", type=pathlib.Path, default=None, help="write the numbers as JSON here")
    ap.add_argument("--box-tol", type=float, default=0.25,
                    help="a continuous action part disagrees when off by more than this")
    ap.add_argument("--rnd-floor", default=None, help="SessionConfig.rnd_std_floor: absolute or relative")
    ap.add_argument("--rnd-floor-ratio", type=float, default=None, help="SessionConfig.rnd_std_floor_ratio")
    ap.add_argument("--rnd-groups", default=None,
                    help="SessionConfig.rnd_groups as start:stop[/bins],... ('none': the whole frame)")
    ap.add_argument("--rnd-goal-relative", default=None, help="SessionConfig.rnd_goal_relative: on or off")
    args = ap.parse_args(argv)
    cli.check_choice("--env", args.env, ENVS)
    cli.check_choice("--preset", args.preset, ("tiny", "quick", "paper"))
    args.methods = args.methods.split(",")
    bad = [m for m in args.methods if m not in LEARNING]
    if bad or not args.methods:
        raise ValueError(f"--methods: {', '.join(bad) or 'none given'} not allowed; allowed: {', '.join(LEARNING)}")
    for name in ("seeds", "frames", "before"):
        cli.check_positive(f"--{name}", getattr(args, name))
    args.rnd = rnd_overrides(args)
    return args


def parse_groups(text: str):
    """``"0:2,3:5,6:137/8"`` -> ``((0, 2, 0), (3, 5, 0), (6, 137, 8))``; ``"none"`` -> None."""
    if text == "none":
        return None
    groups = []
    for item in text.split(","):
        try:
            span, _, bins = item.partition("/")
            start, stop = span.split(":")
            groups.append((int(start), int(stop), int(bins or 0)))
        except ValueError:
            raise ValueError(f"--rnd-groups: {item!r} not allowed; allowed: start:stop or "
                             "start:stop/bins, comma-separated, or none") from None
    return tuple(groups)


def rnd_overrides(args) -> dict:
    """The ``SessionConfig.rnd_*`` fields the flags set (checked by ``make_session``)."""
    out = {}
    if args.rnd_floor is not None:
        out["rnd_std_floor"] = args.rnd_floor
    if args.rnd_floor_ratio is not None:
        out["rnd_std_floor_ratio"] = args.rnd_floor_ratio
    if args.rnd_groups is not None:
        out["rnd_groups"] = parse_groups(args.rnd_groups)
    if args.rnd_goal_relative is not None:
        cli.check_choice("--rnd-goal-relative", args.rnd_goal_relative, ("on", "off"))
        out["rnd_goal_relative"] = args.rnd_goal_relative == "on"
    return out


def disagree(space, a_pi, a_exp, box_tol: float):
    """``[..., a] -> [...]`` bool: the two deterministic actions differ (a key, or a
    continuous part by more than ``box_tol``)."""
    parts = space.parts if isinstance(space, spaces.Composite) else (space,)
    out, i = False, 0
    for p in parts:
        d = jnp.abs(a_pi[..., i:i + p.size] - a_exp[..., i:i + p.size])
        out = out | jnp.any(d > (0.5 if isinstance(p, spaces.Keys) else box_tol), axis=-1)
        i += p.size
    return out


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Rank correlation (ties share their mean rank)."""
    ra, rb = ranks(a), ranks(b)
    if ra.std() == 0 or rb.std() == 0:
        return float("nan")
    return float(np.corrcoef(ra, rb)[0, 1])


def ranks(x: np.ndarray) -> np.ndarray:
    _, inverse, counts = np.unique(x, return_inverse=True, return_counts=True)
    last = np.cumsum(counts)
    return ((last - counts + 1 + last) / 2.0)[inverse]


def episode_stats(frames: dict, before: int) -> dict:
    """Numbers of one learner on one seed from its frames (``[T, B]`` arrays): ``alarm``,
    ``done``, ``success``, ``risk``, ``error`` (RND error / lambda)."""
    alarm, done, success = frames["alarm"], frames["done"], frames["success"]
    risky = frames["risk"] > 1.0
    n_frames = alarm.size
    failed_ends, caught, onsets, warned = 0, 0, 0, 0
    for b in range(alarm.shape[1]):
        start = 0
        for t in np.flatnonzero(done[:, b]):
            if not success[t, b]:
                failed_ends += 1
                caught += bool(alarm[max(start, t - before + 1): t + 1, b].any())
            start = t + 1
        # a risk onset: a risky frame after a calm one of the same episode
        new_episode = np.r_[True, done[:-1, b]]
        for t in np.flatnonzero(risky[:, b] & ~new_episode & ~np.r_[False, risky[:-1, b]]):
            first = t
            while first > 0 and not new_episode[first] and t - first < before - 1:
                first -= 1
            onsets += 1
            warned += bool(alarm[first: t + 1, b].any())
    return {
        "alarm": float(alarm.mean()),
        "fail_per_1000": 1000.0 * failed_ends / n_frames,
        "failed_episodes": failed_ends,
        "fail_recall": caught / failed_ends if failed_ends else float("nan"),
        "risk_onsets": onsets,
        "onset_recall": warned / onsets if onsets else float("nan"),
        "risk_recall": float(alarm[risky].mean()) if risky.any() else float("nan"),
        "alarm_precision": float(risky[alarm].mean()) if alarm.any() else float("nan"),
        "calm_alarm": float(alarm[~risky].mean()) if (~risky).any() else float("nan"),
        "risky_frames": float(risky.mean()),
        "auc": auc(frames["error"][risky], frames["error"][~risky]),
        **(disagreement_stats(frames) if "disagree" in frames else {}),
    }


def disagreement_stats(frames: dict) -> dict:
    """Alarm selectivity against oracle disagreement (``disagree``, ``discrepancy`` ``[T, B]``)."""
    alarm, dis, err = frames["alarm"], frames["disagree"], frames["error"]
    return {
        "disagree": float(dis.mean()),
        "disagree_recall": float(alarm[dis].mean()) if dis.any() else float("nan"),
        "disagree_precision": float(dis[alarm].mean()) if alarm.any() else float("nan"),
        "disagree_auc": auc(err[dis], err[~dis]),
        "discrepancy_rho": spearman(err.ravel(), frames["discrepancy"].ravel()),
    }


def auc(pos: np.ndarray, neg: np.ndarray) -> float:
    """P(a positive scores above a negative), ties counted half (Mann-Whitney)."""
    if pos.size == 0 or neg.size == 0:
        return float("nan")
    scores = np.concatenate([pos, neg])
    r = ranks(scores)  # tied scores share their mean rank
    return float((r[:pos.size].sum() - pos.size * (pos.size + 1) / 2) / (pos.size * neg.size))


def main(argv=None) -> int:
    return cli.main(parse_args, diagnose, argv)


def diagnose(args) -> int:
    cfg, hp, _ = presets.method_batch(args.env, args.methods, args.preset)
    cfg = dataclasses.replace(cfg, **args.rnd)
    env, expert = presets.ENV_SPECS[args.env].build()
    session = make_session(env, expert, cfg, hp)
    ro = session.rollout
    n_chunks = -(-args.frames // cfg.chunk_steps)
    bc_index = METHODS.index("bc")

    def alone(hp_m, s):
        """The learner of state ``s`` drives alone; every measure on every frame."""
        f = ro.trace(ANY, hp_m.replace(method=jnp.int32(bc_index)), learner_of(s), 1.0, s.carry, n_chunks)
        means = bc.member_means(ro.policy_net, ro.space, s.policy.params, normalize.normalize(s.stats, f.obs))
        a_pi = ro.space.act(ro.policy_mean(means, ANY, hp_m))  # what the learner did
        return {"alarm": f.measures.rnd_error > s.thresholds.lam, "done": f.done, "success": f.success,
                "risk": f.measures.risk, "error": f.measures.rnd_error / s.thresholds.lam,
                "disagree": disagree(ro.space, a_pi, f.action, args.box_tol),
                "discrepancy": f.measures.discrepancy}

    over_seeds = lambda f: jax.vmap(f, in_axes=(None, 0))  # then over methods: [methods, seeds, ...]
    init = jax.jit(jax.vmap(over_seeds(session.init), in_axes=(0, None)))
    step = jax.jit(jax.vmap(over_seeds(session.iterate), in_axes=(0, 0)))
    drive = jax.jit(jax.vmap(over_seeds(alone), in_axes=(0, 0)))

    t0 = time.perf_counter()
    state, m0 = init(hp, seed_keys(0, args.seeds, first=args.seed))
    results = {"env": args.env, "preset": args.preset, "seeds": args.seeds, "frames": n_chunks * cfg.chunk_steps,
               "envs": cfg.n_envs, "before": args.before, "jax_version": jax.__version__,
               "device": jax.devices()[0].device_kind,
               "rnd_input": {k: getattr(cfg, k) for k in ("rnd_std_floor", "rnd_std_floor_ratio", "rnd_groups",
                                                          "rnd_goal_relative")},
               "learners": {}}
    rounds = {0: (state, m0)}
    for _ in range(cfg.n_iterations):
        state, m = step(hp, state)
    rounds[cfg.n_iterations] = (state, m)
    for k, (s, m) in rounds.items():
        frames = jax.tree.map(np.asarray, drive(hp, s))  # [methods, seeds, T, B]
        perf = np.asarray(m.task_performance)
        for j, method in enumerate(args.methods):
            per_seed = [episode_stats({n: v[j, i] for n, v in frames.items()}, args.before)
                        for i in range(args.seeds)]
            mean = {n: float(np.nanmean([p[n] for p in per_seed])) for n in per_seed[0]}
            mean["task_performance"] = float(perf[j].mean())
            results["learners"][f"{method}@{k}"] = mean
    results["wall_time_s"] = time.perf_counter() - t0

    print(f"jax {jax.__version__} on {results['device']}; {args.env} preset {args.preset}, {args.seeds} seeds; "
          f"each learner drives alone {results['frames']} frames x {cfg.n_envs} envs; "
          f"{results['wall_time_s']:.0f} s; RND input {results['rnd_input']}")
    print("| learner (method @ round) | task perf. | alarm | fail / 1000 frames | fail recall "
          "| onset recall | risk recall | calm alarm | precision | risky frames | AUC "
          "| disagree | dis. recall | dis. precision | dis. AUC | disc. rho |")
    print("|---|" + "---:|" * 15)
    for name, r in results["learners"].items():
        print(f"| {name} | {r['task_performance']:.3f} | {r['alarm']:.3f} | {r['fail_per_1000']:.2f} | "
              f"{r['fail_recall']:.2f} | {r['onset_recall']:.2f} | {r['risk_recall']:.3f} | "
              f"{r['calm_alarm']:.3f} | {r['alarm_precision']:.2f} | {r['risky_frames']:.3f} | {r['auc']:.2f} | "
              f"{r['disagree']:.3f} | {r['disagree_recall']:.3f} | {r['disagree_precision']:.2f} | "
              f"{r['disagree_auc']:.2f} | {r['discrepancy_rho']:.2f} |")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
