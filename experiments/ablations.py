"""The paper's ablations (Tables 3 and 5, Figs. 6 and 7) on the reporting seeds.

    python -m experiments.ablations [--env racecar,maze,halfcheetah] [--preset paper|quick|tiny]
        [--seeds 8] [--seed 0] [--choices experiments/grid_choices.json] [--out results/ablations-PRESET]
        [--resume] [--devices N] [--max-lanes N] [--stop-after SECONDS] [--tables-only]

Rows, per env, each a variant of a method's chosen hyperparameters (the grid search's
choice for this env and preset where there is one, Table 4's otherwise; the table says which;
where the grid has chosen for some of the three methods of an env and not for the others, all
three keep Table 4's values, as in the benchmark, and a note says so):

* Table 5: RND-DAgger; without MET (W = 0); with a smaller random network (hidden 32 and no
  hidden layer when the chosen one is larger, else hidden 16); with the history changed
  (none when the chosen history is > 0, else 10: the paper's "bigger historical context");
  Lazy-DAgger beside them.
* Table 3: Lazy- and Ensemble-DAgger without MET (W = 0, Table 1's rows) and with MET, W
  from the ``met`` grid (``python -m experiments.grid_search --grid met``), or RND-DAgger's
  chosen W where that grid has not run (the table marks it).
* HalfCheetah: Lazy- and Ensemble-DAgger under the literal zero-factor reading
  (``zero_factor = "literal"``: a factor of 0 is a threshold of 0).

All variants of one method and static shape run in one compiled program (points x seeds,
``experiments/runner/grid_runner.py``), each finished chunk kept for ``--resume``. Output:
``OUT/<env>/<method>/grid.json`` (every row's curves), ``OUT/<env>_ablations.md`` (every
row at the last iteration, then at one dataset size by the benchmark's rule, as a row without
MET may stop short of its quotas) and ``OUT/<env>_ablations.png`` (task performance and
context switches against dataset size).
``--stop-after S`` starts no chunk that would not finish within S seconds and exits with
code 3 (no tables yet) naming the chunks left, as ``experiments.grid_search`` does.
``--tables-only`` writes the tables and curves again from ``--out``'s finished ``grid.json``
files, on any machine and jax version, running nothing (their preset, seeds, evaluation, rows
and grid choices must be those the other arguments make).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time
from typing import Dict, List, Tuple

import numpy as np

from experiments.runner.grid_runner import EXIT_STOPPED  # 3: --stop-after came first

EXIT_BAD_INPUT = 2

# The paper's Table 5 (HalfCheetah) and Table 3 rows: (task performance, context switches)
PAPER = {
    "halfcheetah": {"RND-DAgger": ("2490 ± 160", "708 ± 130"), "RND-DAgger w/o MET": ("2432 ± 175", "1985 ± 215"),
                    "RND-DAgger small network": ("2167 ± 140", "1136 ± 76"),
                    "RND-DAgger history changed": ("2172 ± 290", "554 ± 90"),
                    "Lazy-DAgger": ("2314 ± 278", "312 ± 45"), "Lazy-DAgger + MET": ("2374 ± 325", "78 ± 0"),
                    "Ensemble-DAgger": ("2489 ± 108", "1452 ± 134"), "Ensemble-DAgger + MET": ("2502 ± 228", "315 ± 84")},
    "racecar": {"RND-DAgger": ("0.944 ± 0.014", "368 ± 11"), "Lazy-DAgger": ("0.939 ± 0.025", "3437 ± 89"),
                "Lazy-DAgger + MET": ("0.943 ± 0.011", "759 ± 39"), "Ensemble-DAgger": ("0.952 ± 0.018", "2785 ± 41"),
                "Ensemble-DAgger + MET": ("0.935 ± 0.019", "77 ± 4")},
    "maze": {"RND-DAgger": ("0.717 ± 0.018", "1214 ± 25"), "Lazy-DAgger": ("0.590 ± 0.057", "1238 ± 79"),
             "Lazy-DAgger + MET": ("0.575 ± 0.101", "876 ± 71"), "Ensemble-DAgger": ("0.626 ± 0.045", "2871 ± 94"),
             "Ensemble-DAgger + MET": ("0.707 ± 0.023", "2034 ± 79")},
}


def parse_args(argv=None):
    from experiments.runner import presets
    from experiments.grid_search import DEFAULT_CHOICES
    p = argparse.ArgumentParser(prog="python -m experiments.ablations", description=__doc__.split("\n")[0])
    p.add_argument("--env", default=",".join(presets.ENVS))
    p.add_argument("--preset", default=None)
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--seed", type=int, default=0, help="first reporting seed (default 0)")
    p.add_argument("--choices", default=str(DEFAULT_CHOICES))
    p.add_argument("--out", default=None)
    p.add_argument("--resume", action="store_true")
    p.add_argument("--devices", type=int, default=None)
    p.add_argument("--max-lanes", type=int, default=None)
    p.add_argument("--compile-workers", type=int, default=None)
    p.add_argument("--compiler-options", default="default")
    p.add_argument("--evaluation", default="apart", help="apart or in-collection (as the benchmark's)")
    p.add_argument("--first-fit", default="auto", help="auto, shared or per-point (as the grid search's)")
    p.add_argument("--stop-after", type=float, default=None)
    p.add_argument("--tables-only", action="store_true",
                   help="write the tables and curves from --out's finished grid.json files, running nothing "
                        "(on any machine or jax version)")
    a = p.parse_args(argv)
    from experiments.runner.grid_runner import deadline_of, command_started
    a.deadline = deadline_of(a.stop_after, command_started())
    a.envs = [e for e in a.env.split(",") if e]
    if not a.envs:
        raise ValueError("--env needs at least one name")
    for e in a.envs:
        if e not in presets.ENVS + presets.TEST_ENVS:
            raise ValueError(f"--env: unknown env {e!r}; allowed: {', '.join(presets.ENVS)}")
    if a.seeds < 1:
        raise ValueError(f"--seeds {a.seeds}: allowed values are integers >= 1")
    if a.seed < 0:
        raise ValueError(f"--seed {a.seed}: allowed values are integers >= 0")
    for flag in ("max_lanes", "compile_workers", "devices"):
        v = getattr(a, flag)
        if v is not None and v < 1:
            raise ValueError(f"--{flag.replace('_', '-')} {v}: allowed values are integers >= 1")
    import jax
    gpu = jax.default_backend() != "cpu"
    a.preset = a.preset or ("paper" if gpu else "quick")
    for e in a.envs:
        if a.preset not in presets.ENV_SPECS[e].presets:
            raise ValueError(f"--preset {a.preset!r} is not defined for env {e!r}")
    a.max_lanes = a.max_lanes or (2048 if gpu else 64)
    a.zero_factors, a.threshold_rows = "off", "heldout"
    from experiments.runner.grid_runner import session_flags
    a.overrides = {"zero_factor": "off", "threshold_rows": "heldout", **session_flags(a)}
    a.grid = "ablations"
    a.methods = ["rnd_dagger", "lazy_dagger", "ensemble_dagger"]
    a.out = pathlib.Path(a.out or f"results/ablations-{a.preset}")
    path = pathlib.Path(a.choices)
    if not path.exists() and path.resolve() != DEFAULT_CHOICES.resolve():
        raise ValueError(f"--choices {path}: no such file")
    a.choices_data = json.loads(path.read_text()) if path.exists() else {}
    # the same tuning for the three methods of an env (as the benchmark's): said where withheld
    a.choices_data, a.withheld = presets.same_tuning(a.choices_data, a.envs, a.methods, a.preset, a.overrides)
    for e, w in a.withheld.items():
        print(presets.withheld_note(path, e, w, a.preset, "run the grid search for the others"), file=sys.stderr)
    used = set(range(a.seed, a.seed + a.seeds))
    for e in a.envs:
        for m, c in a.choices_data.get(e, {}).get(a.preset, {}).items():
            clash = sorted(used & set(c["selection_seeds"]))
            if clash:
                raise ValueError(f"--seed {a.seed} --seeds {a.seeds}: seeds {clash[0]}..{clash[-1]} are seeds the "
                                 f"grid search chose {e}/{m} on ({path}); report on other seeds")
    return a


def rows(env: str, args) -> Dict[str, List[Tuple[str, dict]]]:
    """method -> [(row label, point values)], the point on top of the method's chosen values."""
    from experiments.runner import presets
    ch = args.choices_data
    st, dy = presets.method_settings(env, "rnd_dagger", args.preset, args.overrides, ch)
    hidden, layers, hist, w = st["rnd_hidden"], st["rnd_layers"], st["history_length"], dy["min_expert_time"]
    small = {"rnd_hidden": 32, "rnd_layers": 0} if (hidden, layers) != (32, 0) else {"rnd_hidden": 16, "rnd_layers": 0}
    out = {"rnd_dagger": [("RND-DAgger", {}), ("RND-DAgger w/o MET", {"min_expert_time": 0}),
                          ("RND-DAgger small network", small),
                          ("RND-DAgger history changed", {"history_length": 0 if hist > 0 else 10})]}
    for m, name in (("lazy_dagger", "Lazy-DAgger"), ("ensemble_dagger", "Ensemble-DAgger")):
        met, _ = presets.grid_choice(ch, env, f"{m}+met", args.preset, args.overrides)
        w_met = met["min_expert_time"] if met else w
        out[m] = [(name, {"min_expert_time": 0}),
                  (f"{name} + MET" + ("" if met else " (W of RND-DAgger: no met grid)"), {"min_expert_time": w_met})]
    if env == "halfcheetah":
        out["lazy_dagger"].append(("Lazy-DAgger, literal zero factors",
                                   {"min_expert_time": 0, "lazy_beta_h_factor": 0.0, "zero_factor": "literal"}))
        out["ensemble_dagger"].append(("Ensemble-DAgger, literal zero factors",
                                       {"min_expert_time": 0, "ensemble_chi_factor": 0.0, "zero_factor": "literal"}))
    return out


