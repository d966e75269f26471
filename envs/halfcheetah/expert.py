"""The shipped HalfCheetah expert: a PPO policy saved as plain arrays, rebuilt in pure JAX.

Checkpoint = two files in one folder (``checkpoint/`` beside this module by default):

* ``expert.msgpack`` (flax msgpack): ``{"layers": {"0": {"kernel", "bias"}, ...},
  "obs_mean": [17], "obs_var": [17]}``;
* ``expert.json``: the network (``hidden``, ``activation``, sizes, the observation
  normalisation constants), the env options it was trained on, how it was trained and
  its measured returns.

The expert normalises the observation, runs the MLP and returns ``tanh(mean)``, the
deterministic action of the tanh-Gaussian policy. It only reads ``state.obs``. This
module does not import the library (envs never do): the MLP is written out here.
"""

from __future__ import annotations

import json
import os
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization

CHECKPOINT_DIR = os.path.join(os.path.dirname(os.path.abspath(__file__)), "checkpoint")
PARAMS_FILE = "expert.msgpack"
CONFIG_FILE = "expert.json"
FORMAT_VERSION = 1

_ACTIVATIONS = {
    "swish": jax.nn.swish,
    "tanh": jnp.tanh,
    "relu": jax.nn.relu,
    "elu": jax.nn.elu,
}


def save_expert(
    directory: str,
    layers: list[tuple[np.ndarray, np.ndarray]],
    obs_mean: np.ndarray,
    obs_var: np.ndarray,
    config: dict,
) -> tuple[str, str]:
    """Write ``expert.msgpack`` and ``expert.json`` into ``directory``; return their paths.

    ``layers``: ``[(kernel [in, out], bias [out]), ...]`` of the policy MLP, whose last
    layer outputs ``2 * action_size`` (mean, then raw scale). ``config`` must hold
    ``hidden``, ``activation``, ``obs_size``, ``action_size``, ``obs_clip``, ``var_eps``.
    """
    os.makedirs(directory, exist_ok=True)
    tree = {
        "layers": {
            str(i): {"kernel": np.asarray(k, np.float32), "bias": np.asarray(b, np.float32)}
            for i, (k, b) in enumerate(layers)
        },
        "obs_mean": np.asarray(obs_mean, np.float32),
        "obs_var": np.asarray(obs_var, np.float32),
    }
    params_path = os.path.join(directory, PARAMS_FILE)
    config_path = os.path.join(directory, CONFIG_FILE)
    with open(params_path, "wb") as f:
        f.write(serialization.msgpack_serialize(tree))
    with open(config_path, "w") as f:
        json.dump({"format": FORMAT_VERSION, **config}, f, indent=2, sort_keys=True)
        f.write("\n")
    _validate(*_read(directory), params_path)
    return params_path, config_path


def _read(directory: str) -> tuple[dict, dict]:
    params_path = os.path.join(directory, PARAMS_FILE)
    config_path = os.path.join(directory, CONFIG_FILE)
    for p in (params_path, config_path):
        if not os.path.isfile(p):
            raise FileNotFoundError(
                f"HalfCheetah expert checkpoint file not found: {p} "
                "(train one with experiments/train_halfcheetah_expert.py)"
            )
    try:
        with open(config_path) as f:
            config = json.load(f)
        if not isinstance(config, dict):
            raise ValueError("top level is not an object")
    except ValueError as e:
        raise ValueError(f"HalfCheetah expert checkpoint file is corrupt: {config_path} ({e})") from e
    try:
        with open(params_path, "rb") as f:
            tree = serialization.msgpack_restore(f.read())
        if not isinstance(tree, dict):
            raise ValueError("top level is not a map")
    except Exception as e:  # msgpack raises several unrelated types on garbage
        raise ValueError(f"HalfCheetah expert checkpoint file is corrupt: {params_path} ({e})") from e
    return tree, config


