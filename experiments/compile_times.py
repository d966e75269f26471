"""Where the benchmark's compile time goes: each program's executables (init, iterate, the
map's trace, BC's derived row), traced + lowered and compiled, timed apart; nothing runs.

    python -m experiments.compile_times [--envs maze] [--methods ...] [--preset paper]
        [--programs split|per-env] [--compile-workers N] [--json PATH]

The arguments are the benchmark's (``experiments.benchmark``); the programs are the ones
it would build. Without ``--compile-workers`` they compile one after another, so each time
is that program's alone. The persistent compilation cache stays off, so every compile is
cold. XLA flags (``XLA_FLAGS``) are recorded with the times: this is how compiler options
are compared (one process per setting).
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import pathlib
import sys
import tempfile
import time


def main(argv=None) -> int:
    from experiments import benchmark, presets

    argv = list(sys.argv[1:] if argv is None else argv)
    json_out = None
    if "--json" in argv:
        i = argv.index("--json")
        json_out = pathlib.Path(argv[i + 1])
        del argv[i:i + 2]
    with tempfile.TemporaryDirectory() as tmp:
        try:
            args = benchmark.parse_args(argv + ["--out", str(pathlib.Path(tmp) / "run")])
        except benchmark.BadInput as e:
            print(f"error: {e}", file=sys.stderr)
            return benchmark.EXIT_BAD_INPUT
        import jax
        run = benchmark.run_descriptor(args)
        learners = [m for m in args.methods if m != "expert"]
        t0 = time.perf_counter()
        programs = [benchmark.Program(e, g, args, run)
                    for e in args.envs for g in presets.method_groups(learners, args.programs)]
        built = time.perf_counter() - t0
        with concurrent.futures.ThreadPoolExecutor(max_workers=args.compile_workers or 1) as pool:
            list(pool.map(lambda p: p.compile(), programs))
    out = {"device": benchmark.device_name(), "versions": benchmark.versions(),
           "xla_flags": os.environ.get("XLA_FLAGS", ""),
           "compiler_options": benchmark.compiler_options(args.compiler_options),
           "preset": args.preset, "seeds": args.seeds,
           "programs_grouping": args.programs, "compile_workers": args.compile_workers or 1,
           "build_s": built, "wall_s": time.perf_counter() - t0,
           "programs": [{"env": p.env_name, "methods": p.methods, "compile_s": p.compile_s,
                         "parts_s": p.compile_parts_s} for p in programs]}
    for p in out["programs"]:
        parts = ", ".join(f"{k} {v['lower']:.1f} + {v['compile']:.1f}" for k, v in p["parts_s"].items())
        print(f"{p['env']} [{','.join(p['methods'])}]: {p['compile_s']:.1f} s ({parts}; lower + compile, s)")
    print(f"jax {jax.__version__} on {out['device']}; XLA_FLAGS={out['xla_flags']!r}; "
          f"compiler options {out['compiler_options']}; wall {out['wall_s']:.1f} s")
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
