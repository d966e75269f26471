"""``experiments.runner.trace_lock.TraceLock``: one holder; waiters served lowest rank first,
first come first among equals, plain ``with`` last; and the benchmark's stages trace in the
order the programs run."""

import threading
import time
import types

import pytest

from experiments import benchmark
from experiments.runner.trace_lock import TraceLock


def _queue_behind_holder(lock, ranks):
    """Threads that wait for ``lock`` (held by this thread) at ``ranks`` (None: plain
    ``with``), arriving in the list's order; returns the order in which they got it."""
    got, threads = [], []

    def take(i, rank):
        with (lock if rank is None else lock.ranked(rank)):
            got.append(i)
            time.sleep(0.01)
    lock.acquire((0,))
    for i, rank in enumerate(ranks):
        threads.append(threading.Thread(target=take, args=(i, rank)))
        threads[-1].start()
        time.sleep(0.05)  # arrive one after another
    lock.release()
    for t in threads:
        t.join()
    return got


def test_waiters_get_the_lock_lowest_rank_first_ties_first_come_plain_last():
    order = _queue_behind_holder(TraceLock(), [None, (2, 1), (1, 3), (2, 0), (1, 3), None, (0, 4)])
    assert order == [6, 2, 4, 3, 1, 0, 5]


def test_one_holder_at_a_time_and_a_release_unheld_is_an_error():
    lock, inside, most = TraceLock(), [0], [0]

    def work(rank):
        for _ in range(20):
            with lock.ranked(rank):
                inside[0] += 1
                most[0] = max(most[0], inside[0])
                time.sleep(0.001)
                inside[0] -= 1
    threads = [threading.Thread(target=work, args=((i % 3,),)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert most[0] == 1
    with pytest.raises(RuntimeError, match=r"^TraceLock.release: the lock is not held$"):
        lock.release()


def test_the_benchmark_traces_stages_in_the_order_the_programs_run(monkeypatch):
    """``Program._timed`` holds ``TRACE_LOCK`` at ``trace_rank``: with the lock busy, the
    stages that queue up trace in tiers (the first program's, its map's too, then the later
    programs' inits, then their other stages, then their maps' traces), by program
    (``run_order``) and stage within a tier, whatever order their threads came in."""
    lock = TraceLock()
    monkeypatch.setattr(benchmark, "TRACE_LOCK", lock)
    traced = []
    lowered = types.SimpleNamespace(compile=lambda options: "exe")

    def trace_of(label):
        def trace():
            traced.append(label)
            return types.SimpleNamespace(lower=lambda: lowered)
        return trace
    stages = [(2, "init"), (1, "trace"), (0, "iterate"), (1, "init"), (0, "init"), (2, "bc_row"), (0, "bc_row"),
              (0, "trace"), (1, "iterate")]
    programs = {o: types.SimpleNamespace(run_order=o, args=types.SimpleNamespace(compiler_options="none"),
                                         compile_parts_s={}) for o in range(3)}
    lock.acquire((0, 0))
    threads = []
    for o, stage in stages:
        threads.append(threading.Thread(target=benchmark.Program._timed,
                                        args=(programs[o], stage, trace_of((o, stage)))))
        threads[-1].start()
        time.sleep(0.03)
    lock.release()
    for t in threads:
        t.join()
    assert traced == [(0, "init"), (0, "bc_row"), (0, "iterate"), (0, "trace"), (1, "init"), (2, "init"),
                      (1, "iterate"), (2, "bc_row"), (1, "trace")]
    assert benchmark.trace_rank(types.SimpleNamespace(), "shape") == (0, 0, 0)
    assert benchmark.trace_rank(types.SimpleNamespace(run_order=2), "shape") == (1, 2, 0)
    assert benchmark.trace_rank(types.SimpleNamespace(run_order=1), "finish") == (1, 1, 2)
    assert benchmark.trace_rank(types.SimpleNamespace(run_order=0), "trace") == (0, 0, 5)


def test_a_waiter_interrupted_leaves_the_queue():
    """A thread interrupted while it waits (``KeyboardInterrupt`` in its wait) is taken out
    of the queue, so the threads behind it still get the lock."""
    lock, got = TraceLock(), []
    lock.acquire((0,))
    real_wait = lock._cond.wait
    state = {"raised": False}

    def wait_once_interrupted(*a, **kw):
        if threading.current_thread().name == "interrupted" and not state["raised"]:
            state["raised"] = True
            raise KeyboardInterrupt
        return real_wait(*a, **kw)
    lock._cond.wait = wait_once_interrupted

    def take(rank):
        try:
            with lock.ranked(rank):
                got.append(rank)
        except KeyboardInterrupt:
            got.append("interrupted")
    first = threading.Thread(target=take, args=((1,),), name="interrupted")
    first.start()
    first.join()
    later = threading.Thread(target=take, args=((2,),))
    later.start()
    time.sleep(0.05)
    lock.release()
    later.join(timeout=5)
    assert got == ["interrupted", (2,)] and lock._waiting == []


def test_a_stage_traced_already_compiles_without_the_lock(monkeypatch):
    """``init``, traced once under the lock for the state's shape (``Pretraced``), lowers and
    compiles while another thread holds the lock; its trace and wait count in its parts."""
    lock = TraceLock()
    monkeypatch.setattr(benchmark, "TRACE_LOCK", lock)
    lowered = types.SimpleNamespace(compile=lambda options: "exe")
    program = types.SimpleNamespace(run_order=1, args=types.SimpleNamespace(compiler_options="none"),
                                    compile_parts_s={})
    lock.acquire((0, 0))
    done = []
    t = threading.Thread(target=lambda: done.append(benchmark.Program._timed(
        program, "init", benchmark.Pretraced(types.SimpleNamespace(lower=lambda: lowered), 2.0, 3.0))))
    t.start()
    t.join(timeout=5.0)
    lock.release()
    assert done == ["exe"]
    parts = program.compile_parts_s["init"]
    assert 2.0 <= parts["lower"] < 2.5 and 3.0 <= parts["lock_wait"] < 3.5 and parts["compile"] >= 0.0
