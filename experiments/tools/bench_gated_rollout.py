"""The session's gated rollout against a raw env step and a plain policy rollout.

    python -m experiments.tools.bench_gated_rollout --env halfcheetah --batches 128,4096 [--frames 128]
    python -m experiments.tools.bench_gated_rollout --env racecar --batches 2560 --substeps loop,unrolled

Three loops of the same number of frames at the same batch, each one jitted ``lax.scan``:

* raw:   ``vmap(env.step)`` with fixed actions (no policy, no reset);
* plain: the policy acts, finished envs are reset from a pool drawn once per chunk;
* gated: the session's own collection (``Rollout.collect``) for RND-DAgger: policy, expert,
  RND error on the history window, the gate with its W counter, auto-reset and the writes
  into the dataset buffer. The threshold is set out of reach so the learner drives every
  frame, as in the two other loops (the expert's action is computed at every frame anyway).

Each row also gives the seconds of the gated loop's first call (its compilation included).
``--substeps`` (RaceCar only) times RaceCar's physics substeps in each given form, a row each
(``RaceCarParams.substep_loop``: ``loop``, a ``lax.fori_loop``, the CPU's default; ``unrolled``,
other backends' default).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp

from experiments.runner import presets
from experiments.runner.timing import best_time
from rnd_dagger_jax import bc, normalize
from rnd_dagger_jax.config import HyperParams, SessionConfig
from rnd_dagger_jax.rollout import Counters, Learner, select
from rnd_dagger_jax.session import make_session


def measure(env_name: str, n_envs: int, frames: int, repeats: int = 3, env_expert=None,
            policy_hidden=None) -> dict:
    spec = presets.ENV_SPECS[env_name]
    static, dynamic = presets.method_settings(env_name, "rnd_dagger", "tiny")
    if policy_hidden is not None:
        static["policy_hidden"] = tuple(policy_hidden)
    chunk = 16
    frames = max(chunk, frames // chunk * chunk)
    static.update(n_envs=n_envs, samples_per_iteration=n_envs * frames, n_iterations=1,
                  initial_envs=1, initial_steps=chunk, max_steps_per_iteration=frames,
                  bc_updates=1, rnd_updates=1, n_eval_episodes=1, eval_steps=1, chunk_steps=chunk)
    dynamic.update(lambda_factor=1e9)
    cfg = SessionConfig(method="rnd_dagger", **static)
    hp = HyperParams.create(**dynamic)
    env, expert = env_expert or spec.build()
    session = make_session(env, expert, cfg, hp)
    state, _ = jax.jit(session.init)(hp, jax.random.key(0))
    ro = session.rollout
    lrn = Learner(state.policy.params, state.rnd, state.stats, state.thresholds)
    actions = jnp.zeros((n_envs, cfg.action_space.size), jnp.float32)

    @jax.jit
    def raw(env_state):
        def frame(es, _):
            es = ro.step_batch(es, actions)
            return es, es.reward
        return jax.lax.scan(frame, env_state, None, length=frames)

    @jax.jit
    def plain(carry):
        def chunk_fn(c, _):
            k_reset, key = jax.random.split(c.key)
            pool = ro.reset_batch(k_reset, n_envs)
            def frame(es, _):
                a = bc.act(ro.policy_net, ro.space, lrn.policy_params, normalize.normalize(lrn.stats, es.obs))
                nxt = ro.step_batch(es, a)
                return select(nxt.done > 0.5, pool, nxt), nxt.reward
            es, r = jax.lax.scan(frame, c.env_state, None, length=chunk)
            return c.replace(env_state=es, key=key), r
        return jax.lax.scan(chunk_fn, carry, None, length=frames // chunk)

    @jax.jit
    def gated(carry, buf):
        return ro.collect("rnd_dagger", hp, lrn, 1.0, carry, buf, Counters.zeros(),
                          cfg.samples_per_iteration, frames)

    t0 = time.perf_counter()
    jax.block_until_ready(gated(state.carry, state.buffer))
    first_gated = time.perf_counter() - t0
    t_raw = best_time(raw, state.carry.env_state, repeats=repeats)
    t_plain = best_time(plain, state.carry, repeats=repeats)
    t_gated = best_time(gated, state.carry, state.buffer, repeats=repeats)
    steps = n_envs * frames
    return {"env": env_name, "n_envs": n_envs, "frames": frames,
            "raw_steps_per_s": steps / t_raw, "plain_steps_per_s": steps / t_plain,
            "gated_steps_per_s": steps / t_gated, "gated_first_call_s": first_gated,
            "gated_over_raw_time": t_gated / t_raw, "gated_over_plain_time": t_gated / t_plain}


SUBSTEPS = {"loop": True, "unrolled": False}


def racecar_with(substep_loop: bool):
    """RaceCar and its oracle, the physics substeps in the given form."""
    from envs.racecar import RaceCar, RaceCarParams, make_expert
    env = RaceCar(RaceCarParams(substep_loop=substep_loop))
    return env, make_expert(env)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="pointreach", choices=presets.ENVS + presets.TEST_ENVS)
    ap.add_argument("--batches", default="16,256")
    ap.add_argument("--frames", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--policy-hidden", default=None, help="policy widths, e.g. 256,256 (default: the preset's)")
    ap.add_argument("--substeps", default=None,
                    help="RaceCar only: its physics substeps in each of these forms, a row each "
                         "(comma-separated: loop, unrolled; default: the env's own)")
    ap.add_argument("--json", default=None, help="write the rows here")
    args = ap.parse_args(argv)
    forms = [None]
    if args.substeps is not None:
        if args.env != "racecar":
            raise ValueError(f"--substeps: allowed with --env racecar only, not {args.env!r}")
        forms = args.substeps.split(",")
        bad = [f for f in forms if f not in SUBSTEPS]
        if bad:
            raise ValueError(f"--substeps: {', '.join(bad)!r} not allowed; allowed: loop, unrolled")
    dev = jax.devices()[0]
    print(f"jax {jax.__version__} on {dev.platform}: {dev.device_kind}")
    print("| env | substeps | batch | frames | raw env.step steps/s | plain policy steps/s | gated steps/s | "
          "gated/raw time | gated/plain time | gated first call (s) |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    rows = []
    for form in forms:
        built = presets.ENV_SPECS[args.env].build() if form is None else racecar_with(SUBSTEPS[form])
        for b in [int(x) for x in args.batches.split(",")]:
            hidden = None if args.policy_hidden is None else [int(w) for w in args.policy_hidden.split(",")]
            r = measure(args.env, b, args.frames, args.repeats, built, policy_hidden=hidden)
            r["substeps"] = form or "default"
            rows.append(r)
            print(f"| {r['env']} | {r['substeps']} | {b} | {r['frames']} | {r['raw_steps_per_s']:.3g} | "
                  f"{r['plain_steps_per_s']:.3g} | {r['gated_steps_per_s']:.3g} | {r['gated_over_raw_time']:.2f} | "
                  f"{r['gated_over_plain_time']:.2f} | {r['gated_first_call_s']:.1f} |", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"jax_version": jax.__version__, "device": f"{dev.platform}: {dev.device_kind}", "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
