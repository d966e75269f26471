"""HG-DAgger's labels against RND-DAgger's: where they lie, and what they do to BC.

    python -m experiments.tools.hg_labels_probe [--env halfcheetah] [--preset paper] [--rounds 3]
        [--seeds 4] [--eval-episodes 4] [--seed 0] [--out results/measured/DATE/hg-labels]

Runs the preset's HG- and RND-DAgger sessions for ``--rounds`` rounds (one compiled
``SessionConfig(method="any")`` program, methods and seeds vmapped), then per seed:

- **where the labels lie**: each label's distance to its nearest row of D0 (the expert's own
  episodes; features standardised by D0's std, floored at 1e-3), the share of labels with
  at least one feature outside D0's range, the labels' frame within their episode, and the
  share of saturated expert actions (|a| > 0.95 of the bound);
- **what they do to BC**: the preset's first fit (from scratch, ``bc_updates_initial``
  steps, the same key) on D0 alone, on D0 + HG-DAgger's n labels, and on D0 + the first n of
  RND-DAgger's labels (n: HG-DAgger's count in that seed), each evaluated on the same
  ``--eval-episodes`` episodes.

Prints a table per seed and the means, and writes ``OUT/probe.json``.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.runner import presets
from rnd_dagger_jax import seed_keys, spaces
from rnd_dagger_jax.session import learner_of

METHODS = ("hg_dagger", "rnd_dagger")
VARIANTS = ("D0", "D0 + HG labels", "D0 + as many RND labels")


def label_stats(d0: np.ndarray, labels: np.ndarray, t: np.ndarray, actions: np.ndarray, bound) -> dict:
    """Where ``labels`` [n, obs] lie against ``d0`` [N0, obs] (see the module docstring);
    ``bound``: the symmetric action bound (None: no saturation share, e.g. discrete keys)."""
    if len(labels) == 0:
        return {"n": 0}
    std = np.maximum(d0.std(0), 1e-3)
    z0, z = d0 / std, labels / std
    dist = np.sqrt(((z[:, None, :] - z0[None, :, :]) ** 2).sum(-1)).min(1)
    outside = ((labels < d0.min(0)) | (labels > d0.max(0))).any(1)
    return {"n": int(len(labels)), "nn_distance_median": float(np.median(dist)),
            "nn_distance_p90": float(np.percentile(dist, 90)), "outside_d0_range": float(outside.mean()),
            "frame_median": float(np.median(t)),
            "saturated_actions": None if bound is None else float((np.abs(actions) > 0.95 * bound).mean())}


def with_rows(buf, src, n0: int, n: int):
    """``buf`` with its rows [n0, n0 + n) taken from buffer ``src``'s, count n0 + n."""
    put = lambda a, b: a.at[n0:n0 + n].set(b[n0:n0 + n])
    return buf.replace(obs=put(buf.obs, src.obs), action=put(buf.action, src.action),
                       rnd_input=put(buf.rnd_input, src.rnd_input), episode=put(buf.episode, src.episode),
                       t=put(buf.t, src.t), count=jnp.asarray(n0 + n, jnp.int32))


