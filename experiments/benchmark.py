"""Run every method on every env with several seeds; write metrics, tables and plots.

    python -m experiments.benchmark [--envs racecar,maze,halfcheetah]
        [--methods expert,bc,dagger,lazy_dagger,ensemble_dagger,hg_dagger,rnd_dagger]
        [--seeds N (default: the preset's, quick 4, paper 8)] [--seed 0] [--preset quick|paper] [--out results/NAME] [--resume]
        [--zero-factors off|literal] [--threshold-rows heldout|train]
        [--defaults grid|table4] [--choices experiments/grid_choices.json] [--devices N] [--compile-workers N] [--compile-nice N] [--switch-interval S] [--compile-stages auto|at-once|in-turn] [--programs auto|split|per-env]
        [--method-axis auto|map|vmap] [--fits read|every] [--first-fit auto|shared|per-lane] [--bc-session auto|derived|lane]
        [--compiler-options default|deterministic|none] [--picture-iteration I]
        [--wave-width auto|N] [--evaluation auto|apart|in-collection] [--finish apart|inline] [--runs in-turn|at-once]
        [--compile-in auto|threads|processes]

The preset defaults to ``quick`` on a CPU and ``paper`` when a GPU is present. Each
(env, method) is one vmapped session over the seeds, checkpointed after every iteration;
``--resume`` continues an interrupted run and gives the same final metrics. ``--seed N``
runs seeds N, ..., N + seeds - 1 (tuning uses seeds the benchmark does not report, 1000+).
``--zero-factors`` and ``--threshold-rows`` choose the threshold rule's readings
(``rnd_dagger_jax/thresholds.py``). ``--defaults grid`` (the default) takes each method's
hyperparameters from the grid search's choices (``--choices``, written by
``experiments.grid_search``) where it chose for this env and preset under the same threshold
readings, and Table 4's elsewhere; each result's config names every value's source
(``not_table4``), and a run whose seeds overlap the seeds a choice was made on is refused.
``--defaults table4`` keeps Table 4's values. ``--devices``
splits the seeds over devices; all programs compile at once in ``--compile-workers`` threads
(one on a CPU), each in stages (``Stages``: init, iterate, the map's trace), and each runs
as soon as its init is compiled; the compile (and checkpoint-writing and plotting) threads
run ``--compile-nice`` lower in priority than the thread that runs the programs (default
10 on an accelerator, 0 on a CPU, whose runs and compiles share two cores either way; on one
H200 it changed little, as the host's cores were mostly idle: ``runner.threads``), and
Python's GIL switch interval is ``--switch-interval`` seconds while they compile (default 1e-4,
Python's own 5e-3: tracing holds the GIL, and the run's thread waits up to that long each
time it takes it back).
``--compile-stages`` compiles a program's stages at once
(``at-once``, each in a thread; the GPU default: the last stage is ready sooner) or
one after another (``in-turn``, the CPU default: init is ready soonest, and the run's cores
are not taken by the other stages' compiles).
``--programs`` groups an env's methods into compiled programs (``presets.method_groups``):
``per-env`` (default) or ``split``, for every env or per env (``per-env,racecar=split``:
``presets.programs_by_env``); ``--method-axis`` runs a program's methods side by side
(``vmap``, the accelerator default) or one after another, each lane computing only what its
method reads (``map``, the CPU default: ``over_methods``, ``SessionConfig.method_branches``).
With ``vmap``, ``--fits read`` (the default) batches each of a round's fits over the lanes
whose methods read it (``Session.iterate_rows``: the policy's first member over the methods
that collect, its other members over Ensemble-DAgger's lanes, the RND predictor over
RND-DAgger's), the sessions ``map`` computes; ``--fits every`` fits every member and the
predictor in every lane (a single-policy method's ``bc_loss`` then averages its N members).
``--first-fit`` computes each seed's D0 and first fit once for all the lanes of a program
(``shared``; ``auto``, the default, does where the lanes fit alike: ``Session.init_lanes``)
or once per lane (``per-lane``); both give the same sessions (to float32 rounding).
``--bc-session`` computes BC's session from the initial state of a lane that fits its first
policy as BC does (``derived``: ``session.bc_row``, one more compiled program of K
evaluations) or as a lane of the program (``lane``: nothing more to compile; with
``--method-axis map`` the lane skips the refits BC discards); ``auto`` (the default) is
``lane`` with ``--method-axis map``, ``derived`` with ``vmap``. Both give the same session.
``--evaluation in-collection`` steps each fit's evaluation in the next round's collection
loop (``SessionConfig.eval_in_collection``: one batch of env steps for both); ``apart``
gives it a loop of its own; ``auto`` (the default) is ``in-collection`` on a GPU and ``apart``
on a CPU. Both give the same sessions (to float rounding).
``--finish apart`` (the default) stops ``init`` and ``iterate`` after their fit and compiles
the round's evaluation (with ``in-collection``, the next round's collection too) once, as
``finish``, run after either (``Session.halves``); ``inline`` keeps a copy in each. Both
give the same sessions (the thresholds to float32 rounding).
``--compile-in processes`` compiles each program in a spawned process of its own, with its
own GIL (``experiments.runner.compile_process``; one device; the persistent cache there only
on a backend where what it reads serializes: ``compile_process.CACHE_BACKENDS``), where
``threads`` share this process's GIL: the same sessions. ``auto`` (the default) is
``processes`` on one accelerator and ``threads`` on a CPU or several devices.
``--runs`` runs the compiled programs one after another (``in-turn``, the default: each once
its init is compiled, the earliest built first among those ready) or all at once, one
thread each, each starting once its init is compiled (``at-once``: on a device that ran two
executables side by side the wall would fall from the sum of the runs towards the longest;
``experiments.tools.overlap`` measures whether it does, and one H100 does not: overlap 0.01,
and the paper preset ran slower at once, BENCHMARKS.md). Both give the same sessions; at once, an interrupt stops every run
at its next round, checkpointed, and ``--resume`` finishes them.
Output: ``OUT/<env>/<method>/metrics.json``, ``OUT/table.md``, ``OUT/plots/``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import dataclasses
import functools
import json
import os
import pathlib
import sys
import threading
import time
from typing import Optional

from experiments.runner.trace_lock import TraceLock

EXIT_BAD_INPUT = 2
SCHEMA_FIELDS = ("dataset_size", "task_performance", "context_switches", "expert_frames",
                 "total_expert_time")
EXTRA_FIELDS = ("watched_frames", "env_steps", "episodes", "rejected_nonfinite", "collection_steps",
                "labels_added", "round_frames", "episodes_started", "episodes_finished", "episodes_cut",
                "frame_reached", "alarm_frames", "nonfinite_measures", "nonfinite_returns",
                "nonfinite_obs", "labels_out_of_bounds")


class BadInput(Exception):
    pass


def parse_args(argv=None, gpu_present: Optional[bool] = None):
    from experiments.runner import presets

    p = argparse.ArgumentParser(prog="python -m experiments.benchmark", description=__doc__.split("\n")[0])
    p.add_argument("--envs", default=",".join(presets.ENVS))
    p.add_argument("--methods", default=",".join(presets.METHODS))
    p.add_argument("--seeds", type=int, default=None,
                   help="seeds per session (default: the preset's, presets.PRESET_SEEDS: quick 4, paper 8)")
    p.add_argument("--seed", type=int, default=0,
                   help="first seed: seeds N..N+seeds-1 run (default 0; tune on 1000+)")
    p.add_argument("--zero-factors", default="off",
                   help="a threshold factor of 0: off (its criterion is off; default) or literal (threshold 0)")
    p.add_argument("--threshold-rows", default="heldout",
                   help="thresholds from the mean over D's held-out slice (default) or its training rows (train)")
    p.add_argument("--defaults", default="grid",
                   help="grid (the grid search's choices where it made one; default) or table4")
    p.add_argument("--choices", default=str(pathlib.Path(__file__).parent / "grid_choices.json"),
                   help="the grid search's choices file (default experiments/grid_choices.json)")
    p.add_argument("--preset", default=None, help="quick (CPU default) or paper (GPU default)")
    p.add_argument("--out", default=None, help="output folder (default results/<preset>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--devices", type=int, default=None,
                   help="devices the seed axis is split over (default: all visible)")
    p.add_argument("--compile-workers", type=int, default=None,
                   help="programs compiled at once (default: 1 on a CPU backend, else one per "
                        "program up to the CPU count)")
    p.add_argument("--compile-nice", type=int, default=None,
                   help="how much lower the compile, checkpoint and plot threads run than the run's "
                        "(a nice increment, 0-19; default 10 on an accelerator, 0 on a CPU)")
    p.add_argument("--switch-interval", type=float, default=None,
                   help="Python's GIL switch interval (s) while programs compile beside a run (default 1e-4)")
    p.add_argument("--programs", default="auto",
                   help="an env's methods as compiled programs: per-env (one program; default) or "
                        "split (Ensemble-DAgger apart; default on a CPU with --method-axis vmap); "
                        "per env with ENV=GROUPING entries, e.g. per-env,racecar=split,maze=split")
    p.add_argument("--method-axis", default="auto",
                   help="an env's methods in one program: map (one after another; CPU default) "
                        "or vmap (side by side; accelerator default)")
    p.add_argument("--fits", default="read",
                   help="with --method-axis vmap, a round's fits: read (each batched over the lanes "
                        "whose methods read it: Session.iterate_rows; default) or every (every lane "
                        "fits every policy member and the RND predictor)")
    p.add_argument("--first-fit", default="auto",
                   help="each seed's D0 and first fit: shared by a program's lanes (shared; "
                        "auto: where their bc_lr, rnd_lr and hindsight_prob agree) or per-lane")
    p.add_argument("--bc-session", default="auto",
                   help="BC's session: derived from another lane's initial state (derived: one more "
                        "compiled program), a lane of the program (lane), or auto (lane with "
                        "--method-axis map, else derived)")
    p.add_argument("--wave-width", default="auto",
                   help="episodes computed side by side where a preset runs an env's episodes in "
                        "turn (SessionConfig.wave_width; changes no result): auto (the preset's: "
                        "the paper preset's on every env, none for quick) or an int >= 0 (0: one "
                        "episode after another, with auto-reset)")
    p.add_argument("--evaluation", default="auto",
                   help="where each fit's evaluation runs: apart (its own loop of env steps), "
                        "in-collection (in the next round's collection loop, one env step for "
                        "both: SessionConfig.eval_in_collection; changes no result) or auto "
                        "(default: in-collection on a GPU, apart on a CPU, which pays for every "
                        "env step)")
    p.add_argument("--compile-in", default="auto",
                   help="where the programs compile: threads (of this process), processes (one "
                        "spawned process per program, each with its own GIL, the executables sent "
                        "back serialized; one device only) or auto (default: processes on one "
                        "accelerator, threads on a CPU or several devices)")
    p.add_argument("--finish", default="apart",
                   help="where a round's evaluation (with --evaluation in-collection, the next "
                        "round's collection too) is compiled: apart (one executable, finish, for "
                        "init's and iterate's: Session.halves; default) or inline (in each of the "
                        "two; changes no result)")
    p.add_argument("--runs", default="in-turn",
                   help="the compiled programs run in-turn (one after another; default) or at-once "
                        "(one thread each; changes no result)")
    p.add_argument("--compile-stages", default="auto",
                   help="a program's stages (init, iterate, the map's trace): compiled at-once "
                        "(in threads, traced one at a time; the GPU default) or in-turn "
                        "(init first, so that its run starts soonest; the CPU default)")
    p.add_argument("--compiler-options", default="default",
                   help="default (the benchmark's XLA options for the backend: COMPILER_OPTIONS), "
                        "deterministic (those, and on a GPU XLA's deterministic ops) or none")
    p.add_argument("--picture-iteration", type=int, default=1,
                   help="collection round whose interventions the maps show (default 1; 0: no maps, "
                        "and no picture round to compile)")
    args = p.parse_args(argv)

    envs = [e for e in args.envs.split(",") if e]
    allowed_envs = presets.ENVS + presets.TEST_ENVS
    for e in envs:
        if e not in allowed_envs:
            raise BadInput(f"--envs: unknown env {e!r}; allowed: {', '.join(presets.ENVS)}")
    methods = [m for m in args.methods.split(",") if m]
    for m in methods:
        if m not in presets.METHODS:
            raise BadInput(f"--methods: unknown method {m!r}; allowed: {', '.join(presets.METHODS)}")
    if not envs or not methods:
        raise BadInput("--envs and --methods need at least one name each")
    if args.seeds is not None and args.seeds < 1:
        raise BadInput(f"--seeds {args.seeds}: allowed values are integers >= 1")
    if args.seed < 0:
        raise BadInput(f"--seed {args.seed}: allowed values are integers >= 0")
    from rnd_dagger_jax.config import THRESHOLD_ROWS, ZERO_FACTORS
    if args.zero_factors not in ZERO_FACTORS:
        raise BadInput(f"--zero-factors {args.zero_factors!r}: allowed: {', '.join(ZERO_FACTORS)}")
    if args.threshold_rows not in THRESHOLD_ROWS:
        raise BadInput(f"--threshold-rows {args.threshold_rows!r}: allowed: {', '.join(THRESHOLD_ROWS)}")
    args.overrides = {"zero_factor": args.zero_factors, "threshold_rows": args.threshold_rows}
    if args.compile_workers is not None and args.compile_workers < 1:
        raise BadInput(f"--compile-workers {args.compile_workers}: allowed values are integers >= 1")
    if args.compile_nice is not None and not 0 <= args.compile_nice <= 19:
        raise BadInput(f"--compile-nice {args.compile_nice}: allowed values are integers 0-19")
    if args.switch_interval is not None and not args.switch_interval > 0:
        raise BadInput(f"--switch-interval {args.switch_interval:g}: allowed values are > 0 seconds")
    if args.devices is not None:
        import jax
        visible = len(jax.devices())
        if not 1 <= args.devices <= visible:
            raise BadInput(f"--devices {args.devices}: allowed 1..{visible} (devices visible: {visible})")
    if args.compiler_options not in COMPILER_CHOICES:
        raise BadInput(f"--compiler-options {args.compiler_options!r}: allowed: {', '.join(COMPILER_CHOICES)}")
    try:  # each env's grouping; "auto" resolved below
        groups = presets.programs_by_env(args.programs, envs, ("auto",) + presets.PROGRAMS, "auto")
    except ValueError as e:
        raise BadInput(f"--programs {e}") from None
    if args.method_axis not in ("auto",) + METHOD_AXES:
        raise BadInput(f"--method-axis {args.method_axis!r}: allowed: auto, {', '.join(METHOD_AXES)}")
    if args.fits not in FITS:
        raise BadInput(f"--fits {args.fits!r}: allowed: {', '.join(FITS)}")
    if args.first_fit not in FIRST_FITS:
        raise BadInput(f"--first-fit {args.first_fit!r}: allowed: {', '.join(FIRST_FITS)}")
    if args.bc_session not in BC_SESSIONS:
        raise BadInput(f"--bc-session {args.bc_session!r}: allowed: {', '.join(BC_SESSIONS)}")
    if args.compile_stages not in COMPILE_STAGES:
        raise BadInput(f"--compile-stages {args.compile_stages!r}: allowed: {', '.join(COMPILE_STAGES)}")
    if args.runs not in RUNS:
        raise BadInput(f"--runs {args.runs!r}: allowed: {', '.join(RUNS)}")
    if args.evaluation not in EVALUATIONS:
        raise BadInput(f"--evaluation {args.evaluation!r}: allowed: {', '.join(EVALUATIONS)}")
    if args.preset is None or "auto" in (args.method_axis, args.compile_stages, args.evaluation,
                                         *groups.values()):
        if gpu_present is None:
            import jax
            gpu_present = jax.default_backend() == "gpu"
        args.preset = args.preset or ("paper" if gpu_present else "quick")
        if args.compile_stages == "auto":
            # on a CPU the stages' compiles would take the cores that init's run needs
            # (programs compile one at a time there for the same reason)
            args.compile_stages = "at-once" if gpu_present else "in-turn"
        if args.method_axis == "auto":
            args.method_axis = "vmap" if gpu_present else "map"
        if args.evaluation == "auto":
            # a GPU steps the evaluation's envs beside the collection's for about nothing (its
            # MJX step as long at 2,080 envs as at 800); a CPU pays for each (BENCHMARKS.md)
            args.evaluation = "in-collection" if gpu_present else "apart"
        # one program per env, unless a CPU runs its methods side by side, where every
        # lane would train Ensemble-DAgger's N policies (with lanes mapped, each trains
        # only what its method reads: SessionConfig.method_branches)
        auto = "split" if args.method_axis == "vmap" and not gpu_present else "per-env"
        groups = {e: auto if g == "auto" else g for e, g in groups.items()}
    args.program_groups = groups  # env -> split | per-env
    if args.fits == "every" and args.method_axis == "map":
        raise BadInput("--fits every goes with --method-axis vmap (mapped lanes fit only what their "
                       "methods read); allowed with --method-axis map: read")
    # as the run descriptor records it: one grouping, or each env's where they differ
    args.programs = (next(iter(groups.values())) if len(set(groups.values())) == 1
                     else ",".join(f"{e}={g}" for e, g in groups.items()))
    if args.bc_session == "auto":
        # mapped lanes: a BC lane costs K evaluations (it skips the refits), less than the
        # derived row's program costs to compile on a CPU (BENCHMARKS.md)
        args.bc_session = "lane" if args.method_axis == "map" else "derived"
    if args.preset not in presets.PRESETS:
        raise BadInput(f"--preset {args.preset!r}: allowed: quick, paper")
    if args.seeds is None:
        args.seeds = presets.PRESET_SEEDS[args.preset]
    for e in envs:
        if args.preset not in presets.ENV_SPECS[e].presets:
            raise BadInput(f"--preset {args.preset!r} is not defined for env {e!r}")
    if args.wave_width != "auto":
        try:
            width = int(args.wave_width)
        except ValueError:
            width = -1
        if width < 0:
            raise BadInput(f"--wave-width {args.wave_width!r}: allowed: auto or an int >= 0")
        for e in envs:
            preset = presets.ENV_SPECS[e].presets[args.preset]
            if width and (preset.get("n_envs") != 1 or not preset.get("episode_limit")):
                raise BadInput(f"--wave-width {width}: the {args.preset} preset of env {e!r} runs "
                               f"{preset.get('n_envs')} envs at once; allowed there: auto or 0")
        args.overrides["wave_width"] = width
    for e in envs:  # a round outside 1..K would draw no maps without saying so
        k = presets.ENV_SPECS[e].presets[args.preset]["n_iterations"]
        if not 0 <= args.picture_iteration <= k:
            raise BadInput(f"--picture-iteration {args.picture_iteration}: the {args.preset} preset of env "
                           f"{e!r} has {k} rounds; allowed: 0 (no intervention maps) or 1..{k}")
    if args.evaluation == "in-collection":
        args.overrides["eval_in_collection"] = True
    if args.finish not in FINISHES:
        raise BadInput(f"--finish {args.finish!r}: allowed: {', '.join(FINISHES)}")
    if args.compile_in not in COMPILE_IN:
        raise BadInput(f"--compile-in {args.compile_in!r}: allowed: {', '.join(COMPILE_IN)}")
    args.argv = list(sys.argv[1:] if argv is None else argv)  # what a compile process parses again
    args.envs, args.methods = envs, methods
    args.out = pathlib.Path(args.out or f"results/{args.preset}")
    args.choices, args.applied = load_choices(args)
    return args


def load_choices(args):
    """The grid's choices file (parsed) and the choices this run applies,
    ``{env: {method: values}}``; refuses a choice made on any of this run's seeds."""
    from experiments.runner import presets
    if args.defaults not in DEFAULTS:
        raise BadInput(f"--defaults {args.defaults!r}: allowed: {', '.join(DEFAULTS)}")
    args.withheld = {}
    if args.defaults == "table4":
        return None, {}
    path = pathlib.Path(args.choices)
    if not path.exists():
        if path.resolve() != (pathlib.Path(__file__).parent / "grid_choices.json").resolve():
            raise BadInput(f"--choices {path}: no such file")
        return None, {}
    try:
        choices = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise BadInput(f"--choices {path}: not a JSON file ({e})")
    # the same tuning for every method of an env: where the grid has chosen for some of this
    # run's tuned methods and not yet for others, all of them keep Table 4's values (said)
    choices, args.withheld = presets.same_tuning(choices, args.envs, args.methods, args.preset, args.overrides)
    for e, w in args.withheld.items():
        print(presets.withheld_note(path, e, w, args.preset), file=sys.stderr)
    applied, ours = {}, set(seed_numbers(args))
    for e in args.envs:
        for m in args.methods:
            values, _ = presets.grid_choice(choices, e, m, args.preset, args.overrides)
            if not values:
                c = choices.get(e, {}).get(args.preset, {}).get(m)
                if c:  # chosen under other threshold readings: said, not silently dropped
                    print(f"note: {path}'s choice for {e}/{m} was made under --zero-factors "
                          f"{c.get('zero_factors')} --threshold-rows {c.get('threshold_rows')}; this run "
                          "uses Table 4's values for it", file=sys.stderr)
                continue
            used = sorted(ours & set(choices[e][args.preset][m]["selection_seeds"]))
            if used:
                raise BadInput(f"--seed {args.seed} --seeds {args.seeds}: seeds {used[0]}..{used[-1]} are seeds "
                               f"the grid search chose {e}/{m} on ({path}); report on other seeds, or pass "
                               "--defaults table4")
            applied.setdefault(e, {})[m] = values
    return choices, applied


