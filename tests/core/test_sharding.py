"""rnd_dagger_jax.sharding: seeds split over devices give the results of one device.

The device count is fixed when JAX starts, so the multi-device runs happen in subprocesses,
all started at once by the ``runs`` fixture (the CPU has 2 cores; they compile in parallel):

* ``_sharding_worker.py ref``: ``run_seeds`` on one device, and a 1-device mesh (8 seeds);
* ``_sharding_worker.py multi`` on 8 forced CPU devices (8 and 5 seeds on 8 devices, 3 seeds
  on 2, the compiled programs, a fake session for resume / ``hp_axis`` / grids);
* ``experiments.run_distributed``: two processes of 2 CPU devices each, joined over
  loopback by ``jax.distributed`` (gloo collectives), 3 seeds on the 4 global devices.

All run the RND-DAgger PointReach "tiny" preset, seeds ``seed_keys(0, n)``.

Equality: integer counts and task performance are compared exactly. The float metrics
(BC and RND losses, thresholds) agree to 1-2 float32 ulp (relative 2e-7 seen), not bit for
bit: XLA:CPU compiles the session for the per-device batch (8 lanes on one device, 1 or 2
when sharded) and orders the float sums of those means differently; a 1-device mesh (the
same 8-lane batch as ``run_seeds``) is bit-identical. Tolerance: rtol = 2e-6.
"""

import json
import os
import pathlib
import socket
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from rnd_dagger_jax import sharding
from rnd_dagger_jax.session import seed_keys

ROOT = pathlib.Path(__file__).resolve().parents[2]
WORKER = pathlib.Path(__file__).with_name("_sharding_worker.py")
EXACT_FLOATS = {"task_performance"}
RTOL = 2e-6
TIMEOUT = 600


