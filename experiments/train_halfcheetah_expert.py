"""Train the shipped HalfCheetah expert with the project's PPO, on the MJX env we evaluate on.

    python -m experiments.train_halfcheetah_expert              # the real run (GPU)
    python -m experiments.train_halfcheetah_expert --smoke      # a few updates, any machine

Seeds and hyperparameters are in this file. The run trains ``len(SEEDS)`` seeds side by
side (``vmap`` of jitted chunks of updates), keeps the seed with the best mean return
over its last episodes, writes ``expert.msgpack`` and ``expert.json`` into ``--out-dir`` (default:
``envs/halfcheetah/checkpoint/``), then reloads that checkpoint with the loader of
``envs.halfcheetah`` and evaluates it: ``EVAL_EPISODES`` deterministic 1000-step
episodes; the numbers go into ``expert.json``. Last, a throwaway behaviour-cloning check
of headroom: an MLP 2x256 fitted (MSE on tanh outputs) to a few of those expert
episodes, evaluated on fresh episodes (``bc_headroom.json``).

The shipped checkpoint came from ``--time-budget 270`` on one H100 (260 of the 300
updates, 85.2M env steps per seed); see ``envs/halfcheetah/checkpoint/expert.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from envs.halfcheetah import CHECKPOINT_DIR, HalfCheetah, load_policy, save_expert
from rnd_dagger_jax import ppo

SEEDS = (0, 1)
CHUNK_UPDATES = 10
PPO_CONFIG = ppo.PPOConfig(
    total_timesteps=300 * 4096 * 80,  # 300 updates, 98.3M env steps per seed
    num_envs=4096,
    num_steps=80,  # 4096 x 80 = 327,680 transitions per update, as Brax's halfcheetah PPO
    update_epochs=8,
    num_minibatches=32,  # minibatches of 10,240
    gamma=0.95,
    gae_lambda=0.95,
    clip_eps=0.3,
    ent_coef=1e-3,
    vf_coef=0.5,
    max_grad_norm=1.0,
    lr=3e-4,
    anneal_lr=False,
    reward_scale=1.0,
    normalize_obs=True,
    policy_hidden=(32, 32, 32, 32),
    value_hidden=(256, 256, 256, 256, 256),
    activation="swish",
    fresh_resets=False,
)
SMOKE_OVERRIDES = dict(total_timesteps=2 * 256 * 20, num_envs=256, num_steps=20, num_minibatches=4, update_epochs=2)
EVAL_EPISODES = 64
EVAL_SEED = 1_000_003
SELECT_LAST_EPISODES = 3  # seeds are ranked by the mean return of their last episode ends
EARLY_STEPS = 100  # the CPU test rolls the expert out this long: record its return there
BC_EPISODES = (1, 4, 16)
BC_EVAL_EPISODES = 16
BC_STEPS = 5000
BC_BATCH = 256
BC_LR = 1e-3
RISK_MARGIN = 0.25  # risk ranges = expert's [min, max] widened by this fraction on each side


def versions() -> dict:
    out = {"python": platform.python_version(), "jax": jax.__version__}
    for name in ("flax", "optax", "brax", "mujoco", "mujoco_mjx"):
        try:
            from importlib.metadata import version

            out[name] = version(name.replace("_", "-"))
        except Exception:  # pragma: no cover - informative only
            out[name] = None
    out["device"] = str(jax.devices()[0].device_kind)
    return out


def make_rollout(env: HalfCheetah, policy, n: int, steps: int):
    """``rollout(key) -> per-step arrays [steps, n]`` of ``policy(obs) -> action``, no resets."""

    def rollout(key):
        state = jax.vmap(env.reset)(jax.random.split(key, n))

        def body(state, _):
            obs = state.obs
            action = policy(obs)
            state = jax.vmap(env.step)(state, action)
            q = state.pipeline_state.q
            out = {
                "obs": obs,
                "action": action,
                "reward": state.reward,
                "x": state.info["pos"][:, 0],
                "pitch": q[:, 2],
                "height": q[:, 1],
                "risk": state.info["risk"],
                "done": state.done,
            }
            return state, out

        _, traj = jax.lax.scan(body, state, None, steps)
        return traj

    return rollout


def summarize(traj: dict, episode_length: int) -> dict:
    r = np.asarray(traj["reward"], np.float64)  # [T, n]
    ret = r.sum(0)
    early = r[:EARLY_STEPS].sum(0)
    return {
        "episodes": int(r.shape[1]),
        "episode_length": episode_length,
        "return_mean": float(ret.mean()),
        "return_std": float(ret.std()),
        "return_min": float(ret.min()),
        "return_max": float(ret.max()),
        f"return_first_{EARLY_STEPS}_mean": float(early.mean()),
        f"return_first_{EARLY_STEPS}_std": float(early.std()),
        f"x_first_{EARLY_STEPS}_mean": float(np.asarray(traj["x"])[EARLY_STEPS - 1].mean()),
        "final_x_mean": float(np.asarray(traj["x"])[-1].mean()),
        "pitch_min": float(np.min(traj["pitch"])),
        "pitch_max": float(np.max(traj["pitch"])),
        "height_min": float(np.min(traj["height"])),
        "height_max": float(np.max(traj["height"])),
        "risk_above_1_frac": float(np.mean(np.asarray(traj["risk"]) > 1.0)),
        "done_on_last_step": bool(np.all(np.asarray(traj["done"])[-1] == 1.0)),
    }


def last_returns(curve: np.ndarray, k: int = SELECT_LAST_EPISODES) -> float:
    """Mean of the last ``k`` finite entries of a per-update return curve (-inf if none).

    The curve is NaN in updates where no episode ended: with 1000-step episodes and
    envs that all start together, episodes end only every 1000 / num_steps updates.
    """
    finite = curve[np.isfinite(curve)]
    return float(finite[-k:].mean()) if finite.size else -np.inf


def policy_layers(params: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    dense = params["policy"]["params"]
    names = sorted(dense, key=lambda k: int(k.split("_")[-1]))
    return [(np.asarray(dense[k]["kernel"]), np.asarray(dense[k]["bias"])) for k in names]


def bc_headroom(env: HalfCheetah, traj: dict, key: jax.Array, episodes=BC_EPISODES, steps=BC_STEPS) -> dict:
    """Fit a 2x256 MLP to the first k expert episodes of ``traj``; evaluate it on fresh ones."""
    import flax.linen as nn

    class BCNet(nn.Module):
        @nn.compact
        def __call__(self, x):
            x = nn.relu(nn.Dense(256)(x))
            x = nn.relu(nn.Dense(256)(x))
            return jnp.tanh(nn.Dense(env.action_size)(x))

    net = BCNet()
    k_max = max(episodes)
    obs = jnp.asarray(traj["obs"])[:, :k_max]  # [T, k, 17]
    act = jnp.asarray(traj["action"])[:, :k_max]
    # episode-major so that the first k episodes are the first k * T rows
    obs = jnp.reshape(jnp.swapaxes(obs, 0, 1), (-1, obs.shape[-1]))
    act = jnp.reshape(jnp.swapaxes(act, 0, 1), (-1, act.shape[-1]))
    T = traj["obs"].shape[0]
    opt = optax.adam(BC_LR)

    @jax.jit
    def fit(key, n_rows):
        sel = jnp.arange(obs.shape[0]) < n_rows
        w = sel.astype(jnp.float32)[:, None]
        mean = jnp.sum(obs * w, 0) / n_rows
        std = jnp.sqrt(jnp.sum(jnp.square(obs - mean) * w, 0) / n_rows) + 1e-3
        k_init, k_loop = jax.random.split(key)
        params = net.init(k_init, obs[:1])
        state = opt.init(params)

        def step(carry, k):
            params, state = carry
            idx = jax.random.randint(k, (BC_BATCH,), 0, n_rows)

            def loss(p):
                pred = net.apply(p, (obs[idx] - mean) / std)
                return jnp.mean(jnp.sum(jnp.square(pred - act[idx]), -1))

            val, g = jax.value_and_grad(loss)(params)
            upd, state = opt.update(g, state, params)
            return (optax.apply_updates(params, upd), state), val

        (params, _), losses = jax.lax.scan(step, (params, state), jax.random.split(k_loop, steps))
        return params, mean, std, losses[-100:].mean()

    def bc_policy_factory(params, mean, std):
        return lambda o: net.apply(params, (o - mean) / std)

    @jax.jit
    def evaluate(params, mean, std, key):
        return make_rollout(env, bc_policy_factory(params, mean, std), BC_EVAL_EPISODES, env.episode_length)(key)

    out = {}
    for k in episodes:
        key, k_fit, k_eval = jax.random.split(key, 3)
        params, mean, std, loss = fit(k_fit, jnp.asarray(k * T, jnp.int32))
        ev = evaluate(params, mean, std, k_eval)
        ret = np.asarray(ev["reward"], np.float64).sum(0)
        out[f"{k}_episodes"] = {
            "expert_transitions": int(k * T),
            "train_mse": float(loss),
            "return_mean": float(ret.mean()),
            "return_std": float(ret.std()),
            "return_min": float(ret.min()),
            "return_max": float(ret.max()),
        }
        print(f"BC from {k} expert episodes: return {ret.mean():.1f} +- {ret.std():.1f} (train mse {float(loss):.4f})", flush=True)
    out["config"] = {"hidden": [256, 256], "activation": "relu", "loss": "MSE on tanh outputs",
                     "steps": steps, "batch": BC_BATCH, "lr": BC_LR, "eval_episodes": BC_EVAL_EPISODES}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out-dir", default=CHECKPOINT_DIR)
    ap.add_argument("--log-dir", default=None, help="where train_log.json and bc_headroom.json go (default: --out-dir)")
    ap.add_argument("--smoke", action="store_true", help="tiny budget: checks that everything runs")
    ap.add_argument("--no-bc", action="store_true")
    ap.add_argument("--max-updates", type=int, default=None, help="stop after this many updates (timing runs)")
    ap.add_argument("--time-budget", type=float, default=None,
                    help="seconds of training after compilation; no chunk is started that would end past it")
    args = ap.parse_args(argv)
    log_dir = args.log_dir or args.out_dir
    os.makedirs(log_dir, exist_ok=True)

    config = PPO_CONFIG
    seeds = SEEDS
    eval_episodes, bc_episodes = EVAL_EPISODES, BC_EPISODES
    if args.smoke:
        config = dataclasses.replace(config, **SMOKE_OVERRIDES)
        eval_episodes, bc_episodes = 4, (1, 2)
    if args.max_updates is not None:
        config = dataclasses.replace(config, total_timesteps=args.max_updates * config.batch_size)
    env = HalfCheetah()
    info = versions()
    print("versions:", info, flush=True)
    print("config:", config, "seeds:", seeds, flush=True)

    t_start = time.time()

    def progress(index, metrics):
        i = int(np.asarray(index).reshape(-1)[0])
        if i % 5 == 0 or i == config.num_updates - 1 or np.any(np.asarray(metrics["episodes"]) > 0):
            ret = np.round(np.asarray(metrics["episode_return"]), 1)
            kl = np.round(np.asarray(metrics["approx_kl"]), 4)
            sc = np.round(np.asarray(metrics["mean_scale"]), 3)
            print(f"update {i + 1}/{config.num_updates} steps {(i + 1) * config.batch_size:,} "
                  f"t={time.time() - t_start:.0f}s return {ret} kl {kl} scale {sc}", flush=True)

    train = ppo.make_train(config, env, progress_fn=progress)
    keys = jnp.stack([jax.random.key(s) for s in seeds])
    # Seeds side by side (vmap), the updates in jitted chunks so that a wall-clock budget
    # can stop the run between chunks; without a budget this is exactly vmap(train)(keys).
    chunk = min(CHUNK_UPDATES, config.num_updates)
    n_chunks = config.num_updates // chunk
    t0 = time.time()
    runner = jax.jit(jax.vmap(train.init))(keys)
    run_chunk = jax.jit(jax.vmap(train.updates, in_axes=(0, None)))
    indices = jnp.arange(chunk, dtype=jnp.int32)
    run_chunk = run_chunk.lower(runner, indices).compile()
    compile_s = time.time() - t0
    print(f"compiled in {compile_s:.1f}s; {n_chunks} chunks of {chunk} updates", flush=True)
    t0 = time.time()
    pieces = []
    for c in range(n_chunks):
        elapsed = time.time() - t0
        if args.time_budget is not None and c > 0 and elapsed + elapsed / c > args.time_budget:
            print(f"time budget {args.time_budget}s reached after {c} chunks", flush=True)
            break
        runner, m = run_chunk(runner, indices + c * chunk)
        pieces.append(jax.tree.map(np.asarray, m))
    params = runner.params
    jax.block_until_ready(params)
    train_s = time.time() - t0
    metrics = {k: np.concatenate([p[k] for p in pieces], axis=1) for k in pieces[0]}
    done_updates = len(pieces) * chunk
    steps_per_seed = done_updates * config.batch_size
    sps = steps_per_seed * len(seeds) / train_s
    print(f"trained {len(seeds)} seeds x {steps_per_seed:,} steps in {train_s:.1f}s "
          f"({sps:,.0f} env steps/s over all seeds)", flush=True)

    curves = {k: np.asarray(v).tolist() for k, v in metrics.items()}
    score = np.array([last_returns(r) for r in np.asarray(metrics["episode_return"])])
    best = int(np.argmax(score))
    print(f"seed scores (mean of the last {SELECT_LAST_EPISODES} episode returns): "
          f"{dict(zip(seeds, [round(float(x), 1) for x in score]))}; keeping seed {seeds[best]}", flush=True)
    chosen = jax.tree.map(lambda a: a[best], params)

    network = {
        "hidden": list(config.policy_hidden),
        "activation": config.activation,
        "obs_size": env.observation_size,
        "action_size": env.action_size,
        "obs_clip": ppo.OBS_CLIP,
        "var_eps": ppo.VAR_EPS,
        "distribution": "tanh-Gaussian; expert action = tanh(mean)",
    }
    meta = {
        **network,
        "env": {"name": "brax halfcheetah", "backend": "mjx", "episode_length": env.episode_length,
                "solver_options": env.solver_options},
        "training": {
            "script": "experiments/train_halfcheetah_expert.py" + (" --smoke" if args.smoke else ""),
            "seeds": list(seeds),
            "kept_seed": seeds[best],
            "seed_scores": [float(s) for s in score],
            "ppo_config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(config).items()},
            "updates": done_updates,
            "env_steps_per_seed": steps_per_seed,
            "time_budget_s": args.time_budget,
            "compile_s": round(compile_s, 1),
            "train_s": round(train_s, 1),
            "versions": info,
        },
    }
    stats = chosen["obs_stats"]
    save_expert(args.out_dir, policy_layers(chosen), np.asarray(stats.mean), np.asarray(stats.var), meta)

    # Evaluate the checkpoint as shipped: reload it through the env package's loader.
    policy, _ = load_policy(args.out_dir)
    t0 = time.time()
    traj = jax.jit(make_rollout(env, policy, eval_episodes, env.episode_length))(jax.random.key(EVAL_SEED))
    traj = jax.tree.map(np.asarray, traj)
    eval_s = time.time() - t0
    ev = summarize(traj, env.episode_length)
    ev["deterministic"] = True
    ev["eval_seed"] = EVAL_SEED
    ev["wall_s_with_compile"] = round(eval_s, 1)
    ph = (ev["pitch_max"] - ev["pitch_min"]) * RISK_MARGIN
    hh = (ev["height_max"] - ev["height_min"]) * RISK_MARGIN
    ev["suggested_risk_pitch_range"] = [ev["pitch_min"] - ph, ev["pitch_max"] + ph]
    ev["suggested_risk_height_range"] = [ev["height_min"] - hh, ev["height_max"] + hh]
    print("eval:", json.dumps(ev, indent=1), flush=True)
    meta["eval"] = ev
    save_expert(args.out_dir, policy_layers(chosen), np.asarray(stats.mean), np.asarray(stats.var), meta)
    with open(os.path.join(log_dir, "train_log.json"), "w") as f:
        json.dump({"seeds": list(seeds), "metrics": curves, "meta": meta}, f)

    if not args.no_bc:
        t0 = time.time()
        bc = bc_headroom(env, traj, jax.random.key(7), bc_episodes, 200 if args.smoke else BC_STEPS)
        bc["expert_return_mean"] = ev["return_mean"]
        bc["wall_s"] = round(time.time() - t0, 1)
        with open(os.path.join(log_dir, "bc_headroom.json"), "w") as f:
            json.dump(bc, f, indent=2)
    print(f"total {time.time() - t_start:.0f}s", flush=True)


if __name__ == "__main__":
    sys.exit(main())