def probe(env_name: str, preset: str, rounds: int, seeds: int, eval_episodes: int, first_seed: int) -> dict:
    # one policy per lane: neither method reads an ensemble (vmapped, N members would all train)
    cfg, hp, session = presets.method_session(env_name, list(METHODS), preset,
                                              {"n_iterations": rounds, "n_eval_episodes": eval_episodes,
                                               "ensemble_size": 1})
    keys = seed_keys(0, seeds, first=first_seed)
    t0 = time.perf_counter()
    run = jax.jit(jax.vmap(jax.vmap(session.run, (None, 0)), (0, None)))
    s, m = jax.block_until_ready(run(hp, keys))  # fields [method, seed, ...]
    session_s = time.perf_counter() - t0
    n0 = cfg.initial_size
    space = cfg.action_space
    bound = (float(np.max(space.high)) if isinstance(space, spaces.Box)
             and np.allclose(np.negative(space.low), space.high) else None)
    hp_hg = jax.tree.map(lambda x: x[0], hp)
    take = lambda tree, i, j: jax.tree.map(lambda x: x[i, j], tree)

    def refit_and_evaluate(state, key):
        k_fit, k_eval = jax.random.split(key)
        fitted, _, _ = session.learn(hp_hg, state, k_fit, first=True)
        act = session.rollout.policy_act_fn(learner_of(fitted), cfg.method, hp_hg)
        return session.rollout.evaluate_counted(act, k_eval)[0]

    refit = jax.jit(jax.vmap(refit_and_evaluate))
    out = {"env": env_name, "preset": preset, "rounds": rounds, "seed_numbers": list(range(first_seed, first_seed + seeds)),
           "eval_episodes": eval_episodes, "initial_size": n0, "session_s": session_s, "seeds": []}
    states, fit_keys = [], []
    for j in range(seeds):
        hg, rnd = take(s, 0, j), take(s, 1, j)
        b_hg, b_rnd = hg.buffer, rnd.buffer
        n_hg, n_rnd = int(b_hg.count) - n0, int(b_rnd.count) - n0
        n = min(n_hg, n_rnd)
        d0 = np.asarray(b_hg.obs[:n0])
        rows = lambda b, k: (np.asarray(b.obs[n0:n0 + k]), np.asarray(b.t[n0:n0 + k]), np.asarray(b.action[n0:n0 + k]))
        stats = {"HG-DAgger": label_stats(d0, *rows(b_hg, n_hg), bound),
                 "RND-DAgger (first n)": label_stats(d0, *rows(b_rnd, n), bound)}
        base = hg.replace(buffer=b_hg.replace(count=jnp.asarray(n0, jnp.int32)))
        only_hg = hg.replace(buffer=b_hg.replace(count=jnp.asarray(n0 + n, jnp.int32)))
        mixed = hg.replace(buffer=with_rows(b_hg, b_rnd, n0, n))
        states += [base, only_hg, mixed]
        fit_keys += [jax.random.fold_in(keys[j], 7)] * len(VARIANTS)  # the same fit and episodes
        curves = {meth: np.asarray(m.task_performance[i, j]).round(1).tolist() for i, meth in enumerate(METHODS)}
        out["seeds"].append({"seed": first_seed + j, "labels": {"hg_dagger": n_hg, "rnd_dagger": n_rnd, "n": n},
                             "where": stats, "session_curves": curves})
    t1 = time.perf_counter()
    perf = np.asarray(refit(jax.tree.map(lambda *x: jnp.stack(x), *states), jnp.stack(fit_keys)))
    out["refit_s"] = time.perf_counter() - t1
    for j, r in enumerate(out["seeds"]):
        r["refit"] = {v: float(perf[j * len(VARIANTS) + i]) for i, v in enumerate(VARIANTS)}
    return out


def summary_lines(out: dict) -> list:
    lines = [f"| seed | n (HG labels used) | nn distance to D0, median: HG / RND | outside D0's range: HG / RND "
             f"| saturated actions: HG / RND | task performance {' / '.join(VARIANTS)} |", "|---:|---:|---|---|---|---|"]
    for r in out["seeds"]:
        h, d = r["where"]["HG-DAgger"], r["where"]["RND-DAgger (first n)"]
        g = lambda x, k, f: "-" if x.get(k) is None else format(x[k], f)
        lines.append(f"| {r['seed']} | {r['labels']['n']} | {g(h, 'nn_distance_median', '.2f')} / {g(d, 'nn_distance_median', '.2f')} "
                     f"| {g(h, 'outside_d0_range', '.2f')} / {g(d, 'outside_d0_range', '.2f')} "
                     f"| {g(h, 'saturated_actions', '.2f')} / {g(d, 'saturated_actions', '.2f')} "
                     f"| {' / '.join(format(r['refit'][v], '.4g') for v in VARIANTS)} |")
    # seeds where HG-DAgger added no label fit the same D three times: left out of the means
    used = [r for r in out["seeds"] if r["labels"]["n"] > 0]
    left = len(out["seeds"]) - len(used)
    note = f" ({left} seed(s) without HG labels left out)" if left else ""
    if not used:
        return lines + [f"no seed has HG labels: nothing to compare{note}"]
    ret = np.asarray([[r["refit"][v] for v in VARIANTS] for r in used])
    diff = ret[:, 1] - ret[:, 2]
    se = diff.std(ddof=1) / np.sqrt(len(diff)) if len(diff) > 1 else float("nan")
    lines.append(f"mean over {len(used)} seeds {' / '.join(format(x, '.4g') for x in ret.mean(0))}; HG labels "
                 f"minus as many RND labels: {diff.mean():.4g} ± {se:.2g} (mean ± SE){note}")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="halfcheetah", choices=presets.ENVS + presets.TEST_ENVS)
    ap.add_argument("--preset", default="paper", choices=presets.PRESETS)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--eval-episodes", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=pathlib.Path, default=None)
    a = ap.parse_args(argv)
    for name in ("rounds", "seeds", "eval_episodes"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} {getattr(a, name)}: allowed: an int >= 1")
    t = time.perf_counter()
    out = probe(a.env, a.preset, a.rounds, a.seeds, a.eval_episodes, a.seed)
    out.update(wall_s=time.perf_counter() - t, jax_version=jax.__version__, device=str(jax.devices()[0].device_kind))
    print("\n".join(summary_lines(out)))
    print(f"{a.env} {a.preset}, {a.rounds} rounds, {a.seeds} seeds: {out['wall_s']:.0f} s (sessions "
          f"{out['session_s']:.0f} s, refits {out['refit_s']:.0f} s); "
          f"jax {jax.__version__} on {out['device']}")
    if a.out is not None:
        a.out.mkdir(parents=True, exist_ok=True)
        (a.out / "probe.json").write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
