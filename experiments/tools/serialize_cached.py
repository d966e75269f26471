"""Whether an executable read from the persistent compilation cache can be serialized in one
process and run in another, on this machine's backend.

    python -m experiments.tools.serialize_cached [--out FILE.json]

``benchmark --compile-in processes`` compiles in spawned processes and sends the executables
back serialized (``experiments.runner.compile_process``). On the CPU (jax 0.10.2) an
executable the compile process read from the cache, rather than compiled, serialized without
its kernels: loading it worked and calling it failed (``NOT_FOUND: Function iota..._kernel not
found``). Whether the compile processes may use the cache on a backend
(``compile_process.CACHE_BACKENDS``) is measured here: a spawned process compiles a small
program (a scan of tanh layers over ``iota``) with an empty cache and serializes it; a second
process compiles the same program again, now a cache hit (checked: no entry added), and
serializes that; this process loads both and calls them against its own compile (no cache).
Prints one JSON line per case and exits 1 if a case failed.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import pathlib
import sys
import tempfile
import traceback

LAYERS, WIDTH = 4, 64


def program(x):
    import jax
    import jax.numpy as jnp
    w = jnp.arange(WIDTH * WIDTH, dtype=x.dtype).reshape(WIDTH, WIDTH) / (WIDTH * WIDTH)

    def layer(h, i):
        return jnp.tanh(h @ w + i.astype(x.dtype)), h.sum()
    return jax.lax.scan(layer, x, jnp.arange(LAYERS))


def compile_serialized(cache_dir: str, queue) -> None:
    """In a spawned process: ``program`` compiled with the persistent cache in ``cache_dir``
    (every compile kept), serialized onto ``queue`` (or the traceback)."""
    try:
        os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
        import jax
        import jax.numpy as jnp
        from jax.experimental import serialize_executable
        jax.config.update("jax_compilation_cache_dir", cache_dir)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        x = jax.ShapeDtypeStruct((8, WIDTH), jnp.float32)
        queue.put(("ok", serialize_executable.serialize(jax.jit(program).trace(x).lower().compile())))
    except BaseException:
        queue.put(("error", traceback.format_exc()))


def entries(cache_dir: str) -> int:
    return sum(1 for p in pathlib.Path(cache_dir).rglob("*") if p.is_file())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="also write the cases as a JSON list here")
    args = ap.parse_args(argv)
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.experimental import serialize_executable
    jax.config.update("jax_enable_compilation_cache", False)
    x = jnp.linspace(-1.0, 1.0, 8 * WIDTH, dtype=jnp.float32).reshape(8, WIDTH)
    expected = jax.jit(program)(x)
    ctx = multiprocessing.get_context("spawn")
    cases, failed = [], False
    with tempfile.TemporaryDirectory() as cache_dir:
        for case in ("compiled", "read from the cache"):
            before = entries(cache_dir)
            queue = ctx.Queue()
            proc = ctx.Process(target=compile_serialized, args=(cache_dir, queue))
            proc.start()
            status, payload = queue.get(timeout=300)
            proc.join(timeout=60)
            added = entries(cache_dir) - before
            row = {"case": case, "backend": jax.default_backend(), "jax": jax.__version__,
                   "cache_entries_added": added}
            if status == "ok":
                try:
                    got = serialize_executable.deserialize_and_load(*payload)(x)
                    same = all(np.array_equal(np.asarray(a), np.asarray(b))
                               for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(expected)))
                    row.update(ran=True, equal=same)
                    failed |= not same
                except Exception as e:  # the failure this measures: raised when called
                    row.update(ran=False, error=f"{type(e).__name__}: {str(e).splitlines()[0]}")
                    failed = True
            else:
                row.update(ran=False, error=payload.strip().splitlines()[-1])
                failed = True
            if case == "read from the cache" and added:
                row["note"] = "not a cache hit: the second compile added entries"
                failed = True
            cases.append(row)
            print(json.dumps(row), flush=True)
    if args.out:
        pathlib.Path(args.out).write_text(json.dumps(cases, indent=1))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
