"""Where a process's CPU time goes, per thread name, over time (Linux ``/proc``).

    python -m experiments.tools.thread_cpu --match experiments.benchmark --every 5 > threads.txt

Waits for a Python process whose command line contains ``--match`` (or takes ``--pid``), then every
``--every`` seconds prints one line per thread name (``/proc/<pid>/task/<tid>/comm``, the
first 15 characters, threads of one name added up): the CPU seconds its threads used in the
interval, how many there are, and the host's busy cores over the interval (``/proc/stat``).
The threads of its child processes (and theirs) count too, under ``child/<name>``:
``benchmark --compile-in processes`` compiles in spawned processes (their main threads
named ``rdj-compile-p``).
It tells whether a run's launching thread competes with compile threads for the cores (the
paper preset's runs were slower while other programs compiled: BENCHMARKS.md). Stops when
the process exits.
"""

from __future__ import annotations

import argparse
import collections
import os
import sys
import time

TICK = os.sysconf("SC_CLK_TCK")


def find(match: str, timeout: float = 120.0) -> int:
    t0 = time.time()
    while time.time() - t0 < timeout:
        for pid in filter(str.isdigit, os.listdir("/proc")):
            if int(pid) == os.getpid():
                continue
            try:
                cmd = open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode()
                comm = open(f"/proc/{pid}/comm").read()
            except OSError:
                continue
            # the interpreter itself, not a ``timeout`` or shell that carries its command line
            if match in cmd and "thread_cpu" not in cmd and comm.startswith("python"):
                return int(pid)
        time.sleep(0.5)
    raise SystemExit(f"thread_cpu: no process matching {match!r} within {timeout:.0f} s")


def descendants(pid: int) -> list:
    """The process ids of ``pid``'s children, their children, and so on, now."""
    children = collections.defaultdict(list)
    for other in filter(str.isdigit, os.listdir("/proc")):
        try:
            stat = open(f"/proc/{other}/stat").read()
        except OSError:
            continue
        children[int(stat[stat.rindex(")") + 2:].split()[1])].append(int(other))  # its parent
    out, todo = [], [pid]
    while todo:
        kids = children.get(todo.pop(), [])
        out += kids
        todo += kids
    return out


def threads(pid: int) -> dict:
    """``tid -> (name, cpu seconds)`` of the process's threads now, and of its descendants'
    (named ``child/<name>``). The process's own are read first: an error there (it exited)
    is raised, where a descendant that exits meanwhile is skipped."""
    out = {}
    for proc in [pid] + descendants(pid):
        prefix = "" if proc == pid else "child/"
        try:
            tids = os.listdir(f"/proc/{proc}/task")
        except OSError:
            if proc == pid:
                raise
            continue
        for tid in tids:
            try:
                name = open(f"/proc/{proc}/task/{tid}/comm").read().strip()
                stat = open(f"/proc/{proc}/task/{tid}/stat").read()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            out[tid] = (prefix + name, (int(fields[11]) + int(fields[12])) / TICK)  # utime + stime
    return out


def alive(pid: int) -> bool:
    """Whether the process runs (a zombie, exited but not yet waited for, does not)."""
    try:
        stat = open(f"/proc/{pid}/stat").read()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] not in "ZX"


def busy() -> tuple:
    v = [int(x) for x in open("/proc/stat").readline().split()[1:]]
    idle = v[3] + v[4]
    return sum(v) - idle, sum(v)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pid", type=int)
    ap.add_argument("--match", default="experiments.benchmark")
    ap.add_argument("--every", type=float, default=5.0)
    ap.add_argument("--top", type=int, default=8, help="thread names printed per interval")
    args = ap.parse_args(argv)
    pid = args.pid or find(args.match)
    cores = os.cpu_count()
    t_start, before, host = time.time(), threads(pid), busy()
    print(f"thread_cpu: pid {pid} and its child processes, {cores} cores, every {args.every:g} s", flush=True)
    while alive(pid):
        time.sleep(args.every)
        try:
            now = threads(pid)
        except OSError:
            break
        host_now = busy()
        per, count = collections.Counter(), collections.Counter()
        for tid, (name, cpu) in now.items():
            per[name] += cpu - before.get(tid, (name, 0.0))[1]
            count[name] += 1
        used = (host_now[0] - host[0]) / max(1, host_now[1] - host[1]) * cores
        top = ", ".join(f"{n} x{count[n]}: {c:.1f}" for n, c in per.most_common(args.top) if c > 0.05)
        print(f"t={time.time() - t_start:6.0f}s host busy {used:4.1f}/{cores} cores | {top}", flush=True)
        before, host = now, host_now
    return 0


if __name__ == "__main__":
    sys.exit(main())
