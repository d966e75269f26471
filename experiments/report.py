"""Tables (the paper's Table 1 and Table 6, ours beside theirs) and plots (Fig. 3, Fig. 4/8)."""

from __future__ import annotations

import pathlib
import sys
from typing import Dict, List, Optional, Tuple

import numpy as np

from experiments.runner import presets

LOWER_IS_BETTER = {"context_switches": True, "total_expert_time": True, "task_performance": False}


def last(result: dict, field: str) -> np.ndarray:
    return np.asarray(result["iterations"][-1][field], dtype=float)


def fmt(x: float, field: str, env: str) -> str:
    if field == "task_performance" and presets.ENV_SPECS[env].task_metric == "success":
        return f"{x:.3f}"
    return f"{x:.0f}"


def _ranked_cells(results, envs, methods, field, skip=()):
    """Cells 'mean ± std' with the best in bold and the second underlined, per env column."""
    cells = {}
    for env in envs:
        means = {}
        for m in methods:
            r = results.get((env, m))
            if r is None or m in skip:
                continue
            v = last(r, field)
            means[m] = (v.mean(), v.std(), " †" if short_rounds(r) else "")
        ranked = sorted({round(means[m][0], 6) for m in means if m != "expert"},
                        reverse=not LOWER_IS_BETTER[field])
        for m, (mu, sd, mark) in means.items():
            text = f"{fmt(mu, field, env)} ± {fmt(sd, field, env)}"
            rank = ranked.index(round(mu, 6)) if m != "expert" else None
            if rank == 0:  # ties share a rank
                text = f"**{text}**"
            elif rank == 1:
                text = f"<u>{text}</u>"
            cells[(env, m)] = text + mark
    return cells


def table_markdown(results: Dict[Tuple[str, str], dict], preset: str) -> str:
    envs = sorted({e for e, _ in results}, key=lambda e: (presets.ENVS + presets.TEST_ENVS).index(e))
    methods = [m for m in presets.METHODS if any((e, m) in results for e in envs)]
    no_switch = ("expert", "bc", "dagger")  # the paper prints "-" for these
    perf = _ranked_cells(results, envs, methods, "task_performance")
    cs = _ranked_cells(results, envs, methods, "context_switches", skip=no_switch)
    tet = _ranked_cells(results, envs, methods, "total_expert_time", skip=("expert", "bc"))
    seeds = next(iter(results.values()))["seeds"]
    head = " | ".join(envs)
    head2 = " | ".join(f"perf: {e}" for e in envs) + " | " + " | ".join(f"switches: {e}" for e in envs)
    lines = [f"# Results ({preset} preset, {seeds} seeds, mean ± std at the last iteration)", "",
             "Task performance: success rate (racecar, maze) or return (halfcheetah). "
             "**Best**, <u>second best</u> (the expert row is a reference, not ranked). "
             "†: some rounds stopped short of their quota T (see the protocol table).", "",
             "## Table 1: task performance and context switches (ours)", "",
             f"| method | {head2} |", "|---|" + "---|" * (2 * len(envs))]
    for m in methods:
        row = [perf.get((e, m), "") for e in envs] + [cs.get((e, m), "-") for e in envs]
        lines.append(f"| {presets.METHOD_NAMES[m]} | " + " | ".join(row) + " |")
    lines += ["", "## Table 6: total expert time in frames (ours)", "", f"| method | {head} |",
              "|---|" + "---|" * len(envs)]
    for m in methods:
        if m in ("expert", "bc"):
            continue
        lines.append(f"| {presets.METHOD_NAMES[m]} | " + " | ".join(tet.get((e, m), "") for e in envs) + " |")
    lines += ["", "## The paper's numbers (Table 1 and Table 6)", "",
              f"| method | {head2} |", "|---|" + "---|" * (2 * len(envs))]
    for m in methods:
        p = presets.PAPER_TABLE1["task_performance"].get(m, {})
        c = presets.PAPER_TABLE1["context_switches"].get(m, {})
        lines.append(f"| {presets.METHOD_NAMES[m]} | " + " | ".join(p.get(e, "") for e in envs) + " | "
                     + " | ".join(c.get(e, "-") for e in envs) + " |")
    lines += ["", f"| total expert time (paper) | {head} |", "|---|" + "---|" * len(envs)]
    for m, row in presets.PAPER_TABLE6.items():
        lines.append(f"| {presets.METHOD_NAMES[m]} | " + " | ".join(row.get(e, "") for e in envs) + " |")
    lines += protocol_markdown(results, envs, methods)
    lines += equal_size_markdown(results, envs, methods)
    lines += ["", "## Ran on", ""]
    machines: Dict[Tuple[str, str], list] = {}
    for (e, m), r in sorted(results.items(), key=lambda kv: (envs.index(kv[0][0]), methods.index(kv[0][1]))):
        machines.setdefault((r["device"], r["jax_version"]), []).append(f"{e}/{m}")
    for (device, jax_version), sessions in machines.items():
        lines.append(f"- {device}, jax {jax_version}: {', '.join(sessions)}")
    return "\n".join(lines) + "\n"