def ran_on(result: dict, labels: List[str]) -> str:
    """The devices a method's rows ran on: each row's (``grid.json`` points record their
    chunk's device), or, for a grid assembled before they did, the method's chunks counted."""
    points = result["points"]
    if all("device" in p for p in points):
        rows: Dict[str, List[str]] = {}
        for p, label in zip(points, labels):
            rows.setdefault(p["device"], []).append(label)
        return "; ".join(f"{', '.join(r)} on {d}" for d, r in rows.items())
    return f"{', '.join(labels)} in chunks on {result.get('device', 'unrecorded')}"


def table_markdown(env: str, results: Dict[str, dict], labels: Dict[str, List[str]], args) -> str:
    from experiments.runner import presets
    from experiments import report
    lines = [f"# Ablations on {env} ({args.preset} preset, seeds {args.seed}-{args.seed + args.seeds - 1}, "
             "mean ± std at the last iteration)", "",
             "| row | task performance | context switches | total expert time | dataset size | short rounds | "
             "paper: task performance | paper: switches |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    paper = PAPER.get(env, {})
    for m, res in results.items():
        for p, label in zip(res["points"], labels[m]):
            f = p["final"]
            perf, sw = np.asarray(f["task_performance"]), np.asarray(f["context_switches"])
            et, ds = np.asarray(f["total_expert_time"]), np.asarray(f["dataset_size"])
            pp, ps = paper.get(label.split(" (")[0], ("", ""))
            lines.append(f"| {label} | {report.fmt(perf.mean(), 'task_performance', env)} ± "
                         f"{report.fmt(perf.std(), 'task_performance', env)} | {sw.mean():.0f} ± {sw.std():.0f} | "
                         f"{et.mean():.0f} ± {et.std():.0f} | {ds.mean():.0f} | {p['short_rounds']} | {pp} | {ps} |")
    lines += ["", "Where the rows ran: " + "; ".join(ran_on(res, labels[m]) for m, res in results.items()
                                                  if res["points"]) + "."]
    lines += equal_size_lines(env, results, labels)
    sources = {m: presets.hyperparameter_sources(env, m, args.preset, args.choices_data, args.overrides)
               for m in results}
    for m in results:  # the "+ MET" rows' W (Table 3), where the met grid chose it
        values, src = presets.grid_choice(args.choices_data, env, f"{m}+met", args.preset, args.overrides)
        if values:
            sources[f"{m} + MET"] = {k: src for k in values}
    lines += ["", "Chosen values' sources (Table 4 where none is named): "
              + "; ".join(f"{m}: {s or 'Table 4'}" for m, s in sources.items()), ""]
    w = getattr(args, "withheld", {}).get(env)
    if w:  # the same tuning for the three methods (presets.same_tuning)
        lines += [f"The grid's choices for {', '.join(w['chosen'])} were not applied: it has none for "
                  f"{', '.join(w['not_chosen'])} on {env} yet, and every method gets the same tuning.", ""]
    return "\n".join(lines)


def equal_size_lines(env: str, results: Dict[str, dict], labels: Dict[str, List[str]]) -> List[str]:
    """Every row at one dataset size, by the benchmark's rule (``report.common_size``): the
    smallest final size among the rows that added at least one round's T in every seed; a
    row that did not (a round cut at the step cap, as without MET) is read at its last
    value and says so. The last-iteration table above compares rows at their own sizes."""
    from experiments import report
    rows = [(label, p["curves"], res["samples_per_iteration"])
            for m, res in results.items() for p, label in zip(res["points"], labels[m])]
    if not rows:
        return []
    final = {i: float(np.min(np.asarray(cv["dataset_size"])[-1])) for i, (_, cv, _) in enumerate(rows)}
    start = {i: float(np.max(np.asarray(cv["dataset_size"])[0])) for i, (_, cv, _) in enumerate(rows)}
    size = report.common_size(final, start, {i: t for i, (_, _, t) in enumerate(rows)})
    lines = ["", f"At equal dataset size, {size:.0f} (each seed's curve read there, linearly between rounds; "
             "mean ± std over seeds):", "",
             "| row | task performance | context switches | total expert time |", "|---|---:|---:|---:|"]
    for i, (label, cv, _) in enumerate(rows):
        perf, sw, et = (report.at_size(cv["dataset_size"], cv[f], size)
                        for f in ("task_performance", "context_switches", "total_expert_time"))
        lines.append(report.size_row(label, env, final[i], size, perf, sw, et))
    return lines


def plot(env: str, results: Dict[str, dict], labels: Dict[str, List[str]], path: pathlib.Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for m, res in results.items():
        for p, label in zip(res["points"], labels[m]):
            cv = p["curves"]
            size = np.asarray(cv["dataset_size"], float).mean(1)
            perf, cs = np.asarray(cv["task_performance"], float), np.asarray(cv["context_switches"], float)
            line, = ax1.plot(size, perf.mean(1), "-o", ms=3, label=label)
            ax1.fill_between(size, perf.mean(1) - perf.std(1), perf.mean(1) + perf.std(1), color=line.get_color(), alpha=0.12)
            ax2.plot(size, cs.mean(1), "-o", ms=3, color=line.get_color(), label=label)
    ax1.set(xlabel="dataset size", ylabel="task performance", title=f"{env}: ablations, task performance")
    ax2.set(xlabel="dataset size", ylabel="context switches (cumulative)", title=f"{env}: context switches")
    ax1.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def finished_results(env: str, plan: Dict[str, List[Tuple[str, dict]]], args) -> Dict[str, dict]:
    """``--tables-only``: each method's ``grid.json`` in ``--out``, refused (ValueError) when
    missing or when its preset, seeds, evaluation, rows or the chosen values they vary (the
    run's ``grid_run.json``) are not those these arguments make."""
    out = {}
    seeds = list(range(args.seed, args.seed + args.seeds))
    marker = args.out / "grid_run.json"
    run = json.loads(marker.read_text()) if marker.exists() else {}
    chosen_then = run.get("choices", {}).get(env)
    chosen_now = args.choices_data.get(env, {}).get(args.preset, {})
    if chosen_then != chosen_now:
        raise ValueError(f"--tables-only: {marker} ran {env} with other grid choices than --choices has now "
                         f"({sorted(chosen_then or {})} there, {sorted(chosen_now)} here); pass the --choices it ran with")
    for m, rws in plan.items():
        path = args.out / env / m / "grid.json"
        if not path.exists():
            raise ValueError(f"--tables-only: {path} is missing; run the ablations (--resume) to finish it")
        res = json.loads(path.read_text())
        want = {"preset": args.preset, "seed_numbers": seeds, "evaluation": args.evaluation,
                "labels": [label for label, _ in rws], "values": [v for _, v in rws]}
        have = {**res, "evaluation": res.get("evaluation", "apart"), "values": [p["values"] for p in res["points"]]}
        diff = [k for k, v in want.items() if have.get(k) != v]
        if diff:
            raise ValueError(f"--tables-only: {path} differs from these arguments in {', '.join(diff)} "
                             f"({'; '.join(f'{k}: {have.get(k)!r} there, {want[k]!r} here' for k in diff)})")
        out[m] = res
    return out


def write_tables(env: str, results: Dict[str, dict], plan: Dict[str, List[Tuple[str, dict]]], args) -> None:
    labels = {m: [label for label, _ in r] for m, r in plan.items()}
    (args.out / f"{env}_ablations.md").write_text(table_markdown(env, results, labels, args))
    plot(env, results, labels, args.out / f"{env}_ablations.png")
    print((args.out / f"{env}_ablations.md").read_text())


def main(argv=None) -> int:
    from experiments.runner import grid_runner
    from experiments.grid_search import check_out
    try:
        args = parse_args(argv)
        if args.tables_only:
            plans = {e: rows(e, args) for e in args.envs}
            done = {e: finished_results(e, plan, args) for e, plan in plans.items()}
            for e, plan in plans.items():
                write_tables(e, done[e], plan, args)
            return 0
        run = {**grid_runner.run_descriptor(args), "choices": {e: args.choices_data.get(e, {}).get(args.preset, {})
                                                               for e in args.envs}}
        run = check_out(args, run)
        plans = {e: rows(e, args) for e in args.envs}
        grids_ = {(e, m): grid_runner.MethodGrid(e, m, args, points=[v for _, v in r], choices=args.choices_data)
                  for e, plan in plans.items() for m, r in plan.items()}
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    import jax
    from experiments.benchmark import TRACE_LOCK, compiler_options, device_name
    grid_runner.start_run(args, run)
    print(f"ablations: preset {args.preset}, envs {','.join(args.envs)}, seeds {args.seed}.."
          f"{args.seed + args.seeds - 1}; jax {jax.__version__} on {device_name()}; out {args.out}", flush=True)
    t0 = time.perf_counter()
    done = {}

    def on_done(mg):
        res = mg.assemble()
        res["labels"] = [label for label, _ in plans[mg.env][mg.method]]
        grid_runner.write_json(mg.folder / "grid.json", res)
        done[(mg.env, mg.method)] = res

    left = grid_runner.run_all(list(grids_.values()), args, compiler_options(args.compiler_options), TRACE_LOCK, on_done)
    if left:
        print(f"stopped after {time.perf_counter() - t0:.0f} s (--stop-after {args.stop_after:g}): {len(left)} "
              f"chunks not started ({', '.join(left)}); rerun with --resume for the rest", flush=True)
        return EXIT_STOPPED
    for e, plan in plans.items():
        write_tables(e, {m: done[(e, m)] for m in plan}, plan, args)
    print(f"done in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    from experiments.runner.grid_runner import run_main
    run_main(main)
