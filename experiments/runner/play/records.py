"""Files of a play session: frame records (JSON lines, one file per round), atomic writes,
and the checkpoint folders with the pointer that names the last complete one.

A checkpoint is a folder ``ckpt-NNNNNN`` written whole under a ``.part`` name, then
renamed; ``checkpoint.json`` (replaced atomically) names the last complete one. A save cut
short leaves a ``.part`` folder that is never read (and is removed by the next save), so
the previous checkpoint stays whole.
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import shutil
from typing import Callable, Iterable, List, Optional

import numpy as np

POINTER = "checkpoint.json"
FRAMES = "frames"


def plain(x):
    """JSON-ready values: numpy scalars and arrays to Python, NaN and inf to None."""
    if isinstance(x, dict):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return plain(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer, int)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else None
    return x


def _fsync_write(path: pathlib.Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def write_atomic(path, data: bytes) -> pathlib.Path:
    """Write ``data`` to ``path`` through a temporary file and a rename."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    _fsync_write(tmp, data)
    os.replace(tmp, path)
    return path


def write_json(path, obj) -> pathlib.Path:
    return write_atomic(path, (json.dumps(plain(obj), indent=1) + "\n").encode())


def jsonl_bytes(rows: Iterable[dict]) -> bytes:
    return "".join(json.dumps(plain(r), separators=(",", ":")) + "\n" for r in rows).encode()


def write_jsonl(path, rows: Iterable[dict]) -> pathlib.Path:
    return write_atomic(path, jsonl_bytes(rows))


def read_jsonl(path) -> List[dict]:
    text = pathlib.Path(path).read_text()
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def round_file(out, round_index: int) -> pathlib.Path:
    """The frame records of round ``round_index`` (0: D0) once it is closed."""
    return pathlib.Path(out) / FRAMES / f"round_{round_index:02d}.jsonl"


def frame_files(out) -> List[pathlib.Path]:
    return sorted((pathlib.Path(out) / FRAMES).glob("round_*.jsonl"))


class Checkpoints:
    """The checkpoint folders of one session folder ``out``."""

    def __init__(self, out):
        self.out = pathlib.Path(out)

    def latest(self) -> Optional[pathlib.Path]:
        p = self.out / POINTER
        if not p.exists():
            return None
        name = json.loads(p.read_text())["latest"]
        folder = self.out / name
        if not folder.is_dir():
            raise ValueError(f"--resume: {p} names {name}, which is missing; the session folder is damaged")
        return folder

    def save(self, write: Callable[[pathlib.Path], None], about: dict) -> pathlib.Path:
        """``write(folder)`` fills a fresh folder; it becomes the latest checkpoint."""
        self.out.mkdir(parents=True, exist_ok=True)
        for old in self.out.glob("ckpt-*.part"):
            shutil.rmtree(old, ignore_errors=True)
        last = self.latest()
        n = int(last.name.split("-")[1]) + 1 if last is not None else 1
        final = self.out / f"ckpt-{n:06d}"
        tmp = self.out / f"ckpt-{n:06d}.part"
        tmp.mkdir()
        write(tmp)
        for f in tmp.iterdir():
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        os.rename(tmp, final)
        write_json(self.out / POINTER, {"latest": final.name, **about})
        for old in self.out.glob("ckpt-*"):
            if old.is_dir() and old.name != final.name and not old.name.endswith(".part"):
                shutil.rmtree(old, ignore_errors=True)
        return final