COLLECTING = ("dagger", "lazy_dagger", "ensemble_dagger", "hg_dagger", "rnd_dagger")


def _rounds(result: dict, field: str) -> np.ndarray:
    """``[rounds, seeds]`` of a per-round field over the collection rounds (iterations 1..K);
    an older result without the field gives an empty array."""
    its = result["iterations"][1:]
    if not its or field not in its[0]:
        return np.zeros((0, 0))
    return np.asarray([it[field] for it in its], dtype=float)


def short_rounds(result: dict) -> int:
    """(round, seed) pairs whose collection stopped short of its quota T."""
    if result["method"] not in COLLECTING:
        return 0
    labels = _rounds(result, "labels_added")
    quota = result["config"].get("samples_per_iteration")
    return int(np.sum(labels < quota)) if labels.size and quota else 0


def protocol_markdown(results, envs, methods) -> list:
    """What each collecting method's rounds did: the quota filled or not, episodes, how far
    into an episode collection went, the alarm rate, non-finite measures and returns."""
    rows, cut = [], []
    for env in envs:
        for m in methods:
            r = results.get((env, m))
            if r is None or m not in COLLECTING or not _rounds(r, "labels_added").size:
                continue
            n_cut = int(_rounds(r, "episodes_cut").sum())
            if n_cut:
                cut.append(f"{env} {presets.METHOD_NAMES[m]}: {n_cut}")
            labels, frames = _rounds(r, "labels_added"), _rounds(r, "round_frames")
            alarm = _rounds(r, "alarm_frames") / np.maximum(frames, 1)
            quota = r["config"].get("samples_per_iteration")
            rate = " / ".join(f"{100 * a:.0f}" for a in alarm.mean(1)) if m != "dagger" else "-"
            bad_m = int(_rounds(r, "nonfinite_measures").sum())
            bad_r = int(sum(sum(it.get("nonfinite_returns", [0])) for it in r["iterations"]))
            bad_o = int(sum(sum(it.get("nonfinite_obs", [0])) for it in r["iterations"]))
            oob = int(sum(sum(it.get("labels_out_of_bounds", [0])) for it in r["iterations"]))
            rows.append(
                f"| {env} | {presets.METHOD_NAMES[m]} | {quota} | {int(labels.min())} | {short_rounds(r)} "
                f"| {_rounds(r, 'episodes_finished').mean():.1f} | {_rounds(r, 'frame_reached').mean():.0f} "
                f"| {frames.mean():.0f} | {rate} | {bad_m} | {bad_r} | {bad_o} | {oob} |")
    if not rows:
        return []
    n_seeds = next(iter(results.values()))["seeds"]
    return ["", "## Collection protocol: what each round did", "",
            "Every round starts from fresh resets and runs whole episodes until T labels are in "
            f"(per seed; means over the rounds and {n_seeds} seeds). *short*: (round, seed) pairs that hit the "
            "step cap before T; *alarm %*: frames on which the method's trigger fired, per round; "
            "*non-finite*: frames whose gate measure was NaN/inf (the expert drove them) and "
            "evaluation episodes whose return was not finite, frames whose observation was not "
            "finite; *out of bounds*: expert labels outside the action space (D0's included).", "",
            "| env | method | T | fewest labels in a round | short | episodes finished / round "
            "| furthest frame / round | frames / round | alarm % per round | non-finite measures | non-finite returns "
            "| non-finite observations | labels out of bounds |",
            "|---|---|---:|---:|---:|---:|---:|---:|---|---:|---:|---:|---:|"] + rows + (
        ["", "Episodes cut at `SessionConfig.episode_limit` before the env ended them (all rounds "
         "and seeds; not counted as finished): " + "; ".join(cut) + "."] if cut else [])


