"""The gate protocol (JSON lines over TCP): a whole session through the reference client, the
socket's decisions against a local HostGate's, malformed requests, save and restart."""

import json
import socket
import time

import jax
import numpy as np
import pytest

from rnd_dagger_jax import spaces
from rnd_dagger_jax.config import HyperParams, SessionConfig
from rnd_dagger_jax.gate_client import GateClient, GateError
from rnd_dagger_jax.gate_server import OPS, GateServer, encode, parse_request
from rnd_dagger_jax.host_gate import HostGate, external_session

D, A, N0, T, EPISODE = 4, 2, 20, 20, 15
CFG = SessionConfig(method="rnd_dagger", action_space=spaces.Box(A), n_envs=1, samples_per_iteration=T,
                    n_iterations=2, initial_envs=1, initial_steps=N0, policy_hidden=(16,), bc_updates=30,
                    rnd_updates=30, rnd_hidden=16, history_length=1)
HP = HyperParams.create(min_expert_time=2, lambda_factor=1.0)
MAX_LINE = 4096


def expert(obs):
    return np.clip(0.5 * np.asarray(obs[:A], np.float32), -1.0, 1.0)


class Frames:
    """A deterministic stream of observations in episodes of ``EPISODE`` frames."""

    def __init__(self, seed):
        self.rng, self.t = np.random.default_rng(seed), 0

    def next(self):
        first = self.t % EPISODE == 0
        self.t += 1
        return self.rng.normal(size=D).astype(np.float32), first


def drive(gate, frames, n=None):
    """Observe (and label) frames until the quota is filled, or ``n`` frames."""
    k = 0
    while not gate.quota_filled and (n is None or k < n):
        obs, first = frames.next()
        d = gate.observe(obs, first=first)
        if d.label:
            gate.record(obs, expert(obs))
        k += 1
    return k


def test_a_session_round_trips_through_the_socket(tmp_path):
    session = external_session(CFG, obs_size=D)
    ckpt = tmp_path / "gate.npz"
    server = GateServer(HostGate(session, HP, jax.random.key(0)), ckpt, max_line=MAX_LINE, log=None).start()
    port = server.address[1]
    client = GateClient(port)
    info = client.info
    assert (info["method"], info["obs_size"], info["action_size"], info["protocol"]) == ("rnd_dagger", D, A, 1)
    assert info["action_space"] == [{"type": "box", "size": A, "low": [-1.0] * A, "high": [1.0] * A}]
    assert (info["initial_size"], info["samples_per_iteration"], info["n_iterations"]) == (N0, T, 2)
    assert client.phase == "initial" and client.quota == N0

    with pytest.raises(GateError, match=r"^end_round: end_round: the round has no labels yet; nothing to fit$"):
        client.end_round()  # D0 is empty

    # a client that leaves with a label pending ends its episode: the next client goes on
    frames = Frames(1)
    drive(client, frames, n=10)
    assert client.observe(frames.next()[0]).label  # D0: the expert drives every frame
    client.close()
    other = GateClient(port)
    for _ in range(100):
        if not other.refresh()["episode_open"]:
            break
        time.sleep(0.01)
    assert (other.refresh()["round_labels"], other.refresh()["dataset_size"]) == (10, 10)
    drive(other, frames)
    m0 = other.end_round()
    assert (m0["iteration"], m0["dataset_size"], m0["labels_added"], m0["context_switches"]) == (0, N0, 0, 0)
    assert m0["thresholds"]["lam"] > 0 and np.isfinite(m0["bc_loss"])
    assert other.phase == "collect" and other.quota == T
    drive(other, frames)
    m1 = other.end_round(task_performance=0.25)
    assert (m1["iteration"], m1["dataset_size"], m1["labels_added"]) == (1, N0 + T, T)
    assert m1["task_performance"] == 0.25 and m1["expert_frames"] == T == m1["total_expert_time"]
    assert m1["env_steps"] >= T and m1["context_switches"] >= 1
    assert all(isinstance(m1[k], int) for k in ("dataset_size", "context_switches", "alarm_frames"))

    # malformed requests: an error naming the problem each, and nothing changes
    before = other.refresh()
    for line, error in bad_lines():
        reply = other.send_line(line)
        assert reply["ok"] is False, line
        assert reply["error"].startswith(error), (line, reply["error"])
    assert other.send_line(b'{"op": "status", "id": "a7"}')["id"] == "a7"
    assert other.send_line(b'{"op": "observe", "id": 3}') == {
        "ok": False, "error": "observe: field 'obs' is missing (required: obs)", "id": 3}
    assert other.refresh() == before
    with pytest.raises(GateError, match=r"save: save: field \"path\" is unknown \(the server saves only to its own"):
        other.call("save", path=str(tmp_path / "elsewhere.npz"))
    assert not (tmp_path / "elsewhere.npz").exists()
    with pytest.raises(ValueError, match=r"GateServer: host '0.0.0.0' is not a loopback address; allowed: "):
        GateServer(server.gate, host="0.0.0.0")

    # the socket's decisions are a local gate's on the same frames (NaN frames included)
    local = HostGate(session, HP, jax.random.key(9)).load(ckpt)  # the state end_round saved
    assert local.dataset_size == N0 + T
    seen, n, refused = set(), 0, 0
    while not other.quota_filled and n < 12:
        obs, first = frames.next()
        if n == 4:
            obs[1] = np.nan  # a sensor dropout: the measure is not finite, the expert drives
        a, b = other.observe(obs, first=first), local.observe(obs, first=first)
        assert (a.expert_drives, a.label, a.alarm, a.nonfinite) == (b.expert_drives, b.label, b.alarm, b.nonfinite)
        np.testing.assert_array_equal(np.asarray(a.action, np.float32), b.action)
        np.testing.assert_equal([a.measure, a.threshold], [np.float32(b.measure), np.float32(b.threshold)])
        if n == 4:
            assert a.nonfinite and a.expert_drives and a.label and np.isnan(a.measure)
        if a.label:  # the NaN frame's row, and the next one's RND window, are refused
            label = expert(obs)
            added = other.record(obs, label)
            assert added == local.record(obs, label)
            assert added or n in (4, 5)
            refused += not added
        seen.add(a.expert_drives)
        n += 1
    assert seen == {True, False}  # both drove: the comparison is not vacuous
    mid = other.refresh()
    assert mid["counters"]["rejected_nonfinite"] == refused >= 1 and mid["dataset_size"] == local.dataset_size
    assert other.save()["saved"]
    other.bye()
    server.close()

    # restart from the saved state (the local gate becomes the server's) and finish
    server = GateServer.resume(local, ckpt, max_line=MAX_LINE, log=None).start()
    with GateClient(server.address[1]) as client:
        assert client.refresh() == mid  # as saved (bye then ended the open episode of the old server)
        drive(client, frames)
        with pytest.warns(RuntimeWarning) as warned:  # the server's warnings, as HostGate's
            m2 = client.end_round()
        assert [str(w.message) for w in warned] == [
            "round 2: 1 frames with a non-finite observation (nonfinite_obs, in 1 of 1 seeds)",
            "round 2: 2 frames with a non-finite gate measure (the expert drove) (nonfinite_measures, in 1 of 1 seeds)"]
        assert (m2["iteration"], m2["dataset_size"], m2["labels_added"]) == (2, N0 + 2 * T, T)
        assert client.phase == "finished"
        assert client.set_task_performance(2, 0.5)["task_performance"] == 0.5
        with pytest.raises(GateError, match=r"observe: the session is over \(2 rounds closed"):
            client.observe(np.zeros(D))
    server.close()
    history = json.loads(GateServer.history_path(ckpt).read_text())["rounds"]
    assert [r["iteration"] for r in history] == [0, 1, 2] and history[2]["task_performance"] == 0.5
    assert history[1] == m1