def _env(n_devices: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_PLATFORMS", "PYTHONPATH")}
    env.update(XLA_FLAGS=f"--xla_force_host_platform_device_count={n_devices} --xla_backend_optimization_level=0"
                         " --xla_cpu_use_fusion_emitters=false",
               JAX_PLATFORMS="cpu", PYTHONPATH=str(ROOT))
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _start(cmd, n_devices, log):
    return subprocess.Popen(cmd, cwd=ROOT, env=_env(n_devices), stdout=log.open("wb"),
                            stderr=subprocess.STDOUT)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sharding")
    procs, outputs = {}, {}
    for mode, n in (("ref", 1), ("multi", 8)):
        outputs[mode] = tmp / f"{mode}.json"
        procs[mode] = _start([sys.executable, str(WORKER), mode, str(outputs[mode])], n, tmp / f"{mode}.log")
    port = _free_port()
    outputs["loopback"] = tmp / "loopback.json"
    for i in range(2):
        cmd = [sys.executable, "-m", "experiments.run_distributed", "--coordinator", f"127.0.0.1:{port}",
               "--num-processes", "2", "--process-id", str(i), "--env", "pointreach", "--preset", "tiny",
               "--seeds", "3", "--json", str(outputs["loopback"])]
        procs[f"process{i}"] = _start(cmd, 2, tmp / f"process{i}.log")
    deadline = time.monotonic() + TIMEOUT
    while any(p.poll() is None for p in procs.values()) and time.monotonic() < deadline:
        if any(procs[f"process{i}"].poll() not in (None, 0) for i in range(2)):
            for i in range(2):  # its peer would wait for it until jax.distributed times out
                if procs[f"process{i}"].poll() is None:
                    procs[f"process{i}"].kill()
        time.sleep(0.2)
    for p in procs.values():
        if p.poll() is None:
            p.kill()
        p.wait()
    logs = {name: (p.returncode, (tmp / f"{name}.log").read_text(errors="replace")[-4000:])
            for name, p in procs.items()}
    results = {name: json.loads(path.read_text()) if path.exists() else None
               for name, path in outputs.items()}
    return results, logs


def _get(runs, name):
    results, logs = runs
    if results[name] is None:
        detail = {k: v for k, v in logs.items() if v[0] != 0} or logs
        pytest.fail(f"{name} produced no results; logs: {detail}")
    return results[name]


def assert_same(metrics: dict, ref: dict, n_seeds: int, what: str):
    assert set(metrics) == set(ref)
    for k, v in metrics.items():
        a, b = np.asarray(v), np.asarray(ref[k])[:, :n_seeds]
        assert a.shape == b.shape, (what, k, a.shape, b.shape)  # exactly n_seeds: no padding
        if a.dtype.kind in "iu" or k in EXACT_FLOATS:
            np.testing.assert_array_equal(a, b, err_msg=f"{what}: {k}")
        else:
            np.testing.assert_allclose(a, b, rtol=RTOL, atol=0, err_msg=f"{what}: {k}")


def test_make_mesh_rejects_bad_n_devices(runs):
    assert _get(runs, "multi")["errors"] == [
        "n_devices = 9 is invalid; allowed: 1..8 (devices visible: 8)",
        "n_devices = 0 is invalid; allowed: 1..8 (devices visible: 8)",
    ]
    n = len(jax.devices())
    with pytest.raises(ValueError) as e:
        sharding.make_mesh(n + 1)
    assert str(e.value) == f"n_devices = {n + 1} is invalid; allowed: 1..{n} (devices visible: {n})"


def test_pad_and_unpad_axis():
    keys = seed_keys(0, 5)
    tree = {"k": keys, "x": jnp.arange(10.0).reshape(5, 2), "h": np.arange(5)}
    padded, n = sharding.pad_axis(tree, 4)
    assert n == 5 and padded["x"].shape == (8, 2) and padded["h"].shape == (8,)
    assert isinstance(padded["h"], np.ndarray)  # host values stay on the host
    assert padded["h"].tolist() == [0, 1, 2, 3, 4, 4, 4, 4]  # copies of the last real entry
    data = np.asarray(jax.random.key_data(padded["k"]))
    np.testing.assert_array_equal(data[5:], np.repeat(data[4:5], 3, axis=0))
    back = sharding.unpad_axis(padded, n)
    np.testing.assert_array_equal(np.asarray(jax.random.key_data(back["k"])), np.asarray(jax.random.key_data(keys)))
    np.testing.assert_array_equal(back["x"], tree["x"])
    same, n = sharding.pad_axis(tree, 5)
    assert same is tree and n == 5
    col, n = sharding.pad_axis(jnp.zeros((2, 3)), 4, axis=1)
    assert col.shape == (2, 4) and n == 3
    with pytest.raises(ValueError, match="same size along axis 0"):
        sharding.pad_axis({"a": jnp.zeros(3), "b": jnp.zeros(4)}, 2)
    with pytest.raises(ValueError, match="n_multiple = 0 is invalid"):
        sharding.pad_axis(jnp.zeros(3), 0)


def test_seed_keys_do_not_depend_on_the_seed_count():
    np.testing.assert_array_equal(np.asarray(jax.random.key_data(seed_keys(0, 3))),
                                  np.asarray(jax.random.key_data(seed_keys(0, 8)))[:3])


def test_sharded_session_on_8_devices_equals_run_seeds(runs):
    ref = _get(runs, "ref")
    multi = _get(runs, "multi")
    assert_same(multi["d8_s8"]["metrics"], ref["run_seeds"], 8, "8 seeds on 8 devices")
    assert multi["d8_s8"]["state_count"] == np.asarray(ref["run_seeds"]["dataset_size"])[-1].tolist()
    # a 1-device mesh compiles the same 8-lane batch as run_seeds: bit for bit
    for k, v in ref["mesh1"].items():
        np.testing.assert_array_equal(v, ref["run_seeds"][k], err_msg=k)


@pytest.mark.parametrize("name, n_seeds, padded", [("d8_s5", 5, 8), ("d2_s3", 3, 4)])
def test_uneven_splits_are_padded_and_the_padding_never_reaches_results(runs, name, n_seeds, padded):
    ref = _get(runs, "ref")
    run = _get(runs, "multi")[name]
    assert_same(run["metrics"], ref["run_seeds"], n_seeds, name)
    # the callback sees the padded sharded state and unpadded metrics, at every iteration
    assert run["callback"] == [[padded, n_seeds]] * 3
    assert run["state_leaves_seeds"] == [n_seeds]  # every leaf of the returned state
    assert run["state_count"] == np.asarray(ref["run_seeds"]["dataset_size"])[-1, :n_seeds].tolist()


def test_seed_results_do_not_depend_on_the_device_count(runs):
    ref, multi = _get(runs, "ref"), _get(runs, "multi")
    runs_by_devices = {1: ref["mesh1"], 2: multi["d2_s3"]["metrics"], 8: multi["d8_s5"]["metrics"],
                       "8 (8 seeds)": multi["d8_s8"]["metrics"]}
    seed0_2 = {d: {k: np.asarray(v)[:, :3] for k, v in m.items()} for d, m in runs_by_devices.items()}
    for d, m in seed0_2.items():
        assert_same(m, seed0_2[1], 3, f"seeds 0..2 on {d} devices vs 1")


def test_an_iteration_communicates_nothing_and_stays_sharded(runs):
    multi = _get(runs, "multi")
    assert multi["collectives"] == []  # shard_map: each device runs its own lanes
    assert multi["state_sharding"] == "P('batch',)" and multi["state_devices"] == 8
    # (the worker ran two iterations under jax.transfer_guard("disallow"))


def test_helpers_on_a_fake_session(runs):
    multi = _get(runs, "multi")
    assert multi["fake_equal"] and multi["fake_callback"] == [[i, 8, 5] for i in range(4)]
    assert multi["fake_state_seeds"] == 5 and multi["fake_state_numpy"] and multi["fake_state_key_typed"]
    assert multi["padded_state_seeds"] == 8 and multi["padded_state_sharding"] == "P('batch',)"
    assert multi["resume_unpadded"] and multi["resume_padded_same_mesh"] and multi["resume_padded_other_mesh"]
    assert multi["hp_axis_equal"]
    assert multi["grid_sharding"] == "P(None, 'batch')" and multi["grid_equal"]


def test_two_processes_over_loopback_equal_one_process(runs):
    """jax.distributed over 127.0.0.1: 2 processes x 2 CPU devices, 3 seeds padded to 4;
    process 0 gathers the metrics (process_allgather) and writes them."""
    _, logs = runs
    for i in range(2):
        assert logs[f"process{i}"][0] == 0, logs[f"process{i}"][1]
    out = _get(runs, "loopback")
    assert out["processes"] == 2 and out["devices"] == 4 and out["seeds"] == 3
    assert_same(out["metrics"], _get(runs, "ref")["run_seeds"], 3, "2 processes")
    assert "final task performance" in logs["process0"][1]
    assert "final task performance" not in logs["process1"][1]  # only process 0 prints