def at_size(sizes, values, size: float) -> np.ndarray:
    """Per seed: ``values`` ``[K+1, seeds]`` read at dataset size ``size`` along each seed's
    curve of ``sizes`` (linear between rounds; a seed that stopped below it: its last value)."""
    x, y = np.asarray(sizes, float), np.asarray(values, float)
    return np.asarray([np.interp(size, x[:, j], y[:, j]) for j in range(x.shape[1])])


def _at_size(result: dict, field: str, size: float) -> np.ndarray:
    """Per seed: ``field`` interpolated at dataset size ``size`` along the seed's curve."""
    its = result["iterations"]
    return at_size([it["dataset_size"] for it in its], [it[field] for it in its], size)


def common_size(final: dict, start: dict, quota: dict) -> float:
    """The equal dataset size of curves keyed alike in the three dicts (each one's smallest
    final size over seeds, its largest first size, its quota T): the smallest final size
    among those that added at least one T in every seed (one that did not would pin every
    curve to D0), of all of them when none did."""
    setting = [k for k in final if final[k] >= start[k] + quota[k]] or list(final)
    return min(final[k] for k in setting)


def size_row(name: str, env: str, reached: float, size: float, perf, switches, expert_time) -> str:
    """A row of an equal-size table: per-seed values read at ``size`` (``switches`` None: "-"),
    the name saying when the curve reached only ``reached`` (its last value)."""
    short = "" if reached >= size else f" (reached only {reached:.0f}: its last value)"
    sw = "-" if switches is None else f"{switches.mean():.0f} ± {switches.std():.0f}"
    return (f"| {name}{short} | {fmt(perf.mean(), 'task_performance', env)} ± {fmt(perf.std(), 'task_performance', env)}"
            f" | {sw} | {expert_time.mean():.0f} ± {expert_time.std():.0f} |")


def equal_size_markdown(results, envs, methods) -> list:
    """The collecting methods at the same dataset size, per env: the largest size every one
    of them reached (in every seed), each curve read there (linear between rounds). A method
    that did not add one round's quota T in some seed does not set that size (it would pin
    every method to D0); it is listed with the size it reached."""
    lines = ["", "## At equal dataset size", "",
             "Per env, the largest dataset size that every collecting method reached in every seed "
             "(the final size when every quota was filled); each seed's curve is read there "
             "(linearly between rounds). Mean ± std over seeds. A method that added less than one "
             "round's T in some seed does not set the size, and is named below its table.", ""]
    any_row = False
    for env in envs:
        got = [m for m in methods if m in COLLECTING and (env, m) in results]
        if not got:
            continue
        final = {m: float(np.min(last(results[(env, m)], "dataset_size"))) for m in got}
        start = {m: float(np.max(results[(env, m)]["iterations"][0]["dataset_size"])) for m in got}
        quota = {m: results[(env, m)]["config"].get("samples_per_iteration") or 0 for m in got}
        size = common_size(final, start, quota)
        lines += [f"**{env}** at dataset size {size:.0f}:", "",
                  "| method | task performance | context switches | total expert time |", "|---|---|---:|---:|"]
        for m in got:
            r = results[(env, m)]
            perf, cs, tet = (_at_size(r, f, size) for f in ("task_performance", "context_switches", "total_expert_time"))
            lines.append(size_row(presets.METHOD_NAMES[m], env, final[m], size, perf, None if m == "dagger" else cs, tet))
        lines.append("")
        any_row = True
    return lines if any_row else []


COLORS = {"expert": "black", "bc": "tab:gray", "dagger": "tab:purple", "lazy_dagger": "tab:orange",
          "ensemble_dagger": "tab:green", "hg_dagger": "tab:brown", "rnd_dagger": "tab:blue"}