def withheld_lines(args) -> str:
    """What ``table.md`` says under its tables of the grid's choices this run left out
    (``load_choices``: the same tuning for every method of an env); empty when none."""
    return "".join(f"\nThe grid's choices for {e}/{', '.join(w['chosen'])} were not applied: it has none for "
                   f"{e}/{', '.join(w['not_chosen'])} yet, and every method gets the same tuning "
                   "(Table 4's values).\n" for e, w in getattr(args, "withheld", {}).items())


def run_descriptor(args) -> dict:
    import jax
    return {"envs": args.envs, "methods": args.methods, "seeds": args.seeds, "first_seed": args.seed,
            "zero_factors": args.zero_factors, "threshold_rows": args.threshold_rows, "preset": args.preset,
            "jax_version": jax.__version__, "picture_iteration": args.picture_iteration,
            "programs": args.programs, "method_axis": args.method_axis, "first_fit": args.first_fit,
            "compiler_options": args.compiler_options, "defaults": args.defaults, "grid_choices": args.applied,
            "wave_width": args.wave_width, "bc_session": args.bc_session,
            # vmapped lanes' fits (mapped lanes fit what they read): a run recorded before the
            # flag fitted every member in every lane, and resumes with --fits every
            **({"fits": args.fits} if args.method_axis == "vmap" and args.fits != "every" else {}),
            # only when not the default: a run recorded before the flag existed still resumes
            **({"evaluation": args.evaluation} if args.evaluation != "apart" else {})}


