"""Run by tests/core/test_sharding.py in a subprocess (the device count is fixed when JAX
starts): ``python tests/core/_sharding_worker.py MODE OUT.json``.

* ``ref``: the single-device references: ``run_seeds`` and a 1-device mesh, 8 seeds;
* ``multi``: 8 forced CPU devices: sharded sessions (8 and 5 seeds on 8 devices, 3 on 2),
  the compiled programs, the error message and the helpers on a cheap fake session.

The session is the PointReach "tiny" preset of RND-DAgger, the same one the loopback test
runs through ``experiments.run_distributed``.
"""

import json
import sys
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from experiments.runner import presets
from rnd_dagger_jax import HyperParams, SessionConfig, make_session, metrics_to_numpy, run_seeds, seed_keys
from rnd_dagger_jax import sharding


def session_and_hp():
    static, dynamic = presets.method_settings("pointreach", "rnd_dagger", "tiny")
    hp = HyperParams.create(**dynamic)
    env, expert = presets.ENV_SPECS["pointreach"].build()
    return make_session(env, expert, SessionConfig(method="rnd_dagger", **static), hp), hp


def lists(m: dict) -> dict:
    return {k: np.asarray(v).tolist() for k, v in m.items()}


def ref():
    session, hp = session_and_hp()
    keys = seed_keys(0, 8)
    _, hist = run_seeds(session, hp, keys)
    _, hist1 = sharding.sharded_run_seeds(session, hp, keys, sharding.make_mesh(1))
    return {"run_seeds": lists(metrics_to_numpy(hist)), "mesh1": lists(metrics_to_numpy(hist1))}


# A cheap stand-in for a Session: same calling convention, compiles in a blink.
class FakeCfg(NamedTuple):
    n_iterations: int


class FakeSession(NamedTuple):
    cfg: FakeCfg
    init: Callable
    iterate: Callable


def fake_init(hp, key):
    k, key = jax.random.split(key)
    x = jax.random.normal(k, (3,))
    return {"x": x, "key": key, "i": jnp.zeros((), jnp.int32)}, {"v": hp["a"] * x.sum(), "i": jnp.zeros((), jnp.int32)}


def fake_iterate(hp, s):
    k, key = jax.random.split(s["key"])
    x = s["x"] * hp["a"] + jax.random.normal(k, (3,))
    s = {"x": x, "key": key, "i": s["i"] + 1}
    return s, {"v": x.sum(), "i": s["i"]}


