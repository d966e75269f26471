"""Tune every method the same way: Table 4's grid search, one vmap per static combination.

    python -m experiments.grid_search --env racecar[,maze,halfcheetah]
        --method rnd_dagger[,dagger,lazy_dagger,ensemble_dagger] --grid paper|vmappable|small|met
        [--preset paper|quick|tiny] [--seeds 8] [--seed 1000] [--out results/grid-NAME]
        [--axis NAME=v1,v2,...] [--resume] [--devices N] [--max-lanes N] [--compile-workers N] [--choices PATH]
        [--zero-factors off|literal] [--threshold-rows heldout|train] [--stop-after SECONDS]

The grids are data (``experiments/runner/grids.py``). The points of one combination of static
values (sizes, history, N) run together x seeds in one compiled program, in chunks that fit
the device (``experiments/runner/grid_runner.py``); each finished chunk is kept, so ``--resume``
continues a killed grid, across calls. Selection (``rnd_dagger_jax.grid.select``): the best
mean final task performance (the paper's criterion) among points that filled every quota,
ties within one standard error broken by the lower total expert time (then by the better
performance), on seeds the
benchmark does not report (``--seed``, default 1000).

Output: ``OUT/<env>/<method>/grid.json`` (every point: values, per-seed final metrics and
curves; compile and run times per combination), ``OUT/<env>/<method>/heat_*.png``,
``OUT/table.md``, and the choice in ``--choices`` (default ``experiments/grid_choices.json``),
which the benchmark reads as its defaults (``--defaults table4`` keeps Table 4's).
Bad grid names, empty axes, unknown methods or an ``--out`` of another run exit with code 2
before compiling. ``--resume`` may name more envs or methods than the run in ``--out`` had
(each (env, method) grid has its own folder; ``table.md`` lists them all); any other
setting must match. ``--stop-after S`` starts no chunk that would not finish within S
seconds of the command's start (estimated from finished chunks), and exits with code 3,
naming the chunks left for the next ``--resume``, once nothing more fits.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

from experiments.runner.grid_runner import EXIT_STOPPED  # 3: --stop-after came first

EXIT_BAD_INPUT = 2
DEFAULT_CHOICES = pathlib.Path(__file__).parent / "grid_choices.json"


def parse_args(argv=None):
    from experiments.runner import grids, presets
    from rnd_dagger_jax.config import THRESHOLD_ROWS, ZERO_FACTORS
    p = argparse.ArgumentParser(prog="python -m experiments.grid_search", description=__doc__.split("\n")[0])
    p.add_argument("--env", default="racecar")
    p.add_argument("--method", default="rnd_dagger")
    p.add_argument("--grid", default="vmappable")
    p.add_argument("--preset", default=None, help="quick (CPU default) or paper (GPU default), or tiny")
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--seed", type=int, default=1000, help="first selection seed (default 1000: not reported)")
    p.add_argument("--out", default=None, help="output folder (default results/grid-<grid>-<preset>)")
    p.add_argument("--axis", action="append", default=[],
                   help="NAME=v1,v2,...: replace (or add) one axis of the grid; repeatable")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--devices", type=int, default=None, help="devices the points are split over (default 1)")
    p.add_argument("--max-lanes", type=int, default=None,
                   help="points x seeds per device in one chunk (default: 64 on a CPU, 2048 otherwise; "
                        "also bounded by a quarter of the device memory)")
    p.add_argument("--compile-workers", type=int, default=None)
    p.add_argument("--choices", default=str(DEFAULT_CHOICES), help="the choices file to update")
    p.add_argument("--zero-factors", default="off")
    p.add_argument("--threshold-rows", default="heldout")
    p.add_argument("--compiler-options", default="default")
    p.add_argument("--evaluation", default="apart",
                   help="apart or in-collection: where each fit's evaluation runs (as the benchmark's "
                        "--evaluation; the same sessions)")
    p.add_argument("--first-fit", default="auto",
                   help="auto (each seed's D0 and first fit computed once for a program's points where "
                        "they fit alike), shared (an error where they do not) or per-point")
    p.add_argument("--stop-after", type=float, default=None,
                   help="seconds: start no chunk that would not finish within them (default: no limit)")
    a = p.parse_args(argv)

    a.envs = [e for e in a.env.split(",") if e]
    a.methods = [m for m in a.method.split(",") if m]
    if not a.envs or not a.methods:
        raise ValueError("--env and --method need at least one name each")
    for e in a.envs:
        if e not in presets.ENVS + presets.TEST_ENVS:
            raise ValueError(f"--env: unknown env {e!r}; allowed: {', '.join(presets.ENVS)}")
    if a.grid not in grids.GRID_NAMES:
        raise ValueError(f"--grid {a.grid!r}: allowed: {', '.join(grids.GRID_NAMES)}")
    for m in a.methods:
        if m not in presets.METHODS:
            raise ValueError(f"--method: unknown method {m!r}; allowed: {', '.join(grids.GRID_METHODS)}")
        grids.axes_of(a.grid, m)  # no grid for this method: ValueError
    if a.seeds < 2:
        raise ValueError(f"--seeds {a.seeds}: allowed values are integers >= 2 (the selection's "
                         "standard error needs two)")
    if a.seed < 0:
        raise ValueError(f"--seed {a.seed}: allowed values are integers >= 0")
    if a.zero_factors not in ZERO_FACTORS:
        raise ValueError(f"--zero-factors {a.zero_factors!r}: allowed: {', '.join(ZERO_FACTORS)}")
    if a.threshold_rows not in THRESHOLD_ROWS:
        raise ValueError(f"--threshold-rows {a.threshold_rows!r}: allowed: {', '.join(THRESHOLD_ROWS)}")
    from experiments.benchmark import COMPILER_CHOICES
    if a.compiler_options not in COMPILER_CHOICES:
        raise ValueError(f"--compiler-options {a.compiler_options!r}: allowed: {', '.join(COMPILER_CHOICES)}")
    from experiments.runner.grid_runner import deadline_of, command_started, session_flags
    session_overrides = session_flags(a)
    a.deadline = deadline_of(a.stop_after, command_started())
    for flag in ("max_lanes", "compile_workers", "devices"):
        v = getattr(a, flag)
        if v is not None and v < 1:
            raise ValueError(f"--{flag.replace('_', '-')} {v}: allowed values are integers >= 1")
    import jax
    if a.devices is not None and a.devices > len(jax.devices()):
        raise ValueError(f"--devices {a.devices}: allowed 1..{len(jax.devices())} (devices visible)")
    gpu = jax.default_backend() != "cpu"
    a.preset = a.preset or ("paper" if gpu else "quick")
    for e in a.envs:
        if a.preset not in presets.ENV_SPECS[e].presets:
            raise ValueError(f"--preset {a.preset!r} is not defined for env {e!r}; allowed: "
                             + ", ".join(presets.ENV_SPECS[e].presets))
    a.axes = parse_axes(a.axis)
    a.max_lanes = a.max_lanes or (2048 if gpu else 64)
    a.overrides = {"zero_factor": a.zero_factors, "threshold_rows": a.threshold_rows, **session_overrides}
    a.out = pathlib.Path(a.out or f"results/grid-{a.grid}-{a.preset}")
    a.choices = pathlib.Path(a.choices)
    return a


def parse_axes(items) -> dict:
    """``["lambda_factor=2,3", ...]`` -> ``{"lambda_factor": [2.0, 3.0]}`` (ints for int fields)."""
    import dataclasses
    from rnd_dagger_jax import SessionConfig, grid
    from rnd_dagger_jax.config import INT_FIELDS
    kinds = {f.name: f.type for f in dataclasses.fields(SessionConfig)}
    ints = set(INT_FIELDS)
    out = {}
    for item in items:
        name, sep, values = item.partition("=")
        if not sep:
            raise ValueError(f"--axis {item!r}: allowed: NAME=v1,v2,... (a HyperParams or SessionConfig field)")
        is_int = name in ints or kinds.get(name) == "int"
        try:
            out[name] = [int(v) if is_int else float(v) for v in values.split(",") if v.strip()]
        except ValueError:
            raise ValueError(f"--axis {item!r}: values must be {'integers' if is_int else 'numbers'}")
    if out:
        grid.validate_axes(out)
    return out


EXTENSIBLE = ("envs", "methods")  # a resumed grid may add to these; every other setting must match


def check_out(args, run: dict) -> dict:
    """Refuse an ``--out`` that holds another run (or any run, without ``--resume``); returns
    the run descriptor to record (a resume that adds envs or methods records their union)."""
    marker = args.out / "grid_run.json"
    if args.out.exists() and any(args.out.iterdir()):
        if not marker.exists():
            raise ValueError(f"--out {args.out} is not empty and holds no grid search; choose another --out")
        old = json.loads(marker.read_text())
        if not args.resume:
            raise ValueError(f"--out {args.out} already holds a grid search; pass --resume to continue it "
                             "or choose another --out")
        diff = sorted(k for k in set(old) | set(run) if k not in EXTENSIBLE and old.get(k) != run.get(k))
        if diff:
            raise ValueError(f"--out {args.out} holds a different grid search (differs in: {', '.join(diff)}); "
                             "choose another --out")
        return {**run, **{k: old.get(k, []) + [v for v in run[k] if v not in old.get(k, [])] for k in EXTENSIBLE
                          if k in run}}
    return run


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        from experiments.runner import grid_runner
        run = check_out(args, grid_runner.run_descriptor(args))
        method_grids = [grid_runner.MethodGrid(e, m, args) for e in args.envs for m in args.methods]
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT

    import jax
    from experiments.benchmark import TRACE_LOCK, compiler_options, device_name
    grid_runner.start_run(args, run)
    n_points = sum(len(mg.points) for mg in method_grids)
    n_combos = sum(len(mg.combinations) for mg in method_grids)
    print(f"grid_search: {args.grid} grid, preset {args.preset}, {n_points} points x {args.seeds} seeds "
          f"(seeds {args.seed}..{args.seed + args.seeds - 1}) in {n_combos} programs; jax {jax.__version__} "
          f"on {device_name()}; out {args.out}", flush=True)
    for mg in method_grids:
        for s in mg.skipped:
            print(f"  skipped {mg.env}/{mg.method} {s['values']}: {s['reason']}")
    t0 = time.perf_counter()
    finished = {}

    def on_done(mg):
        res = mg.assemble()
        grid_runner.write_json(mg.folder / "grid.json", res)
        grid_runner.heat_maps(res, mg.folder)
        grid_runner.update_choices(args.choices, res, args.out)
        finished[(mg.env, mg.method)] = res
        c = res["choice"]
        print(f"  {mg.env}/{mg.method}: chose {c['values']} (task performance {c['task_performance'][0]:.3f} "
              f"± {c['task_performance'][1]:.3f}, {len(c['tied'])} tied)", flush=True)

    left = grid_runner.run_all(method_grids, args, compiler_options(args.compiler_options), TRACE_LOCK, on_done)
    results = []
    for path in sorted(args.out.glob("*/*/grid.json")):
        results.append(json.loads(path.read_text()))
    (args.out / "table.md").write_text(grid_runner.table_markdown(results))
    if left:
        print(f"stopped after {time.perf_counter() - t0:.0f} s (--stop-after {args.stop_after:g}): "
              f"{len(left)} chunks not started ({', '.join(left)}); the finished ones are kept: rerun with "
              f"--resume for the rest; {args.out / 'table.md'} lists the finished grids", flush=True)
        return EXIT_STOPPED
    print(f"done in {time.perf_counter() - t0:.0f} s: {args.out / 'table.md'}; choices in {args.choices}")
    return 0


if __name__ == "__main__":
    from experiments.runner.grid_runner import run_main
    run_main(main)
