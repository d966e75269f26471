"""Timing helper shared by the benchmark scripts."""

from __future__ import annotations

import time

import jax


def best_time(fn, *args, repeats: int = 3) -> float:
    """Best wall time of ``repeats`` calls of ``fn(*args)``, after one call to compile."""
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best