def check_out(args, run: dict) -> None:
    """Refuse an --out that holds another run (or any run, without --resume)."""
    marker = args.out / "run.json"
    if args.out.exists() and any(args.out.iterdir()):
        if not marker.exists():
            raise BadInput(f"--out {args.out} is not empty and holds no benchmark run; choose another --out")
        old = json.loads(marker.read_text())
        if not args.resume:
            raise BadInput(f"--out {args.out} already holds a run (preset {old.get('preset')}, envs "
                           f"{','.join(old.get('envs', []))}); pass --resume to continue it or choose another --out")
        if old != run:
            diff = sorted(k for k in set(old) | set(run) if old.get(k) != run.get(k))
            raise BadInput(f"--out {args.out} holds a different run (differs in: {', '.join(diff)}); "
                           "--resume continues only the same run: choose another --out")


def to_lists(m) -> dict:
    import numpy as np
    row = {"iteration": int(np.asarray(m.iteration).reshape(-1)[0])}
    for k in SCHEMA_FIELDS + EXTRA_FIELDS:
        v = np.asarray(getattr(m, k))
        row[k] = [float(x) for x in v] if k == "task_performance" else [int(x) for x in v]
    row["thresholds"] = {k: [float(x) for x in np.asarray(v)] for k, v in vars(m.thresholds).items()}
    return row


def versions() -> dict:
    """Python and the installed versions of the packages a result depends on, and the
    ``XLA_FLAGS`` it ran under (None if unset): they change XLA's compile options."""
    import platform
    from importlib import metadata
    out = {"python": platform.python_version(), "XLA_FLAGS": os.environ.get("XLA_FLAGS")}
    for name in ("jax", "jaxlib", "flax", "optax", "chex", "orbax-checkpoint", "brax", "mujoco", "mujoco-mjx"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def device_name() -> str:
    import jax
    d = jax.devices()[0]
    return f"{d.platform}: {d.device_kind}"


def _config_record(cfg, hp_kwargs: dict) -> dict:
    import numpy as np
    rec = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "action_space"}
    rec["action_space"] = repr(cfg.action_space)
    rec.update({k: (v if isinstance(v, str) else float(np.asarray(v))) for k, v in hp_kwargs.items()})
    return rec


# XLA options every program of the benchmark compiles with, per backend (measured in
# BENCHMARKS.md, "Compile time"): on the CPU, LLVM's -O1 instead of -O2 compiles 17-30%
# faster and runs as fast; on a GPU, no autotuning and no Triton GEMM fusions (cuBLAS for
# every product) compile 17% faster. ``--compiler-options none`` compiles with XLA's own.
COMPILER_OPTIONS = {
    "cpu": {"xla_backend_optimization_level": 1},
    "gpu": {"xla_gpu_autotune_level": 0, "xla_gpu_enable_triton_gemm": False,
            "xla_gpu_experimental_enable_fusion_autotuner": False},
}
# ``--compiler-options deterministic`` adds these. On the H100, two runs of the same
# executables gave RaceCar's and Maze's sessions bit for bit but not HalfCheetah's (MJX's
# physics, likely its scatter-adds, which a GPU does with atomics in a varying order): XLA's
# deterministic ops trade that for speed. The CPU is deterministic already. Their cost on a
# GPU is not measured yet.
DETERMINISTIC_OPTIONS = {"gpu": {"xla_gpu_deterministic_ops": True}}
COMPILER_CHOICES = ("default", "deterministic", "none")
METHOD_AXES = ("map", "vmap")
FITS = ("read", "every")
FIRST_FITS = ("auto", "shared", "per-lane")
BC_SESSIONS = ("auto", "derived", "lane")
COMPILE_STAGES = ("auto", "at-once", "in-turn")
RUNS = ("in-turn", "at-once")
EVALUATION_PLACES = ("apart", "in-collection")  # the grid commands' (no auto there)
EVALUATIONS = ("auto",) + EVALUATION_PLACES
FINISHES = ("apart", "inline")
COMPILE_IN = ("auto", "threads", "processes")
DEFAULTS = ("grid", "table4")


# Programs compile in threads, but trace one at a time. JAX caches the jaxprs of
# the jitted helpers that every program calls (jnp.where's, dynamic_update_index_in_dim's,
# ...), and a lowered module holds one private function per distinct jaxpr: when two
# threads trace the same helper at once, each makes its own, the module gets extra
# functions and other names, and its persistent-cache key changes from run to run
# (2026-12-13: two of the three `init` programs missed a warm cache on the H100). Lowering
# a traced jaxpr to its module, and XLA's compile, still run in parallel. The programs then
# run one at a time in the order they were built, so the lock serves first the stage
# needed soonest, and among the later programs the stage that takes longest to be ready
# (``trace_rank``).
TRACE_LOCK = TraceLock()
STAGE_ORDER = ("shape", "init", "finish", "bc_row", "iterate", "trace")


def trace_rank(program, stage: str) -> tuple:
    """``TRACE_LOCK``'s rank of a program's stage, lowest first: (tier, the program's place
    in the run order (``run_order``, set before it compiles; 0 if unset), the stage's place
    in ``STAGE_ORDER``). Tier 0: every stage of the first program, its map's trace too: the
    run reaches its picture round within seconds and waits there for the trace (ranked
    behind every later program's stages, RaceCar's run waited 62 s for it on one H100,
    2026-12-24). Tier 1: every later program's ``shape``, ``init`` and ``finish``: a later
    program's ``init`` is needed only once the runs before it have ended, but it is the
    longest compile (HalfCheetah's 85-91 s of XLA on a GPU, 2026-12-24): ranked behind every
    stage of the programs that run before it, as it was, HalfCheetah's ``init`` traced last
    and the run waited for it (BENCHMARKS.md). Tier 2: the later programs' ``bc_row`` and
    ``iterate``. Tier 3: the later programs' maps' traces, needed after their first round."""
    order, i = getattr(program, "run_order", 0), STAGE_ORDER.index(stage)
    if order == 0:
        return (0, order, i)
    if stage == "trace":
        return (3, order, i)
    return (1 if stage in ("shape", "init", "finish") else 2, order, i)


def xla_flag_names() -> set:
    """The XLA options that the ``XLA_FLAGS`` environment variable sets (``--name=value``)."""
    return {f[2:].split("=", 1)[0] for f in os.environ.get("XLA_FLAGS", "").split() if f.startswith("--")}


def compiler_options(choice: str = "default") -> Optional[dict]:
    """The options for this process's backend (None: XLA's defaults). An option that
    ``XLA_FLAGS`` sets is left to it: options given to a compile override XLA_FLAGS, and a
    user's (or the tests') explicit setting wins over our defaults (``versions`` records
    XLA_FLAGS beside every result)."""
    import jax
    if choice == "none":
        return None
    backend = jax.default_backend()
    options = dict(COMPILER_OPTIONS.get(backend, {}))
    if choice == "deterministic":
        options.update(DETERMINISTIC_OPTIONS.get(backend, {}))
    options = {k: v for k, v in options.items() if k not in xla_flag_names()}
    return options or None


