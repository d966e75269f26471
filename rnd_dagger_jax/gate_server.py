"""The host-side gate over a socket: JSON lines over TCP on localhost, so that a game or a
robot written in any language (Godot, Unity, C++) can ask, frame by frame, who drives.

``GateServer`` serves one ``HostGate`` (``rnd_dagger_jax/host_gate.py``): each line a
client sends is one JSON object (a request), and each gets exactly one line back (a reply
with ``"ok"``). The protocol is written out in ``docs/gate_protocol.md``; the reference
client, ``rnd_dagger_jax/gate_client.py``, uses only Python's standard library.

    gate = HostGate(external_session(cfg, obs_size=17), hp, jax.random.key(0))
    with GateServer(gate, checkpoint="run/gate.npz", port=5555) as server:
        server.serve_forever()        # or server.start(): in a thread

What the server guarantees:

* Every request is checked before it reaches the gate: a line that is not UTF-8, not JSON,
  not an object, too long, with an unknown op or field, a missing or ill-typed field, or a
  vector of the wrong length gets ``{"ok": false, "error": "..."}`` naming the field and
  what is allowed, and changes nothing. The gate's own refusals (``ValueError``: a label
  not recorded, a filled quota, ...) become error replies the same way. No request crashes
  the server.
* Non-finite values follow the library's rules: in a vector, ``null`` (or the tokens
  ``NaN``, ``Infinity``, ``-Infinity``) is a non-finite entry; a non-finite observation is
  counted (``nonfinite_obs``) and its measure hands the frame to the expert; a non-finite
  label is refused by the dataset and counted (``rejected_nonfinite``, ``added: false``).
  Replies are strict JSON: a number that is not finite is sent as ``null``.
* One gate, one lock: requests from several connections are served one at a time, whole.
  Frames are one sequence, so one client should drive them; others may ask ``status``.
  A client that disconnects (or says ``bye``) while its episode is open ends that episode
  (``HostGate.end_episode``: a label it asked for and never recorded is dropped).
* ``save`` writes the server's own checkpoint (never a path a client names), and so does
  every ``end_round``: the gate's state (``HostGate.save``) and the rounds' metrics
  (``<checkpoint>.history.json``), which ``GateServer.resume`` reads back.
"""

from __future__ import annotations

import dataclasses
import ipaddress
import json
import math
import os
import pathlib
import socket
import socketserver
import sys
import threading
import traceback
import warnings
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

from rnd_dagger_jax import spaces

PROTOCOL = 1
MAX_LINE = 1 << 20  # bytes of one request, without its newline
HISTORY_FORMAT = 1

# op -> (required fields, optional fields); each field's kind (see _check_field)
_OPS: Dict[str, Tuple[Dict[str, str], Dict[str, str]]] = {
    "hello": ({}, {"protocol": "int"}),
    "observe": ({"obs": "obs"}, {"first": "bool", "expert_action": "action", "intervene": "bool",
                                 "risk": "number"}),
    "record": ({"obs": "obs", "expert_action": "action"}, {}),
    "end_episode": ({}, {}),
    "end_round": ({}, {"task_performance": "number", "nonfinite_returns": "count"}),
    "set_task_performance": ({"iteration": "count", "task_performance": "number"},
                             {"nonfinite_returns": "count"}),
    "act": ({"obs": "obs"}, {}),
    "status": ({}, {}),
    "save": ({}, {}),
    "bye": ({}, {}),
}
OPS = tuple(_OPS)
_METRIC_INTS = ("iteration", "dataset_size", "context_switches", "expert_frames", "total_expert_time",
                "watched_frames", "env_steps", "episodes", "rejected_nonfinite", "collection_steps",
                "labels_added", "round_frames", "episodes_started", "episodes_finished", "episodes_cut", "frame_reached",
                "alarm_frames", "nonfinite_measures", "nonfinite_obs", "labels_out_of_bounds",
                "nonfinite_returns")


class RequestError(ValueError):
    """A request the server refuses (its message is the reply's ``error``)."""


