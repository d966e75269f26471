"""Background threads that leave the cores to the thread that runs the programs.

On an accelerator a round is launch-bound: one host thread issues each step's kernels (RaceCar's
gated frame: about 107 kernels a sequential step, BENCHMARKS.md), so a run slows when the
other programs' compiles take the host's cores. ``background(name, nice)`` is a thread pool
initializer for the compile, checkpoint and plot threads: it names the thread for the OS
(``/proc/<pid>/task/<tid>/comm``, so that ``experiments.tools.thread_cpu`` tells them apart)
and raises its nice value by ``nice`` (Linux keeps one per thread, and the threads it starts
inherit it), so that under contention the scheduler runs the launching thread first. Raising
a nice value needs no privilege; on a system without per-thread priorities (not Linux) only
the name is set, where it can be.

The cores were not what the run lacked, though: on a 16-core host beside three compiles the
host was mostly under half busy, yet RaceCar's BC row took 16 s against 2.3 s alone
(BENCHMARKS.md).
The GIL was: tracing and lowering a program is Python that holds it, and every time the run's
thread hands it over (any call into jax or XLA that releases it) it waits up to Python's
switch interval (5 ms) to get it back, a convoy. ``switch_interval`` shortens that wait while
the compile threads run, and the benchmark's run thread makes few such calls a round.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import sys
import threading

_PR_SET_NAME = 15


def set_os_name(name: str) -> None:
    """The calling thread's OS name (at most 15 bytes on Linux); nothing elsewhere."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(_PR_SET_NAME, name.encode()[:15], 0, 0, 0)
    except OSError:
        pass


def lower_priority(nice: int) -> int:
    """Raise the calling thread's nice value by ``nice`` (>= 0); returns the thread's nice
    value after it (0 where threads have no priority of their own)."""
    if nice < 0:
        raise ValueError(f"nice {nice}: allowed values are integers >= 0 (a thread may only lower its priority)")
    if not sys.platform.startswith("linux"):
        return 0
    tid = threading.get_native_id()
    now = os.getpriority(os.PRIO_PROCESS, tid)
    if nice:
        os.setpriority(os.PRIO_PROCESS, tid, min(19, now + nice))
    return os.getpriority(os.PRIO_PROCESS, tid)


def background(name: str, nice: int):
    """A ``ThreadPoolExecutor`` initializer: the thread named ``name`` and ``nice`` lower."""
    def init() -> None:
        set_os_name(name)
        lower_priority(nice)
    return init


SWITCH_INTERVAL_S = 1e-4  # sys.setswitchinterval while programs compile beside a run (Python's: 5e-3)


@contextlib.contextmanager
def switch_interval(seconds: float = SWITCH_INTERVAL_S):
    """Python's GIL switch interval set to ``seconds`` inside the block, restored after: a
    thread that waits for the GIL gets it within that time (measured on the 2-core CPU: 60
    cached eager slices took 0.012 s alone, 1.93 s beside a pure-Python thread at 5 ms, 0.069 s
    at 0.1 ms; ``results/measured/2026-12-24/gil-convoy-cpu/``)."""
    if not seconds > 0:
        raise ValueError(f"switch interval {seconds}: allowed values are > 0 seconds")
    before = sys.getswitchinterval()
    sys.setswitchinterval(seconds)
    try:
        yield seconds
    finally:
        sys.setswitchinterval(before)
