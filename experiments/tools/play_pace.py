"""How fast a play session ran against its clock: the pace each round's frames reached.

    python -m experiments.tools.play_pace results/play-racecar-rnd_dagger-oracle

Reads the frame records of a ``python -m experiments.play`` folder (``frames/round_NN.jsonl``
and ``metrics.json``'s ``play`` block). For each round and pace (``real``: 10 decisions a
second; ``fast``: ``--speedup`` times that), it takes the interval between consecutive
frames of that pace in the same episode, leaving out those that end in a countdown, and
prints their count, median, mean and 90th percentile (ms), the speed reached (0.1 s / the
mean interval, as a multiple of real time) against the one asked for, and the frames whose
lateness moved the cadence (``slip_s`` > 0). Run the session with ``--clock real``: a
virtual clock reaches its pace by construction.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
from typing import Dict, List

import numpy as np

from experiments.runner.cli import EXIT_BAD_INPUT
from experiments.runner.play.clock import DECISION_HZ, FAST, REAL, frame_seconds
from experiments.runner.play.records import frame_files, read_jsonl


def pace_rows(frames: List[dict], speedup: float) -> List[Dict]:
    """One row per (round, pace) of ``frames`` (a session's records, in order)."""
    out = []
    for rnd in sorted({f["round"] for f in frames}):
        rows = [f for f in frames if f["round"] == rnd]
        for pc in (REAL, FAST):
            gaps, slips = [], 0
            for a, b in zip(rows, rows[1:]):
                if a["pace"] == pc and b["pace"] == pc and a["episode"] == b["episode"] and not b["countdown_s"]:
                    gaps.append(b["t_s"] - a["t_s"])
                    slips += b.get("slip_s", 0.0) > 0
            if not gaps:
                continue
            g = np.asarray(gaps)
            out.append({"round": rnd, "pace": pc, "intervals": len(g), "median_ms": float(np.median(g) * 1e3),
                        "mean_ms": float(g.mean() * 1e3), "p90_ms": float(np.percentile(g, 90) * 1e3),
                        "reached_x": float(1.0 / (DECISION_HZ * g.mean())),
                        "asked_x": float(1.0 / (DECISION_HZ * frame_seconds(pc, speedup))), "slips": int(slips)})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", help="a play session's --out folder")
    args = ap.parse_args(argv)
    folder = pathlib.Path(args.folder)
    files = frame_files(folder) if folder.is_dir() else []
    if not files or not (folder / "metrics.json").exists():
        print(f"play_pace: {folder} has no frames/round_NN.jsonl and metrics.json (a play session's --out)",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    play = json.loads((folder / "metrics.json").read_text())["play"]
    frames = [r for f in files for r in read_jsonl(f)]
    print(f"{folder}: clock {play['clock']}, --speedup {play['speedup']:g}, {len(frames)} frames")
    print("round  pace  intervals  median ms  mean ms  p90 ms  reached x  asked x  slips")
    for r in pace_rows(frames, play["speedup"]):
        print(f"{r['round']:5d}  {r['pace']:4s}  {r['intervals']:9d}  {r['median_ms']:9.3f}  {r['mean_ms']:7.3f}"
              f"  {r['p90_ms']:6.3f}  {r['reached_x']:9.2f}  {r['asked_x']:7.2f}  {r['slips']:5d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
