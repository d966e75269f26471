"""The benchmark's compile layouts give the same sessions: one ``finish`` for ``init`` and
``iterate`` against a copy in each (``--finish``), programs compiled in processes against
threads (``--compile-in``). Apart from ``test_benchmark.py``, so that the suite's two workers
share the files' runs."""

import json

import numpy as np

import pytest

from experiments import benchmark

ARGS = ["--envs", "pointreach", "--methods", "expert,bc,rnd_dagger", "--seeds", "2", "--preset", "tiny"]


def run(out, *extra):
    return benchmark.main(ARGS + ["--out", str(out), *extra])


def load(out, method):
    return json.loads((out / "pointreach" / method / "metrics.json").read_text())


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """The tiny benchmark in the CPU's defaults (``--finish apart``, threads)."""
    out = tmp_path_factory.mktemp("layouts") / "default"
    assert run(out) == 0
    return out


@pytest.mark.parametrize("layout", [[], ["--method-axis", "vmap", "--evaluation", "in-collection",
                                           "--compile-stages", "at-once"]], ids=["cpu", "accelerator"])
def test_finish_apart_computes_the_sessions_of_finish_inline(finished, tmp_path, layout):
    """``--finish apart`` (the default: ``init`` and ``iterate`` stop after their fit and one
    executable, ``finish``, evaluates both; with ``--evaluation in-collection`` it collects
    the next round too) gives the sessions of ``--finish inline`` (each holds its own copy),
    in the CPU's layout (methods mapped, evaluation apart) and the accelerator's (methods
    vmapped, the evaluation in the collection): every count and task performance exactly,
    the thresholds to float32 rounding (XLA fuses their means with other code in each
    layout: RND-DAgger's first lambda differed in its last bit on one seed)."""
    apart = finished
    if layout:
        apart = tmp_path / "apart"
        assert run(apart, *layout) == 0
    inline = tmp_path / "inline"
    assert run(inline, *layout, "--finish", "inline") == 0
    summary = lambda out: json.loads((out / "summary.json").read_text())
    assert (summary(apart)["finish"], summary(inline)["finish"]) == ("apart", "inline")
    assert "finish" in load(apart, "rnd_dagger")["compile_parts_s"]
    assert "finish" not in load(inline, "rnd_dagger")["compile_parts_s"]
    for method in ("expert", "bc", "rnd_dagger"):
        for a, b in zip(load(apart, method)["iterations"], load(inline, method)["iterations"], strict=True):
            assert {k: v for k, v in a.items() if k != "thresholds"} == {k: v for k, v in b.items() if k != "thresholds"}
            for k, v in a.get("thresholds", {}).items():
                np.testing.assert_allclose(b["thresholds"][k], v, rtol=1e-6)


def test_programs_compiled_in_processes_compute_the_sessions_compiled_in_threads(finished, tmp_path):
    """``--compile-in processes``: each program is built and compiled in a spawned process
    of its own, its stages' executables sent back serialized and loaded here
    (``experiments.runner.compile_process``); the run starts on its ``init`` as with
    threads, and computes the same sessions, every field of every iteration."""
    out = tmp_path / "processes"
    assert run(out, "--compile-in", "processes") == 0
    assert json.loads((out / "summary.json").read_text())["compile_in"] == "processes"
    rnd = load(out, "rnd_dagger")
    assert rnd["compile_process_build_s"] > 0 and "compile_process_build_s" not in load(finished, "rnd_dagger")
    assert rnd["compile_process_cache"] is False  # the CPU is not in compile_process.CACHE_BACKENDS
    assert sorted(rnd["compile_parts_s"]) == ["finish", "init", "iterate", "trace"]
    assert all(part["load"] > 0 and sorted(part) == ["compile", "load", "lock_wait", "lower"]
               for part in rnd["compile_parts_s"].values())
    for method in ("expert", "bc", "rnd_dagger"):
        assert load(out, method)["iterations"] == load(finished, method)["iterations"], method
    assert sorted(p.name for p in (out / "pointreach" / "rnd_dagger").iterdir()) == \
        sorted(p.name for p in (finished / "pointreach" / "rnd_dagger").iterdir())


def test_a_compile_process_reports_its_failure_with_its_traceback():
    """``compile_process.compile_program`` puts any failure on its queue as the traceback,
    which the run's process raises (``Program._compile_in_process``)."""
    import queue
    from experiments.runner import compile_process
    messages = queue.Queue()
    compile_process.compile_program(ARGS + ["--seeds", "0"], "pointreach", ["rnd_dagger"], 0, False, messages)
    kind, text = messages.get_nowait()
    assert kind == "error" and "BadInput: --seeds 0: allowed values are integers >= 1" in text
    assert messages.empty()


def test_on_the_cpu_an_executable_read_from_the_cache_does_not_serialize_whole(tmp_path, capsys):
    """Why the compile processes do not use the persistent cache on the CPU
    (``compile_process.CACHE_BACKENDS``): ``experiments.tools.serialize_cached`` compiles a
    program in a spawned process, serializes it and runs it here (equal to this process's
    compile), then again where the second process reads it from the cache, which loads but
    fails when called. Should a jax fix it, this fails: add the CPU to ``CACHE_BACKENDS``."""
    from experiments.runner import compile_process
    from experiments.tools import serialize_cached
    assert "cpu" not in compile_process.CACHE_BACKENDS
    assert serialize_cached.main(["--out", str(tmp_path / "cases.json")]) == 1
    compiled, cached = json.loads((tmp_path / "cases.json").read_text())
    assert (compiled["case"], compiled["ran"], compiled["equal"], compiled["cache_entries_added"]) == \
        ("compiled", True, True, 1)
    assert (cached["case"], cached["ran"], cached["cache_entries_added"]) == ("read from the cache", False, 0)
    assert cached["error"].startswith("JaxRuntimeError: NOT_FOUND: Function ") and "not found" in cached["error"]