def bad_lines():
    """(line, the start of its error) pairs: each is refused, none changes the gate."""
    ops = ", ".join(OPS)
    vector = "must be a list of 4 numbers (null for a non-finite entry)"
    return [
        (b"\xff\xfe{}", "the line is not UTF-8 text (byte 0xff at offset 0); allowed: one JSON object per line, in UTF-8"),
        (b"not json", "the line is not JSON (Expecting value: line 1 column 1 (char 0)); allowed: one JSON object"),
        (b"", "the line is empty; allowed: one JSON object per line"),
        (b"[1, 2]", 'the request is a list, not a JSON object; allowed: {"op": "...", ...} with op one of ' + ops),
        (b"3", "the request is a number, not a JSON object"),
        (b"{}", "field 'op' is missing; allowed: " + ops),
        (b'{"op": "jump"}', 'op "jump" is unknown; allowed: ' + ops),
        (b'{"op": 7}', "op 7 is unknown; allowed: "),
        (b"[" * 3000, "the line is not JSON (maximum recursion depth exceeded"),
        (b'{"op": "observe", "obs": [1, 2]}', f"observe: field 'obs' {vector}; got a list of 2"),
        (b'{"op": "observe", "obs": "1 2 3 4"}', f"observe: field 'obs' {vector}; got \"1 2 3 4\""),
        (b'{"op": "observe", "obs": [1, 2, "x", 4]}', "observe: field 'obs'[2] must be a number or null; got \"x\""),
        (b'{"op": "observe", "obs": [1, 2, true, 4]}', "observe: field 'obs'[2] must be a number or null; got true"),
        (b'{"op": "observe", "obs": [0, 0, 0, 0], "first": 1}', "observe: field 'first' must be true or false; got 1"),
        (b'{"op": "observe", "obs": [0, 0, 0, 0], "firts": true}',
         'observe: field "firts" is unknown; allowed: expert_action, first, id, intervene, obs, risk'),
        (b'{"op": "observe", "obs": [0, 0, 0, 0], "intervene": true}',
         "observe: intervene / risk are HG-DAgger's; method is 'rnd_dagger'"),
        (b'{"op": "observe", "obs": [0, 0, 0, 0], "expert_action": [0]}',
         "observe: field 'expert_action' must be a list of 2 numbers (null for a non-finite entry); got a list of 1"),
        (b'{"op": "record", "obs": [0, 0, 0, 0]}', "record: field 'expert_action' is missing (required: obs, expert_action)"),
        (b'{"op": "record", "obs": [0, 0, 0, 0], "expert_action": [0, 0]}', "record: no frame observed (call observe"),
        (b'{"op": "end_episode"}', "end_episode: no frame of an episode has been observed"),
        (b'{"op": "end_round", "task_performance": "high"}',
         "end_round: field 'task_performance' must be a number (or null for none); got \"high\""),
        (b'{"op": "end_round", "nonfinite_returns": -1}', "end_round: field 'nonfinite_returns' must be an integer >= 0; got -1"),
        (b'{"op": "set_task_performance", "iteration": 7, "task_performance": 1}',
         "set_task_performance: iteration 7 has not been closed; allowed: 0, 1"),
        (b'{"op": "hello", "protocol": 2}', "hello: protocol 2 is not served; allowed: 1"),
        (b'{"op": "status", "id": [1]}', "field 'id' must be a string or a number; got [1]"),
        (b'{"op": "act", "obs": [0, 0, 0, 0, 0]}', f"act: field 'obs' {vector}; got a list of 5"),
    ] + [(long, f"the line is longer than {MAX_LINE} bytes (at least {len(long) + 1}); allowed: at most "
                f"{MAX_LINE} bytes per request") for long in [b'{"op": "observe", "obs": [' + b"0, " * 2000 + b"0]}"]]


