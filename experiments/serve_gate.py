"""Serve the host-side gate on a localhost port, for a game or a robot outside JAX.

    python -m experiments.serve_gate --env racecar|maze|halfcheetah|external --method rnd_dagger
        [--preset quick|tiny|paper] [--obs-size N --action box:6|keys:4|keys:4+box:1]
        [--samples-per-round T] [--rounds K] [--initial-size N0] [--hg-signal intervene|risk]
        [--port 5555] [--out results/gate-NAME] [--resume] [--seed 0] [--max-line BYTES]

The protocol (JSON lines over TCP) is ``docs/gate_protocol.md``; the reference client is
``rnd_dagger_jax/gate_client.py``. A named env takes the benchmark's settings for the
method at the preset (``experiments/runner/presets.py``: its observation size, action space,
T, K, D0, networks and fits; the game must send that env's observation); ``external`` is an
env described by its sizes alone, with the quick preset's learner. ``--samples-per-round``,
``--rounds`` and ``--initial-size`` replace the preset's T, K and D0 size.

``--out`` holds the gate's checkpoint (``gate.npz``, written after every round and on
``save``, and on stop), the rounds' metrics (``metrics.json``, the benchmark's schema, one
seed) and the run's settings (``run.json``); ``--resume`` continues it (the same settings
only). Stop with Ctrl-C or SIGTERM: the state is saved first. HG-DAgger reads a person's key
(``--hg-signal intervene``, the default: ``observe`` takes ``intervene``) or the game's own
risk signal (``risk``: the simulated human's gate decides).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import signal
import sys
import time

from experiments.runner.cli import EXIT_BAD_INPUT, check_choice, check_positive, check_seed
from experiments.runner.host_results import HOST_METHODS

ENVS = ("racecar", "maze", "halfcheetah", "external")
SIGNALS = ("intervene", "risk")
ACTION_FORMS = "box:N, box:N:LOW:HIGH, keys:N, or parts joined by + (keys:4+box:1)"


def parse_action(text: str):
    """``--action``'s value as an action space."""
    from rnd_dagger_jax import spaces
    parts = []
    for part in text.split("+"):
        bits = part.split(":")
        try:
            if bits[0] == "keys" and len(bits) == 2:
                parts.append(spaces.Keys(int(bits[1])))
            elif bits[0] == "box" and len(bits) in (2, 4):
                n = int(bits[1])
                parts.append(spaces.Box(n) if len(bits) == 2 else spaces.Box(n, float(bits[2]), float(bits[3])))
            else:
                raise ValueError
        except ValueError:
            raise ValueError(f"--action {text!r}: part {part!r} is not understood; allowed: {ACTION_FORMS}") from None
        if parts[-1].size < 1:
            raise ValueError(f"--action {text!r}: part {part!r} has size {parts[-1].size}; allowed: sizes >= 1")
    space = parts[0] if len(parts) == 1 else spaces.Composite(tuple(parts))
    try:
        spaces.validate_space(space)
    except ValueError as e:
        raise ValueError(f"--action {text!r}: {e}") from None
    return space


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="python -m experiments.serve_gate", description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True)
    p.add_argument("--method", default="rnd_dagger")
    p.add_argument("--preset", default="quick")
    p.add_argument("--obs-size", type=int, default=None, help="--env external: the observation's size")
    p.add_argument("--action", default=None, help=f"--env external: the action space ({ACTION_FORMS})")
    p.add_argument("--samples-per-round", type=int, default=None, help="T (default: the preset's; external 1000)")
    p.add_argument("--rounds", type=int, default=None, help="K (default: the preset's; external 3)")
    p.add_argument("--initial-size", type=int, default=None, help="D0's labels (default: the preset's; external 1000)")
    p.add_argument("--hg-signal", default="intervene")
    p.add_argument("--port", type=int, default=5555, help="0: any free port (printed)")
    p.add_argument("--out", default=None, help="default results/gate-<env>-<method>")
    p.add_argument("--resume", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-line", type=int, default=None, help="bytes of one request at most (default 1 MiB)")
    args = p.parse_args(argv)
    check_choice("--env", args.env, ENVS)
    check_choice("--method", args.method, HOST_METHODS)
    check_choice("--hg-signal", args.hg_signal, SIGNALS)
    check_seed(args.seed)
    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port {args.port}: allowed values are 0..65535")
    for flag in ("samples_per_round", "rounds", "initial_size"):
        if getattr(args, flag) is not None:
            check_positive("--" + flag.replace("_", "-"), getattr(args, flag))
    if args.env == "external":
        if args.obs_size is None or args.action is None:
            raise ValueError("--env external needs --obs-size N and --action "
                             f"({ACTION_FORMS})")
        check_positive("--obs-size", args.obs_size)
        args.action_space = parse_action(args.action)
    else:
        from experiments.runner import presets
        for flag in ("obs_size", "action"):
            if getattr(args, flag) is not None:
                raise ValueError(f"--{flag.replace('_', '-')} is for --env external; --env {args.env} "
                                 "takes its observation and action space from the env")
        check_choice("--preset", args.preset, tuple(presets.ENV_SPECS[args.env].presets))
        args.action_space = presets.ENV_SPECS[args.env].action_space
    if args.max_line is not None and args.max_line < 64:
        raise ValueError(f"--max-line {args.max_line}: allowed values are integers >= 64")
    args.out = pathlib.Path(args.out or f"results/gate-{args.env}-{args.method}")
    return args


def descriptor(args) -> dict:
    return {"env": args.env, "method": args.method, "preset": args.preset if args.env != "external" else None,
            "obs_size": args.obs_size, "action_space": repr(args.action_space),
            "samples_per_round": args.samples_per_round, "rounds": args.rounds,
            "initial_size": args.initial_size, "hg_signal": args.hg_signal, "seed": args.seed}


def check_out(args) -> None:
    run_file, ckpt = args.out / "run.json", args.out / "gate.npz"
    if args.resume:
        if not ckpt.exists():
            raise ValueError(f"--resume: {ckpt} does not exist; start without --resume")
        old = json.loads(run_file.read_text()) if run_file.exists() else {}
        new = descriptor(args)
        diff = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        if diff:
            raise ValueError(f"--resume: {args.out} holds a run with other settings (differs in: "
                             f"{', '.join(diff)}); pass the same flags, or choose another --out")
    elif ckpt.exists() or run_file.exists():
        raise ValueError(f"--out {args.out} holds a run; continue it with --resume, or choose another --out")


def build(args):
    """``(SessionConfig, HyperParams, hp kwargs, not_table4, obs_size)``."""
    from experiments.runner import host_results, presets
    overrides = {}
    if args.samples_per_round is not None:
        overrides["samples_per_iteration"] = args.samples_per_round
    if args.rounds is not None:
        overrides["n_iterations"] = args.rounds
    if args.initial_size is not None:
        overrides.update(initial_envs=1, initial_steps=args.initial_size)
    if args.env == "external":
        from rnd_dagger_jax import HyperParams, SessionConfig
        fits = {k: v for k, v in presets.WARM_BC_QUICK.items() if k != "hyper"}
        static = dict(n_envs=1, samples_per_iteration=1000, n_iterations=3, initial_envs=1, initial_steps=1000,
                      **fits)
        static.update(overrides)
        hp_kwargs = dict(presets.WARM_BC_QUICK["hyper"])
        cfg = SessionConfig(method=args.method, action_space=args.action_space, **static)
        return cfg, HyperParams.create(method=args.method, **hp_kwargs), hp_kwargs, {}, args.obs_size
    cfg, hp, hp_kwargs, not_table4 = host_results.settings(args.env, args.method, args.preset, args.seed, overrides)
    env, _ = presets.ENV_SPECS[args.env].build()
    return cfg, hp, hp_kwargs, not_table4, int(env.observation_size)


def run(args) -> int:
    import jax

    from experiments.runner import host_results
    from rnd_dagger_jax.gate_server import GateServer
    from rnd_dagger_jax.host_gate import HostGate, external_session

    t0 = time.perf_counter()
    cfg, hp, hp_kwargs, not_table4, obs_size = build(args)
    gate = HostGate(external_session(cfg, obs_size), hp, jax.random.key(args.seed),
                    person=args.hg_signal == "intervene")
    args.out.mkdir(parents=True, exist_ok=True)
    ckpt = args.out / "gate.npz"

    def write_metrics(server):
        res = host_results.result(args.env, args.method, args.preset, args.seed, cfg, hp_kwargs, not_table4,
                                  server.history, time.perf_counter() - t0, via="socket", run=descriptor(args))
        host_results.write(args.out / "metrics.json", res)

    kw = dict(port=args.port, on_change=write_metrics)
    if args.max_line is not None:
        kw["max_line"] = args.max_line
    server = GateServer.resume(gate, ckpt, **kw) if args.resume else GateServer(gate, ckpt, **kw)
    (args.out / "run.json").write_text(json.dumps(descriptor(args), indent=1))

    def stop(signum, frame):
        raise KeyboardInterrupt
    for sig in (signal.SIGTERM, signal.SIGINT):  # SIGINT too: a shell's background job ignores it
        signal.signal(sig, stop)
    host, port = server.address
    print(f"serving {args.method} ({args.env}: obs_size {obs_size}, action {cfg.action_space!r}; "
          f"phase {server.status()['phase']}, {gate.dataset_size} labels) on {host}:{port}; "
          f"checkpoint {ckpt}", flush=True)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        server.save()
        print(f"stopped; saved {ckpt} ({gate.dataset_size} labels)", flush=True)
    return 0


def main(argv=None) -> int:
    try:
        args = parse_args(argv)
        check_out(args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
