"""The session's figures, from ``metrics.json`` (this session's and, where they exist, the
play sessions of the same env in sibling folders, to compare methods):

* ``person_time.png``: the person's time per session, driven and watched (the paper's
  Fig. 5b: RND-DAgger against HG-DAgger), and the time watched against the dataset size;
* ``performance_vs_dataset.png``: the policy's task performance alone against the dataset
  size after each round.
"""

from __future__ import annotations

import json
import pathlib
from typing import List, Tuple

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

METHOD_NAMES = {"rnd_dagger": "RND-DAgger", "hg_dagger": "HG-DAgger"}
METHOD_COLOURS = {"rnd_dagger": "tab:blue", "hg_dagger": "tab:orange"}


def play_runs(out) -> List[Tuple[pathlib.Path, dict]]:
    """This session's metrics first, then those of sibling folders holding a play session of
    the same env (sorted by name)."""
    out = pathlib.Path(out)
    mine = json.loads((out / "metrics.json").read_text())
    runs = [(out, mine)]
    for p in sorted(out.parent.glob("*/metrics.json")):
        if p.parent.resolve() == out.resolve():
            continue
        try:
            m = json.loads(p.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        if "play" in m and m.get("env") == mine["env"] and m.get("iterations"):
            runs.append((p.parent, m))
    return runs


def _label(folder: pathlib.Path, m: dict, runs) -> str:
    name = METHOD_NAMES.get(m["method"], m["method"])
    same = sum(r[1]["method"] == m["method"] for r in runs)
    return f"{name}\n{folder.name}" if same > 1 else name


def _num(v) -> float:
    return float("nan") if v is None else float(v)


def write_figures(out) -> List[pathlib.Path]:
    out = pathlib.Path(out)
    runs = play_runs(out)
    env = runs[0][1]["env"]
    paths = []

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    labels = [_label(f, m, runs) for f, m in runs]
    xs = range(len(runs))
    longest = max(m["play"]["person_watch_s"] for _, m in runs)
    unit, per = ("min", 60.0) if longest >= 120 else ("s", 1.0)
    drive = [m["play"]["person_drive_s"] / per for _, m in runs]
    watch = [m["play"]["person_watch_s"] / per for _, m in runs]
    colours = [METHOD_COLOURS.get(m["method"], "tab:gray") for _, m in runs]
    ax.bar([x - 0.2 for x in xs], watch, width=0.4, color=colours, alpha=0.45, label="watched")
    ax.bar([x + 0.2 for x in xs], drive, width=0.4, color=colours, label="driven")
    for x, w, d in zip(xs, watch, drive):
        ax.text(x - 0.2, w, f"{w:.1f}", ha="center", va="bottom", fontsize=8)
        ax.text(x + 0.2, d, f"{d:.1f}", ha="center", va="bottom", fontsize=8)
    ax.set_xticks(list(xs), labels, fontsize=8)
    ax.set_ylabel(f"person's time ({unit})")
    ax.set_title(f"{env}: the person's time (cf. the paper's Fig. 5b)", fontsize=10)
    ax.legend(fontsize=8)
    for (folder, m), label in zip(runs, labels):
        it = m["iterations"]
        ax2.plot([r["dataset_size"][0] for r in it], [r.get("person_watch_s", [0.0])[0] / per for r in it],
                 marker="o", color=METHOD_COLOURS.get(m["method"], "tab:gray"), label=label.replace("\n", " "))
    ax2.set_xlabel("dataset size (labels)")
    ax2.set_ylabel(f"time watched so far ({unit})")
    ax2.set_title("the person's time against the dataset", fontsize=10)
    ax2.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "person_time.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for (folder, m), label in zip(runs, labels):
        it = m["iterations"]
        ax.plot([r["dataset_size"][0] for r in it], [_num(r["task_performance"][0]) for r in it], marker="o",
                color=METHOD_COLOURS.get(m["method"], "tab:gray"), label=label.replace("\n", " "))
    metric = runs[0][1]["config"].get("task_metric", "success")
    ax.set_xlabel("dataset size (labels)")
    ax.set_ylabel(f"task performance ({metric} of the policy alone)")
    ax.set_title(f"{env}: task performance against dataset size", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "performance_vs_dataset.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths
