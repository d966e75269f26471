"""Checkpoints of a vmapped session with orbax, refused when they do not match the run.

After every iteration the whole ``SessionState`` (train states, buffer, gate states,
env states, keys) is saved with the metrics so far and a fingerprint of the run (config,
versions). Typed PRNG keys go through ``jax.random.key_data`` on the way out and are
wrapped again on the way in. orbax writes a step to a temporary folder and renames it
when complete, so a run killed mid-save leaves the previous step as the latest one.

Two things keep saves off the critical path:
- the dataset is append-only (``buffer.add`` writes at ``count`` only), so each step stores
  only the rows that may have changed since the step before: ``[floor, max count)``, where
  ``floor`` is the smallest ``count`` of any lane at the previous step (rows below it are
  final in every lane). Every step is kept; the restore lays the steps' rows over zeros in
  order, bit for bit;
- ``save`` copies what it stores on the state's device (the state without its rows, and
  the rows from the floor on, in a window of a power-of-two size so that a few compiled
  copies serve a whole run; so that the next, donating step may reuse the buffers) and
  returns: a thread of the checkpointer's own fetches the copies to host memory, cuts the
  rows to ``[floor, max count)`` and hands them to orbax while the next iteration runs. The next ``save`` (so at most one
  copy waits), ``restore``, ``latest`` and ``wait`` wait for it, and raise what it raised.
"""

from __future__ import annotations

import concurrent.futures
import copy
import functools
import hashlib
import json
import pathlib
import time
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from experiments.runner import threads
from rnd_dagger_jax import buffer as buffer_lib

ROW_FIELDS = ("obs", "action", "rnd_input", "episode", "t")  # a Buffer's [..., C, ...] fields


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be used for this run (corrupt, or of another run)."""


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def _empty(x) -> bool:
    return 0 in tuple(x.shape)


# orbax refuses zero-size arrays (an unused [C, 0] field): they travel as one-element
# placeholders and are rebuilt from the abstract tree's shape.
def to_saveable(tree):
    def out(x):
        if _is_key(x):
            return jax.random.key_data(x)
        return jnp.zeros((1,), x.dtype) if _empty(x) else x
    return jax.tree.map(out, tree)


def _abstract_saveable(abstract):
    def out(x):
        if _is_key(x):
            return jax.eval_shape(jax.random.key_data, x)
        return jax.ShapeDtypeStruct((1,), x.dtype) if _empty(x) else x
    return jax.tree.map(out, abstract)


def _from_saveable(restored, abstract):
    def back(r, a):
        if _is_key(a):
            return jax.random.wrap_key_data(r)
        return jnp.zeros(a.shape, a.dtype) if _empty(a) else r
    return jax.tree.map(back, restored, abstract)


def _buffer(state) -> Optional[buffer_lib.Buffer]:
    buf = getattr(state, "buffer", None)
    return buf if isinstance(buf, buffer_lib.Buffer) else None


def trim_rows(state, rows: int):
    """``state`` with its dataset cut to rows ``[0, rows)`` (on the row axis, after the
    batch axes of ``count``); abstract (``ShapeDtypeStruct``) trees are cut alike."""
    buf = _buffer(state)
    if buf is None:
        return state
    axis = len(buf.count.shape)

    def cut(x):
        shape = tuple(x.shape[:axis]) + (rows,) + tuple(x.shape[axis + 1:])
        if isinstance(x, jax.ShapeDtypeStruct):
            return jax.ShapeDtypeStruct(shape, x.dtype)
        return x[(slice(None),) * axis + (slice(0, rows),)]
    return state.replace(buffer=buf.replace(**{f: cut(getattr(buf, f)) for f in ROW_FIELDS}))


def used_rows(state) -> Optional[int]:
    buf = _buffer(state)
    return None if buf is None else int(np.max(np.asarray(buf.count), initial=0))


def final_rows(state) -> int:
    """Rows below the smallest ``count`` of any lane: final, whatever comes next."""
    buf = _buffer(state)
    count = None if buf is None else np.asarray(buf.count)
    return 0 if count is None or count.size == 0 else int(np.min(count))


def row_chunk(state, lo: int, hi: int) -> dict:
    """The dataset's row fields, rows ``[lo, hi)`` (arrays or abstract shapes alike)."""
    buf = _buffer(state)
    axis = len(buf.count.shape)

    def cut(x):
        shape = tuple(x.shape[:axis]) + (hi - lo,) + tuple(x.shape[axis + 1:])
        if isinstance(x, jax.ShapeDtypeStruct):
            return jax.ShapeDtypeStruct(shape, x.dtype)
        return x[(slice(None),) * axis + (slice(lo, hi),)]
    return {f: cut(getattr(buf, f)) for f in ROW_FIELDS}


