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
"""

from __future__ import annotations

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
