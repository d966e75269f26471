"""Calibrating HG-DAgger's simulated human by measurement (BENCHMARKS.md, "HG-DAgger's
simulated human").

    python -m experiments.tools.hg_human_probe --env halfcheetah --preset quick --seeds 4 \\
        --humans old=3:0:inf,new=3:4:2.0

Seeds 1000, 1001, ... by default (``--seed``): what it calibrates is not chosen on the
seeds the benchmark reports.

``--humans``: ``name=delay:horizon:lost`` (``hg_reaction_delay``, ``hg_trend_horizon``,
``hg_lost_risk``; threshold and W from the preset). One compiled program (method "any":
a BC lane and one HG-DAgger lane per human, the seeds vmapped) runs the preset's session
and reports, as means over seeds:

1. the round-0 learner (BC on D0) driving alone for ``--frames`` frames: its risk onsets
   (risk > threshold after a frame at or under it) and, per horizon, how many frames
   before the onset the trend-extrapolated alarm fired, and the share of its alarmed
   frames that are not followed by an onset within ``--lead`` frames (false alarms);
2. the first human's takeovers from the same learner: per level L, of the takeovers whose
   risk went above L, the share in which the expert brought the risk back to or under
   the threshold (where that share is near 0, the situation is lost);
3. per lane and round: task performance, expert frames, context switches; and the share
   of D that are collected labels with risk > threshold (HalfCheetah: the risk of each
   row's pose, which the observation holds).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.runner import cli, presets
from rnd_dagger_jax import HyperParams, SessionConfig, make_session, seed_keys

HORIZONS = (0, 2, 4, 8, 12)
LEVELS = (1.0, 1.25, 1.5, 2.0, 2.5, 3.0)


def parse_humans(text):
    out = {}
    for item in text.split(","):
        name, spec = item.split("=")
        d, h, lost = spec.split(":")
        out[name] = dict(hg_reaction_delay=int(d), hg_trend_horizon=int(h), hg_lost_risk=float(lost))
    return out


def onsets_and_alarms(risk, done, thr, delay, lead):
    """risk, done: [T, E] of a learner driving alone. Per horizon: mean frames from the
    first alarm (held > delay frames) to the onset it precedes, and the false-alarm share."""
    T, E = risk.shape
    prev = np.vstack([risk[:1], risk[:-1]])
    first = np.vstack([np.ones((1, E), bool), done[:-1]])  # first frame of an episode
    trend = np.where(first, 0.0, risk - prev)
    onset = (risk > thr) & ((prev <= thr) | first)
    onset &= ~first
    out = {"onsets_per_1000": 1000 * onset.sum() / (T * E), "by_horizon": {}}
    for h in HORIZONS:
        alarm = (risk + h * trend > thr) & (risk <= thr)  # early alarms only
        leads, false = [], 0
        run = np.zeros(E, int)
        fire = np.zeros((T, E), bool)
        for t in range(T):
            run = np.where(first[t], 0, run)
            run = np.where(alarm[t] | (risk[t] > thr), run + 1, 0)
            fire[t] = alarm[t] & (run > delay)
        for e in range(E):
            on = np.flatnonzero(onset[:, e])
            for t in np.flatnonzero(fire[:, e]):
                nxt = on[on >= t]
                if nxt.size == 0 or nxt[0] - t > lead:
                    false += 1
            for t0 in on:
                lo = t0
                while lo > 0 and fire[lo - 1, e] and not first[lo, e]:
                    lo -= 1
                leads.append(t0 - lo)
        n_fire = int(fire.sum())
        out["by_horizon"][h] = {"lead_frames": float(np.mean(leads)) if leads else 0.0,
                                "early_alarm_frames": n_fire / (T * E),
                                "false_alarm_share": false / n_fire if n_fire else 0.0}
    return out


def recoveries(risk, expert, done, thr):
    """Per takeover of a level-only human: its peak risk before the risk came back to or
    under thr, and whether it did. -> {level: (takeovers above it, share recovered)}."""
    T, E = risk.shape
    peaks, back = [], []
    for e in range(E):
        t = 0
        while t < T:
            if expert[t, e] and (t == 0 or not expert[t - 1, e] or done[t - 1, e]):
                peak, rec, u = risk[t, e], False, t
                while u < T and expert[u, e]:
                    peak = max(peak, risk[u, e])
                    if risk[u, e] <= thr:
                        rec = True
                        break
                    if done[u, e]:
                        break
                    u += 1
                if u >= T:  # trace ended first: unknown
                    break
                peaks.append(peak)
                back.append(rec)
                while u < T and expert[u, e] and not done[u, e]:
                    u += 1
                t = u + 1
            else:
                t += 1
    peaks, back = np.asarray(peaks), np.asarray(back, bool)
    return {lvl: (int((peaks > lvl).sum()), float(back[peaks > lvl].mean()) if (peaks > lvl).any() else None)
            for lvl in LEVELS}


def main(argv=None):
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="halfcheetah")
    p.add_argument("--preset", default="quick")
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--seed", type=int, default=1000,
                   help="first seed (default 1000: it calibrates the human, so not the benchmark's seeds)")
    p.add_argument("--humans", default="old=3:0:inf,new=3:4:2.0")
    p.add_argument("--frames", type=int, default=400, help="frames of the round-0 traces")
    p.add_argument("--lead", type=int, default=20)
    p.add_argument("--rounds", type=int, default=None, help="rounds to run (default: the preset's K)")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    try:
        cli.check_choice("--env", args.env, presets.ENVS)
        cli.check_choice("--preset", args.preset, presets.PRESETS)
        cli.check_positive("--seeds", args.seeds)
        cli.check_seed(args.seed)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return cli.EXIT_BAD_INPUT
    import os
    jax.config.update("jax_compilation_cache_dir", os.environ.get(
        "RND_DAGGER_JAX_CACHE", str(pathlib.Path.home() / ".cache" / "rnd_dagger_jax" / "xla")))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    t0 = time.perf_counter()
    humans = parse_humans(args.humans)
    static, dynamic = presets.env_settings(args.env, ["bc", "hg_dagger"], args.preset)
    hp_list = [HyperParams.create(method="bc", **dynamic["bc"])]
    hp_list += [HyperParams.create(method="hg_dagger", **{**dynamic["hg_dagger"], **h}) for h in humans.values()]
    names = ["bc"] + [f"hg:{n}" for n in humans]
    hp = jax.tree.map(lambda *x: jnp.stack(x), *hp_list)
    cfg = SessionConfig(method="any", any_methods=("bc", "hg_dagger"), **static)
    env, expert = presets.ENV_SPECS[args.env].build()
    session = make_session(env, expert, cfg)
    keys = seed_keys(0, args.seeds, first=args.seed)
    # lanes (the outer axis: hp and state) x seeds (the inner one: keys and state)
    lanes = lambda f, outer: jax.vmap(jax.vmap(f, in_axes=(None, 0)), in_axes=(0, outer))
    init = jax.jit(lanes(session.init, None))
    step = jax.jit(lanes(session.iterate, 0))
    n_chunks = -(-args.frames // cfg.chunk_steps)
    trace = jax.jit(lanes(lambda h, s: session.trace(h, s, n_chunks), 0))

    state, m = init(hp, keys)
    frames = trace(hp, state)  # [L, S, T, B]
    thr = float(dynamic["hg_dagger"].get("hg_risk_threshold", 1.0))
    flat = lambda x, lane: np.asarray(x[lane]).transpose(1, 0, 2).reshape(x.shape[2], -1)  # [T, S*B]
    risk0, done0 = flat(frames.measures.risk, 0), flat(frames.done, 0)
    first_human = next(iter(humans.values()))
    report = {"env": args.env, "preset": args.preset, "seeds": args.seeds,
              "seed_numbers": list(range(args.seed, args.seed + args.seeds)), "humans": humans,
              "jax": jax.__version__, "device": str(jax.devices()[0]),
              "learner_alone": onsets_and_alarms(risk0, done0, thr, first_human["hg_reaction_delay"], args.lead),
              "learner_risk_share_above_thr": float((risk0 > thr).mean()),
              "recovery_by_peak": recoveries(flat(frames.measures.risk, 1), flat(frames.expert, 1),
                                             flat(frames.done, 1), thr)}
    print(json.dumps({k: report[k] for k in ("learner_alone", "learner_risk_share_above_thr",
                                             "recovery_by_peak")}, indent=1, default=str), flush=True)
    rounds = [m]
    for _ in range(cfg.n_iterations if args.rounds is None else args.rounds):
        state, m = step(hp, state)
        rounds.append(m)
    n0 = cfg.initial_size
    per_lane = {}
    for i, name in enumerate(names):
        lane = {"task_performance": [float(np.mean(r.task_performance[i])) for r in rounds],
                "task_performance_std": [float(np.std(r.task_performance[i])) for r in rounds],
                "expert_frames": [float(np.mean(r.expert_frames[i])) for r in rounds],
                "context_switches": [float(np.mean(r.context_switches[i])) for r in rounds]}
        if args.env == "halfcheetah":
            from envs.halfcheetah.env import risk_from_pose
            obs = np.asarray(state.buffer.obs[i])  # [S, cap, 17]: obs[0] height, obs[1] pitch
            count = np.asarray(state.buffer.count[i])
            r = np.asarray(risk_from_pose(jnp.asarray(obs[..., 1]), jnp.asarray(obs[..., 0])))
            idx = np.arange(obs.shape[1])[None]
            collected = (idx >= n0) & (idx < count[:, None])
            lane["collected_labels"] = float(collected.sum(1).mean())
            lane["share_of_D_labels_risk_gt_thr"] = float(((r > thr) & collected).sum(1).mean() / count.mean())
            lane["share_of_labels_risk_gt_thr"] = float(((r > thr) & collected).sum() / max(collected.sum(), 1))
            lane["share_of_labels_risk_gt_2"] = float(((r > 2) & collected).sum() / max(collected.sum(), 1))
        per_lane[name] = lane
    report["lanes"] = per_lane
    report["wall_time_s"] = time.perf_counter() - t0
    text = json.dumps(report, indent=1, default=str)
    print(text)
    if args.out:
        pathlib.Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