def test_requests_are_parsed_without_a_gate():
    sizes = {"obs": 3, "action": 1}
    rid, op, f = parse_request(b'{"op": "observe", "obs": [1, null, NaN], "first": true, "id": "x"}\r\n', sizes)
    assert (rid, op, f["first"]) == ("x", "observe", True)
    np.testing.assert_equal(f["obs"], np.array([1, np.nan, np.nan], np.float32))
    assert f["obs"].dtype == np.float32
    # replies are strict JSON: a non-finite number is null
    assert encode({"ok": True, "measure": float("nan"), "t": np.float32(np.inf), "a": np.arange(2)}) == \
        b'{"ok":true,"measure":null,"t":null,"a":[0,1]}\n'


def test_a_raw_socket_client_needs_only_json_lines(tmp_path):
    """What a game in another language does: open a socket, write lines, read lines."""
    gate = HostGate(external_session(CFG, obs_size=D), HP, jax.random.key(0))
    with GateServer(gate, None, log=None).start() as server:
        with socket.create_connection(server.address) as s, s.makefile("rwb") as f:
            f.write(b'{"op":"hello"}\n{"op":"save"}\n{"op":"bye"}\n')
            f.flush()
            hello, save, bye = (json.loads(f.readline()) for _ in range(3))
            assert hello["ok"] and hello["status"]["phase"] == "initial"
            assert save == {"ok": False, "error": "save: this server has no checkpoint (start it with one: "
                                                  "serve_gate --out DIR)"}
            assert bye == {"ok": True, "bye": True}
            assert f.readline() == b""  # the server closed the connection after bye


def test_serve_gate_refuses_bad_flags_before_building(tmp_path, capsys):
    from experiments import serve_gate
    (tmp_path / "run.json").write_text("{}")
    cases = [
        (["--env", "doom"], "--env: 'doom' not allowed; allowed: racecar, maze, halfcheetah, external"),
        (["--env", "racecar", "--method", "bc"],
         "--method: 'bc' not allowed; allowed: dagger, lazy_dagger, ensemble_dagger, hg_dagger, rnd_dagger"),
        (["--env", "external", "--obs-size", "4"], "--env external needs --obs-size N and --action"),
        (["--env", "external", "--obs-size", "4", "--action", "wheel:2"],
         "--action 'wheel:2': part 'wheel:2' is not understood; allowed: box:N, box:N:LOW:HIGH, keys:N, or parts"),
        (["--env", "external", "--obs-size", "4", "--action", "box:2:1:-1"], "--action 'box:2:1:-1': action_space part"),
        (["--env", "racecar", "--obs-size", "3"], "--obs-size is for --env external; --env racecar takes its"),
        (["--env", "racecar", "--preset", "huge"], "--preset: 'huge' not allowed; allowed: tiny, quick, paper"),
        (["--env", "racecar", "--port", "70000"], "--port 70000: allowed values are 0..65535"),
        (["--env", "racecar", "--out", str(tmp_path)], f"--out {tmp_path} holds a run; continue it with --resume"),
        (["--env", "racecar", "--out", str(tmp_path / "new"), "--resume"], "--resume: "),
    ]
    for argv, msg in cases:
        assert serve_gate.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith(f"error: {msg}"), (argv, err)
    assert serve_gate.parse_action("keys:4+box:1") == spaces.Composite((spaces.Keys(4), spaces.Box(1)))
