"""A benchmark program's compile in a process of its own (``benchmark --compile-in processes``).

Tracing and lowering are Python and hold the GIL: in one process, the programs' compiles take
turns at it, however many threads they have (on one H100 the paper preset's tracing and
lowering added up to 143 s, one thread at a time: BENCHMARKS.md). Here each program is built
and compiled in a spawned process, with its own GIL, exactly as ``Program.compile`` does it in
the run's process (the same arguments, so the same modules and persistent-cache keys); each
stage's executable is sent back as it is ready, serialized
(``jax.experimental.serialize_executable``), and loaded there (``Program._compile_in_process``).
The processes read and write the persistent compilation cache only on the backends of
``CACHE_BACKENDS`` (an executable read from it on the CPU serializes without its kernels):
elsewhere a run in processes always compiles cold, and ``--compile-in threads`` is the way to
reuse a cache.

Messages on the queue, in order: ``("shape", state_shape)``; ``("stage", name, payload)`` for
each executable (``init``, ``finish``, ``bc_row``, ``iterate``, ``trace``); ``("ready", stage)``
when a ``Stages`` stage is complete; ``("done", record)``; or ``("error", traceback)``.
"""

from __future__ import annotations

import contextlib
import io
import os
import time
import traceback


# The backends where a compile process uses the persistent compilation cache: those where an
# executable read from it serializes whole (``python -m experiments.tools.serialize_cached``).
# Not the CPU: there (jax 0.10.2) one read from the cache serialized without its kernels, and
# the run's call failed ("NOT_FOUND: Function broadcast_multiply_fusion not found").
CACHE_BACKENDS = ("gpu",)


def serialize(executable) -> tuple:
    """``(bytes, in_tree, out_tree)`` of a compiled executable, for ``deserialize_and_load``."""
    from jax.experimental import serialize_executable
    return serialize_executable.serialize(executable)


def load(payload: tuple):
    """The executable ``serialize`` gave, loaded onto this process's backend."""
    from jax.experimental import serialize_executable
    return serialize_executable.deserialize_and_load(*payload)


def process_main(argv: list, env_name: str, methods: list, run_order: int, expert_row: bool, nice: int,
                 queue) -> None:
    """The spawned process's target: the process set up for compiling beside the run
    (``nice`` lower, no preallocation of the device's memory, which the run's process
    holds: a compile needs little of it), then ``compile_program``."""
    os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
    from experiments.runner import threads
    threads.set_os_name("rdj-compile-p")
    threads.lower_priority(nice)  # the threads it starts inherit it
    compile_program(argv, env_name, methods, run_order, expert_row, queue)


def compile_program(argv: list, env_name: str, methods: list, run_order: int, expert_row: bool, queue) -> None:
    """Build the program of ``methods`` on ``env_name`` from the benchmark's ``argv``,
    compile it (``Program.compile``, stages in threads as the arguments ask), and put its
    shape, stages and record on ``queue`` (the module's docstring). Any failure is put
    there as its traceback."""
    t0 = time.perf_counter()
    try:
        from experiments import benchmark
        with contextlib.redirect_stderr(io.StringIO()):  # the run's process printed its notes
            args = benchmark.parse_args(argv)
        import jax
        cache = jax.default_backend() in CACHE_BACKENDS
        if cache:
            benchmark.configure_cache()
        else:
            jax.config.update("jax_enable_compilation_cache", False)
        program = benchmark.Program(env_name, methods, args, benchmark.run_descriptor(args))
        program.run_order = run_order
        if expert_row:
            program.add_expert_row()
        built = time.perf_counter() - t0

        def on_stage(name: str, value) -> None:
            queue.put(("shape", value) if name == "shape" else ("stage", name, serialize(value)))
        program.on_stage = on_stage
        done = program.stages.done

        def ready(name: str) -> None:
            done(name)
            queue.put(("ready", name))
        program.stages.done = ready
        program.compile()
        queue.put(("done", {"compile_parts_s": program.compile_parts_s, "build_s": built, "cache": cache}))
    except BaseException:
        queue.put(("error", traceback.format_exc()))