# --- JSON on the wire ---------------------------------------------------------------------
def jsonable(x):
    """``x`` with numpy scalars and arrays as Python numbers and lists, and every non-finite
    float as ``None`` (strict JSON)."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if hasattr(x, "shape") and hasattr(x, "dtype"):  # a jax array
        return jsonable(np.asarray(x))
    return x


def encode(reply: dict) -> bytes:
    """One reply line: strict JSON (non-finite numbers as null), ASCII, newline-terminated."""
    return (json.dumps(jsonable(reply), allow_nan=False, separators=(",", ":")) + "\n").encode("ascii")


def metrics_to_json(m) -> dict:
    """An ``IterationMetrics`` of one seed (scalar leaves) as a flat JSON object: ints for
    the counts, floats for task performance and the losses, and ``thresholds`` as an object
    (a turned-off criterion's threshold is +inf: ``null`` on the wire)."""
    out = {}
    for f in dataclasses.fields(m):
        v = getattr(m, f.name)
        if f.name == "thresholds":
            out[f.name] = {t.name: float(np.asarray(getattr(v, t.name))) for t in dataclasses.fields(v)}
        elif f.name in _METRIC_INTS:
            out[f.name] = int(np.asarray(v))
        else:
            out[f.name] = float(np.asarray(v))
    return out


def action_space_json(space) -> List[dict]:
    """The action vector's parts, in order: ``{"type": "box", "size", "low", "high"}`` or
    ``{"type": "keys", "size"}`` (each key 1.0 pressed or 0.0)."""
    out = []
    for p in spaces.parts_of(space):
        if isinstance(p, spaces.Box):
            lo, hi = p.bounds()
            out.append({"type": "box", "size": p.size, "low": np.asarray(lo).tolist(),
                        "high": np.asarray(hi).tolist()})
        else:
            out.append({"type": "keys", "size": p.size})
    return out


def _show(v) -> str:
    s = json.dumps(v) if not isinstance(v, float) or math.isfinite(v) else str(v)
    return s if len(s) <= 40 else s[:37] + "..."


def _check_field(op: str, name: str, kind: str, v, sizes: Dict[str, int]):
    """The field's value for the gate, or a RequestError naming the field and what is allowed."""
    where = f"{op}: field {name!r}"
    if kind == "bool":
        if not isinstance(v, bool):
            raise RequestError(f"{where} must be true or false; got {_show(v)}")
        return v
    if kind in ("int", "count"):
        if isinstance(v, bool) or not isinstance(v, int) or (kind == "count" and v < 0):
            allowed = "an integer >= 0" if kind == "count" else "an integer"
            raise RequestError(f"{where} must be {allowed}; got {_show(v)}")
        return v
    if kind == "number":
        if v is None:
            return float("nan")
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise RequestError(f"{where} must be a number (or null for none); got {_show(v)}")
        return float(v)
    # a vector: obs or action
    n = sizes[kind]
    allowed = f"a list of {n} numbers (null for a non-finite entry)"
    if not isinstance(v, list):
        raise RequestError(f"{where} must be {allowed}; got {_show(v)}")
    if len(v) != n:
        raise RequestError(f"{where} must be {allowed}; got a list of {len(v)}")
    out = np.empty((n,), np.float32)
    for i, x in enumerate(v):
        if x is None:
            out[i] = np.nan
        elif isinstance(x, bool) or not isinstance(x, (int, float)):
            raise RequestError(f"{where}[{i}] must be a number or null; got {_show(x)}")
        else:
            out[i] = x
    return out


def parse_request(line: bytes, sizes: Dict[str, int], max_line: int = MAX_LINE) -> Tuple[Any, str, dict]:
    """``(id, op, fields)`` of one request line (with or without its newline), every field
    checked and converted; a ``RequestError`` (whose ``id`` attribute is the request's id
    where it could be read) otherwise. ``sizes``: ``{"obs": d, "action": a}``."""
    body = line[:-1] if line.endswith(b"\n") else line
    body = body[:-1] if body.endswith(b"\r") else body
    if len(body) > max_line:
        raise RequestError(f"the line is {len(body)} bytes long; allowed: at most {max_line} bytes "
                           "per request")
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError as e:
        raise RequestError(f"the line is not UTF-8 text (byte 0x{body[e.start]:02x} at offset {e.start}); "
                           "allowed: one JSON object per line, in UTF-8") from None
    if not text.strip():
        raise RequestError("the line is empty; allowed: one JSON object per line")
    try:
        msg = json.loads(text)
    except (json.JSONDecodeError, RecursionError) as e:
        raise RequestError(f"the line is not JSON ({e}); allowed: one JSON object per line") from None
    if not isinstance(msg, dict):
        kind = {list: "a list", str: "a string", bool: "a boolean", type(None): "null"}.get(type(msg), "a number")
        raise RequestError(f"the request is {kind}, not a JSON object; allowed: "
                           '{"op": "...", ...} with op one of ' + ", ".join(OPS))
    rid = msg.get("id")
    try:
        if rid is not None and (isinstance(rid, (dict, list)) or isinstance(rid, bool)):
            rid = None
            raise RequestError(f"field 'id' must be a string or a number; got {_show(msg['id'])}")
        if "op" not in msg:
            raise RequestError("field 'op' is missing; allowed: " + ", ".join(OPS))
        op = msg["op"]
        if not isinstance(op, str) or op not in _OPS:
            raise RequestError(f"op {_show(op)} is unknown; allowed: " + ", ".join(OPS))
        required, optional = _OPS[op]
        known = {"op", "id", *required, *optional}
        for name in msg:
            if name not in known:
                extra = " (the server saves only to its own checkpoint)" if op == "save" and name == "path" else ""
                raise RequestError(f"{op}: field {_show(name)} is unknown{extra}; allowed: "
                                   + ", ".join(sorted(known - {"op"})))
        fields = {}
        for name, kind in required.items():
            if name not in msg:
                raise RequestError(f"{op}: field {name!r} is missing (required: {', '.join(required)})")
            fields[name] = _check_field(op, name, kind, msg[name], sizes)
        for name, kind in optional.items():
            if name in msg:
                fields[name] = _check_field(op, name, kind, msg[name], sizes)
    except RequestError as e:
        e.id = rid
        raise
    return rid, op, fields


# --- the server ----------------------------------------------------------------------------
class _Connection:
    def __init__(self, n: int):
        self.n, self.said_bye = n, False


class GateServer:
    """A server around one ``HostGate`` (see the module docstring).

    ``checkpoint``: where ``save`` (and every ``end_round``) writes the gate's state
    (``None``: ``save`` is refused). ``host``: a loopback address (the protocol has no
    authentication). ``port``: 0 picks a free one (``address`` tells which). ``history``:
    the metrics of the rounds closed so far (``resume`` reads it); ``on_change(server)`` is
    called after each ``end_round`` and ``set_task_performance`` (the command writes its
    metrics.json there). ``log``: a file for one line per connection and internal error.
    """

    def __init__(self, gate, checkpoint=None, *, host: str = "127.0.0.1", port: int = 0,
                 max_line: int = MAX_LINE, history: Optional[List[dict]] = None,
                 on_change: Optional[Callable[["GateServer"], None]] = None, log=sys.stderr):
        try:
            loopback = ipaddress.ip_address(socket.gethostbyname(host)).is_loopback
        except (OSError, ValueError):
            loopback = False
        if not loopback:
            raise ValueError(f"GateServer: host {host!r} is not a loopback address; allowed: 127.0.0.1, "
                             "localhost, or another address of 127.0.0.0/8 (the protocol has no authentication)")
        if not isinstance(max_line, int) or max_line < 64:
            raise ValueError(f"GateServer: max_line = {max_line!r}; allowed: an int >= 64 (bytes)")
        self.gate = gate
        self.checkpoint = None if checkpoint is None else pathlib.Path(checkpoint)
        self.max_line, self.on_change, self.log = max_line, on_change, log
        self.history: List[dict] = list(history or [])
        self.lock = threading.RLock()
        self.sizes = {"obs": int(gate.state.last_obs.shape[0]), "action": int(gate.cfg.action_space.size)}
        self._owner: Optional[_Connection] = None  # the connection whose frames are open
        self._connections = 0
        self._thread: Optional[threading.Thread] = None
        self._tcp = _TCPServer((host, port), _Handler)
        self._tcp.gate_server = self

    # --- life ------------------------------------------------------------------------------
    @property
    def address(self) -> Tuple[str, int]:
        return self._tcp.server_address[:2]

    def serve_forever(self) -> None:
        self._tcp.serve_forever(poll_interval=0.2)

    def start(self) -> "GateServer":
        """Serve in a daemon thread (tests, or a host that runs the gate in-process)."""
        self._thread = threading.Thread(target=self.serve_forever, name="gate-server", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        if self._thread is not None:
            self._tcp.shutdown()
            self._thread.join()
            self._thread = None
        self._tcp.server_close()

    def __enter__(self) -> "GateServer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _say(self, msg: str) -> None:
        if self.log is not None:
            print(f"gate server: {msg}", file=self.log, flush=True)

    # --- checkpoints -----------------------------------------------------------------------
    @staticmethod
    def history_path(checkpoint) -> pathlib.Path:
        checkpoint = pathlib.Path(checkpoint)
        return checkpoint.with_name(checkpoint.name + ".history.json")

    def save(self) -> pathlib.Path:
        """Write the history (first) and the gate's state (``HostGate.save``, atomic)."""
        if self.checkpoint is None:
            raise RequestError("save: this server has no checkpoint (start it with one: "
                               "serve_gate --out DIR)")
        with self.lock:
            hp = self.history_path(self.checkpoint)
            hp.parent.mkdir(parents=True, exist_ok=True)
            tmp = hp.with_name(hp.name + ".part")
            tmp.write_text(json.dumps({"format": HISTORY_FORMAT, "rounds": jsonable(self.history)}))
            os.replace(tmp, hp)
            return self.gate.save(self.checkpoint)

    @classmethod
    def resume(cls, gate, checkpoint, **kw) -> "GateServer":
        """A server over ``gate`` restored from ``checkpoint`` (``HostGate.load``, which
        refuses another method, config or hyperparameters) and its history."""
        checkpoint = pathlib.Path(checkpoint)
        gate.load(checkpoint)
        hp = cls.history_path(checkpoint)
        try:
            h = json.loads(hp.read_text())
            rounds = h["rounds"]
            if h.get("format") != HISTORY_FORMAT or not isinstance(rounds, list):
                raise ValueError(f"format {h.get('format')!r}")
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"GateServer.resume: {hp} is missing or not a history of format "
                             f"{HISTORY_FORMAT} ({e})") from None
        closed = 0 if gate.initial else gate.iteration + 1
        if len(rounds) < closed:
            raise ValueError(f"GateServer.resume: {hp} holds {len(rounds)} rounds; the gate has closed {closed}")
        # a save interrupted between the history and the gate leaves one round too many
        return cls(gate, checkpoint, history=rounds[:closed], **kw)

    # --- requests --------------------------------------------------------------------------
    def status(self, full: bool = True) -> dict:
        g = self.gate
        out = {"phase": "finished" if g.finished else ("initial" if g.initial else "collect"),
               "iteration": g.iteration, "quota": g.quota, "round_labels": g.round_labels,
               "quota_filled": g.quota_filled}
        if full:
            s = g.state
            out.update(n_iterations=g.cfg.n_iterations, dataset_size=g.dataset_size,
                       episode_open=bool(s.observed),
                       label_pending=bool(s.last_label) and not bool(s.last_recorded),
                       counters={f.name: int(getattr(s.counters, f.name))
                                 for f in dataclasses.fields(s.counters)},
                       rounds_reported=len(self.history))
        return out

    def _hello(self, f: dict) -> dict:
        g = self.gate
        if "protocol" in f and f["protocol"] != PROTOCOL:
            raise RequestError(f"hello: protocol {f['protocol']} is not served; allowed: {PROTOCOL}")
        signal = None
        if g.method == "hg_dagger":
            signal = "intervene" if g.person else "risk"
        return {"protocol": PROTOCOL, "method": g.method, "obs_size": self.sizes["obs"],
                "action_size": self.sizes["action"], "action_space": action_space_json(g.cfg.action_space),
                "initial_size": g.cfg.initial_size, "samples_per_iteration": g.cfg.samples_per_iteration,
                "n_iterations": g.cfg.n_iterations,
                "needs_expert_action": g.method in ("lazy_dagger", "ensemble_dagger"),
                "hg_signal": signal, "max_line_bytes": self.max_line,
                "checkpoint": self.checkpoint is not None, "status": self.status()}

    def _end_round(self, f: dict) -> dict:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            m = self.gate.end_round(task_performance=f.get("task_performance", float("nan")),
                                    nonfinite_returns=f.get("nonfinite_returns", 0))
        metrics = metrics_to_json(m)
        self.history.append(metrics)
        msgs = [str(w.message) for w in caught]
        for msg in msgs:
            self._say(msg)
        saved = False
        if self.checkpoint is not None:
            self.save()
            saved = True
        if self.on_change is not None:
            self.on_change(self)
        return {"metrics": metrics, "warnings": msgs, "saved": saved, "status": self.status()}

    def _set_task_performance(self, f: dict) -> dict:
        i = f["iteration"]
        rows = [r for r in self.history if r["iteration"] == i]
        if not rows:
            have = sorted({r["iteration"] for r in self.history})
            raise RequestError(f"set_task_performance: iteration {i} has not been closed; allowed: "
                               + (", ".join(map(str, have)) if have else "none yet (call end_round first)"))
        rows[-1]["task_performance"] = f["task_performance"]
        if "nonfinite_returns" in f:
            rows[-1]["nonfinite_returns"] = f["nonfinite_returns"]
        if self.checkpoint is not None:
            self.save()
        if self.on_change is not None:
            self.on_change(self)
        return {"metrics": rows[-1]}

    def _observe(self, f: dict, conn: _Connection) -> dict:
        d = self.gate.observe(f["obs"], first=f.get("first", False), expert_action=f.get("expert_action"),
                              risk=f.get("risk"), intervene=f.get("intervene"))
        self._owner = conn
        return {"expert_drives": d.expert_drives, "label": d.label, "action": d.action,
                "measure": d.measure, "threshold": d.threshold, "alarm": d.alarm, "nonfinite": d.nonfinite,
                "status": self.status(full=False)}

    def _record(self, f: dict) -> dict:
        added = self.gate.record(f["obs"], f["expert_action"])
        return {"added": added, "dataset_size": self.gate.dataset_size, "status": self.status(full=False)}

    def _end_episode(self, f: dict) -> dict:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            dropped = self.gate.end_episode()
        return {"dropped_label": dropped, "warnings": [str(w.message) for w in caught],
                "status": self.status(full=False)}

    def _save(self, f: dict) -> dict:
        self.save()
        return {"saved": True, "status": self.status()}

    def handle(self, op: str, fields: dict, conn: Optional[_Connection] = None) -> dict:
        """Run one checked request on the gate (under the lock): the reply without ``ok``."""
        with self.lock:
            if op == "hello":
                return self._hello(fields)
            if op == "observe":
                return self._observe(fields, conn)
            if op == "record":
                return self._record(fields)
            if op == "end_episode":
                return self._end_episode(fields)
            if op == "end_round":
                return self._end_round(fields)
            if op == "set_task_performance":
                return self._set_task_performance(fields)
            if op == "act":
                return {"action": self.gate.act(fields["obs"])}
            if op == "status":
                return {"status": self.status()}
            if op == "save":
                return self._save(fields)
            if op == "bye":
                if conn is not None:
                    conn.said_bye = True
                    self._release(conn)
                return {"bye": True}
        raise RequestError(f"op {op!r} is unknown; allowed: " + ", ".join(OPS))  # parse_request stops it

    def handle_line(self, line: bytes, conn: Optional[_Connection] = None) -> dict:
        """One request line -> its reply (a dict with ``ok``); never raises."""
        rid = None
        try:
            rid, op, fields = parse_request(line, self.sizes, self.max_line)
            reply = {"ok": True, **self.handle(op, fields, conn)}
        except RequestError as e:
            rid = getattr(e, "id", rid)
            reply = {"ok": False, "error": str(e)}
        except ValueError as e:  # the gate's refusals: its state is unchanged
            reply = {"ok": False, "error": str(e)}
        except Exception as e:  # a bug: say it, keep serving (the gate assigns its state last)
            self._say("internal error:\n" + traceback.format_exc())
            reply = {"ok": False, "error": f"internal error ({type(e).__name__}: {e}); the request changed nothing"}
        if rid is not None:
            reply["id"] = rid
        return reply

    # --- connections -----------------------------------------------------------------------
    def _connect(self) -> _Connection:
        with self.lock:
            self._connections += 1
            return _Connection(self._connections)

    def _release(self, conn: _Connection) -> None:
        """A client left: end the episode it had open (dropping a label it never recorded)."""
        with self.lock:
            if self._owner is conn:
                self._owner = None
                if bool(self.gate.state.observed):
                    with warnings.catch_warnings(record=True) as caught:
                        warnings.simplefilter("always")
                        self.gate.end_episode()
                    self._say(f"client {conn.n} left with an open episode: ended it"
                              + ("; its pending label was dropped" if caught else ""))


class _TCPServer(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True


class _Handler(socketserver.StreamRequestHandler):
    def handle(self):
        srv: GateServer = self.server.gate_server
        conn = srv._connect()
        try:
            while not conn.said_bye:
                line = self.rfile.readline(srv.max_line + 2)  # room for "\r\n"
                if not line:
                    break
                if not line.endswith(b"\n") and len(line) > srv.max_line:
                    n = len(line)
                    while True:  # skip to the end of the oversized line, then serve the next
                        rest = self.rfile.readline(1 << 16)
                        n += len(rest)
                        if not rest or rest.endswith(b"\n"):
                            break
                    reply = {"ok": False, "error": f"the line is longer than {srv.max_line} bytes "
                                                   f"(at least {n}); allowed: at most {srv.max_line} "
                                                   "bytes per request"}
                else:
                    reply = srv.handle_line(line, conn)
                self.wfile.write(encode(reply))
                self.wfile.flush()
        except (ConnectionError, OSError):
            pass
        finally:
            srv._release(conn)
