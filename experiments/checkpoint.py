"""Checkpoints of a vmapped session with orbax, refused when they do not match the run.

After every iteration the whole ``SessionState`` (train states, buffer, gate states,
env states, keys) is saved with the metrics so far and a fingerprint of the run (config,
versions). Typed PRNG keys go through ``jax.random.key_data`` on the way out and are
wrapped again on the way in. orbax writes a step to a temporary folder and renames it
when complete, so a run killed mid-save leaves the previous step as the latest one.
"""

from __future__ import annotations

import hashlib
import json
import pathlib
from typing import Any, Optional

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp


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


def fingerprint(run: dict) -> str:
    return hashlib.sha256(json.dumps(run, sort_keys=True, default=str).encode()).hexdigest()[:16]


class SessionCheckpointer:
    def __init__(self, directory: pathlib.Path, run: dict):
        self.directory = pathlib.Path(directory).absolute()
        self.run = run
        self.fingerprint = fingerprint(run)
        self.manager = ocp.CheckpointManager(
            self.directory, options=ocp.CheckpointManagerOptions(max_to_keep=1, create=True))

    def save(self, iteration: int, state: Any, metrics: list) -> None:
        meta = {"fingerprint": self.fingerprint, "run": self.run, "iteration": iteration,
                "metrics": metrics}
        self.manager.save(iteration, args=ocp.args.Composite(
            state=ocp.args.StandardSave(to_saveable(state)), meta=ocp.args.JsonSave(meta)))
        self.manager.wait_until_finished()

    def latest(self) -> Optional[int]:
        return self.manager.latest_step()

    def restore(self, abstract_state: Any):
        """``(iteration, state, metrics)`` of the latest step, checked against this run."""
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
        try:
            restored = self.manager.restore(step, args=ocp.args.Composite(
                state=ocp.args.StandardRestore(_abstract_saveable(abstract_state))))["state"]
        except Exception as e:  # noqa: BLE001
            raise CheckpointError(f"checkpoint {where} is corrupt or unreadable ({type(e).__name__}: {e}); "
                                  "delete it or choose another --out") from e
        return meta["iteration"], _from_saveable(restored, abstract_state), meta["metrics"]
