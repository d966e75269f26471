"""The reference client of the gate protocol (JSON lines over TCP; ``docs/gate_protocol.md``).

Python's standard library only: copy this file into any project. It speaks to a
``GateServer`` (``python -m experiments.serve_gate``) and mirrors ``HostGate``'s methods, so a
host loop written for one runs with the other::

    from gate_client import GateClient

    gate = GateClient(port=5555)              # hello: method, sizes, quota, phase
    obs, first = env.reset(), True
    while not gate.finished:
        while not gate.quota_filled:
            d = gate.observe(obs, first=first)   # who drives this frame
            if d.label:
                a = expert(obs)                  # the expert (or a person) is asked
                gate.record(obs, a)
            else:
                a = d.action                     # the learner drives
            obs, done = env.step(a)
            first = done
            if done:
                gate.end_episode()
                obs = env.reset()
        metrics = gate.end_round()               # the server refits and saves
        first = True
        obs = env.reset()

Every reply has ``ok``; a refused request raises ``GateError`` with the server's message
(the server's state is unchanged). The client keeps the last ``status`` the server sent,
so ``quota_filled``, ``initial``, ``finished`` ... cost no round trip. Numbers the server
sends as ``null`` (not finite) come back as NaN in the decision's ``measure`` and
``threshold``; NaN entries of a vector are sent as ``null``.
"""

from __future__ import annotations

import json
import math
import socket
import warnings
from typing import Any, List, NamedTuple, Optional, Sequence

PROTOCOL = 1


class GateError(Exception):
    """The server refused a request; ``reply`` is its whole reply."""

    def __init__(self, op: str, reply: dict):
        super().__init__(f"{op}: {reply.get('error')}")
        self.op, self.reply = op, reply


class Decision(NamedTuple):
    """One frame's decision, as ``HostGate.observe`` gives it."""

    expert_drives: bool
    label: bool
    action: List[float]
    measure: float
    threshold: float
    alarm: bool
    nonfinite: bool


def _nan(x) -> float:
    return float("nan") if x is None else float(x)


def _vector(x: Sequence[float]) -> List[Optional[float]]:
    """A list of floats with non-finite entries as None (``null``: strict JSON)."""
    out = []
    for v in x:
        v = float(v)
        out.append(v if math.isfinite(v) else None)
    return out


class GateClient:
    """One connection to a gate server. ``hello()`` runs on connect; ``info`` holds its
    reply (``method``, ``obs_size``, ``action_size``, ``action_space``, ``hg_signal``, ...)."""

    def __init__(self, port: int, host: str = "127.0.0.1", timeout: Optional[float] = None):
        self._sock = socket.create_connection((host, port), timeout=timeout)
        self._file = self._sock.makefile("rb")
        self.status: dict = {}
        self.info = self.call("hello", protocol=PROTOCOL)
        self.method: str = self.info["method"]

    # --- the wire --------------------------------------------------------------------------
    def send_line(self, line: bytes) -> dict:
        """Send one raw line (a newline is added if missing) and return the reply as it is
        (``ok`` true or false): for testing a server with malformed requests."""
        if not line.endswith(b"\n"):
            line += b"\n"
        self._sock.sendall(line)
        reply = self._file.readline()
        if not reply:
            raise ConnectionError("the gate server closed the connection")
        return json.loads(reply)

    def call(self, op: str, **fields: Any) -> dict:
        """Send ``{"op": op, **fields}``; the reply, or ``GateError`` if it is not ok."""
        line = json.dumps({"op": op, **fields}, allow_nan=False, separators=(",", ":")).encode("utf-8")
        reply = self.send_line(line)
        if not reply.get("ok"):
            raise GateError(op, reply)
        if isinstance(reply.get("status"), dict):
            self.status.update(reply["status"])
        return reply

    def close(self) -> None:
        try:
            self._file.close()
        finally:
            self._sock.close()

    def __enter__(self) -> "GateClient":
        return self

    def __exit__(self, *exc) -> None:
        try:
            self.bye()
        except (OSError, GateError, ConnectionError):
            pass
        self.close()

    # --- HostGate's methods ----------------------------------------------------------------
    def observe(self, obs: Sequence[float], first: bool = False, expert_action=None, risk=None,
                intervene: Optional[bool] = None) -> Decision:
        fields: dict = {"obs": _vector(obs), "first": bool(first)}
        if expert_action is not None:
            fields["expert_action"] = _vector(expert_action)
        if risk is not None:
            risk = float(risk)
            fields["risk"] = risk if math.isfinite(risk) else None
        if intervene is not None:
            fields["intervene"] = bool(intervene)
        r = self.call("observe", **fields)
        return Decision(r["expert_drives"], r["label"], [_nan(v) for v in r["action"]], _nan(r["measure"]),
                        _nan(r["threshold"]), r["alarm"], r["nonfinite"])

    def record(self, obs: Sequence[float], expert_action: Sequence[float]) -> bool:
        """True if the label entered the dataset (False: refused as non-finite)."""
        return self.call("record", obs=_vector(obs), expert_action=_vector(expert_action))["added"]

    def end_episode(self) -> bool:
        """True if a label the last frame asked for was never recorded (dropped)."""
        return self.call("end_episode")["dropped_label"]

    def end_round(self, task_performance: Optional[float] = None, nonfinite_returns: int = 0) -> dict:
        """Close the round: the server refits; its metrics (the benchmark's fields). What the
        server warned of (a round closed short of its quota, ...) is warned here too, as
        ``HostGate.end_round`` does (``RuntimeWarning``)."""
        fields: dict = {"nonfinite_returns": int(nonfinite_returns)}
        if task_performance is not None and math.isfinite(task_performance):
            fields["task_performance"] = float(task_performance)
        reply = self.call("end_round", **fields)
        for msg in reply.get("warnings", []):
            warnings.warn(msg, RuntimeWarning, stacklevel=2)
        return reply["metrics"]

    def set_task_performance(self, iteration: int, task_performance: float, nonfinite_returns: int = 0) -> dict:
        """The host's evaluation of the policy fitted at ``iteration`` (after its end_round)."""
        v = float(task_performance)
        return self.call("set_task_performance", iteration=int(iteration),
                         task_performance=v if math.isfinite(v) else None,
                         nonfinite_returns=int(nonfinite_returns))["metrics"]

    def act(self, obs: Sequence[float]) -> List[float]:
        """The learner's action alone (evaluation); changes nothing."""
        return [_nan(v) for v in self.call("act", obs=_vector(obs))["action"]]

    def save(self) -> dict:
        return self.call("save")

    def refresh(self) -> dict:
        """Ask the server for its full status (counters, dataset size, ...)."""
        return self.call("status")["status"]

    def bye(self) -> None:
        self.call("bye")

    # --- the last status the server sent ---------------------------------------------------
    @property
    def phase(self) -> str:
        return self.status["phase"]

    @property
    def initial(self) -> bool:
        return self.status["phase"] == "initial"

    @property
    def finished(self) -> bool:
        return self.status["phase"] == "finished"

    @property
    def iteration(self) -> int:
        return self.status["iteration"]

    @property
    def quota(self) -> int:
        return self.status["quota"]

    @property
    def round_labels(self) -> int:
        return self.status["round_labels"]

    @property
    def quota_filled(self) -> bool:
        return self.status["quota_filled"]

    @property
    def dataset_size(self) -> int:
        return self.refresh()["dataset_size"]
