"""Where a compiled call's device time goes: one call under ``jax.profiler.trace`` (its
Perfetto export, ``perfetto_trace.json.gz``), summarised from the trace's device lanes.

``trace_call`` runs an already compiled call once inside a trace; ``summarize`` reads the
trace: the events on the device's streams (process ``/device:GPU:N``, threads
``Stream ...``; every thread of the device process if none is so named) are its kernels and
copies. It reports how many there were, how long the device was busy (the union of their
intervals, so overlapping streams count once) against the span from the first to the last,
the copies (names with ``memcpy``/``memset``: device-to-device copies of loop carries, and
the host's reads, such as a ``while`` loop's condition each trip), and the kernels by total time. ``profile_iteration --trace DIR`` prints this
for a round's collection, evaluation and learning, so that a phase's distance from its floor
can be read as launches (many short kernels, an idle device) or as work (busy, few kernels).
On a CPU backend there is no device process: the lanes are then XLA:CPU's thunks, the host
events that carry an ``hlo_op`` (each fusion, copy or library call of the executable, on
whichever host thread ran it), so a CPU trace says which fusion holds the time (RaceCar's
unrolled substeps were found so: BENCHMARKS.md, "RaceCar's substeps"); with neither,
``summarize`` returns ``device=None``.
"""

from __future__ import annotations

import collections
import glob
import gzip
import json
import os
import re
import time
from typing import List, NamedTuple, Optional, Tuple

import jax

DEVICE = re.compile(r"/device:(GPU|TPU):\d+")
COPY = re.compile(r"memcpy|memset", re.IGNORECASE)


class TraceSummary(NamedTuple):
    device: Optional[str]  # the device process's name; None: no device lanes in the trace
    threads: List[Tuple[str, int]]  # the device's threads and their event counts
    kernels: int  # events that are not copies
    copies: int
    busy_us: float  # union of the counted events' intervals
    span_us: float  # first start to last end of the counted events
    top: List[Tuple[str, int, float]]  # (name, count, total us), most total time first


def trace_call(f, *args, log_dir: str) -> float:
    """Run ``f(*args)`` once (compile it first: the trace should hold the run alone) inside
    ``jax.profiler.trace(log_dir)``; returns the call's wall seconds."""
    os.makedirs(log_dir, exist_ok=True)
    with jax.profiler.trace(log_dir, create_perfetto_trace=True):
        t = time.perf_counter()
        jax.block_until_ready(f(*args))
        wall = time.perf_counter() - t
    return wall


def latest_trace(log_dir: str) -> str:
    """The newest ``perfetto_trace.json.gz`` under ``log_dir``."""
    found = glob.glob(os.path.join(log_dir, "**", "perfetto_trace.json.gz"), recursive=True)
    if not found:
        raise FileNotFoundError(f"no perfetto_trace.json.gz under {log_dir} (was it written by "
                                "jax.profiler.trace(..., create_perfetto_trace=True)?)")
    return max(found, key=os.path.getmtime)


def _union(intervals) -> float:
    busy, end = 0.0, float("-inf")
    for s, e in sorted(intervals):
        if e <= end:
            continue
        busy += e - max(s, end)
        end = e
    return busy


def summarize(path: str, top: int = 8) -> TraceSummary:
    """The device lanes of one Perfetto trace (a file, or a folder holding one; module
    docstring)."""
    if os.path.isdir(path):
        path = latest_trace(path)
    with gzip.open(path, "rt") as fh:
        data = json.load(fh)
    events = data["traceEvents"] if isinstance(data, dict) else data
    procs, threads = {}, {}
    for e in events:
        if e.get("ph") != "M":
            continue
        if e.get("name") == "process_name":
            procs[e["pid"]] = e["args"]["name"]
        elif e.get("name") == "thread_name":
            threads[(e["pid"], e.get("tid"))] = e["args"]["name"]
    device_pids = sorted(pid for pid, name in procs.items() if DEVICE.search(name))
    timed = [e for e in events if e.get("ph") == "X" and "dur" in e]
    if device_pids:
        pid = device_pids[0]  # the first device: a session's programs run on one
        device, spans = procs[pid], [e for e in timed if e.get("pid") == pid]
    else:  # XLA:CPU: the executable's thunks, on the host's threads
        spans = [e for e in timed if "hlo_op" in (e.get("args") or {}) and not e["name"].startswith("end: ")]
        if not spans:
            return TraceSummary(None, [], 0, 0, 0.0, 0.0, [])
        device = f"{procs.get(spans[0]['pid'], 'host')} (XLA:CPU thunks)"
    thread = lambda e: threads.get((e.get("pid"), e.get("tid")), str(e.get("tid")))
    per_thread = collections.Counter(thread(e) for e in spans)
    streams = {t for t in per_thread if t.startswith("Stream")}
    if streams:
        spans = [e for e in spans if thread(e) in streams]
    intervals = [(float(e["ts"]), float(e["ts"]) + float(e["dur"])) for e in spans]
    copies = sum(1 for e in spans if COPY.search(e.get("name", "")))
    totals, counts = collections.Counter(), collections.Counter()
    for e in spans:
        if not COPY.search(e.get("name", "")):
            totals[e["name"]] += float(e["dur"])
            counts[e["name"]] += 1
    span = (max(e for _, e in intervals) - min(s for s, _ in intervals)) if intervals else 0.0
    return TraceSummary(
        device=device, threads=sorted(per_thread.items()), kernels=len(spans) - copies,
        copies=copies, busy_us=_union(intervals), span_us=span,
        top=[(name, counts[name], us) for name, us in totals.most_common(top)])


def print_summaries(rows, out=print) -> None:
    """``rows``: ``(phase, wall s, sequential steps or None, TraceSummary)``."""
    if all(s.device is None for *_, s in rows):
        out(f"no device lanes and no XLA:CPU thunks in the traces (backend {jax.default_backend()}): "
            "host events only")
        return
    out(f"device lanes: {'; '.join(sorted({s.device for *_, s in rows if s.device}))}")
    out("| phase | wall (ms) | device busy (ms) | busy / wall | kernels | copies | kernels a sequential step |")
    out("|---|---:|---:|---:|---:|---:|---:|")
    for phase, wall, seq, s in rows:
        per = f"{s.kernels / seq:.1f}" if seq else ""
        out(f"| {phase} | {wall * 1e3:.1f} | {s.busy_us / 1e3:.1f} | {s.busy_us / 1e6 / max(wall, 1e-9):.0%} "
            f"| {s.kernels} | {s.copies} | {per} |")
    for phase, _, _, s in rows:
        out(f"\n{phase}: the kernels with most device time (of {s.busy_us / 1e3:.1f} ms busy; "
            f"device lanes: {', '.join(f'{t} ({n})' for t, n in s.threads)})")
        out("| kernel | launches | total (ms) | mean (us) |")
        out("|---|---:|---:|---:|")
        for name, n, us in s.top:
            out(f"| {name[:80]} | {n} | {us / 1e3:.2f} | {us / n:.1f} |")