FORMAT = 2  # meta["format"]: 2 = rows saved per step since the previous floor


def _window(lo: int, hi: int, capacity: int):
    """``(start, size)``: a window of rows holding ``[lo, hi)``, its size a power of two (at
    least 256) or the capacity, its start where ``lax.dynamic_slice`` leaves it."""
    size = min(capacity, max(256, 1 << max(0, hi - lo - 1).bit_length()))
    return min(lo, capacity - size), size


@functools.partial(jax.jit, static_argnums=2)
def _snapshot(state, start, size: int):
    """On the state's device: a copy of ``state`` without its rows, and rows ``[start,
    start + size)`` of its dataset (new buffers: ``copy`` and slices are not elided)."""
    buf = _buffer(state)
    rest = jax.tree.map(jnp.copy, trim_rows(state, 0))
    if buf is None:
        return rest, None
    axis = len(buf.count.shape)
    return rest, {f: jax.lax.dynamic_slice_in_dim(getattr(buf, f), start, size, axis=axis) for f in ROW_FIELDS}


def fingerprint(run: dict) -> str:
    return hashlib.sha256(json.dumps(run, sort_keys=True, default=str).encode()).hexdigest()[:16]


class SessionCheckpointer:
    def __init__(self, directory: pathlib.Path, run: dict):
        self.directory = pathlib.Path(directory).absolute()
        self.run = run
        self.fingerprint = fingerprint(run)
        self.manager = ocp.CheckpointManager(
            self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=None, create=True))
        self.blocked_s = 0.0  # time the caller spent in save and wait (a benchmark figure)
        self._floor = 0  # rows final in every lane at the last step saved or restored
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="checkpoint",
                                                           initializer=threads.background("rdj-checkpoint", 0))
        self._pending: Optional[concurrent.futures.Future] = None

    def save(self, iteration: int, state: Any, metrics: list) -> None:
        """Start saving step ``iteration``: waits for the previous save to reach orbax, copies
        what this step stores on the state's device and returns; the copies are fetched and
        written in the background (``wait`` waits for them). ``state`` may be donated after."""
        t0 = time.perf_counter()
        self._join()
        hi = used_rows(state)
        span = window = None
        if hi is not None:  # the dataset's rows that may have changed, [lo, hi), apart
            span = [min(self._floor, hi), hi]
            buf = _buffer(state)
            window = _window(*span, buf.obs.shape[np.ndim(buf.count)])  # rows after the batch axes
            floor = final_rows(state)
        rest, rows = _snapshot(state, *(window or (0, 0)))
        if hi is not None:
            self._floor = floor
        self._pending = self._pool.submit(self._write, iteration, rest, rows, span, window,
                                          copy.deepcopy(metrics))
        self.blocked_s += time.perf_counter() - t0

    def _write(self, iteration: int, rest: Any, rows: Optional[dict], span, window, metrics: list) -> None:
        items = {}
        if rows is not None:
            start = window[0]
            cut = (slice(None),) * (np.ndim(rest.buffer.count)) + (slice(span[0] - start, span[1] - start),)
            cut_rows = {f: np.asarray(x)[cut] for f, x in jax.device_get(rows).items()}
            items["rows"] = ocp.args.StandardSave(jax.device_get(to_saveable(cut_rows)))
        host = jax.device_get(to_saveable(rest))
        meta = {"fingerprint": self.fingerprint, "run": self.run, "iteration": iteration,
                "metrics": metrics, "buffer_rows": span, "format": FORMAT}
        self.manager.save(iteration, args=ocp.args.Composite(
            state=ocp.args.StandardSave(host), meta=ocp.args.JsonSave(meta), **items))

    def _join(self) -> None:
        """Wait for the save in the background thread, raising what it raised."""
        pending, self._pending = self._pending, None
        if pending is not None:
            pending.result()

    def wait(self) -> None:
        """Block until the last ``save`` is on disk."""
        t0 = time.perf_counter()
        try:
            self._join()
        finally:
            self.manager.wait_until_finished()
            self.blocked_s += time.perf_counter() - t0

    def latest(self) -> Optional[int]:
        self._join()
        return self.manager.latest_step()

    def _meta(self, step: int) -> dict:
        where = self.directory / str(step)
        try:
            meta = self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))["meta"]
        except Exception as e:  # noqa: BLE001 - any failure to read is a corrupt checkpoint
            raise CheckpointError(f"checkpoint {where} is corrupt or unreadable ({type(e).__name__}: {e}); "
                                  "delete it or choose another --out") from e
        if meta.get("fingerprint") != self.fingerprint:
            old = meta.get("run", {})
            diff = sorted(k for k in set(old) | set(self.run) if old.get(k) != self.run.get(k))
            raise CheckpointError(
                f"checkpoint {where} belongs to another run (differs in: {', '.join(diff) or 'fingerprint'}); "
                "refusing to reuse it: choose another --out or rerun with the same settings")
        if meta.get("format") != FORMAT:
            raise CheckpointError(f"checkpoint {where} was written in another format ({meta.get('format')!r}, "
                                  f"this version reads {FORMAT}); choose another --out")
        return meta

    def _item(self, step: int, name: str, abstract):
        try:
            return self.manager.restore(step, args=ocp.args.Composite(
                **{name: ocp.args.StandardRestore(_abstract_saveable(abstract))}))[name]
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(f"checkpoint {self.directory / str(step)} is corrupt or unreadable "
                                  f"({type(e).__name__}: {e}); delete it or choose another --out") from e

    def restore(self, abstract_state: Any):
        """``(iteration, state, metrics)`` of the latest step, checked against this run."""
        self.wait()
        step = self.latest()
        if step is None:
            return None
        meta = self._meta(step)
        if meta.get("buffer_rows") is None:
            state = _from_saveable(self._item(step, "state", abstract_state), abstract_state)
            return meta["iteration"], state, meta["metrics"]
        stored = trim_rows(abstract_state, 0)
        state = _from_saveable(self._item(step, "state", stored), stored)
        # the dataset: every step's rows, in order, over zeros
        full = _buffer(abstract_state)
        fields = {f: np.zeros(getattr(full, f).shape, getattr(full, f).dtype) for f in ROW_FIELDS}
        axis = len(full.count.shape)
        steps = sorted(s for s in self.manager.all_steps() if s <= step)
        if steps != list(range(step + 1)):
            raise CheckpointError(f"checkpoint {self.directory} lacks steps of its dataset (has {steps}, "
                                  f"needs 0..{step}); delete it or choose another --out")
        for s in steps:
            lo, hi = (meta if s == step else self._meta(s))["buffer_rows"]
            abstract = row_chunk(abstract_state, lo, hi)
            chunk = _from_saveable(self._item(s, "rows", abstract), abstract)
            for f in ROW_FIELDS:
                fields[f][(slice(None),) * axis + (slice(lo, hi),)] = np.asarray(chunk[f])
        buf = _buffer(state)
        state = state.replace(buffer=buf.replace(**{f: jnp.asarray(v) for f, v in fields.items()}))
        self._floor = final_rows(state)
        return meta["iteration"], state, meta["metrics"]