class Stages:
    """A program's compile in stages that its run can start on before the rest is compiled:
    one future per stage, set (or failed) by ``compile`` in order. The run waits on a stage
    only where it needs it (``wait``, which returns the seconds waited), so a program's
    ``init`` runs while its ``iterate`` compiles, and on a CPU, where programs compile one at
    a time, the next program's compile overlaps this one's run."""

    def __init__(self, *names: str):
        self.futures = {n: concurrent.futures.Future() for n in names}

    def done(self, name: str) -> None:
        self.futures[name].set_result(time.perf_counter())

    def fail(self, error: BaseException) -> None:
        for f in self.futures.values():
            if not f.done():
                f.set_exception(error)

    def wait(self, name: str) -> float:
        t0 = time.perf_counter()
        self.futures[name].result()
        return time.perf_counter() - t0


class ExpertRow:
    """The expert-only reference row: the expert's task performance at every iteration
    (fresh episodes each time, nothing collected), all iterations and seeds in one vmapped
    evaluation. ``compile`` and ``run`` as ``Program``'s."""

    def __init__(self, env_name: str, args):
        from experiments.runner import presets
        from rnd_dagger_jax import SessionConfig, make_session, seed_keys

        self.env_name, self.args, self.methods = env_name, args, ["expert"]
        self.lead = "expert"
        self.final = args.out / env_name / "expert" / "metrics.json"
        self.done = self.final.exists()
        if self.done:
            return
        static, _ = presets.method_settings(env_name, "bc", args.preset, args.overrides)
        self.cfg = SessionConfig(method="bc", **static)
        env, expert = presets.ENV_SPECS[env_name].build()
        self.session = make_session(env, expert, self.cfg)
        keys = seed_keys(0, args.seeds, first=args.seed)
        # iteration i's episodes: the seed's key folded with i
        self.keys = jax_fold_iterations(keys, self.cfg.n_iterations + 1)  # [K+1, seeds]
        self.compile_s = None
        self.stages = Stages("init")

    def compile(self) -> "ExpertRow":
        import jax
        t0 = time.perf_counter()
        try:
            evaluate = jax.jit(jax.vmap(jax.vmap(self.session.evaluate_expert)))
            with TRACE_LOCK.ranked(trace_rank(self, "init")):
                traced = evaluate.trace(self.keys)
            self.evaluate = traced.lower().compile(compiler_options(self.args.compiler_options))
        except BaseException as e:
            self.stages.fail(e)
            raise
        self.compiled_at = time.perf_counter()
        self.compile_s = self.compiled_at - t0
        self.stages.done("init")
        return self

    def run(self, bar_factory) -> dict:
        import numpy as np
        if self.done:
            return {"expert": json.loads(self.final.read_text())}
        self.stages.wait("init")
        t0 = time.perf_counter()
        bar = bar_factory(f"{self.env_name}/expert", self.cfg.n_iterations + 1)
        perf = np.asarray(self.evaluate(self.keys))  # [K+1, seeds]
        bar.update(self.cfg.n_iterations + 1)
        bar.close()
        run_s = time.perf_counter() - t0
        out = expert_result(self.env_name, self.args, self.cfg, perf, self.compile_s, run_s)
        write_json(self.final, out)
        return {"expert": out}


def expert_result(env_name: str, args, cfg, perf, compile_s: float, run_s: float, **extra) -> dict:
    """The expert row's metrics.json from its task performance ``perf [K+1, seeds]``: row
    ``i`` is iteration ``i``'s fresh episodes (every seed's key folded with ``i``,
    ``jax_fold_iterations``); nothing is collected, so every count is 0."""
    import jax
    zeros = [0] * args.seeds
    iterations = [{"iteration": i, "dataset_size": zeros, "task_performance": [float(x) for x in perf[i]],
                   "context_switches": zeros, "expert_frames": zeros, "total_expert_time": zeros}
                  for i in range(cfg.n_iterations + 1)]
    return {"env": env_name, "method": "expert", "preset": args.preset, "seeds": args.seeds,
            "seed_numbers": seed_numbers(args),
            "config": {**_config_record(cfg, {}), "method": "expert"}, "jax_version": jax.__version__, "versions": versions(),
            "device": device_name(), "wall_time_s": compile_s + run_s,
            "compile_time_s": compile_s, "run_time_s": run_s,
            "compiler_options": compiler_options(args.compiler_options), **extra, "iterations": iterations}


def write_json(path: pathlib.Path, record: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=1))


def with_expert_row(init, session, n_iterations: int):
    """``init(hp, keys) -> (state, metrics)`` that also returns the expert row's task
    performance ``[K+1, seeds]`` (``session.evaluate_expert`` on every seed's key folded
    with each iteration, as ``ExpertRow`` computes it): the row compiles inside the program's
    ``init``, beside the MJX code it shares, instead of as a program of its own."""
    import jax

    def init_and_expert(hp, keys):
        perf = jax.vmap(jax.vmap(session.evaluate_expert))(jax_fold_iterations(keys, n_iterations + 1))
        return init(hp, keys), perf
    init_and_expert.__name__ = "init"  # the module's name
    return init_and_expert


def seed_numbers(args) -> list:
    """The seeds a run reports: ``--seed`` .. ``--seed + --seeds - 1``."""
    return list(range(args.seed, args.seed + args.seeds))


def jax_fold_iterations(keys, n: int):
    """``keys [seeds] -> [n, seeds]``: row ``i`` is every key folded with ``i``."""
    import jax
    import jax.numpy as jnp
    return jax.vmap(lambda i: jax.vmap(lambda k: jax.random.fold_in(k, i))(keys))(jnp.arange(n))


class StageJobs:
    """A program's stages to compile (``submit(name, job)``, in the order a run needs them;
    a job is a function that traces the stage, or a ``Pretraced``) and their executables
    (``jobs(name)``). At once (``--compile-stages at-once``), each job starts when submitted,
    in its own thread (tracing still one at a time, ``TRACE_LOCK``), so the program's last
    stage is ready sooner; in turn, each is compiled when asked for, so init is ready
    soonest. A failure reaches the caller when it asks for that stage. ``program._timed``
    compiles a job."""

    def __init__(self, program, at_once: bool):
        self.program, self.jobs, self.futures = program, {}, {}
        self.pool = None
        if at_once:
            from experiments.runner import threads
            # each stage's thread keeps the nice value of the compile thread that starts it
            self.pool = concurrent.futures.ThreadPoolExecutor(
                max_workers=len(STAGE_ORDER), thread_name_prefix="stage",
                initializer=threads.background("rdj-stage", 0))

    def submit(self, name: str, job) -> None:
        self.jobs[name] = job
        if self.pool is not None:
            self.futures[name] = self.pool.submit(self.program._timed, name, job)

    def close(self) -> None:
        """Nothing more is submitted; the threads finish their compiles."""
        if self.pool is not None:
            self.pool.shutdown(wait=False)

    def __contains__(self, name: str) -> bool:
        return name in self.jobs

    def __call__(self, name: str):
        if self.pool is None:
            return self.program._timed(name, self.jobs[name])
        return self.futures[name].result()


def same_shapes(a, b) -> bool:
    """Whether two pytrees of arrays (or ``ShapeDtypeStruct``s) agree in structure, shapes
    and dtypes."""
    import jax
    spec = lambda t: jax.tree.map(lambda x: (tuple(x.shape), str(x.dtype)), t)
    return jax.tree.structure(a) == jax.tree.structure(b) and spec(a) == spec(b)


@dataclasses.dataclass(frozen=True)
class Pretraced:
    """A stage traced already (``jit(f).trace(...)``), with the seconds its trace took and
    waited for ``TRACE_LOCK``: ``Program._timed`` lowers and compiles it without the lock."""
    traced: object
    trace_s: float
    lock_wait_s: float