def fake_checks() -> dict:
    out = {}
    hp = {"a": jnp.float32(0.5)}
    keys = seed_keys(1, 5)
    full = lambda n: FakeSession(FakeCfg(n), fake_init, fake_iterate)
    _, ref_hist = run_seeds(full(3), hp, keys)
    ref_v = np.stack([np.asarray(m["v"]) for m in ref_hist])
    mesh8, mesh2 = sharding.make_mesh(8), sharding.make_mesh(2)

    seen = []
    st, hist = sharding.sharded_run_seeds(full(3), hp, keys, mesh8,
                                          callback=lambda i, s, m: seen.append((i, s["x"].shape[0], m["v"].shape[0])))
    out["fake_equal"] = bool(np.allclose(np.stack([m["v"] for m in hist]), ref_v, rtol=1e-6))
    out["fake_callback"] = seen  # (iteration, padded state seeds, metrics seeds)
    out["fake_state_seeds"] = int(st["x"].shape[0])
    out["fake_state_numpy"] = isinstance(st["x"], np.ndarray)
    out["fake_state_key_typed"] = bool(jax.dtypes.issubdtype(st["key"].dtype, jax.dtypes.prng_key))

    # resume after one iteration: from the unpadded host state, from the padded sharded state
    # (same mesh), and from a state padded for 8 devices onto 2
    def resumed(state, mesh):
        _, h = sharding.sharded_run_seeds(full(3), hp, keys, mesh, state=state, start_iteration=1)
        return bool(np.allclose(np.stack([m["v"] for m in h]), ref_v[2:], rtol=1e-6))
    st1, _ = sharding.sharded_run_seeds(full(1), hp, keys, mesh8)
    out["resume_unpadded"] = resumed(st1, mesh8)
    st1p, _ = sharding.sharded_run_seeds(full(1), hp, keys, mesh8, unpad_state=False)
    out["padded_state_seeds"] = int(st1p["x"].shape[0])
    out["padded_state_sharding"] = str(st1p["x"].sharding.spec)
    out["resume_padded_same_mesh"] = resumed(st1p, mesh8)
    st1p, _ = sharding.sharded_run_seeds(full(1), hp, keys, mesh8, unpad_state=False)
    out["resume_padded_other_mesh"] = resumed(st1p, mesh2)

    # hp_axis = 0: one hyperparameter per seed (a grid flattened into lanes)
    a = jnp.asarray([0.5, 0.1, 0.9, 0.5, 0.3], jnp.float32)
    _, hist = sharding.sharded_run_seeds(full(2), {"a": a}, keys, mesh8, hp_axis=0)
    lane = [np.stack([np.asarray(m["v"])[0] for m in run_seeds(full(2), {"a": a[i]}, keys[i:i + 1])[1]])
            for i in range(5)]
    out["hp_axis_equal"] = bool(np.allclose(np.stack([m["v"] for m in hist]), np.stack(lane, 1), rtol=1e-6))

    # shard_batched on a grid x seeds vmap, the seed axis (1) sharded: outputs [grid, seeds]
    f = jax.vmap(jax.vmap(lambda h, k: h * jax.random.normal(k, ()), in_axes=(None, 0)), in_axes=(0, None))
    grid = jnp.asarray([1.0, 2.0, 3.0])
    k6, n6 = sharding.pad_axis(seed_keys(2, 6), 8)
    g = sharding.shard_batched(f, mesh8, in_axes=(None, 0), out_axes=1)(
        sharding.replicate(grid, mesh8), sharding.shard_axis(k6, mesh8))
    out["grid_sharding"] = str(g.sharding.spec)
    out["grid_equal"] = bool(np.allclose(sharding.unpad_axis(sharding.fetch(g), n6, axis=1),
                                         f(grid, seed_keys(2, 6)), rtol=1e-6))
    return out


def multi():
    assert len(jax.devices()) == 8, jax.devices()
    out = {"errors": []}
    for n in (9, 0):
        try:
            sharding.make_mesh(n)
        except ValueError as e:
            out["errors"].append(str(e))
    session, hp = session_and_hp()
    keys = seed_keys(0, 8)
    for name, n_dev, n_seeds in (("d8_s8", 8, 8), ("d8_s5", 8, 5), ("d2_s3", 2, 3)):
        mesh = sharding.make_mesh(n_dev)
        seen = []
        state, hist = sharding.sharded_run_seeds(
            session, hp, keys[:n_seeds], mesh,
            callback=lambda i, s, m, seen=seen: seen.append([int(np.shape(s.buffer.count)[0]),
                                                  int(np.shape(m.task_performance)[0])]))
        out[name] = {"metrics": lists(metrics_to_numpy(hist)), "callback": seen,
                     "state_count": np.asarray(state.buffer.count).tolist(),
                     "state_leaves_seeds": sorted({int(np.shape(x)[0]) for x in jax.tree.leaves(state)})}

    # the compiled iteration: no collective, no host transfer
    mesh = sharding.make_mesh(8)
    init, step = sharding.sharded_session_steps(session, mesh)
    hp_p = sharding.replicate(hp, mesh)
    state, _ = init(hp_p, sharding.shard_axis(keys, mesh))
    hlo = step.lower(hp_p, state).compile().as_text() + init.lower(hp_p, sharding.shard_axis(keys, mesh)).compile().as_text()
    out["collectives"] = [op for op in ("all-gather", "all-reduce", "collective-permute", "all-to-all",
                                        "reduce-scatter") if op in hlo]
    with jax.transfer_guard("disallow"):
        state, _ = step(hp_p, state)
        state, _ = step(hp_p, state)
    out["state_sharding"] = str(state.buffer.count.sharding.spec)
    out["state_devices"] = len(state.buffer.count.sharding.device_set)
    out.update(fake_checks())
    return out


if __name__ == "__main__":
    mode, path = sys.argv[1], sys.argv[2]
    result = {"ref": ref, "multi": multi}[mode]()
    with open(path, "w") as f:
        json.dump(result, f)