def plot_curves(results, out: pathlib.Path, envs=None) -> list:
    """Per env (of ``envs``; None: every env of ``results``): task performance and context
    switches against dataset size (Fig. 3)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for env in sorted({e for e, _ in results} if envs is None else envs):
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4))
        for m in presets.METHODS:
            r = results.get((env, m))
            if r is None:
                continue
            its = r["iterations"]
            perf = np.array([it["task_performance"] for it in its], float)
            if m == "expert":
                ax1.axhline(perf.mean(), color=COLORS[m], ls="--", label=presets.METHOD_NAMES[m])
                continue
            size = np.array([it["dataset_size"] for it in its], float).mean(1)
            cs = np.array([it["context_switches"] for it in its], float)
            ax1.plot(size, perf.mean(1), "-o", ms=3, color=COLORS[m], label=presets.METHOD_NAMES[m])
            ax1.fill_between(size, perf.mean(1) - perf.std(1), perf.mean(1) + perf.std(1), color=COLORS[m], alpha=0.15)
            if m not in ("bc", "dagger"):
                ax2.plot(size, cs.mean(1), "-o", ms=3, color=COLORS[m], label=presets.METHOD_NAMES[m])
                ax2.fill_between(size, cs.mean(1) - cs.std(1), cs.mean(1) + cs.std(1), color=COLORS[m], alpha=0.15)
        ax1.set(xlabel="dataset size", ylabel="task performance", title=f"{env}: task performance")
        ax2.set(xlabel="dataset size", ylabel="context switches (cumulative)", title=f"{env}: context switches")
        ax1.legend(fontsize=8)
        ax2.legend(fontsize=8)
        fig.tight_layout()
        path = out / f"{env}_curves.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths


def plot_interventions(run_dir: pathlib.Path, results, out: pathlib.Path, envs=None) -> list:
    """One map per (env, method) from the saved traces (same seed, same iteration), for the
    envs of ``envs`` (None: all)."""
    paths = []
    for (env, method) in results:
        if envs is not None and env not in envs:
            continue
        trace = run_dir / env / method / "trace.npz"
        spec = presets.ENV_SPECS[env]
        if method not in ("rnd_dagger", "lazy_dagger", "ensemble_dagger") or not trace.exists() or spec.render is None:
            continue
        d = np.load(trace)
        env_obj = None
        path = out / f"{env}_{method}_interventions.png"
        spec.render(d["pos"], d["expert"].astype(bool), d["done"].astype(bool), str(path),
                    title=f"{env}: {presets.METHOD_NAMES[method]} (seed 0, collection round "
                          f"{run_dir_picture_iteration(run_dir)})", env=env_obj)
        paths.append(path)
    return paths


def run_dir_picture_iteration(run_dir: pathlib.Path) -> int:
    import json
    return json.loads((pathlib.Path(run_dir) / "run.json").read_text()).get("picture_iteration", 1)


def write_all(run_dir: pathlib.Path, results, preset: str) -> None:
    run_dir = pathlib.Path(run_dir)
    (run_dir / "table.md").write_text(table_markdown(results, preset))
    write_plots(run_dir, results)


def write_plots(run_dir: pathlib.Path, results, envs=None) -> list:
    """The curves and intervention maps of ``envs`` (None: every env of ``results``) into
    ``run_dir/plots``: what an env's plots need is its own sessions, so the benchmark draws
    them while the next env's programs run."""
    plots = pathlib.Path(run_dir) / "plots"
    plots.mkdir(exist_ok=True)
    return plot_curves(results, plots, envs) + plot_interventions(run_dir, results, plots, envs)


def load_results(run_dir: pathlib.Path) -> Dict[Tuple[str, str], dict]:
    """Every ``<env>/<method>/metrics.json`` under a run folder."""
    import json
    out = {}
    for path in sorted(pathlib.Path(run_dir).glob("*/*/metrics.json")):
        r = json.loads(path.read_text())
        out[(r["env"], r["method"])] = r
    return out


def split_spec(spec) -> Tuple[pathlib.Path, Optional[List[str]]]:
    """``DIR`` -> (DIR, None); ``DIR:ENV[,ENV]`` -> (DIR, [ENV, ...]), each env a known one."""
    text = str(spec)
    if ":" not in text:
        return pathlib.Path(text), None
    folder, envs = text.rsplit(":", 1)
    taken = [e for e in envs.split(",") if e]
    known = presets.ENVS + presets.TEST_ENVS
    bad = [e for e in taken if e not in known]
    if not taken or bad:
        raise ValueError(f"{text}: after ':' give envs of {', '.join(known)}"
                         + (f" (got {', '.join(map(repr, bad))})" if bad else " (got none)"))
    return pathlib.Path(folder), taken