class Program:
    """One env's learning methods as ONE compiled program (SessionConfig.method = 'any'):
    vmap over methods of vmap over seeds. The constructor builds it (host work), ``compile``
    compiles it ahead of time (thread-safe: several programs compile at once), ``run`` runs
    it, checkpointed after every iteration."""

    stop: Optional[threading.Event] = None  # --runs at-once: set when interrupted, stop at the next round

    def __init__(self, env_name: str, methods: list, args, run: dict):
        from experiments.runner import checkpoint, presets
        from rnd_dagger_jax import HyperParams, make_session, seed_keys
        from rnd_dagger_jax.session import shares_first_fit

        self.env_name, self.methods, self.args = env_name, methods, args
        self.group = list(methods)  # as built (add_expert_row prepends the expert's row)
        self.on_stage = None  # (name, executable or the state's shape) as each is ready: compile_process
        self.process_build_s = None  # with --compile-in processes: the process's start and build
        self.process_cache = None  # and whether it used the persistent cache
        self.lead = next((m for m in methods if m != "bc"), methods[0])  # its times are the program's
        self.finals = {m: args.out / env_name / m / "metrics.json" for m in methods}
        self.done = all(f.exists() for f in self.finals.values())
        if self.done:
            return
        spec = presets.ENV_SPECS[env_name]
        dynamic, self.bc_from, self.lanes = program_lanes(env_name, methods, args)
        # lanes run one after another (--method-axis map): each computes what its method reads
        branches = {"method_branches": args.method_axis == "map"}
        self.cfg, self.hp, _ = presets.method_batch(env_name, self.lanes, args.preset,
                                                    {**args.overrides, **branches}, args.choices)
        cfg = self.cfg
        env, expert = spec.build()
        self.session = make_session(env, expert, cfg, self.hp)
        # D0 and the first fit once per seed (--first-fit; "shared" where the lanes cannot
        # share was refused before the run started: check_first_fit)
        self.shared_fit = args.first_fit != "per-lane" and shares_first_fit(self.hp)
        self.configs = {m: {**_config_record(dataclasses.replace(cfg, method=m), {**dynamic[m]}),
                            "not_table4": presets.hyperparameter_sources(env_name, m, args.preset,
                                                                         args.choices, args.overrides),
                            "seed_numbers": seed_numbers(args)}
                        for m in methods}
        if self.bc_from:
            self.configs["bc"]["derived_from_initial_state_of"] = self.bc_from
            self.hp_bc = HyperParams.create(method="bc", **dynamic["bc"])
        self.folder = args.out / env_name
        self.ckpt = checkpoint.SessionCheckpointer(
            self.folder / ("checkpoint_" + "+".join(self.lanes)),
            {**run, "env": env_name, "session_methods": self.lanes, "configs": self.configs})
        self.seeds = SeedAxis(args.devices, args.seeds)  # [methods, seeds, ...]: seeds on the devices
        self.warnings = {}
        self.hp_in = self.seeds.place_hp(self.hp)
        self.keys_in = self.seeds.place_keys(seed_keys(0, args.seeds, first=args.seed))
        self.compile_s = None
        self.stages = Stages("init", "iterate", "trace")
        self.expert_row = False
        self.finish = None  # with --finish apart, the executable that completes init and iterate
        self.hp_host = None  # the lanes' hyperparameters as numpy, for the round's messages

    @property
    def fresh(self) -> bool:
        """Whether the program has nothing done yet (no metrics, no checkpoint): its ``init``
        will run, so it can compute its env's expert row (``add_expert_row``)."""
        return not self.done and self.ckpt.latest() is None

    def add_expert_row(self) -> None:
        """Compute the env's expert row in this program's ``init`` (``with_expert_row``), its
        ``metrics.json`` written right after ``init`` has run, before the first checkpoint
        (so a resumed run never lacks it)."""
        assert self.fresh, "the expert row goes only into a program whose init will run"
        self.expert_row = True
        self.methods = ["expert"] + self.methods
        self.finals["expert"] = self.args.out / self.env_name / "expert" / "metrics.json"

    def compile(self) -> "Program":
        """Lower and compile init and step ahead of time, so that compilation is timed on
        its own (the persistent cache makes a repeated run's compile a cache read), in the
        stages a run needs them (``Stages``): ``init`` (with ``finish`` and ``bc_row``, which
        run right after it), ``iterate``, then the picture round's ``trace``, which the run
        replays after that round. With ``--finish apart`` (``over_methods(halves=True)``)
        ``init`` and ``iterate`` stop after their fit and ``finish`` evaluates both: the
        round's evaluation (and collection, with ``--evaluation in-collection``) compiled once.
        ``compile_parts_s`` records each executable's tracing + lowering and compiling.
        With ``--compile-in processes`` all this runs in a process of its own
        (``_compile_in_process``)."""
        if self.args.compile_in == "processes" and self.on_stage is None:
            return self._compile_in_process()
        import jax
        t0 = time.perf_counter()
        self.compile_parts_s = {}
        halves = self.args.finish == "apart"
        try:
            batched = over_methods(self.session, self.args.method_axis, self.shared_fit, self.lanes,
                                   self.args.fits, halves=halves)
            batched_init = batched[0]
            if self.expert_row:
                batched_init = with_expert_row(batched_init, self.session, self.cfg.n_iterations)
            init, step, *finish = self.seeds.compile(batched_init, *batched[1:])
            jobs = StageJobs(self, self.args.compile_stages == "at-once")
            # init traced once, for the state's shape and as its own stage, which so needs
            # the lock no more (it waited there for a later program's trace: 7.5 s on RaceCar)
            traced = self._pretrace("shape", init, self.hp_in, self.keys_in)
            jobs.submit("init", traced)
            shapes = traced.traced.out_info
            shapes = shapes[0] if self.expert_row else shapes
            if halves:
                fitted_state = shapes[0]
                traced = self._pretrace("finish", finish[0], self.hp_in, *shapes)
                jobs.submit("finish", traced)
                shapes = traced.traced.out_info
                # one finish for init's and iterate's states: the fitted state is the finished one's shape
                if not same_shapes(shapes[0], fitted_state):
                    raise AssertionError("finish: the state it returns differs from the fitted state it "
                                         "takes, so one executable cannot finish both init and iterate")
            self.state_shape, metrics_shape = shapes
            self._ready("shape", self.state_shape)
            if self.bc_from:
                # the source lane taken inside the executable: in the run's thread, one call
                # (eager slices of every leaf, each a handover of the GIL to the compile
                # threads, took seconds beside them: BENCHMARKS.md)
                j = self.lanes.index(self.bc_from)
                row = jax.vmap(self.session.bc_row, in_axes=(None, 0, 0))

                def bc_row(hp, state, m):
                    lane = lambda tree: jax.tree.map(lambda x: x[j], tree)
                    return row(hp, lane(state), lane(m))
                bc_row = jax.jit(bc_row)
                # on several devices the lane's seeds stay sharded: compiled at the first call
                if self.seeds.mesh is None:
                    jobs.submit("bc_row", lambda: bc_row.trace(self.hp_bc, self.state_shape, metrics_shape))
                else:
                    self.bc_row = bc_row
            jobs.submit("iterate", lambda: step.trace(self.hp_in, self.state_shape))
            trace_job = self.trace_job()
            if trace_job is not None:
                jobs.submit("trace", trace_job)
            jobs.close()
            self.init = self._ready("init", jobs("init"))
            if halves:
                self.finish = self._ready("finish", jobs("finish"))
            if "bc_row" in jobs:
                self.bc_row = self._ready("bc_row", jobs("bc_row"))
            self.init_compile_s = time.perf_counter() - t0
            self.stages.done("init")
            self.step = self._ready("iterate", jobs("iterate"))
            self.stages.done("iterate")
            self.trace = self._ready("trace", jobs("trace")) if trace_job is not None else None
        except BaseException as e:
            self.stages.fail(e)
            raise
        self.compiled_at = time.perf_counter()
        self.compile_s = self.compiled_at - t0
        self.stages.done("trace")
        return self

    def _ready(self, name: str, value):
        """``value`` (a stage's executable, or the state's shape for ``shape``), handed to
        ``on_stage`` where a compile process sends it on."""
        if self.on_stage is not None:
            self.on_stage(name, value)
        return value

    # a stage's executable from a compile process, and the attribute it goes in
    STAGE_ATTRIBUTES = {"init": "init", "finish": "finish", "bc_row": "bc_row", "iterate": "step", "trace": "trace"}

    def _compile_in_process(self) -> "Program":
        """``compile`` in a spawned process (``experiments.runner.compile_process``): its
        stages' executables arrive as they are ready and are loaded here, and the program's
        ``Stages`` are set as the process sets its own, so that the run starts on ``init``
        as it does with threads. Its record (``compile_parts_s``) is the process's, with
        each stage's ``load`` (seconds to deserialize and load it here);
        ``process_build_s`` is the process's start and build before it compiled."""
        import multiprocessing
        import queue as queue_lib
        from experiments.runner import compile_process
        t0 = time.perf_counter()
        ctx = multiprocessing.get_context("spawn")  # this process's jax and device are not to be forked
        messages = ctx.Queue()
        nice = process_nice(self.args)
        order = getattr(self, "run_order", 0)
        proc = ctx.Process(target=compile_process.process_main, daemon=True, name=f"compile-{self.env_name}-{order}",
                           args=(self.args.argv, self.env_name, self.group, order, self.expert_row, nice, messages))
        proc.start()
        self.compile_parts_s = {}
        self.trace = None
        loads = {}  # each stage's seconds to load here, beside the process's lower and compile
        try:
            while True:
                try:
                    msg = messages.get(timeout=5.0)
                except queue_lib.Empty:
                    if not proc.is_alive():
                        raise RuntimeError(f"{self.env_name} [{','.join(self.methods)}]: its compile process "
                                           f"exited (code {proc.exitcode}) before its compile was done") from None
                    continue
                if msg[0] == "error":
                    raise RuntimeError(f"{self.env_name} [{','.join(self.methods)}]: its compile process "
                                       f"failed:\n{msg[1]}")
                if msg[0] == "shape":
                    self.state_shape = msg[1]
                elif msg[0] == "stage":
                    t_load = time.perf_counter()
                    setattr(self, self.STAGE_ATTRIBUTES[msg[1]], compile_process.load(msg[2]))
                    loads[msg[1]] = time.perf_counter() - t_load
                elif msg[0] == "ready":
                    if msg[1] == "init":
                        self.init_compile_s = time.perf_counter() - t0
                    if msg[1] != "trace":
                        self.stages.done(msg[1])
                else:  # done
                    self.compile_parts_s = {name: {**parts, "load": loads.get(name)}
                                            for name, parts in msg[1]["compile_parts_s"].items()}
                    self.process_build_s = msg[1]["build_s"]
                    self.process_cache = msg[1]["cache"]
                    break
        except BaseException as e:
            self.stages.fail(e)
            raise
        finally:
            proc.join(timeout=30.0)
        self.compiled_at = time.perf_counter()
        self.compile_s = self.compiled_at - t0
        self.stages.done("trace")
        return self

    def round(self, state):
        """One compiled round: ``iterate``, then ``finish`` where it is apart."""
        out = self.step(self.hp_in, state)
        return out if self.finish is None else self.finish(self.hp_in, *out)

    def _pretrace(self, rank: str, jitted, *args) -> "Pretraced":
        """``jitted`` traced now under ``TRACE_LOCK`` (ranked as ``rank``), for the shapes
        it gives and as a stage that lowers and compiles without the lock."""
        t_wait = time.perf_counter()
        with TRACE_LOCK.ranked(trace_rank(self, rank)):
            t_trace = time.perf_counter()
            traced = jitted.trace(*args)
        return Pretraced(traced, time.perf_counter() - t_trace, t_trace - t_wait)

    def _timed(self, name: str, trace):
        """``trace()``'s executable (``jit(f).trace(...)``, under ``TRACE_LOCK``; or a
        ``Pretraced``'s, traced already), lowered and compiled; its tracing + lowering time,
        compile time and wait for the lock recorded."""
        t_wait = time.perf_counter()
        if isinstance(trace, Pretraced):
            t0, traced, before = t_wait, trace.traced, (trace.trace_s, trace.lock_wait_s)
        else:
            with TRACE_LOCK.ranked(trace_rank(self, name)):
                t0 = time.perf_counter()
                traced = trace()
            before = (0.0, 0.0)
        lowered = traced.lower()
        t1 = time.perf_counter()
        compiled = lowered.compile(compiler_options(self.args.compiler_options))
        self.compile_parts_s[name] = {"lower": t1 - t0 + before[0], "compile": time.perf_counter() - t1,
                                      "lock_wait": t0 - t_wait + before[1]}
        return compiled

    def trace_job(self):
        """The picture round's trace (seed 0 of every pictured lane, the lanes vmapped: one
        executable and one rollout for all their maps) to compile with the rest (a function
        that traces it), or None when no map is due (no picture method, or its round is out
        of range)."""
        import jax
        pictured = picture_lanes(self.lanes)
        if not pictured or not 1 <= self.args.picture_iteration <= self.cfg.n_iterations:
            return None
        n = len(pictured)
        hp_j = jax.tree.map(lambda x: jax.ShapeDtypeStruct((n,) + x.shape[1:], x.dtype), self.hp)
        s_j0 = jax.tree.map(lambda x: jax.ShapeDtypeStruct((n,) + x.shape[2:], x.dtype), self.state_shape)
        trace = jax.jit(jax.vmap(self.session.trace, in_axes=(0, 0, None)), static_argnums=2)
        return lambda: trace.trace(hp_j, s_j0, trace_chunks(self.cfg))

    def result(self, method: str, iterations: list, wall: float, run_s: float, wait_s, compile_wait_s: float,
               compile_s: Optional[float] = None) -> dict:
        import jax
        return {"env": self.env_name, "method": method, "preset": self.args.preset, "seeds": self.args.seeds,
                "seed_numbers": seed_numbers(self.args),
                "config": self.configs[method], "jax_version": jax.__version__, "versions": versions(),
                "device": device_name(), "wall_time_s": wall,
                "compile_time_s": self.compile_s if compile_s is None else compile_s,
                "compile_parts_s": getattr(self, "compile_parts_s", None), "run_time_s": run_s,
                **({"compile_process_build_s": self.process_build_s, "compile_process_cache": self.process_cache}
                   if self.process_build_s is not None else {}),
                "compile_wait_s": compile_wait_s, "checkpoint_wait_s": wait_s, "wall_time_shared_with": self.methods,
                "method_axis": self.args.method_axis,
                **({"fits": self.args.fits} if self.args.method_axis == "vmap" else {}),
                "first_fit": "shared by the lanes" if self.shared_fit else "per lane",
                "bc_session": self.args.bc_session,
                "compiler_options": compiler_options(self.args.compiler_options),
                "warnings": self.warnings.get(method, []), "iterations": iterations}

    def report_round(self, i: int, m) -> None:
        """Print what went wrong in round ``i`` per lane (``session.round_warnings``: a quota
        short at the step cap, labels refused or out of bounds, non-finite values) and keep
        it for the lane's metrics.json (``warnings``); a resumed run reports its own rounds."""
        import jax
        from tqdm import tqdm
        from rnd_dagger_jax.session import round_warnings
        if self.hp_host is None:
            self.hp_host = jax.device_get(self.hp)
        for j, method in enumerate(self.lanes):
            lane = lambda tree: jax.tree.map(lambda x: x[j], tree)
            for msg in round_warnings(i, self.cfg, lane(self.hp_host), lane(m)):
                tqdm.write(f"{self.env_name}/{method}: {msg}")
                self.warnings.setdefault(method, []).append(msg)

    def write(self, method: str, res: dict) -> dict:
        write_json(self.finals[method], res)
        return res

    def write_bc(self, state, m, t0: float, waited: float) -> None:
        """BC's session from the source lane's initial state, written before the first
        checkpoint (so a resumed run, which has no initial state left, finds it done). Its
        compile time is the ``init`` stage's (with ``bc_row``), all it needed."""
        import jax
        import numpy as np
        rows = jax.device_get(self.bc_row(self.hp_bc, state, m))  # [seeds, K+1], the source lane's
        rows = jax.tree.map(lambda x: np.asarray(x[0]), self.seeds.unpad(jax.tree.map(lambda x: x[None], rows)))
        iterations = [to_lists(jax.tree.map(lambda x: x[:, i], rows)) for i in range(self.cfg.n_iterations + 1)]
        run_s = time.perf_counter() - t0 - waited
        self.write("bc", self.result("bc", iterations, self.init_compile_s + run_s, run_s, None, waited,
                                     compile_s=self.init_compile_s))

    def write_expert(self, perf, t0: float, waited: float) -> None:
        """The expert row that ``init`` computed (``with_expert_row``), written before the
        first checkpoint. Its compile and run times are ``init``'s, which it shares."""
        import numpy as np
        perf = np.asarray(self.seeds.unpad(perf))  # [K+1, seeds]
        run_s = time.perf_counter() - t0 - waited
        write_json(self.finals["expert"], expert_result(
            self.env_name, self.args, self.cfg, perf, self.init_compile_s, run_s,
            computed_in=f"the init of the program of {', '.join(self.lanes)}", compile_wait_s=waited))

    def run(self, bar_factory) -> dict:
        """Init, then the K rounds, checkpointed after each. Each compile stage is waited for
        where it is first needed (``Stages``); the seconds waited are ``compile_wait_s`` and
        are not part of ``run_time_s``. The picture round's trace input (seed 0 of each
        pictured lane) is kept when its round comes, so that the trace compiles during that
        round, and replayed after it, before its checkpoint."""
        if self.done:
            return {m: json.loads(f.read_text()) for m, f in self.finals.items()}
        import jax
        args, lanes, seeds, ckpt, cfg = self.args, self.lanes, self.seeds, self.ckpt, self.cfg
        t0 = time.perf_counter()
        waited = 0.0
        bar = bar_factory(f"{self.env_name} [{','.join(self.methods)}]", cfg.n_iterations + 1)
        restored = None
        if ckpt.latest() is not None:
            waited += self.stages.wait("init")  # the state's shape
            restored = ckpt.restore(seeds.unpadded_shape(self.state_shape))
        pictures = None  # the picture round's trace inputs, until replayed after that round

        def replay() -> float:
            nonlocal pictures
            if pictures is None:
                return 0.0
            w = self.stages.wait("trace")
            if self.trace is not None:
                save_traces(self.trace, pictures)
            pictures = None
            return w
        try:  # each save is written while the next iteration runs; an interrupt lets it finish
            if restored is None:
                waited += self.stages.wait("init")
                first = self.init(self.hp_in, self.keys_in)
                first, perf = first if self.expert_row else (first, None)
                state, m = first if self.finish is None else self.finish(self.hp_in, *first)
                if self.expert_row:
                    self.write_expert(perf, t0, waited)
                if self.bc_from:
                    self.write_bc(state, m, t0, waited)
                # the metrics to the host in one call, then read there: eager device ops here
                # would each hand the GIL over to the compile threads (runner.threads)
                m = jax.device_get(seeds.unpad(m))
                iterations = [to_lists_per_method(m, lanes)]
                self.report_round(0, m)
                start = 0
                ckpt.save(0, seeds.unpad(state), iterations)
            else:
                start, state, iterations = restored
                state = seeds.place_state(state)
            bar.update(start + 1)
            waited += self.stages.wait("iterate")
            for i in range(start, cfg.n_iterations):
                if self.stop is not None and self.stop.is_set():  # --runs at-once, interrupted
                    raise KeyboardInterrupt(f"{self.env_name}: stopped after iteration {i}")
                if i + 1 == args.picture_iteration:
                    pictures = trace_inputs(self.hp, state, lanes, self.folder)
                state, m = self.round(state)
                m = jax.device_get(seeds.unpad(m))
                iterations.append(to_lists_per_method(m, lanes))
                self.report_round(i + 1, m)
                # the maps are written before this round's checkpoint: a run resumed from it
                # (which cannot replay the round) never lacks them
                waited += replay()
                ckpt.save(i + 1, seeds.unpad(state), iterations)
                bar.update(1)
            waited += self.stages.wait("trace")
        finally:
            ckpt.wait()
        bar.close()
        run_s = time.perf_counter() - t0 - waited
        out = {m: self.write(m, self.result(m, [it[m] for it in iterations], run_s + self.compile_s,
                                            run_s, ckpt.blocked_s, waited)) for m in lanes}
        for m in (m for m in self.methods if m not in lanes):  # written after init: BC's derived row, the expert's
            out[m] = json.loads(self.finals[m].read_text())
        return {m: out[m] for m in self.methods}


