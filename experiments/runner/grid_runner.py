"""The grid search's machinery: programs per static combination, chunks, resume, selection.

For one (env, method) the grid's points (``grids.axes_of``, expanded by
``rnd_dagger_jax.grid``) are grouped by their static values. Each group is a
``Combination``: one session, one compiled program ``points x seeds`` of whole sessions
(``grid.points_run``), traced once and reused for every chunk of the group's points (the last
chunk padded with copies of its last point, which never reach the outputs). A chunk holds as
many points as fit ``--max-lanes`` lanes and a quarter of the device's memory (an estimate
from the session's state); once compiled, the program's own need (XLA's memory analysis)
is checked against ``MEMORY_FRACTION`` of the device's memory, and a chunk that would not
fit is split smaller and compiled again, before any of its points run; on an accelerator a
chunk that needs under ``MEMORY_GROW_BELOW`` of it grows once, within ``--max-lanes`` (each
printed, and counted as ``memory_replans`` in grid.json's timing). On several devices the
points axis is split over them (``rnd_dagger_jax.sharding``). All combinations compile in a thread pool while earlier ones run (tracing one at a time, as the benchmark
does, so that persistent-cache keys stay stable).

Every finished chunk is written at once (``OUT/<env>/<method>/chunks/``): a killed grid,
rerun with ``--resume``, runs only the chunks it lacks and writes the same ``grid.json``
(its ``timing`` fields aside); each chunk records the device and jax version it ran on, and
``grid.json`` counts them (a grid resumed on another card says so). With ``--stop-after S``
no chunk starts that would not finish within S seconds of the start (its length estimated
from the finished chunks of its combination, else of its method's grid, else the shortest
of its env's; a chunk without an estimate starts): the command then stops with ``EXIT_STOPPED`` and the chunks it did not
start listed, leaving the rest of a device call's time to other work instead of to a chunk
that a timeout would kill. Points that would turn every trigger of their method off
(a factor of 0 under ``zero_factor = "off"``) are not run and are listed under ``skipped``.
"""

from __future__ import annotations

import concurrent.futures
import json
import os
import pathlib
import time
from typing import Callable, Dict, List, Optional

import numpy as np

from experiments.runner import grids, presets

CURVE_FIELDS = ("task_performance", "dataset_size", "context_switches", "expert_frames",
                "total_expert_time", "labels_added", "alarm_frames", "nonfinite_measures",
                "nonfinite_returns", "nonfinite_obs", "labels_out_of_bounds")
# The share of a device's memory a compiled chunk may need (arguments, outputs and XLA's
# temporaries, per device); the rest is the runtime's own and the next program's.
MEMORY_FRACTION = 0.8
# On an accelerator a compiled chunk that needs less than this share of that memory, with
# points left over for later chunks, grows once (to what fits, within --max-lanes) and is
# compiled again: a session's time there is nearly flat in its lanes (its SGD steps run one
# after another), so fewer, wider chunks finish sooner. Not on a CPU, which pays per lane.
MEMORY_GROW_BELOW = 0.5
GROW_ON_CPU = False  # the tests turn it on
EXIT_STOPPED = 3  # --stop-after came first: finished chunks are kept, resume for the rest
# a hook the tests use to interrupt a run after a chunk (None: never)
after_chunk: Optional[Callable[[str], None]] = None


