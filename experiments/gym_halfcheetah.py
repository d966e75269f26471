"""RND-DAgger on a simulator that is not JAX: Gymnasium's native-MuJoCo HalfCheetah, stepped
from Python, with the shipped expert in the person's seat, through the host-side gate.

    python -m experiments.gym_halfcheetah [--method rnd_dagger|dagger|lazy_dagger|ensemble_dagger|hg_dagger|expert]
        [--via local|socket] [--preset quick|tiny] [--seed 0] [--gym-env HalfCheetah-v5]
        [--eval-episodes 5] [--expert-episodes 10] [--mjx-episodes 0] [--episode-length N]
        [--max-frames N] [--out results/gym-halfcheetah]

The session's settings are the benchmark's for HalfCheetah at the preset (``presets``: Table 4,
the grid search's choices, ``OVERRIDES``); ``tiny`` adds small networks (32 units), 100-frame
episodes and RND-DAgger's lambda factor 1 (``TINY``), for the tests. The loop (``rnd_dagger_jax/host_loop.py``) asks the gate
every frame: ``--via local`` calls a ``HostGate`` in this process, ``--via socket`` serves it
on a localhost port (``GateServer``) and drives it through the reference client
(``GateClient``), the path a game in another language takes. HG-DAgger's simulated human
reads the risk the MJX env defines, computed from the Gymnasium observation.

First the expert's own return is measured in Gymnasium (``--expert-episodes``) and, with
``--mjx-episodes N``, in the MJX env on the same machine. Task performance is the mean
Gymnasium return of the policy alone on ``--eval-episodes`` fresh episodes after each fit.
Writes ``OUT/<method>[-socket]/metrics.json`` (the benchmark's schema, one seed, with an
``expert`` section and per-round wall times; ``--method expert`` writes only that section).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

from experiments.runner.cli import EXIT_BAD_INPUT, check_choice, check_positive, check_seed

METHODS = ("rnd_dagger", "dagger", "lazy_dagger", "ensemble_dagger", "hg_dagger", "expert")
VIAS = ("local", "socket")
PRESETS = ("quick", "tiny")
# --preset tiny (the tests): presets' halfcheetah tiny (T = 100, K = 2, D0 = 200, 100-step
# fits) with 32-unit networks, and RND-DAgger's lambda factor 1: the errors of a predictor
# fitted for 100 steps are nearly flat, and at Table 4's factor 2 its alarm seldom fires (a
# round of 10,000 frames took 32 of its 100 labels)
TINY = dict(policy_hidden=(32, 32), rnd_hidden=32)
TINY_HYPER = {"rnd_dagger": {"lambda_factor": 1.0}}
TINY_EPISODE_LENGTH = 100


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m experiments.gym_halfcheetah", description=__doc__.splitlines()[0])
    p.add_argument("--method", default="rnd_dagger")
    p.add_argument("--via", default="local")
    p.add_argument("--preset", default="quick")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--gym-env", default="HalfCheetah-v5")
    p.add_argument("--eval-episodes", type=int, default=5)
    p.add_argument("--expert-episodes", type=int, default=10)
    p.add_argument("--mjx-episodes", type=int, default=0)
    p.add_argument("--episode-length", type=int, default=None,
                   help="frames per episode (default 1000; 100 for --preset tiny)")
    p.add_argument("--max-frames", type=int, default=None,
                   help="frames per round at most (default: the preset's step cap x B)")
    p.add_argument("--out", default="results/gym-halfcheetah")
    args = p.parse_args(argv)
    check_choice("--method", args.method, METHODS)
    check_choice("--via", args.via, VIAS)
    check_choice("--preset", args.preset, PRESETS)
    check_choice("--gym-env", args.gym_env, ("HalfCheetah-v5", "HalfCheetah-v4"))
    check_seed(args.seed)
    check_positive("--eval-episodes", args.eval_episodes)
    check_positive("--expert-episodes", args.expert_episodes)
    if args.mjx_episodes < 0:
        raise ValueError(f"--mjx-episodes {args.mjx_episodes}: allowed values are integers >= 0")
    if args.episode_length is None:
        args.episode_length = TINY_EPISODE_LENGTH if args.preset == "tiny" else 1000
    check_positive("--episode-length", args.episode_length)
    if args.max_frames is not None:
        check_positive("--max-frames", args.max_frames)
    args.out = pathlib.Path(args.out)
    return args


def measure_expert(args, env, expert) -> dict:
    from envs.halfcheetah import gymnasium_env
    out = {"gym_env": args.gym_env, "episode_length": args.episode_length}
    t0 = time.perf_counter()
    r = gymnasium_env.expert_returns(env, expert, args.expert_episodes, seed=10**8 + args.seed * 1000)
    out.update(gym_return_mean=float(r.mean()), gym_return_std=float(r.std()), gym_returns=r.tolist(),
               gym_episodes=len(r), gym_wall_s=time.perf_counter() - t0)
    print(f"expert in Gymnasium {args.gym_env}: return {r.mean():.1f} ± {r.std():.1f} over {len(r)} episodes")
    if args.mjx_episodes:
        t0 = time.perf_counter()
        r = gymnasium_env.mjx_expert_returns(args.mjx_episodes, seed=args.seed, episode_length=args.episode_length)
        out.update(mjx_return_mean=float(r.mean()), mjx_return_std=float(r.std()), mjx_returns=r.tolist(),
                   mjx_episodes=len(r), mjx_wall_s=time.perf_counter() - t0)
        print(f"expert in the MJX env: return {r.mean():.1f} ± {r.std():.1f} over {len(r)} episodes")
    return out


def run(args) -> int:
    import jax

    from envs.halfcheetah import gymnasium_env
    from experiments.runner import host_results
    from rnd_dagger_jax import host_loop
    from rnd_dagger_jax.host_gate import HostGate, external_session

    t_start = time.perf_counter()
    env = gymnasium_env.make(args.gym_env, episode_length=args.episode_length)
    expert = gymnasium_env.expert()
    folder = args.out / (args.method + ("-socket" if args.via == "socket" else ""))
    expert_info = measure_expert(args, env, expert)
    if args.method == "expert":
        from experiments.benchmark import device_name
        host_results.write(folder / "metrics.json", {"env": "gym-halfcheetah", "method": "expert",
                                                     "device": device_name(), "versions": host_results.versions(),
                                                     "expert": expert_info})
        return 0

    overrides = dict(TINY) if args.preset == "tiny" else {}
    hyper = TINY_HYPER.get(args.method) if args.preset == "tiny" else None
    cfg, hp, hp_kwargs, not_table4 = host_results.settings("halfcheetah", args.method, args.preset, args.seed,
                                                           overrides, hyper)
    gate = HostGate(external_session(cfg, env.observation_space.shape[0]), hp, jax.random.key(args.seed),
                    person=False)
    max_frames = args.max_frames or cfg.step_cap * cfg.n_envs
    rounds, infos = [], []

    def write():
        res = host_results.result(
            "gym-halfcheetah", args.method, args.preset, args.seed, cfg, hp_kwargs, not_table4, rounds,
            time.perf_counter() - t_start, via=args.via, gym_env=args.gym_env, episode_length=args.episode_length,
            eval_episodes=args.eval_episodes, max_frames_per_round=max_frames, expert=expert_info,
            warnings=[w for info in infos for w in info["warnings"]], round_info=infos)
        host_results.write(folder / "metrics.json", res)

    def on_round(m, info):
        rounds.append(m)
        infos.append(info)
        print(f"round {m['iteration']}: dataset {m['dataset_size']}, labels {m['labels_added']}, "
              f"frames {info['frames']}, switches {m['context_switches']}, expert frames {m['expert_frames']}, "
              f"task performance {m['task_performance']:.1f} ({info['s_per_frame'] * 1e3:.2f} ms/frame, "
              f"fit {info['fit_s']:.1f} s)", flush=True)
        write()

    signal = (lambda obs, frame: gymnasium_env.risk(obs)) if args.method == "hg_dagger" else None
    kw = dict(eval_episodes=args.eval_episodes, seed=args.seed, max_frames=max_frames, signal=signal,
              on_round=on_round)
    if args.via == "local":
        host_loop.run_session(gate, env, expert, **kw)
    else:
        from rnd_dagger_jax.gate_client import GateClient
        from rnd_dagger_jax.gate_server import GateServer
        with GateServer(gate, log=None).start() as server, GateClient(server.address[1]) as client:
            host_loop.run_session(client, env, expert, **kw)
    print(f"done in {time.perf_counter() - t_start:.0f} s: {folder / 'metrics.json'}")
    return 0


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        return run(args)
    except ImportError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
