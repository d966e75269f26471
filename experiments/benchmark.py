"""Run every method on every env with several seeds; write metrics, tables and plots.

    python -m experiments.benchmark [--envs racecar,maze,halfcheetah]
        [--methods expert,bc,dagger,lazy_dagger,ensemble_dagger,hg_dagger,rnd_dagger]
        [--seeds 8] [--preset quick|paper] [--out results/NAME] [--resume]

The preset defaults to ``quick`` on a CPU and ``paper`` when a GPU is present. Each
(env, method) is one vmapped session over the seeds, checkpointed after every iteration;
``--resume`` continues an interrupted run and gives the same final metrics.
Output: ``OUT/<env>/<method>/metrics.json``, ``OUT/table.md``, ``OUT/plots/``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import pathlib
import platform
import sys
import time
from typing import Optional

EXIT_BAD_INPUT = 2
SCHEMA_FIELDS = ("dataset_size", "task_performance", "context_switches", "expert_frames",
                 "total_expert_time")
EXTRA_FIELDS = ("watched_frames", "env_steps", "episodes", "rejected_nonfinite", "collection_steps")


class BadInput(Exception):
    pass


def parse_args(argv=None, gpu_present: Optional[bool] = None):
    from experiments import presets

    p = argparse.ArgumentParser(prog="python -m experiments.benchmark", description=__doc__.split("\n")[0])
    p.add_argument("--envs", default=",".join(presets.ENVS))
    p.add_argument("--methods", default=",".join(presets.METHODS))
    p.add_argument("--seeds", type=int, default=8)
    p.add_argument("--preset", default=None, help="quick (CPU default) or paper (GPU default)")
    p.add_argument("--out", default=None, help="output folder (default results/<preset>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--picture-iteration", type=int, default=1,
                   help="collection round whose interventions the maps show (default 1)")
    args = p.parse_args(argv)

    envs = [e for e in args.envs.split(",") if e]
    allowed_envs = presets.ENVS + presets.TEST_ENVS
    for e in envs:
        if e not in allowed_envs:
            raise BadInput(f"--envs: unknown env {e!r}; allowed: {', '.join(presets.ENVS)}")
    methods = [m for m in args.methods.split(",") if m]
    for m in methods:
        if m not in presets.METHODS:
            raise BadInput(f"--methods: unknown method {m!r}; allowed: {', '.join(presets.METHODS)}")
    if not envs or not methods:
        raise BadInput("--envs and --methods need at least one name each")
    if args.seeds < 1:
        raise BadInput(f"--seeds {args.seeds}: allowed values are integers >= 1")
    if args.preset is None:
        if gpu_present is None:
            import jax
            gpu_present = jax.default_backend() == "gpu"
        args.preset = "paper" if gpu_present else "quick"
    if args.preset not in presets.PRESETS:
        raise BadInput(f"--preset {args.preset!r}: allowed: quick, paper")
    for e in envs:
        if args.preset not in presets.ENV_SPECS[e].presets:
            raise BadInput(f"--preset {args.preset!r} is not defined for env {e!r}")
    args.envs, args.methods = envs, methods
    args.out = pathlib.Path(args.out or f"results/{args.preset}")
    return args


def run_descriptor(args) -> dict:
    import jax
    return {"envs": args.envs, "methods": args.methods, "seeds": args.seeds, "preset": args.preset,
            "jax_version": jax.__version__, "picture_iteration": args.picture_iteration}


def check_out(args, run: dict) -> None:
    """Refuse an --out that holds another run (or any run, without --resume)."""
    marker = args.out / "run.json"
    if args.out.exists() and any(args.out.iterdir()):
        if not marker.exists():
            raise BadInput(f"--out {args.out} is not empty and holds no benchmark run; choose another --out")
        old = json.loads(marker.read_text())
        if not args.resume:
            raise BadInput(f"--out {args.out} already holds a run (preset {old.get('preset')}, envs "
                           f"{','.join(old.get('envs', []))}); pass --resume to continue it or choose another --out")
        if old != run:
            diff = sorted(k for k in set(old) | set(run) if old.get(k) != run.get(k))
            raise BadInput(f"--out {args.out} holds a different run (differs in: {', '.join(diff)}); "
                           "--resume continues only the same run: choose another --out")


def to_lists(m) -> dict:
    import numpy as np
    row = {"iteration": int(np.asarray(m.iteration).reshape(-1)[0])}
    for k in SCHEMA_FIELDS + EXTRA_FIELDS:
        v = np.asarray(getattr(m, k))
        row[k] = [float(x) for x in v] if k == "task_performance" else [int(x) for x in v]
    row["thresholds"] = {k: [float(x) for x in np.asarray(v)] for k, v in vars(m.thresholds).items()}
    return row


def device_name() -> str:
    import jax
    d = jax.devices()[0]
    return f"{d.platform}: {d.device_kind}"


def run_one(env_name: str, method: str, args, run: dict, bar_factory) -> dict:
    """One (env, method): a vmapped session over the seeds, checkpointed per iteration."""
    import jax
    import numpy as np

    from experiments import checkpoint, presets
    from rnd_dagger_jax import HyperParams, SessionConfig, make_session, seed_keys

    spec = presets.ENV_SPECS[env_name]
    folder = args.out / env_name / method
    folder.mkdir(parents=True, exist_ok=True)
    final = folder / "metrics.json"
    if final.exists():
        return json.loads(final.read_text())

    static, dynamic = presets.method_settings(env_name, method, args.preset)
    session_method = "bc" if method == "expert" else method
    cfg = SessionConfig(method=session_method, **static)
    hp = HyperParams.create(**dynamic)
    env, expert = spec.build()
    session = make_session(env, expert, cfg, hp)
    keys = seed_keys(0, args.seeds)
    config = {**{k: (v if not dataclasses.is_dataclass(v) else repr(v))
                 for k, v in dataclasses.asdict(cfg).items() if k != "action_space"},
              "action_space": repr(cfg.action_space),
              **{k: float(np.asarray(v)) for k, v in dataclasses.asdict(hp).items()}}
    meta = {"env": env_name, "method": method, "preset": args.preset, "seeds": args.seeds,
            "config": config, "jax_version": jax.__version__, "device": device_name()}
    t0 = time.perf_counter()
    bar = bar_factory(f"{env_name}/{method}", cfg.n_iterations + 1)

    if method == "expert":
        evaluate = jax.jit(jax.vmap(session.evaluate_expert))
        iterations = []
        for i in range(cfg.n_iterations + 1):
            perf = np.asarray(evaluate(jax.vmap(lambda k: jax.random.fold_in(k, i))(keys)))
            zeros = [0] * args.seeds
            iterations.append({"iteration": i, "dataset_size": zeros, "task_performance": perf.tolist(),
                               "context_switches": zeros, "expert_frames": zeros, "total_expert_time": zeros})
            bar.update(1)
        bar.close()
        out = {**meta, "wall_time_s": time.perf_counter() - t0, "iterations": iterations}
        final.write_text(json.dumps(out, indent=1))
        return out

    ckpt = checkpoint.SessionCheckpointer(folder / "checkpoint", {**run, "env": env_name, "method": method,
                                                                  "config": config})
    init = jax.jit(jax.vmap(session.init, in_axes=(None, 0)))
    step = jax.jit(jax.vmap(session.iterate, in_axes=(None, 0)), donate_argnums=(1,))
    restored = None
    if ckpt.latest() is not None:
        abstract = jax.eval_shape(init, hp, keys)[0]
        restored = ckpt.restore(abstract)
    if restored is None:
        state, m = init(hp, keys)
        iterations = [to_lists(m)]
        start = 0
        ckpt.save(0, state, iterations)
    else:
        start, state, iterations = restored
    bar.update(start + 1)
    trace_file = folder / "trace.npz"
    for i in range(start, cfg.n_iterations):
        if i + 1 == args.picture_iteration and not trace_file.exists() and spec.render is not None:
            save_trace(session, hp, state, trace_file, cfg)
        state, m = step(hp, state)
        iterations.append(to_lists(m))
        ckpt.save(i + 1, state, iterations)
        bar.update(1)
    bar.close()
    out = {**meta, "wall_time_s": time.perf_counter() - t0, "iterations": iterations}
    final.write_text(json.dumps(out, indent=1))
    return out


def save_trace(session, hp, state, path: pathlib.Path, cfg, n_envs: int = 4) -> None:
    """Frames of seed 0's next collection round (the same frames the round will see)."""
    import jax
    import numpy as np

    s0 = jax.tree.map(lambda x: x[0], state)
    n_chunks = max(1, (2 * cfg.eval_steps) // cfg.chunk_steps)
    frames = jax.jit(session.trace, static_argnums=2)(hp, s0, n_chunks)
    np.savez_compressed(path, pos=np.asarray(frames.pos)[:, :n_envs],
                        expert=np.asarray(frames.expert)[:, :n_envs],
                        done=np.asarray(frames.done)[:, :n_envs])


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        run = run_descriptor(args)
        check_out(args, run)
    except BadInput as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT

    import jax
    from tqdm import tqdm

    from experiments import checkpoint, report

    cache = os.environ.get("RND_DAGGER_JAX_CACHE", str(pathlib.Path.home() / ".cache" / "rnd_dagger_jax" / "xla"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)

    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "run.json").write_text(json.dumps(run, indent=1))
    print(f"benchmark: preset {args.preset}, {args.seeds} seeds, envs {','.join(args.envs)}, "
          f"methods {','.join(args.methods)}; jax {jax.__version__} on {device_name()}; out {args.out}")
    t0 = time.perf_counter()
    results = {}
    bar_factory = lambda desc, total: tqdm(total=total, desc=desc, unit="it", dynamic_ncols=True, file=sys.stdout)
    try:
        for env_name in args.envs:
            for method in args.methods:
                results[(env_name, method)] = run_one(env_name, method, args, run, bar_factory)
    except checkpoint.CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    report.write_all(args.out, results, args.preset)
    total = time.perf_counter() - t0
    print(f"done: {len(results)} sessions x {args.seeds} seeds in {total:.0f} s; "
          f"table {args.out / 'table.md'}, plots {args.out / 'plots'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
