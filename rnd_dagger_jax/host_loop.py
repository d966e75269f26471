"""A host loop for envs with Gymnasium's API (``reset(seed=) -> (obs, info)``,
``step(a) -> (obs, reward, terminated, truncated, info)``), stepped from Python, with an
expert in the person's seat: the loop a game or a robot would run, written once.

``gate`` is a ``HostGate`` or a ``GateClient`` (the socket protocol's reference client):
both have ``observe``, ``record``, ``end_episode``, ``end_round``, ``act`` and the
``initial`` / ``quota_filled`` / ``finished`` properties. Nothing here imports Gymnasium.

The collection protocol is the vectorised rollout's (``rnd_dagger_jax/rollout.py``): each
round starts from a fresh reset and runs whole episodes until the round's quota of labels is
in, stopping where it is reached, or at ``max_frames`` (the vectorised round's step cap:
``cfg.step_cap x cfg.n_envs`` frames); a round closed short says so (``end_round`` warns).
Task performance is the mean return of the policy alone on fresh evaluation episodes after
each fit (``evaluate``), as the benchmark's.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import Callable, List, Optional

import numpy as np


def _metrics(m) -> dict:
    if isinstance(m, dict):
        return dict(m)
    from rnd_dagger_jax.gate_server import metrics_to_json
    return metrics_to_json(m)


def hg_signal(gate) -> Optional[str]:
    """What HG-DAgger's gate reads: ``"intervene"`` (a person's key), ``"risk"`` (the
    simulated human's), or None for the other methods."""
    if gate.method != "hg_dagger":
        return None
    info = getattr(gate, "info", None)
    if isinstance(info, dict):  # a GateClient: the server said in its hello
        return info["hg_signal"]
    return "intervene" if gate.person else "risk"


def collect_round(gate, env, expert: Callable, seed: Callable[[int], int], max_frames: Optional[int] = None,
                  signal: Optional[Callable] = None) -> dict:
    """Run the open round until its quota is filled or ``max_frames`` frames are observed.

    ``expert(obs) -> action``: asked every frame (its action is the label, what it drives,
    and Lazy-/Ensemble-DAgger's measure). ``seed(n)``: the seed of the round's n-th episode.
    ``signal(obs, frame) -> float | bool``: HG-DAgger's risk or a person's key (``hg_signal``).
    Returns the round's frames, episodes started and the wall time per frame."""
    kind = None if gate.initial else hg_signal(gate)
    if kind is not None and signal is None:
        raise ValueError(f"collect_round: hg_dagger reads {kind!r} every frame; pass signal(obs, frame)")
    obs, _ = env.reset(seed=seed(0))
    first, frames, episodes = True, 0, 1
    t0 = time.perf_counter()
    while not gate.quota_filled and (max_frames is None or frames < max_frames):
        a_exp = np.asarray(expert(obs), np.float32)
        kw = {kind: signal(obs, frames)} if kind is not None else {}
        d = gate.observe(obs, first=first, expert_action=a_exp, **kw)
        if d.label:
            gate.record(obs, a_exp)
        a = a_exp if d.expert_drives else np.asarray(d.action, np.float32)
        obs, _, terminated, truncated, _ = env.step(a)
        frames += 1
        first = bool(terminated or truncated)
        if first:
            gate.end_episode()
            obs, _ = env.reset(seed=seed(episodes))
            episodes += 1
    wall = time.perf_counter() - t0
    return {"frames": frames, "episodes": episodes, "wall_s": wall,
            "s_per_frame": wall / frames if frames else float("nan")}


def evaluate(act: Callable, env, episodes: int, seed: Callable[[int], int]) -> dict:
    """The policy alone (``act(obs) -> action``) for ``episodes`` whole episodes: the mean
    undiscounted return over the finite ones, and how many were not finite (left out)."""
    returns = []
    for n in range(episodes):
        obs, _ = env.reset(seed=seed(n))
        total, done = 0.0, False
        while not done:
            obs, r, terminated, truncated, _ = env.step(np.asarray(act(obs), np.float32))
            total += float(r)
            done = bool(terminated or truncated)
        returns.append(total)
    finite = [r for r in returns if math.isfinite(r)]
    return {"mean": float(np.mean(finite)) if finite else float("nan"),
            "std": float(np.std(finite)) if finite else float("nan"),
            "nonfinite": len(returns) - len(finite), "returns": returns}


def run_session(gate, env, expert: Callable, eval_episodes: int, seed: int = 0,
                max_frames: Optional[int] = None, signal: Optional[Callable] = None,
                eval_env=None, on_round: Optional[Callable[[dict, dict], None]] = None) -> List[dict]:
    """D0, then every collection round to the end of the session: collect, ``end_round``
    (fit), evaluate the policy alone, and report its mean return as the round's task
    performance (``set_task_performance`` on a ``GateClient``). Returns each round's metrics
    (the benchmark's fields, ``gate_server.metrics_to_json``); ``on_round(metrics, info)``
    after each (info: the round's frames and wall times, the evaluation's returns, and what
    ``end_round`` warned of).

    Episode seeds: collection ``seed * 10**6 + round * 10**4 + n``, evaluation the same
    plus ``5 * 10**3`` (fresh episodes every round, never a collection episode's)."""
    eval_env = env if eval_env is None else eval_env
    out = []
    while not gate.finished:
        r = 0 if gate.initial else gate.iteration + 1
        base = seed * 10**6 + r * 10**4
        info = collect_round(gate, env, expert, lambda n: base + n, max_frames=max_frames, signal=signal)
        t0 = time.perf_counter()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            m = _metrics(gate.end_round())
        info["fit_s"] = time.perf_counter() - t0
        info["warnings"] = [str(w.message) for w in caught]
        for msg in info["warnings"]:  # said, and kept for the results
            warnings.warn(msg, RuntimeWarning, stacklevel=2)
        t0 = time.perf_counter()
        ev = evaluate(gate.act, eval_env, eval_episodes, lambda n: base + 5 * 10**3 + n)
        info["eval_s"] = time.perf_counter() - t0
        info["eval_returns"] = ev["returns"]
        m["task_performance"], m["nonfinite_returns"] = ev["mean"], ev["nonfinite"]
        if hasattr(gate, "set_task_performance"):
            gate.set_task_performance(m["iteration"], ev["mean"], ev["nonfinite"])
        out.append(m)
        if on_round is not None:
            on_round(m, info)
    return out