def write_json(path: pathlib.Path, obj) -> None:
    """Write atomically: a run killed mid-write leaves the old file or none."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".part")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


def _plain(v):
    return v.item() if isinstance(v, np.generic) else v


def run_descriptor(args) -> dict:
    import jax
    return {"envs": args.envs, "methods": args.methods, "grid": args.grid, "preset": args.preset,
            "seeds": args.seeds, "first_seed": args.seed, "zero_factors": args.zero_factors,
            "threshold_rows": args.threshold_rows, "axes": getattr(args, "axes", {}),
            "jax_version": jax.__version__, **_evaluation(args), **_first_fit(args)}


def shared_first_fit(mode: str, points: List[dict], base_dynamic: dict, name: str) -> bool:
    """Whether a combination's points share each seed's D0 and first fit
    (``grid.points_run_shared``): ``--first-fit auto`` where they fit their first policy
    alike (``session.shares_first_fit``), ``shared`` (an error where they do not) or
    ``per-point``."""
    from rnd_dagger_jax import grid
    if mode == "per-point":
        return False
    return grid.first_fit_shared(mode, grid.stack(points, base_dynamic),
                                 f"--first-fit shared: the points of {name}", "auto or per-point")


def session_flags(args) -> dict:
    """The grid commands' (``grid_search``, ``ablations``) ``--evaluation`` and
    ``--first-fit`` checked (a ``ValueError`` naming the flag and the allowed values), and
    the ``SessionConfig`` override ``--evaluation in-collection`` makes."""
    from experiments.benchmark import EVALUATION_PLACES
    from rnd_dagger_jax.grid import FIRST_FITS
    if args.evaluation not in EVALUATION_PLACES:
        raise ValueError(f"--evaluation {args.evaluation!r}: allowed: {', '.join(EVALUATION_PLACES)}")
    if args.first_fit not in FIRST_FITS:
        raise ValueError(f"--first-fit {args.first_fit!r}: allowed: {', '.join(FIRST_FITS)}")
    return {"eval_in_collection": True} if args.evaluation == "in-collection" else {}


def _first_fit(args) -> dict:
    """``{"first_fit": ...}`` unless ``per-point``, the one mode before the flag existed (so
    that the grids run then resume with ``--first-fit per-point``)."""
    mode = getattr(args, "first_fit", "per-point")
    return {} if mode == "per-point" else {"first_fit": mode}


def _evaluation(args) -> dict:
    """``{"evaluation": ...}`` where it is not the default ``apart`` (older records lack it)."""
    ev = getattr(args, "evaluation", "apart")
    return {} if ev == "apart" else {"evaluation": ev}


class MethodGrid:
    """The grid of one (env, method): its points, skipped points and combinations.

    ``points`` (a list of ``{field: value}``) replaces the grid's expansion: the ablations
    run named variants this way, on ``choices`` (the parsed choices file: the method's grid
    choice under every point; by default Table 4's values and ``presets.OVERRIDES``)."""

    def __init__(self, env: str, method: str, args, points: Optional[List[dict]] = None,
                 choices: Optional[dict] = None, folder: Optional[pathlib.Path] = None):
        from rnd_dagger_jax import grid
        from rnd_dagger_jax.config import validate_triggers
        self.env, self.method, self.args = env, method, args
        self.folder = folder or args.out / env / method
        if points is None:
            self.axes = {**grids.axes_of(args.grid, method), **getattr(args, "axes", {})}
            # the ``met`` grid tunes W on top of the method's grid choice and records its own
            # under "<method>+met" (Table 3's rows: the benchmark's Table 1 rows keep W = 0)
            if args.grid == "met" and choices is None and args.choices.exists():
                choices = json.loads(args.choices.read_text())
            self.choice_key = f"{method}+met" if args.grid == "met" else method
        else:
            self.axes, self.choice_key = None, None
        self.base_static, self.base_dynamic = presets.method_settings(env, method, args.preset,
                                                                      args.overrides, choices)
        self.points, self.skipped = [], []
        for p in grid.expand(self.axes) if points is None else points:
            try:
                hp = grid.stack([p], self.base_dynamic)
                validate_triggers(hp, method, p.get("zero_factor", args.zero_factors))
                self.points.append(p)
            except ValueError as e:
                if points is not None:
                    raise
                self.skipped.append({"values": p, "reason": str(e)})
        groups = grid.by_static(self.points)
        self.combinations = [Combination(self, i, dict(static), ids) for i, (static, ids) in enumerate(groups.items())]

    def done(self) -> bool:
        return all(c.done() for c in self.combinations)

    def assemble(self) -> dict:
        """``grid.json``: every point's values, per-seed final metrics and curves; the
        combinations with their traces and times; the devices its chunks ran on; the choice."""
        import jax
        from experiments.benchmark import versions
        curves, devices = {}, {}
        for c in self.combinations:
            for j in range(len(c.chunks)):
                chunk = json.loads(c.chunk_path(j).read_text())
                for i, pid in enumerate(chunk["points"]):
                    curves[pid] = {f: chunk["curves"][f][i] for f in CURVE_FIELDS}
                    devices[pid] = chunk.get("device", "unrecorded")
        T = self.base_static["samples_per_iteration"]
        points = []
        for pid, values in enumerate(self.points):
            cv = curves[pid]
            labels = np.asarray(cv["labels_added"])[1:]  # [K, S]: round 0 is D0
            points.append({"id": pid, "values": values,
                           "final": {f: cv[f][-1] for f in ("task_performance", "context_switches",
                                                            "total_expert_time", "dataset_size")},
                           "short_rounds": int(np.sum(labels < T)), "device": devices[pid], "curves": cv})
        base = {"env": self.env, "method": self.method, "preset": self.args.preset,
                "seed_numbers": seed_numbers(self.args), "zero_factors": self.args.zero_factors,
                "threshold_rows": self.args.threshold_rows, **_evaluation(self.args), "samples_per_iteration": T,
                "n_points": len(points), "points": points,
                "combinations": [c.record() for c in self.combinations],
                "jax_version": jax.__version__, "versions": versions(), **chunk_provenance(self.combinations)}
        if self.axes is None:
            return base
        table4 = {k: _plain(v) for k, v in {**self.base_static, **self.base_dynamic}.items() if k in self.axes}
        choice = choice_of(points, table4)
        return {**base, "choice_key": self.choice_key, "grid": self.args.grid, "axes": self.axes,
                "skipped": self.skipped, "choice": choice}


def choice_of(points: List[dict], table4: dict) -> dict:
    """``grid.json``'s ``choice`` from its ``points`` (``grid.select`` on their final values)."""
    from rnd_dagger_jax import grid
    perf = np.asarray([p["final"]["task_performance"] for p in points])
    time_ = np.asarray([p["final"]["total_expert_time"] for p in points])
    full = np.asarray([p["short_rounds"] == 0 for p in points])
    ch = grid.select(perf, time_, full)
    chosen = points[ch.index]
    mean, std = perf.mean(axis=1), perf.std(axis=1)
    return {"point": ch.index, "values": chosen["values"], "tied": list(ch.tied),
            "eligible": ch.eligible, "quotas_filled": ch.quotas_filled,
            "task_performance": [float(mean[ch.index]), float(std[ch.index])],
            "context_switches": float(np.mean(chosen["final"]["context_switches"])),
            "total_expert_time": float(np.mean(chosen["final"]["total_expert_time"])),
            "table4": table4,
            "rule": "best mean final task performance among points with finite values and "
                    "full quotas (all points when none has them); ties within one standard "
                    "error of the best broken by the lower mean total expert time, then by "
                    "the better mean performance"}


def chunk_provenance(combinations) -> dict:
    """Where a grid's chunks ran: ``chunk_devices`` and ``chunk_jax_versions`` count them, and
    ``device`` names the device (or lists each with its count when a resumed grid ran on
    several)."""
    devices: Dict[str, int] = {}
    versions_: Dict[str, int] = {}
    probes: Dict[str, dict] = {}
    for c in combinations:
        for j in range(len(c.chunks)):
            rec = json.loads(c.chunk_path(j).read_text())
            add_counts(devices, {rec.get("device", "unrecorded"): 1})
            add_counts(versions_, {rec.get("jax_version", "unrecorded"): 1})
            if "machine_probe" in rec:
                probes[c.chunk_name(j)] = {k: rec["machine_probe"][k] for k in ("compile_s", "run_s")}
    return {"device": describe_counts(devices), "chunk_devices": devices, "chunk_jax_versions": versions_,
            "chunk_machine_probes": probes}


def add_counts(into: Dict[str, int], counts: Dict[str, int]) -> None:
    for k, n in counts.items():
        into[k] = into.get(k, 0) + n


def describe_counts(counts: Dict[str, int]) -> str:
    if len(counts) == 1:
        return next(iter(counts))
    return "; ".join(f"{k} ({n} chunk{'s' if n != 1 else ''})" for k, n in sorted(counts.items()))


def seed_numbers(args) -> list:
    return list(range(args.seed, args.seed + args.seeds))


class Combination:
    """One static combination of one method's grid: a session and its compiled program."""

    def __init__(self, mg: MethodGrid, index: int, static: dict, point_ids: List[int]):
        self.mg, self.index, self.static, self.point_ids = mg, index, static, point_ids
        self.name = f"{mg.env}/{mg.method}/{index:03d}"
        self.shared_fit = shared_first_fit(getattr(mg.args, "first_fit", "per-point"),
                                           [mg.points[i] for i in point_ids], mg.base_dynamic, self.name)
        self.traces = 0
        self.run_order = 0  # its place in run_all's order, the rank it traces at
        self.compile_s = None
        self.chunk_points = None
        self.chunks: List[List[int]] = []
        self.program_bytes = None  # what the compiled chunk needs per device (None: unknown)
        self.memory_replans = 0
        # every XLA compilation of this combination's program, over all calls (a resumed run,
        # a memory replan and a call on a fresh machine each compile again)
        self.compiles, self.compile_s_total = 0, 0.0
        self.compiles_complete = True  # False: the meta file predates the count (a lower bound)

    def chunk_path(self, j: int) -> pathlib.Path:
        return self.mg.folder / "chunks" / f"{self.index:03d}-{j:03d}.json"

    def meta_path(self) -> pathlib.Path:
        return self.mg.folder / "chunks" / f"{self.index:03d}.json"

    def plan(self, max_lanes: int, n_devices: int) -> None:
        """Split the points into chunks (from the meta file when resuming: the same split,
        unless none of its chunks has run and it holds more than ``max_lanes`` lanes a
        device, when it is split again)."""
        seeds = self.mg.args.seeds
        if self.meta_path().exists():
            meta = json.loads(self.meta_path().read_text())
            self.chunk_points, self.chunks = meta["chunk_points"], meta["chunks"]
            self.compile_s, self.traces = meta.get("compile_s"), meta.get("traces", 0)
            self.program_bytes, self.memory_replans = meta.get("program_bytes"), meta.get("memory_replans", 0)
            self.compiles, self.compile_s_total = meta.get("compiles", 0), meta.get("compile_s_total", 0.0)
            self.compiles_complete = meta.get("compiles_complete", "compiles" in meta)
            # a resumed split stays as it ran; one that has not run yet follows a lower --max-lanes
            if self.ran_any() or self.chunk_points // n_devices * seeds <= max_lanes:
                return
            print(f"  {self.name}: planned {self.chunk_points} points x {seeds} seeds a chunk, more than "
                  f"--max-lanes {max_lanes} a device; none has run: planned again", flush=True)
        self.build()
        per_lane = self.lane_bytes()
        fit = max(1, int(0.25 * device_memory() // max(1, 3 * per_lane)))  # state, copies, temporaries
        lanes = min(max_lanes, fit) * n_devices
        cp = max(1, lanes // seeds)
        cp = min(cp, len(self.point_ids))
        self.split(cp, n_devices)

    def split(self, cp: int, n_devices: int) -> None:
        cp = -(-cp // n_devices) * n_devices  # every device gets as many points
        self.chunk_points = cp
        self.chunks = [self.point_ids[i:i + cp] for i in range(0, len(self.point_ids), cp)]
        self.write_meta()

    def write_meta(self) -> None:
        write_json(self.meta_path(), {"static": self.static, "points": self.point_ids,
                                      "chunk_points": self.chunk_points, "chunks": self.chunks,
                                      "compile_s": self.compile_s, "traces": self.traces,
                                      "program_bytes": self.program_bytes,
                                      "memory_replans": self.memory_replans, "compiles": self.compiles,
                                      "compile_s_total": self.compile_s_total,
                                      "compiles_complete": self.compiles_complete})

    def done(self) -> bool:
        return bool(self.chunks) and all(self.chunk_path(j).exists() for j in range(len(self.chunks)))

    def build(self) -> None:
        if getattr(self, "session", None) is not None:
            return
        from rnd_dagger_jax import SessionConfig, grid, make_session
        mg = self.mg
        static = {**mg.base_static, **self.static}
        if mg.method != "ensemble_dagger":
            static["ensemble_size"] = 1
        self.cfg = SessionConfig(method=mg.method, **static)
        env, expert = presets.ENV_SPECS[mg.env].build()
        self.session = make_session(env, expert, self.cfg,
                                    grid.stack([mg.points[i] for i in self.point_ids], mg.base_dynamic))

    def lane_bytes(self) -> int:
        import jax
        from rnd_dagger_jax import grid, seed_keys
        hp = jax.tree.map(lambda x: x[0], grid.stack([self.mg.points[self.point_ids[0]]], self.mg.base_dynamic))
        out = jax.eval_shape(self.session.run, hp, seed_keys(0, 1)[0])
        state = sum(int(np.prod(x.shape)) * x.dtype.itemsize for x in jax.tree.leaves(out)
                    if hasattr(x, "dtype") and not jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key))
        return state + self.session.rollout.wave_bytes(out[0].buffer.obs.shape[-1])

    def chunk_hp(self, j: int):
        from rnd_dagger_jax import grid
        ids = self.chunks[j] + [self.chunks[j][-1]] * (self.chunk_points - len(self.chunks[j]))
        return grid.stack([self.mg.points[i] for i in ids], self.mg.base_dynamic)

    def compile(self, mesh, options, lock) -> "Combination":
        import jax
        from rnd_dagger_jax import grid, seed_keys, sharding
        self.build()
        t0 = time.perf_counter()
        self.traces = 0  # this compilation's (a resumed run compiles again)

        # each seed's first fit once for the chunk's points, or once per point and seed
        sessions = grid.points_run_shared(self.session) if self.shared_fit else grid.points_run(self.session.run)

        def batched(hp, keys):
            self.traces += 1  # runs once per trace, never per call
            return sessions(hp, keys)
        self.keys = seed_keys(0, self.mg.args.seeds, first=self.mg.args.seed)
        n_dev = 1 if mesh is None else mesh.size
        if mesh is None:
            fn = jax.jit(batched)
        else:
            fn = sharding.shard_batched(batched, mesh, (0, None), 0)
            self.keys = sharding.replicate(self.keys, mesh)
        self.mesh = mesh
        may_grow = GROW_ON_CPU or jax.default_backend() != "cpu"
        while True:
            hp0 = self.chunk_hp(0)
            if mesh is not None:
                hp0 = sharding.shard_axis(hp0, mesh)
            with lock.ranked((self.run_order,)):  # the combinations run in plan order
                traced = fn.trace(hp0, self.keys)
            t1 = time.perf_counter()
            self.exe = traced.lower().compile(options)
            self.compiles += 1
            self.compile_s_total += time.perf_counter() - t1
            self.program_bytes = program_bytes(self.exe)
            have = int(MEMORY_FRACTION * device_memory())
            if self.program_bytes is None:
                break
            if self.program_bytes > have:
                cp, why = self.smaller_chunk(have, n_dev), "more than"
            elif may_grow and self.program_bytes < MEMORY_GROW_BELOW * have:
                cp, why = self.larger_chunk(have, n_dev), f"under {MEMORY_GROW_BELOW:.0%} of"
                may_grow = False  # once: a grown chunk only shrinks again
                if cp <= self.chunk_points:
                    break
            else:
                break
            print(f"  {self.name}: a chunk of {self.chunk_points} points x {self.mg.args.seeds} seeds needs "
                  f"{self.program_bytes / 2**30:.2f} GiB per device, {why} {MEMORY_FRACTION:.0%} of its "
                  f"{device_memory() / 2**30:.1f} GiB: {cp} points a chunk, compiling again", flush=True)
            self.memory_replans += 1
            self.split(cp, n_dev)
        self.compile_s = time.perf_counter() - t0
        self.write_meta()
        return self

    def chunk_name(self, j: int) -> str:
        return f"{self.name}-{j:03d}"  # <env>/<method>/<combination>-<chunk>

    def missing(self) -> List[str]:
        """The names of the chunks without a file."""
        return [self.chunk_name(j) for j in range(len(self.chunks)) if not self.chunk_path(j).exists()]

    def ran_any(self) -> bool:
        return any(self.chunk_path(j).exists() for j in range(len(self.chunks)))

    def fitting(self, have: int) -> int:
        """Points a chunk of ``have`` bytes holds, scaled from the compiled one (a program's
        need grows about linearly with its points), with a 10% margin."""
        return int(self.chunk_points * 0.9 * have / max(1, self.program_bytes))

    def larger_chunk(self, have: int, n_dev: int) -> int:
        """The chunk size that fills ``have`` bytes, within ``--max-lanes`` per device and the
        combination's points; the current size when some chunk has already run (a resumed
        split stays as it ran)."""
        if self.ran_any() or len(self.chunks) < 2:
            return self.chunk_points
        cp = min(self.fitting(have), max(1, self.mg.args.max_lanes * n_dev // self.mg.args.seeds),
                 len(self.point_ids))
        return max(self.chunk_points, cp // n_dev * n_dev)

    def smaller_chunk(self, have: int, n_dev: int) -> int:
        """The chunk size that fits ``have`` bytes; an error when no smaller split is left."""
        if self.ran_any():
            raise MemoryError(f"{self.name}: its finished chunks ran {self.chunk_points} points a chunk, "
                              f"which now needs {self.program_bytes / 2**30:.1f} GiB per device of "
                              f"{have / 2**30:.1f} GiB; rerun without --resume into a new --out")
        if self.chunk_points <= n_dev:
            raise MemoryError(f"{self.name}: one point a device ({self.mg.args.seeds} seeds) needs "
                              f"{self.program_bytes / 2**30:.1f} GiB per device of {have / 2**30:.1f} GiB; "
                              f"allowed: fewer --seeds, or more --devices")
        return min(max(self.fitting(have) // n_dev * n_dev, n_dev), self.chunk_points - n_dev)

    def finished_run_s(self) -> List[float]:
        return [json.loads(self.chunk_path(j).read_text())["run_s"] for j in range(len(self.chunks))
                if self.chunk_path(j).exists()]

    def estimate_s(self, env_peers: List["Combination"] = ()) -> Optional[float]:
        """How long a chunk of this combination runs: its longest finished chunk, else the
        longest of its method's grid, else the shortest of its env's other grids
        (``env_peers``: a chunk that even that would not fit is not started); None when
        nothing has run yet."""
        own = self.finished_run_s()
        if own:
            return max(own)
        method = [t for c in self.mg.combinations if c is not self and c.chunks for t in c.finished_run_s()]
        if method:
            return max(method)
        env = [t for c in env_peers if c.mg.env == self.mg.env and c.chunks for t in c.finished_run_s()]
        return min(env) if env else None

    def run(self, device: str, deadline: Optional[float] = None, env_peers: List["Combination"] = (),
            probe: Optional[dict] = None) -> List[str]:
        """Run the chunks that lack a file; returns those not started because the deadline
        (``time.monotonic()`` seconds) would have come first (``estimate_s``), as ``missing``
        names them. ``probe``: this machine's ``timing.machine_probe``, kept in each chunk's file."""
        import jax
        from rnd_dagger_jax import sharding
        left_out = []
        for j in range(len(self.chunks)):
            if self.chunk_path(j).exists():
                continue
            est = self.estimate_s(env_peers)
            if deadline is not None and est is not None and time.monotonic() + est > deadline:
                left_out.append(j)
                continue
            if deadline is not None and est is not None and not any(
                    c.finished_run_s() for c in self.mg.combinations if c.chunks):
                # said: on the H100 (2026-12-22), HalfCheetah's Lazy-DAgger chunk runs 284 s
                # against DAgger's 112 s; a call was killed at its timeout, most likely in it
                print(f"  {self.chunk_name(j)}: starts on another method's chunk time ({est:.0f} s, the "
                      f"shortest of {self.mg.env}'s); it may run longer, past --stop-after", flush=True)
            hp = self.chunk_hp(j)
            if self.mesh is not None:
                hp = sharding.shard_axis(hp, self.mesh)
            t0 = time.perf_counter()
            _, m = self.exe(hp, self.keys)
            m = jax.tree.map(np.asarray, sharding.fetch(m) if self.mesh is not None else m)
            run_s = time.perf_counter() - t0
            n = len(self.chunks[j])
            curves = {}
            for f in CURVE_FIELDS:
                v = np.asarray(getattr(m, f))[:n]  # [points, seeds, K+1]
                v = np.moveaxis(v, 2, 1)  # [points, K+1, seeds]
                curves[f] = v.astype(float).tolist() if f == "task_performance" else v.astype(int).tolist()
            write_json(self.chunk_path(j), {"points": self.chunks[j], "curves": curves, "run_s": run_s,
                                            "device": device, "jax_version": jax.__version__,
                                            **({"machine_probe": probe} if probe else {})})
            if after_chunk is not None:
                after_chunk(self.name)
        return [self.chunk_name(j) for j in left_out]

    def record(self) -> dict:
        run_s = sum(json.loads(self.chunk_path(j).read_text())["run_s"] for j in range(len(self.chunks)))
        return {"index": self.index, "static": self.static, "points": len(self.point_ids),
                "chunk_points": self.chunk_points, "chunks": len(self.chunks),
                "first_fit": "shared by the points" if self.shared_fit else "per point",
                "timing": {"traces": self.traces, "compile_s": self.compile_s, "run_s": run_s,
                           "compiles": self.compiles, "compile_s_total": self.compile_s_total,
                           "compiles_complete": self.compiles_complete,
                           "program_bytes": self.program_bytes, "memory_replans": self.memory_replans}}


def enable_cache() -> None:
    """The benchmark's persistent compilation cache (``RND_DAGGER_JAX_CACHE``)."""
    import jax
    cache = os.environ.get("RND_DAGGER_JAX_CACHE", str(pathlib.Path.home() / ".cache" / "rnd_dagger_jax" / "xla"))
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def start_run(args, run: dict) -> None:
    """What a grid-like command does once its input is checked: the persistent compilation
    cache, the output folder and its run descriptor (what ``--resume`` compares)."""
    enable_cache()
    args.out.mkdir(parents=True, exist_ok=True)
    write_json(args.out / "grid_run.json", run)


def program_bytes(exe) -> Optional[int]:
    """Bytes a compiled program needs per device (arguments, outputs, temporaries, less what
    its outputs alias), from XLA's memory analysis; None where the backend gives none."""
    try:
        m = exe.memory_analysis()
    except Exception:  # noqa: BLE001 - a backend without memory analysis
        return None
    if m is None:
        return None
    return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes
               - getattr(m, "alias_size_in_bytes", 0))


def device_memory() -> int:
    """Bytes of the first device's memory (the host's RAM on a CPU)."""
    import jax
    try:
        stats = jax.devices()[0].memory_stats() or {}
    except Exception:  # noqa: BLE001 - a backend without memory stats
        stats = {}
    if stats.get("bytes_limit"):
        return int(stats["bytes_limit"])
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def run_all(grids_: List[MethodGrid], args, options, lock, on_done: Callable[[MethodGrid], None]) -> List[str]:
    """Plan, compile (in ``args.compile_workers`` threads) and run every combination that
    lacks a chunk, earliest first among those compiled; ``on_done`` for each method's grid
    once all its chunks exist. Returns the chunks left for a later ``--resume`` because
    ``args.deadline`` (``time.monotonic()`` seconds; None: none) would have come first,
    as ``<env>/<method>/<combination>-<chunk>`` (empty: the grid is finished). ``lock``
    (``trace_lock.TraceLock``) orders the combinations' tracing as they will run."""
    import jax
    from experiments.benchmark import device_name
    from rnd_dagger_jax import sharding
    n_dev = args.devices or 1
    mesh = sharding.make_mesh(n_dev) if n_dev > 1 else None
    deadline = getattr(args, "deadline", None)
    device = device_name()
    for mg in grids_:
        for c in mg.combinations:
            c.plan(args.max_lanes, n_dev)
    every = [c for mg in grids_ for c in mg.combinations]
    todo = [c for c in every if not c.done()]
    for mg in grids_:
        if mg.done():
            on_done(mg)
    if not todo:
        return []
    left: List[str] = []
    from experiments.runner import timing
    probe = timing.machine_probe()  # this machine's speed, kept beside each chunk's run_s
    workers = args.compile_workers or (1 if jax.default_backend() == "cpu" else min(len(todo), os.cpu_count() or 1))
    from experiments.runner import threads
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=workers, initializer=threads.background("rdj-compile", 0))
    for i, c in enumerate(todo):
        c.run_order = i  # they run in this order (earliest first among those compiled): trace in it too
    # the combinations trace (Python, holding the GIL) beside a running chunk: a short switch
    # interval keeps the run's thread from waiting behind them (threads.switch_interval)
    with threads.switch_interval():
        futures = {pool.submit(c.compile, mesh, options, lock): c for c in todo}
        pending = set(futures)
        interrupted = False
        try:
            while pending:
                timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
                ready, _ = concurrent.futures.wait(pending, timeout=timeout,
                                                   return_when=concurrent.futures.FIRST_COMPLETED)
                if not ready:  # the deadline came while these were still compiling
                    break
                fut = min(ready, key=lambda f: todo.index(futures[f]))
                pending.remove(fut)
                c = fut.result()
                if deadline is not None and time.monotonic() >= deadline:
                    left += c.missing()
                    continue
                left += c.run(device, deadline, every, probe)
                if c.mg.done():
                    on_done(c.mg)
        except BaseException:  # Ctrl-C: a command (run_main) leaves at once, the finished chunks written
            interrupted = _COMMAND_STARTED is not None
            raise
        finally:
            for f in pending:
                f.cancel()
            # a compilation still running when the deadline came, or at a command's interrupt, is
            # abandoned, not waited for (called from other code, an interrupt waits for it: its
            # thread would write the combination's meta file later)
            pool.shutdown(wait=deadline is None and not interrupted, cancel_futures=True)
    for f in pending:
        left += futures[f].missing()
    return left


def process_started() -> float:
    """This process's start in ``time.monotonic()`` seconds (Linux: ``/proc/self/stat``), so
    that ``--stop-after`` counts the imports before ``main`` too (about 3 s on the 2-core CPU:
    a deadline set a few seconds below a timeout fell after it); the time of the call where
    that is not readable."""
    now = time.monotonic()
    try:
        with open("/proc/self/stat") as f:
            ticks = int(f.read().rsplit(")", 1)[1].split()[19])  # field 22: starttime
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        age = uptime - ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return now
    return now - min(max(age, 0.0), now)


_COMMAND_STARTED: Optional[float] = None  # set by run_main: the process's start


def command_started() -> float:
    """Where ``--stop-after`` counts from: the process's start when the command runs as
    ``python -m`` (``run_main``), else now (``main`` called from other code)."""
    return _COMMAND_STARTED if _COMMAND_STARTED is not None else time.monotonic()


def deadline_of(stop_after: Optional[float], started: float) -> Optional[float]:
    """``--stop-after``'s deadline in ``time.monotonic()`` seconds (None: no limit)."""
    if stop_after is None:
        return None
    if not stop_after > 0:
        raise ValueError(f"--stop-after {stop_after:g}: allowed values are numbers of seconds > 0")
    return started + stop_after


EXIT_INTERRUPTED = 130  # Ctrl-C (SIGINT): the finished chunks are kept, resume for the rest


def run_main(main: Callable[[], int]) -> None:
    """A grid-like command's ``__main__``: ``main()``, and on Ctrl-C (or a timeout's SIGINT) a
    line saying what is kept and ``EXIT_INTERRUPTED``, without waiting for a compilation a
    thread is still running (which would hold the exit until it ended). Python raises the
    interrupt once the main thread is back in Python: a chunk running on the device ends first."""
    import sys
    global _COMMAND_STARTED
    _COMMAND_STARTED = process_started()
    try:
        code = main()
    except KeyboardInterrupt:
        print("interrupted: every finished chunk is kept; rerun with --resume for the rest",
              file=sys.stderr, flush=True)
        code = EXIT_INTERRUPTED
    exit_process(code)


def exit_process(code: int) -> None:
    """Leave a grid-like command with ``code``; a stopped or interrupted one (``EXIT_STOPPED``,
    ``EXIT_INTERRUPTED``) without waiting for a compilation abandoned at its deadline or at the
    interrupt (``os._exit``, streams flushed)."""
    import sys
    if code in (EXIT_STOPPED, EXIT_INTERRUPTED):
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


def table_markdown(results: List[dict]) -> str:
    """The chosen point per env and method beside Table 4's pick."""
    if not results:
        return "# Grid search\n\n(no finished grid)\n"
    r0 = results[0]
    seeds = r0["seed_numbers"]
    lines = [f"# Grid search ({r0['grid']} grid, {r0['preset']} preset, selection seeds "
             f"{seeds[0]}-{seeds[-1]}, zero factors {r0['zero_factors']}, threshold rows {r0['threshold_rows']})",
             "", "Chosen by the best mean final task performance; ties within one standard error "
             "broken by the lower total expert time, then by the better performance; points with a short round only when no "
             "point filled every quota.", "",
             "| env | method | points (skipped) | chosen | Table 4 | task performance (mean ± std over seeds) | switches | "
             "total expert time | tied | full quotas |", "|---|---|---:|---|---|---:|---:|---:|---:|---|"]
    for r in results:
        c = r["choice"]
        fmt = lambda d: ", ".join(f"{k} {v:g}" if isinstance(v, (int, float)) else f"{k} {v}" for k, v in d.items())
        lines.append(f"| {r['env']} | {presets.METHOD_NAMES[r['method']]} | {r['n_points']} ({len(r['skipped'])}) | "
                     f"{fmt(c['values'])} | {fmt(c['table4'])} | {c['task_performance'][0]:.3f} ± "
                     f"{c['task_performance'][1]:.3f} | {c['context_switches']:.0f} | "
                     f"{c['total_expert_time']:.0f} | {len(c['tied'])} | {'yes' if c['quotas_filled'] else 'no'} |")
    lines += ["", "| env | method | combinations | traces | compile s | compilations (s) | run s | sessions | "
              "sessions/s |", "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in results:
        t = [c["timing"] for c in r["combinations"]]
        run_s = sum(x["run_s"] for x in t)
        sessions = r["n_points"] * len(r["seed_numbers"])
        comp = sum(x["compile_s"] or 0.0 for x in t)
        n_comp = sum(x.get("compiles", 0) for x in t)
        comp_all = sum(x.get("compile_s_total", 0.0) for x in t)
        known = all(x.get("compiles_complete", False) for x in t)
        n_comp = (f"{n_comp} ({comp_all:.0f})" if known else f">= {n_comp} ({comp_all:.0f})" if n_comp
                  else "not recorded")
        lines.append(f"| {r['env']} | {presets.METHOD_NAMES[r['method']]} | {len(t)} | "
                     f"{sum(x['traces'] for x in t)} | {comp:.0f} | {n_comp} | {run_s:.0f} | "
                     f"{sessions} | {sessions / max(run_s, 1e-9):.2f} |")
    devices: Dict[str, int] = {}
    versions_: Dict[str, int] = {}
    for r in results:
        add_counts(devices, r.get("chunk_devices", {r["device"]: 1}))
        add_counts(versions_, r.get("chunk_jax_versions", {r["jax_version"]: 1}))
    lines += ["", "Compile s: the last call's compilation of each program (its memory replans included); "
              "compilations: every XLA compilation over all calls, with their seconds added up (>=: "
              "a program planned before this count was kept counts only its later ones); "
              "run s: the finished chunks' (a chunk a call's timeout killed is not counted).", "",
              f"Chunks ran on: {describe_counts(devices)}; jax {describe_counts(versions_)}.", ""]
    return "\n".join(lines)


def heat_maps(result: dict, folder: pathlib.Path) -> List[pathlib.Path]:
    """Task performance and context switches over the method's two main axes: each cell is
    the best point (mean final performance) over the other axes; the chosen point is boxed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    # the method's two main axes where this grid varies them, else the axes it does vary (the
    # ``met`` grid varies W alone); a grid of one point has no map
    varied = [a for a, v in result["axes"].items() if len(v) > 1]
    axes = [a for a in grids.MAIN_AXES[result["method"]] if a in varied] or varied[:2]
    if not axes:
        return []
    xs = result["axes"][axes[0]]
    ys = result["axes"][axes[1]] if len(axes) > 1 else [None]
    perf = np.full((len(ys), len(xs)), np.nan)
    sw = np.full_like(perf, np.nan)
    for p in result["points"]:
        i = ys.index(p["values"][axes[1]]) if len(axes) > 1 else 0
        j = xs.index(p["values"][axes[0]])
        mu = float(np.mean(p["final"]["task_performance"]))
        if np.isnan(perf[i, j]) or mu > perf[i, j]:
            perf[i, j], sw[i, j] = mu, float(np.mean(p["final"]["context_switches"]))
    cv = result["choice"]["values"]
    ci = ys.index(cv[axes[1]]) if len(axes) > 1 else 0
    cj = xs.index(cv[axes[0]])
    out = []
    for name, data in (("task_performance", perf), ("context_switches", sw)):
        fig, ax = plt.subplots(figsize=(1.0 + 0.8 * len(xs), 1.2 + 0.6 * len(ys)))
        im = ax.imshow(data, origin="lower", aspect="auto", cmap="viridis" if name == "task_performance" else "magma_r")
        for i in range(len(ys)):
            for j in range(len(xs)):
                if np.isfinite(data[i, j]):
                    ax.text(j, i, f"{data[i, j]:.3g}", ha="center", va="center", fontsize=7, color="w")
        ax.add_patch(plt.Rectangle((cj - 0.5, ci - 0.5), 1, 1, fill=False, ec="red", lw=2))
        ax.set_xticks(range(len(xs)), [f"{x:g}" for x in xs])
        ax.set_xlabel(axes[0])
        if len(axes) > 1:
            ax.set_yticks(range(len(ys)), [f"{y:g}" for y in ys])
            ax.set_ylabel(axes[1])
        else:
            ax.set_yticks([])
        ax.set_title(f"{result['env']} {presets.METHOD_NAMES[result['method']]}: {name.replace('_', ' ')}\n"
                     "(best over the other axes; red: chosen)", fontsize=8)
        fig.colorbar(im, ax=ax)
        path = folder / f"heat_{name}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
        out.append(path)
    return out


def update_choices(path: pathlib.Path, result: dict, out: pathlib.Path) -> None:
    """Record the grid's choice for (env, preset, method) in the choices file the benchmark
    reads (other entries are kept)."""
    choices = json.loads(path.read_text()) if path.exists() else {}
    c = result["choice"]
    choices.setdefault(result["env"], {}).setdefault(result["preset"], {})[result["choice_key"]] = {
        "values": c["values"], "grid": result["grid"], "source": str(out),
        "selection_seeds": result["seed_numbers"], "zero_factors": result["zero_factors"],
        "threshold_rows": result["threshold_rows"], "task_performance": c["task_performance"],
        "quotas_filled": c["quotas_filled"], "device": result["device"], "jax_version": result["jax_version"]}
    write_json(path, choices)


def strip_timing(grid_json: dict) -> dict:
    """``grid.json`` without what depends on the run's timing (for resume comparisons)."""
    g = dict(grid_json)
    g["combinations"] = [{k: v for k, v in c.items() if k != "timing"} for c in g["combinations"]]
    g.pop("device", None)
    g.pop("chunk_machine_probes", None)
    return g