def _validate(tree: dict, config: dict, params_path: str) -> None:
    def bad(why):
        raise ValueError(f"HalfCheetah expert checkpoint file is corrupt: {params_path} ({why})")

    for k in ("hidden", "activation", "obs_size", "action_size", "obs_clip", "var_eps"):
        if k not in config:
            bad(f"{CONFIG_FILE} lacks {k!r}")
    if config.get("format") != FORMAT_VERSION:
        bad(f"format {config.get('format')!r}, this loader reads {FORMAT_VERSION}")
    if config["activation"] not in _ACTIVATIONS:
        bad(f"unknown activation {config['activation']!r}")
    for k in ("layers", "obs_mean", "obs_var"):
        if k not in tree:
            bad(f"missing entry {k!r}")
    sizes = [int(config["obs_size"]), *map(int, config["hidden"]), 2 * int(config["action_size"])]
    layers = tree["layers"]
    if sorted(layers) != [str(i) for i in range(len(sizes) - 1)]:
        bad(f"expected {len(sizes) - 1} layers, found {sorted(layers)}")
    for i in range(len(sizes) - 1):
        k, b = np.asarray(layers[str(i)]["kernel"]), np.asarray(layers[str(i)]["bias"])
        if k.shape != (sizes[i], sizes[i + 1]) or b.shape != (sizes[i + 1],):
            bad(f"layer {i}: kernel {k.shape}, bias {b.shape}, expected {(sizes[i], sizes[i + 1])}")
    for k in ("obs_mean", "obs_var"):
        if np.asarray(tree[k]).shape != (sizes[0],):
            bad(f"{k} has shape {np.asarray(tree[k]).shape}, expected {(sizes[0],)}")
    arrays = [np.asarray(a) for a in jax.tree.leaves(tree)]
    if not all(np.all(np.isfinite(a)) for a in arrays):
        bad("non-finite values")


def load_config(path: str | None = None) -> dict:
    """The ``expert.json`` of the checkpoint folder ``path`` (default: the shipped one)."""
    return _read(CHECKPOINT_DIR if path is None else path)[1]


def load_policy(path: str | None = None) -> tuple[Callable[[jax.Array], jax.Array], dict]:
    """``(policy(obs [..., 17]) -> action [..., 6] in (-1, 1), config)``, pure and jittable."""
    directory = CHECKPOINT_DIR if path is None else path
    tree, config = _read(directory)
    _validate(tree, config, os.path.join(directory, PARAMS_FILE))
    n = len(tree["layers"])
    layers = [
        (jnp.asarray(tree["layers"][str(i)]["kernel"]), jnp.asarray(tree["layers"][str(i)]["bias"]))
        for i in range(n)
    ]
    mean, var = jnp.asarray(tree["obs_mean"]), jnp.asarray(tree["obs_var"])
    clip, eps = float(config["obs_clip"]), float(config["var_eps"])
    act = _ACTIVATIONS[config["activation"]]
    action_size = int(config["action_size"])

    def policy(obs: jax.Array) -> jax.Array:
        x = jnp.clip((obs - mean) / jnp.sqrt(var + eps), -clip, clip)
        for i, (k, b) in enumerate(layers):
            x = x @ k + b
            if i < n - 1:
                x = act(x)
        return jnp.tanh(x[..., :action_size])

    return policy, config


def load_expert(path: str | None = None) -> Callable[[Any, jax.Array], jax.Array]:
    """The expert ``expert(state, key) -> action [6]`` of the checkpoint folder ``path``.

    Deterministic (``key`` is unused); raises ``FileNotFoundError`` / ``ValueError``
    naming the file when a checkpoint file is missing or corrupt.
    """
    policy, _ = load_policy(path)

    def expert(state: Any, key: jax.Array) -> jax.Array:
        del key
        return policy(state.obs)

    return expert


def make_expert(env: Any = None, path: str | None = None) -> Callable[[Any, jax.Array], jax.Array]:
    """The shipped expert; checks that ``env`` (if given) uses the solver options it was trained on."""
    if env is not None and hasattr(env, "solver_options"):
        trained_on = load_config(path).get("env", {}).get("solver_options")
        if trained_on is not None and dict(trained_on) != dict(env.solver_options):
            raise ValueError(
                f"HalfCheetah expert was trained with MJX solver options {trained_on}, "
                f"the env uses {env.solver_options}"
            )
    return load_expert(path)
