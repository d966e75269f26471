"""Checkpoints of a vmapped session with orbax, refused when they do not match the run.

After every iteration the whole ``SessionState`` (train states, buffer, gate states,
env states, keys) is saved with the metrics so far and a fingerprint of the run (config,
versions). Typed PRNG keys go through ``jax.random.key_data`` on the way out and are
wrapped again on the way in. orbax writes a step to a temporary folder and renames it
when complete, so a run killed mid-save leaves the previous step as the latest one.

Two things keep saves off the critical path:
- the dataset's rows at or past the largest ``count`` are never written (``buffer.add``
  only writes at ``count``), so they stay zero: a step stores rows ``[0, max count)`` only
  and the restore pads the zeros back, bit for bit;
- ``save`` copies the state to host memory (so the next, donating step may reuse the
  device buffers) and writes it in the background while the next iteration runs; the next
  ``save``, ``restore`` and ``wait`` wait for it.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import time
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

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


def pad_rows(state, abstract):
    """Undo ``trim_rows``: zeros back to the capacity of ``abstract``'s dataset."""
    buf, full = _buffer(state), _buffer(abstract)
    if buf is None:
        return state
    axis = len(buf.count.shape)

    def pad(x, a):
        widths = [(0, 0)] * x.ndim
        widths[axis] = (0, a.shape[axis] - x.shape[axis])
        return jnp.pad(x, widths)
    return state.replace(buffer=buf.replace(
        **{f: pad(getattr(buf, f), getattr(full, f)) for f in ROW_FIELDS}))


def used_rows(state) -> Optional[int]:
    buf = _buffer(state)
    return None if buf is None else int(np.max(np.asarray(buf.count), initial=0))


def fingerprint(run: dict) -> str:
    return hashlib.sha256(json.dumps(run, sort_keys=True, default=str).encode()).hexdigest()[:16]


class SessionCheckpointer:
    def __init__(self, directory: pathlib.Path, run: dict):
        self.directory = pathlib.Path(directory).absolute()
        self.run = run
        self.fingerprint = fingerprint(run)
        self.manager = ocp.CheckpointManager(
            self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=1, create=True))
        self.blocked_s = 0.0  # time the caller spent in save and wait (a benchmark figure)

    def save(self, iteration: int, state: Any, metrics: list) -> None:
        """Start saving step ``iteration``; returns once ``state`` is in host memory, while
        the files are written in the background (``wait`` waits for them)."""
        t0 = time.perf_counter()
        rows = used_rows(state)
        if rows is not None:
            state = trim_rows(state, rows)
        host = jax.device_get(to_saveable(state))  # the donated device buffers are free after this
        meta = {"fingerprint": self.fingerprint, "run": self.run, "iteration": iteration,
                "metrics": metrics, "buffer_rows": rows}
        self.manager.save(iteration, args=ocp.args.Composite(
            state=ocp.args.StandardSave(host), meta=ocp.args.JsonSave(meta)))
        self.blocked_s += time.perf_counter() - t0

    def wait(self) -> None:
        """Block until the last ``save`` is on disk."""
        t0 = time.perf_counter()
        self.manager.wait_until_finished()
        self.blocked_s += time.perf_counter() - t0

    def latest(self) -> Optional[int]:
        return self.manager.latest_step()

    def restore(self, abstract_state: Any):
        """``(iteration, state, metrics)`` of the latest step, checked against this run."""
        self.wait()
        step = self.latest()
        if step is None:
            return None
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
        rows = meta.get("buffer_rows")
        stored = abstract_state if rows is None else trim_rows(abstract_state, rows)
        try:
            restored = self.manager.restore(step, args=ocp.args.Composite(
                state=ocp.args.StandardRestore(_abstract_saveable(stored))))["state"]
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(f"checkpoint {where} is corrupt or unreadable ({type(e).__name__}: {e}); "
                                  "delete it or choose another --out") from e
        state = _from_saveable(restored, stored)
        if rows is not None:
            state = pad_rows(state, abstract_state)
        return meta["iteration"], state, meta["metrics"]