def over_methods(session, method_axis: str, shared: bool = False, methods=None, fits: str = "every",
                 halves: bool = False):
    """``(init, iterate)`` over ``[methods, seeds]``: vmapped over seeds, and over methods
    either vmapped too (``vmap``: one wide frame, every lane running until the slowest lane
    of the round has its T labels) or mapped one method after another (``map``: each
    method's seeds stop with that method's slowest seed, and with
    ``SessionConfig.method_branches`` each lane computes only what its method reads). Both
    compute the same sessions on everything a method reads. ``map`` is the CPU's default: it
    lets one program per env train N policies in Ensemble-DAgger's lanes alone, where a CPU
    pays for every policy it fits (BENCHMARKS.md, "The quick preset on a cold CPU");
    ``vmap`` the accelerator's, whose width is nearly free.

    ``shared`` (the lanes fit their first policy alike: ``session.shares_first_fit``):
    ``init`` computes each seed's D0 and first fit once for all its lanes
    (``Session.init_lanes``), the same sessions at a fraction of the first fit's cost.

    ``fits`` (``vmap`` only): ``read`` batches each of a round's fits over the lanes whose
    methods read it (``Session.iterate_rows``, ``methods`` naming the rows), the sessions
    ``map`` computes; ``every`` fits every policy member and the RND predictor in every lane.

    ``halves`` (``--finish apart``): ``(init, iterate, finish)``, ``init`` and ``iterate``
    cut after their fit (``Session.halves``: each returns ``(state, Fitted)``) and
    ``finish(hp, state, fitted)`` the evaluation that completes either, over the lanes as
    ``iterate`` runs them: one executable where ``init`` and ``iterate`` would each hold a
    copy of the round's evaluation (and with ``--evaluation in-collection`` its collection)."""
    import jax
    import jax.numpy as jnp
    h = session.halves
    one = h if halves else session
    over_seeds = lambda f: jax.vmap(f, in_axes=(None, 0))
    init, iterate = over_seeds(one.init), over_seeds(one.iterate)
    shared_init = over_seeds(lambda hp, key: one.init_lanes(hp, key, method_axis))
    finish_seeds = jax.vmap(h.finish, in_axes=(None, 0, 0))

    def init_shared(hp, keys):  # [seeds, methods] -> [methods, seeds]
        return jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), shared_init(hp, keys))
    init_shared.__name__ = "init"

    def named(init_f, iterate_f, finish_f):
        init_f.__name__, iterate_f.__name__, finish_f.__name__ = "init", "iterate", "finish"  # the modules' names
        return (init_f, iterate_f, finish_f) if halves else (init_f, iterate_f)
    if method_axis == "vmap":
        if fits not in FITS:
            raise ValueError(f"fits {fits!r}: allowed: {', '.join(FITS)}")
        init_v = init_shared if shared else jax.vmap(init, in_axes=(0, None))
        if fits == "read":
            if methods is None:
                raise ValueError("fits 'read' needs methods, the method of each row of hp")

            def iterate_read(hp, state):  # hp [methods], state [methods, seeds]
                return jax.vmap(lambda s: one.iterate_rows(hp, s, methods), in_axes=1, out_axes=1)(state)

            def finish_read(hp, state, fitted):  # as iterate_rows finishes its rows, seeds outside
                return jax.vmap(lambda s, f: jax.vmap(h.finish)(hp, s, f), in_axes=1, out_axes=1)(state, fitted)
            return named(init_v, iterate_read, finish_read)
        return named(init_v, jax.vmap(iterate, in_axes=(0, 0)), jax.vmap(finish_seeds, in_axes=(0, 0, 0)))

    def init_lanes(hp, keys):
        if shared:
            return init_shared(hp, keys)
        return jax.lax.map(lambda h: init(h, keys), hp)

    def iterate_lanes(hp, state):
        return jax.lax.map(lambda a: iterate(*a), (hp, state))

    def finish_lanes(hp, state, fitted):
        return jax.lax.map(lambda a: finish_seeds(*a), (hp, state, fitted))
    return named(init_lanes, iterate_lanes, finish_lanes)


