"""What the host-side commands (``serve_gate``, ``gym_halfcheetah``) share: a method's
session settings for a named env (the benchmark's: Table 4, ``presets.OVERRIDES``, the grid
search's choices), and their metrics.json in the benchmark's schema (one seed)."""

from __future__ import annotations

import json
import pathlib
from typing import Optional

CHOICES = pathlib.Path(__file__).parent / "grid_choices.json"
HOST_METHODS = ("dagger", "lazy_dagger", "ensemble_dagger", "hg_dagger", "rnd_dagger")


def settings(env: str, method: str, preset: str, seed: int, overrides: Optional[dict] = None,
             hyper: Optional[dict] = None):
    """``(SessionConfig, HyperParams, hyperparameter kwargs, not_table4)`` of ``method`` on
    ``env``'s ``preset``, as the benchmark runs it with ``--defaults grid``; ``overrides``:
    SessionConfig fields set on top, ``hyper``: HyperParams fields (named in not_table4).
    A grid choice made on ``seed`` is refused (ValueError)."""
    from experiments.runner import presets
    from rnd_dagger_jax import HyperParams, SessionConfig
    choices = json.loads(CHOICES.read_text()) if CHOICES.exists() else None
    values, src = presets.grid_choice(choices, env, method, preset)
    if values and seed in choices[env][preset][method]["selection_seeds"]:
        raise ValueError(f"--seed {seed}: the grid search chose {env}/{method} on it ({src}); use another seed")
    static, dynamic = presets.method_settings(env, method, preset, choices=choices)
    static.update(overrides or {})
    dynamic.update(hyper or {})
    cfg = SessionConfig(method=method, **static)
    hp = HyperParams.create(method=method, **dynamic)
    sources = presets.hyperparameter_sources(env, method, preset, choices)
    sources.update({k: "set by the command" for k in (hyper or {})})
    return cfg, hp, dynamic, sources


def row(m: dict) -> dict:
    """One round's metrics (``gate_server.metrics_to_json``) as a row of the benchmark's
    metrics.json (``benchmark.to_lists``: each field a list over seeds, here one)."""
    from experiments.benchmark import EXTRA_FIELDS, SCHEMA_FIELDS
    out = {"iteration": int(m["iteration"])}
    for k in SCHEMA_FIELDS + EXTRA_FIELDS:
        out[k] = [float("nan") if m[k] is None else float(m[k])] if k == "task_performance" else [int(m[k])]
    out["thresholds"] = {k: [float("nan") if v is None else float(v)] for k, v in m["thresholds"].items()}
    out["bc_loss"], out["rnd_loss"] = [m["bc_loss"]], [m["rnd_loss"]]
    return out


def result(env: str, method: str, preset: str, seed: int, cfg, hp_kwargs: dict, not_table4: dict,
           rounds: list, wall_s: float, **extra) -> dict:
    """The benchmark's result record for one host-side session (``benchmark.Program.result``'s
    fields that apply; ``extra`` adds the command's own)."""
    import jax
    from experiments.benchmark import _config_record, device_name
    config = _config_record(cfg, hp_kwargs)
    config["not_table4"] = not_table4
    return {"env": env, "method": method, "preset": preset, "seeds": 1, "seed_numbers": [seed],
            "config": config, "jax_version": jax.__version__, "versions": versions(), "device": device_name(),
            "wall_time_s": wall_s, **extra, "iterations": [row(m) for m in rounds]}


def versions() -> dict:
    """The benchmark's versions, and Gymnasium's."""
    from importlib import metadata

    from experiments.benchmark import versions as benchmark_versions
    out = benchmark_versions()
    try:
        out["gymnasium"] = metadata.version("gymnasium")
    except metadata.PackageNotFoundError:
        out["gymnasium"] = None
    return out


def write(path: pathlib.Path, res: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(res, indent=1))
    tmp.replace(path)