def merge(run_dirs, out: pathlib.Path) -> Dict[Tuple[str, str], dict]:
    """Gather runs of one preset made apart (one env per device call, say) into ``out``:
    their metrics and traces, a ``run.json`` and ``summary.json`` that name the parts, then
    the table and plots of the whole.

    A folder given as ``DIR:ENV[,ENV]`` brings only those envs' sessions (an env rerun
    elsewhere, say, with other choices). Its run times cover envs left out, so they are not
    added up: ``summary.json`` lists such a folder under ``parts_with_envs_left_out``, with
    the envs taken, and gives no total."""
    import json
    import shutil
    out = pathlib.Path(out)
    specs = [split_spec(d) for d in run_dirs]
    if any(d.resolve() == out.resolve() for d, _ in specs):
        raise ValueError(f"--out {out} is one of the folders to merge; choose another --out")
    results, runs, summaries, without, left_out = {}, [], [], [], []
    for d, taken in specs:
        part = load_results(d)
        if not part:
            raise ValueError(f"{d} holds no <env>/<method>/metrics.json")
        held = list(dict.fromkeys(e for e, _ in part))
        if taken is not None:
            missing = [e for e in taken if e not in held]
            if missing:
                raise ValueError(f"{d} holds no sessions of {', '.join(map(repr, missing))}; "
                                 f"it holds: {', '.join(held)}")
            part = {k: v for k, v in part.items() if k[0] in taken}
        partial = taken is not None and len(taken) < len(held)
        clash = sorted(set(part) & set(results))
        if clash:
            raise ValueError(f"{d} repeats sessions of an earlier folder: {clash}")
        results.update(part)
        r = json.loads((d / "run.json").read_text())
        for one in r.get("parts", [r]):  # a merged folder counts as its parts
            if partial:
                one = {**one, "envs": [e for e in one["envs"] if e in taken], "envs_taken_from": str(d)}
            runs.append(one)
        if partial:
            left_out.append({"folder": str(d), "envs_taken": list(taken)})
        elif (d / "summary.json").exists():
            summaries.append(json.loads((d / "summary.json").read_text()))
            without += summaries[-1].get("parts_without_summary", [])
        else:
            without.append(str(d))
        for (env, method) in part:
            dst = out / env / method
            dst.mkdir(parents=True, exist_ok=True)
            for name in ("metrics.json", "trace.npz"):
                if (d / env / method / name).exists():
                    shutil.copy2(d / env / method / name, dst / name)
    presets_used = {r["preset"] for r in results.values()}
    if len(presets_used) != 1:
        raise ValueError(f"the runs mix presets {sorted(presets_used)}; merge runs of one preset")
    pictures = {r.get("picture_iteration", 1) for r in runs}
    envs = list(dict.fromkeys(e for r in runs for e in r["envs"]))  # each once, in order
    jax_versions = sorted({r["jax_version"] for r in results.values()})
    devices = sorted({r["device"] for r in results.values()})
    run = {**runs[0], "envs": envs, "picture_iteration": min(pictures),
           # parts may have run on other machines or versions: say so, never one of them
           "jax_version": jax_versions[0] if len(jax_versions) == 1 else jax_versions,
           "devices": devices, "merged_from": [str(d) for d in run_dirs], "parts": runs}
    (out / "run.json").write_text(json.dumps(run, indent=1))
    # Times add up per machine only; a part stopped before its summary has none to add.
    # A merged folder's summary brings its parts (and the parts it lacked) along.
    parts = [p for sm in summaries for p in sm.get("parts", [sm])]
    by_device: Dict[str, Dict[str, float]] = {}
    for sm in parts:
        t = by_device.setdefault(sm["device"], {"wall_time_s": 0.0, "compile_time_s": 0.0})
        t["wall_time_s"] += sm["wall_time_s"]
        t["compile_time_s"] += sm.get("compile_time_s", 0.0)
    summary = {"merged_from": [str(d) for d in run_dirs], "parts": parts, "by_device": by_device,
               "parts_without_summary": without, "parts_with_envs_left_out": left_out}
    if len(by_device) == 1 and not without and not left_out:
        summary.update(next(iter(by_device.values())))
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    write_all(out, results, presets_used.pop())
    return results


def main(argv=None) -> int:
    import argparse
    p = argparse.ArgumentParser(prog="python -m experiments.report",
                                description="Merge benchmark runs of one preset and write their table and plots.")
    p.add_argument("runs", nargs="+", help="benchmark output folders; DIR:ENV[,ENV] takes only those envs' sessions")
    p.add_argument("--out", required=True, help="folder of the merged run")
    args = p.parse_args(argv)
    try:
        results = merge(args.runs, args.out)
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"merged {len(results)} sessions into {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
