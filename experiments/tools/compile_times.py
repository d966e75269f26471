"""Where the benchmark's compile time goes: each program's executables (init, iterate, the
map's trace, BC's derived row), traced + lowered and compiled, timed apart.

    python -m experiments.tools.compile_times [--envs maze] [--methods ...] [--preset paper]
        [--programs split|per-env] [--compiler-options default|deterministic|none]
        [--compile-workers N] [--run] [--json PATH] [--without evaluation|collection|env-step|resets|physics|bc-fit|rnd-fit]

The arguments are the benchmark's (``experiments.benchmark``); the programs are the ones
it would build. Without ``--compile-workers`` they compile one after another, so each time
is that program's alone. The persistent compilation cache stays off, so every compile is
cold. The benchmark's compiler options (``--compiler-options``) and
``XLA_FLAGS`` are recorded with the times: this is how XLA options are compared (one
process per setting; ``experiments/device/compile_flags.sh`` on a GPU). Nothing runs unless
``--run``: then each program's ``init`` and one ``iterate`` are timed (wall and process CPU
seconds), so that an option's cost at run time is measured with its saving at compile time.
``--without evaluation`` compiles the same programs with the policy evaluation
(``Rollout.evaluate_counted``: its episodes' loop of env steps) replaced by a constant;
``--without collection`` with a round's collection (``Rollout.collect_round``, the
evaluation with it under ``--evaluation in-collection``) returning its input; ``--without env-step`` with the env's step (``Rollout.step_batch``, MJX's physics on
HalfCheetah) replaced by a cheap function of the action (resets stay); ``--without resets``
the resets (``Rollout.reset_batch``: copies of one state computed before tracing, so no
reset is compiled into the program); ``--without physics`` both; ``--without bc-fit``
and ``--without rnd-fit`` with the policy's and the RND predictor's SGD loops
(``bc.train``, ``rnd.train``) returning their input state. The difference to a
run without the flag is what that part adds to each executable's compile (a measurement
only: such programs compute nothing meaningful, and nothing is run).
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
    from experiments import benchmark

    argv = list(sys.argv[1:] if argv is None else argv)
    run_them = "--run" in argv
    argv = [a for a in argv if a != "--run"]
    without = None
    if "--without" in argv:
        i = argv.index("--without")
        without = argv[i + 1] if i + 1 < len(argv) else None
        del argv[i:i + 2]
        if without not in STUBS:
            print(f"error: --without {without}: allowed: {', '.join(STUBS)}", file=sys.stderr)
            return benchmark.EXIT_BAD_INPUT
        if run_them:
            print(f"error: --without {without} compiles programs that must not run; drop --run", file=sys.stderr)
            return benchmark.EXIT_BAD_INPUT
    if without is None:
        return measure(argv, run_them, None)
    owner, names, stubs = STUBS[without]
    names, stubs = (names, stubs) if isinstance(names, tuple) else ((names,), (stubs,))
    real = [getattr(owner(), n) for n in names]
    for n, stub in zip(names, stubs):
        setattr(owner(), n, stub)
    try:
        return measure(argv, False, without)
    finally:
        for n, r in zip(names, real):
            setattr(owner(), n, r)


def _no_evaluation(self, act_fn, key):
    import jax.numpy as jnp
    return jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32)


def _no_env_step(self, state, action):
    import jax.numpy as jnp
    return state.replace(obs=state.obs + 1e-3 * jnp.mean(action, axis=-1, keepdims=True))


def _no_collection(self, method, hp, learner, beta, carry, buf, counters, quota, step_cap, evaluation=None,
                   max_quota=None):
    import jax.numpy as jnp
    from rnd_dagger_jax.rollout import RoundStats
    out = (carry, buf, counters, RoundStats.zeros())
    return out if evaluation is None else out + ((jnp.zeros((), jnp.float32), jnp.zeros((), jnp.int32)),)


def _constant_resets(self, key, n):
    import jax
    import jax.numpy as jnp
    if not hasattr(self, "_one_reset"):
        with jax.ensure_compile_time_eval():  # computed now, a constant of the program
            self._one_reset = jax.device_get(jax.jit(self.env.reset)(jax.random.key(0)))
    return jax.tree.map(lambda x: jnp.broadcast_to(jnp.asarray(x), (n,) + jnp.shape(x)), self._one_reset)


def _no_bc_fit(net, space, state, *args, **kwargs):
    import jax
    import jax.numpy as jnp
    return state, jnp.zeros((jax.tree.leaves(state.params)[0].shape[0],), jnp.float32)


def _no_rnd_fit(target_net, predictor_net, state, *args, **kwargs):
    import jax.numpy as jnp
    return state, jnp.zeros((), jnp.float32)


def _rollout():
    from rnd_dagger_jax.rollout import Rollout
    return Rollout


def _module(name):
    import importlib
    return lambda: importlib.import_module(f"rnd_dagger_jax.{name}")


# --without NAME: what is replaced (its owner, attributes) and by what
STUBS = {"evaluation": (_rollout, "evaluate_counted", _no_evaluation),
         "env-step": (_rollout, "step_batch", _no_env_step),
         "collection": (_rollout, "collect_round", _no_collection),
         "resets": (_rollout, "reset_batch", _constant_resets),
         "physics": (_rollout, ("step_batch", "reset_batch"), (_no_env_step, _constant_resets)),
         "bc-fit": (_module("bc"), "train", _no_bc_fit),
         "rnd-fit": (_module("rnd"), "train", _no_rnd_fit)}


def measure(argv, run_them: bool, without) -> int:
    from experiments import benchmark
    from experiments.runner import presets

    json_out = None
    if "--json" in argv:
        i = argv.index("--json")
        json_out = pathlib.Path(argv[i + 1])
        del argv[i:i + 2]
    with tempfile.TemporaryDirectory() as tmp:
        # a program's stages one after another unless asked otherwise: each part's time its own
        stages = [] if "--compile-stages" in argv else ["--compile-stages", "in-turn"]
        try:
            args = benchmark.parse_args(argv + stages + ["--out", str(pathlib.Path(tmp) / "run")])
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
        runs = [timed_rounds(p) for p in programs] if run_them else [None] * len(programs)
    out = {"device": benchmark.device_name(), "versions": benchmark.versions(),
           "xla_flags": os.environ.get("XLA_FLAGS", ""),
           "compiler_options": benchmark.compiler_options(args.compiler_options),
           "preset": args.preset, "seeds": args.seeds, "without": without,
           "programs_grouping": args.programs, "compile_workers": args.compile_workers or 1,
           "compile_stages": args.compile_stages,
           "build_s": built, "wall_s": time.perf_counter() - t0,
           "programs": [{"env": p.env_name, "methods": p.methods, "compile_s": p.compile_s,
                         "parts_s": p.compile_parts_s, "run_s": r} for p, r in zip(programs, runs)]}
    for p in out["programs"]:
        parts = ", ".join(f"{k} {v['lower']:.1f} + {v['compile']:.1f}" for k, v in p["parts_s"].items())
        print(f"{p['env']} [{','.join(p['methods'])}]: {p['compile_s']:.1f} s ({parts}; lower + compile, s)")
        if p["run_s"]:
            print("  run: " + ", ".join(f"{k} {v['wall']:.1f} s (CPU {v['cpu']:.1f} s)" for k, v in p["run_s"].items()))
    print(f"jax {jax.__version__} on {out['device']}; XLA_FLAGS={out['xla_flags']!r}; "
          f"compiler options {out['compiler_options']}; wall {out['wall_s']:.1f} s")
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(out, indent=1))
    return 0


def timed_rounds(p) -> dict:
    """Wall and process CPU seconds of one ``init`` (and ``finish``, where it is apart) and
    one round (``iterate``, and ``finish`` where it is apart) of program ``p``."""
    import jax
    out = {}

    def timed(name, f, *a):
        t, c = time.perf_counter(), time.process_time()
        res = jax.block_until_ready(f(*a))
        out[name] = {"wall": time.perf_counter() - t, "cpu": time.process_time() - c}
        return res

    first = timed("init", p.init, p.hp_in, p.keys_in)
    first = first[0] if p.expert_row else first
    state, _ = first if p.finish is None else timed("finish", p.finish, p.hp_in, *first)
    timed("iterate", p.round, state)  # with --finish apart, iterate then finish
    return out


if __name__ == "__main__":
    sys.exit(main())