def program_lanes(env_name: str, methods, args):
    """A program's ``(each method's HyperParams kwargs, the method BC's session is derived
    from or None, the methods that run as lanes)``. BC trains only on D0: its session is
    derived from the initial state of a lane that fits its first policy the same way
    (``session.bc_row``), so it needs no lane of its own, unless ``--bc-session lane``."""
    from experiments.runner import presets
    _, dynamic = presets.env_settings(env_name, methods, args.preset, args.overrides, args.choices)
    bc_from = bc_source(methods, dynamic) if args.bc_session == "derived" else None
    return dynamic, bc_from, [m for m in methods if not (m == "bc" and bc_from)]


def check_first_fit(args) -> None:
    """``--first-fit shared`` where a program's lanes do not fit their first policy alike
    (``session.shares_first_fit``): refused before anything is written or compiled."""
    if args.first_fit != "shared":
        return
    from experiments.runner import presets
    from rnd_dagger_jax.session import SHARED_FIT_FIELDS, shares_first_fit
    for e in args.envs:
        for group in presets.method_groups([m for m in args.methods if m != "expert"], args.program_groups[e]):
            _, _, lanes = program_lanes(e, group, args)
            _, hp, _ = presets.method_batch(e, lanes, args.preset, args.overrides, args.choices)
            if not shares_first_fit(hp):
                raise BadInput(f"--first-fit shared: the lanes {', '.join(lanes)} of {e} do not fit alike "
                               f"(their {', '.join(SHARED_FIT_FIELDS)} differ); allowed here: auto, per-lane")


def bc_source(methods, dynamic) -> Optional[str]:
    """The first other method of a program whose first fit is BC's (same learning rates and
    hindsight probability), from which BC's session can be derived; None if BC is not in
    the program or no method qualifies (BC then runs as a lane)."""
    if "bc" not in methods:
        return None
    from rnd_dagger_jax import HyperParams
    from rnd_dagger_jax.session import SHARED_FIT_FIELDS
    fit = lambda m: tuple(float(getattr(HyperParams.create(method=m, **dynamic[m]), k))
                          for k in SHARED_FIT_FIELDS)
    return next((m for m in methods if m != "bc" and fit(m) == fit("bc")), None)


class SeedAxis:
    """Where the seed axis (axis 1 of ``[methods, seeds, ...]``) lives: on one device, or
    split over ``n_devices`` with ``rnd_dagger_jax.sharding`` (padded to a multiple of the
    device count with copies of the last seed; the copies never reach metrics or
    checkpoints, which hold exactly ``n_seeds`` seeds, so a run resumes on any device count)."""

    def __init__(self, n_devices: Optional[int], n_seeds: int):
        import jax
        from rnd_dagger_jax import sharding
        self.sh, self.n_seeds = sharding, n_seeds
        n = len(jax.devices()) if n_devices is None else n_devices
        self.mesh = sharding.make_mesh(n) if n > 1 else None

    def compile(self, batched_init, batched_step, *batched_finish):
        """The jitted (or sharded) ``init``, ``iterate`` and, when given, ``finish``
        (``over_methods(halves=True)``); the state is donated to ``iterate`` and ``finish``."""
        import jax
        if self.mesh is None:
            return (jax.jit(batched_init), jax.jit(batched_step, donate_argnums=(1,)),
                    *(jax.jit(f, donate_argnums=(1,)) for f in batched_finish))
        sb = self.sh.shard_batched
        return (sb(batched_init, self.mesh, in_axes=(None, 0), out_axes=1),
                sb(batched_step, self.mesh, in_axes=(None, 1), out_axes=1, donate_argnums=(1,)),
                *(sb(f, self.mesh, in_axes=(None, 1, 1), out_axes=1, donate_argnums=(1,)) for f in batched_finish))

    def place_hp(self, hp):
        return hp if self.mesh is None else self.sh.replicate(hp, self.mesh)

    def place_keys(self, keys):
        if self.mesh is None:
            return keys
        return self.sh.shard_axis(self.sh.pad_axis(keys, self.sh.n_shards(self.mesh))[0], self.mesh)

    def place_state(self, state):
        if self.mesh is None:
            return state
        padded = self.sh.pad_axis(state, self.sh.n_shards(self.mesh), axis=1)[0]
        return self.sh.shard_axis(padded, self.mesh, axis=1)

    def unpad(self, tree):
        """Exactly ``n_seeds`` seeds of a (possibly sharded) tree: for metrics and checkpoints."""
        return tree if self.mesh is None else self.sh.unpad_axis(self.sh.fetch(tree), self.n_seeds, axis=1)

    def unpadded_shape(self, shape):
        import jax
        if self.mesh is None:
            return shape
        return jax.tree.map(lambda x: jax.ShapeDtypeStruct(
            (x.shape[0], self.n_seeds) + tuple(x.shape[2:]), x.dtype), shape)


def to_lists_per_method(m, methods) -> dict:
    import jax
    return {method: to_lists(jax.tree.map(lambda x: x[j], m)) for j, method in enumerate(methods)}


PICTURE_METHODS = ("rnd_dagger", "lazy_dagger", "ensemble_dagger")


def trace_chunks(cfg) -> int:
    """Chunks of a map's trace: two evaluation episodes' worth of frames."""
    return max(1, (2 * cfg.eval_steps) // cfg.chunk_steps)


def picture_lanes(methods) -> list:
    """The indices of the lanes of ``methods`` that have maps (``PICTURE_METHODS``)."""
    return [j for j, m in enumerate(methods) if m in PICTURE_METHODS]


def trace_inputs(hp, state, methods, folder: pathlib.Path):
    """``(paths, hp, state)``: the map files of the pictured lanes (``picture_lanes``) and
    seed 0 of each of those lanes, stacked, sliced out of the batched ``hp`` / ``state``
    ``[methods, seeds, ...]`` in one executable onto seed 0's device, so that they outlive
    the donated state; None when every map is written already (a resumed run)."""
    import jax

    lanes = picture_lanes(methods)
    paths = [folder / methods[j] / "trace.npz" for j in lanes]
    if not lanes or all(p.exists() for p in paths):
        return None
    device = jax.devices()[0]  # seed 0's shard: the executable's device
    index = (tuple(lanes),)
    return paths, jax.device_put(take(hp, index), device), jax.device_put(take(state, index + (0,)), device)


@functools.cache
def _take():
    import jax
    return jax.jit(lambda t, index: jax.tree.map(lambda x: x[index], t), static_argnums=1)


def take(tree, index: tuple):
    """``x[index]`` of every leaf of ``tree``, in one executable (compiled once per tree
    structure and index): in the run's thread, eager slices of each leaf would each hand the
    GIL over to the compile threads, a wait of up to the switch interval each."""
    return _take()(tree, index)


def save_traces(trace, inputs, n_envs: int = 4) -> None:
    """Frames of seed 0's next collection round for the lanes that have maps (the same
    frames that round will see, as ``trace`` replays the collection's keys), from
    ``trace_inputs``: one call for all of them, each map written where it is not yet.
    ``trace`` is the executable of ``session.trace`` (vmapped over those lanes) that
    ``Program.compile`` made from ``Program.trace_job``."""
    import jax
    import numpy as np

    paths, hp, state = inputs
    frames = jax.device_get(trace(hp, state))  # [lanes, frames, envs, ...]
    for j, path in enumerate(paths):
        if path.exists():
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, pos=np.asarray(frames.pos[j])[:, :n_envs],
                            expert=np.asarray(frames.expert[j])[:, :n_envs],
                            done=np.asarray(frames.done[j])[:, :n_envs])


def run_at_once(programs: list, run_program) -> None:
    """``run_program`` of every program at once, one thread each. An interrupt (Ctrl-C, the
    device scripts' SIGINT) reaches this thread: it asks every run to stop before its next
    round (``Program.stop``), waits for them (each saves its checkpoint as it stops), and is
    raised again; a run's failure is raised once all have ended."""
    stop = threading.Event()
    for p in programs:
        p.stop = stop
    runners = concurrent.futures.ThreadPoolExecutor(max_workers=max(1, len(programs)), thread_name_prefix="run")
    runs = [runners.submit(run_program, p) for p in programs]
    try:
        while concurrent.futures.wait(runs, timeout=0.5).not_done:
            pass
    except KeyboardInterrupt:
        stop.set()
        concurrent.futures.wait(runs)
        raise
    finally:
        runners.shutdown(wait=True)
    for f in runs:
        f.result()  # the first failure is the run's


def env_programs(args, run: dict):
    """Each env's programs (a list per env, envs in run order): its learning methods'
    (``presets.method_groups``) and its expert row, which its first program that starts
    afresh computes in its ``init`` (``Program.add_expert_row``), or a program of its own
    (``ExpertRow``) where none does. A generator: the benchmark compiles an env's programs
    while it builds the next env's."""
    from experiments.runner import presets
    learners = [m for m in args.methods if m != "expert"]
    for e in args.envs:
        own = [Program(e, g, args, run) for g in presets.method_groups(learners, args.program_groups[e])]
        if "expert" in args.methods:
            host = next((p for p in own if p.fresh), None)
            if host is not None and not (args.out / e / "expert" / "metrics.json").exists():
                host.add_expert_row()
            else:
                own.insert(0, ExpertRow(e, args))
        yield own


def resolve_compile_in(choice: str, backend: str, n_devices: int) -> str:
    """``--compile-in``'s ``auto``: ``processes`` on one accelerator, where the programs'
    tracing, in threads, took turns at one GIL (the paper preset cold on one H100: 269 and
    287 s in processes against 324 s in threads, BENCHMARKS.md); ``threads`` on a CPU (two
    cores, and a compile process there may not read the persistent cache:
    ``compile_process.CACHE_BACKENDS``) or with several devices."""
    if choice != "auto":
        return choice
    return "processes" if backend != "cpu" and n_devices == 1 else "threads"


def process_nice(args) -> int:
    """The niceness of ``--compile-in processes``' compile processes: ``--compile-nice``, or 0
    (as measured: BENCHMARKS.md; threads on an accelerator default to 10)."""
    return args.compile_nice if args.compile_nice is not None else 0


def configure_cache() -> None:
    """The persistent compilation cache: ``RND_DAGGER_JAX_CACHE`` or
    ``~/.cache/rnd_dagger_jax/xla``, entries for compiles of 1 s and more."""
    import jax
    cache = os.environ.get("RND_DAGGER_JAX_CACHE", str(pathlib.Path.home() / ".cache" / "rnd_dagger_jax" / "xla"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def build_programs(args, run: dict) -> list:
    """Every env's programs, in run order (``env_programs``)."""
    return [p for own in env_programs(args, run) for p in own]


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        run = run_descriptor(args)
        check_out(args, run)
        check_first_fit(args)
    except BadInput as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT

    import jax
    from tqdm import tqdm

    from experiments.runner import checkpoint, threads, timing

    from experiments import report

    configure_cache()
    n_devices = args.devices or len(jax.devices())
    if args.compile_in == "processes" and n_devices > 1:
        print(f"error: --compile-in processes goes with one device ({n_devices} here); allowed with "
              "several: threads or auto", file=sys.stderr)
        return EXIT_BAD_INPUT
    args.compile_in = resolve_compile_in(args.compile_in, jax.default_backend(), n_devices)

    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "run.json").write_text(json.dumps(run, indent=1))
    print(f"benchmark: preset {args.preset}, {args.seeds} seeds, envs {','.join(args.envs)}, "
          f"methods {','.join(args.methods)}; jax {jax.__version__} on {device_name()}; out {args.out}")
    probe = timing.machine_probe()  # this machine's speed, beside the run's times
    t0 = time.perf_counter()
    results = {}
    bar_factory = lambda desc, total: tqdm(total=total, desc=desc, unit="it", dynamic_ncols=True, file=sys.stdout)
    try:
        # Each env's programs are built (an env's expert row in its first program's init, or
        # a program of its own where no program of the env starts afresh) and submitted to
        # compile while the next env's are built (the first env's tracing starts after its
        # own build, not after every env's: HalfCheetah's takes 4-9 s), all compiling at once
        # in threads (XLA compiles outside the GIL); each runs as soon as its init is
        # compiled, one at a time, the earliest submitted first among those ready, and waits
        # for the rest of its compile where it needs it (Stages).
        # On a CPU backend the programs' runs need the same cores: compiling at once measured
        # no faster there (BENCHMARKS.md), so one at a time; on an accelerator, all at once
        # (the pool starts a thread per program submitted, up to the cores).
        default_workers = 1 if jax.default_backend() == "cpu" else os.cpu_count() or 1
        workers = args.compile_workers or max(1, default_workers)
        switch_s = args.switch_interval or threads.SWITCH_INTERVAL_S
        nice = args.compile_nice if args.compile_nice is not None else (0 if jax.default_backend() == "cpu" else 10)
        t_compile = time.perf_counter()
        # an env's plots are drawn (in this thread, the only one that draws) as soon as its
        # last program has run, while the next env's run
        plotter = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="plots",
                                                        initializer=threads.background("rdj-plots", nice))
        drawn, ran, book = [], [], threading.Lock()

        def run_program(p) -> None:
            out = p.run(bar_factory)
            with book:  # with --runs at-once, programs finish in threads
                results.update({(p.env_name, m): r for m, r in out.items()})
                ran.append(p)
                if all(q in ran for q in programs if q.env_name == p.env_name):
                    mine = {k: r for k, r in results.items() if k[0] == p.env_name}
                    drawn.append(plotter.submit(report.write_plots, args.out, mine, [p.env_name]))
        with plotter, threads.switch_interval(switch_s), concurrent.futures.ThreadPoolExecutor(
                max_workers=workers, initializer=threads.background("rdj-compile", nice)) as pool:
            programs, todo = [], []
            for own in env_programs(args, run):  # a build's failure waits for the compiles under way
                for p in own:
                    programs.append(p)
                    if not p.done:
                        p.run_order = len(todo)  # the programs run in this order: their stages trace in it (TRACE_LOCK)
                        todo.append(p)
                        pool.submit(p.compile)  # its failure reaches the run through p.stages
            workers = min(workers, max(1, len(todo)))  # the compile threads the pool started
            for p in (p for p in programs if p.done):
                run_program(p)
            if args.runs == "at-once":  # each run waits for its own init (Stages)
                run_at_once(todo, run_program)
            # each program runs once its init is compiled (the rest compiles meanwhile: Stages)
            pending = list(todo) if args.runs == "in-turn" else []
            while pending:
                firsts = {p.stages.futures["init"]: p for p in pending}
                ready, _ = concurrent.futures.wait(firsts, return_when=concurrent.futures.FIRST_COMPLETED)
                p = min((firsts[f] for f in ready), key=todo.index)
                pending.remove(p)
                run_program(p)
            for f in drawn:
                f.result()  # a plot's failure is the run's
    except (checkpoint.CheckpointError, BadInput) as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    # compilation alone: from the start of the pool until the last program was compiled
    compile_wall = max((p.compiled_at for p in todo), default=t_compile) - t_compile
    (args.out / "table.md").write_text(report.table_markdown(results, args.preset) + withheld_lines(args))
    total = time.perf_counter() - t0
    by_program = {(p.env_name, tuple(p.methods)): results[(p.env_name, p.lead)] for p in programs}
    compile_s = sum(r.get("compile_time_s") or 0.0 for r in by_program.values())
    summary = {"preset": args.preset, "seeds": args.seeds, "first_seed": args.seed, "envs": args.envs,
               "defaults": args.defaults, "grid_choices": args.applied,
               "grid_choices_withheld": args.withheld,
               "methods": args.methods, "zero_factors": args.zero_factors, "threshold_rows": args.threshold_rows,
               "device": device_name(), "versions": versions(), "wall_time_s": total,
               "compile_time_s": compile_s, "compile_wall_time_s": compile_wall,
               "compile_workers": workers,
               "compile_nice": process_nice(args) if args.compile_in == "processes" else nice,
               "switch_interval_s": switch_s, "compile_stages": args.compile_stages, "runs": args.runs,
               "finish": args.finish, "compile_in": args.compile_in,
               "programs_grouping": args.programs, "programs_by_env": args.program_groups,
               "compiler_options": compiler_options(args.compiler_options), "resumed": bool(args.resume),
               "devices": args.devices or len(jax.devices()), "machine_probe": probe,
               "programs": [{"env": e, "methods": list(ms), "wall_time_s": r["wall_time_s"],
                             "compile_time_s": r.get("compile_time_s"),
                             "compile_parts_s": r.get("compile_parts_s"), "run_time_s": r.get("run_time_s"),
                             "checkpoint_wait_s": r.get("checkpoint_wait_s")}
                            for (e, ms), r in by_program.items()]}
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"done: {len(results)} sessions x {args.seeds} seeds in {total:.0f} s "
          f"(compiling the session programs: {compile_wall:.0f} s with {workers} at once, "
          f"{compile_s:.0f} s added up); "
          f"table {args.out / 'table.md'}, plots {args.out / 'plots'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
