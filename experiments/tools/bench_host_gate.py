"""A frame through the host-side gate: ``HostGate`` in the process, and over the socket.

    python -m experiments.tools.bench_host_gate [--env halfcheetah] [--preset quick]
        [--methods dagger,lazy_dagger,ensemble_dagger,hg_dagger,rnd_dagger] [--via local,socket]
        [--frames 2000] [--rounds K] [--out results/bench-host-gate.json]

What a game or a robot pays per frame to ask who drives. For each method and path, one gate
(``host_results.settings``: the benchmark's settings for ``--env``/``--preset``, on an env
the library does not step, ``external_session``) collects D0 with the expert driving, fits
it, then runs ``--frames`` timed frames of a collection round: ``observe`` every frame, and
``record`` where the decision asks for a label; a round whose quota fills is closed
(``end_round``, timed apart as ``fit_s``, not in the frames), so the timed frames are a
collection round's. The frames come from a stream that stands in for the env (a smooth
random walk in the observation space, the episode length of ``--env``, an expert and a risk
signal that are fixed functions of the observation): only the gate is timed, not an env.

Beside each path's per-frame times (median, 90th and 99th percentile, mean, ms):
``jit_ms``, the median of the decision's compiled call alone (``HostGate._observe``, its
outputs fetched), the floor of the in-process path; the rest is the Python around it (the
checks, the host copies of the gate's flags, the decision's fields). The socket path adds
the JSON lines and the localhost round trip of ``GateClient``/``GateServer``. ``--rounds K``
sets the session's rounds, and so its dataset's size (D0 + K x T rows): a label's cost
should not grow with it.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

from experiments.runner.cli import check_choice, check_positive, check_seed, main as cli_main

VIAS = ("local", "socket")
ENVS = ("halfcheetah", "racecar", "maze")


def parse_args(argv=None):
    from experiments.runner.host_results import HOST_METHODS
    ap = argparse.ArgumentParser(prog="python -m experiments.tools.bench_host_gate",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="halfcheetah")
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--methods", default=",".join(HOST_METHODS))
    ap.add_argument("--via", default=",".join(VIAS))
    ap.add_argument("--frames", type=int, default=2000, help="timed frames per method and path")
    ap.add_argument("--rounds", type=int, default=None,
                    help="the session's rounds K (sizes its dataset; default: the preset's)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="results/bench-host-gate.json")
    args = ap.parse_args(argv)
    check_choice("--env", args.env, ENVS)
    check_choice("--preset", args.preset, ("quick", "tiny"))
    args.methods = args.methods.split(",")
    for m in args.methods:
        check_choice("--methods", m, HOST_METHODS)
    args.via = args.via.split(",")
    for v in args.via:
        check_choice("--via", v, VIAS)
    check_positive("--frames", args.frames)
    if args.rounds is not None:
        check_positive("--rounds", args.rounds)
    check_seed(args.seed)
    args.out = pathlib.Path(args.out)
    return args


class Stream:
    """Stands in for the env: a smooth random walk of observations, episodes of ``length``
    frames, an expert and a risk that are fixed functions of the observation."""

    def __init__(self, obs_size: int, action_size: int, length: int, seed: int):
        import numpy as np
        self.np, self.length = np, length
        self.rng = np.random.default_rng(seed)
        self.w = self.rng.normal(size=(obs_size, action_size)).astype(np.float32) / np.sqrt(obs_size)
        self.obs_size = obs_size
        self.reset()

    def reset(self):
        self.obs = self.rng.normal(size=self.obs_size).astype(self.np.float32)
        self.t = 0

    def step(self) -> bool:
        """Advance one frame; True where the episode ended (the stream is reset)."""
        self.obs = (0.95 * self.obs + 0.3 * self.rng.normal(size=self.obs_size)).astype(self.np.float32)
        self.t += 1
        if self.t >= self.length:
            self.reset()
            return True
        return False

    def expert(self, obs):
        return self.np.tanh(obs @ self.w).astype(self.np.float32)

    def risk(self, obs) -> float:
        return float(1.0 / (1.0 + self.np.exp(-(obs[0] - 1.5) * 4.0)))


def _frame(gate, stream, first: bool, method: str):
    """One frame: observe, and record where a label is asked for. Returns the decision."""
    obs = stream.obs
    a_exp = stream.expert(obs)
    kw = {"risk": stream.risk(obs)} if method == "hg_dagger" and not gate.initial else {}
    d = gate.observe(obs, first=first, expert_action=a_exp, **kw)
    if d.label:
        gate.record(obs, a_exp)
    return d


def measure(gate, stream, method: str, frames: int) -> dict:
    """D0 (untimed), its fit, then ``frames`` timed frames of collection."""
    import numpy as np
    first = True
    while not gate.quota_filled:  # D0: the expert drives
        _frame(gate, stream, first, method)
        first = stream.step()
        if first:
            gate.end_episode()
    t0 = time.perf_counter()
    gate.end_round()
    fits = [time.perf_counter() - t0]
    stream.reset()
    first, times, labels, expert_frames = True, [], 0, 0
    for _ in range(frames):
        t0 = time.perf_counter()
        d = _frame(gate, stream, first, method)
        times.append(time.perf_counter() - t0)
        labels += bool(d.label)
        expert_frames += bool(d.expert_drives)
        first = stream.step()
        if first:
            gate.end_episode()
        if gate.quota_filled:
            t0 = time.perf_counter()
            gate.end_round()
            fits.append(time.perf_counter() - t0)
            stream.reset()
            first = True
            if gate.finished:
                break
    ms = np.asarray(times) * 1e3
    # the first timed frames compile the collection round's decision: reported apart
    warm = ms[min(len(ms) - 1, 20):]
    return {"frames": int(len(ms)), "labels": labels, "expert_frames": expert_frames,
            "first_frame_ms": float(ms[0]), "median_ms": float(np.median(warm)),
            "p90_ms": float(np.percentile(warm, 90)), "p99_ms": float(np.percentile(warm, 99)),
            "mean_ms": float(warm.mean()), "fit_s": fits}


def jit_floor(gate, stream, calls: int = 200) -> float:
    """Median ms of the decision's compiled call alone (``HostGate._observe`` on the gate's
    state, its outputs fetched to the host), the state left as it was."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from rnd_dagger_jax.host_gate import _frame_part
    from rnd_dagger_jax.session import learner_of
    obs = jnp.asarray(stream.obs)
    a = jnp.asarray(stream.expert(stream.obs))
    risk = jnp.float32(stream.risk(stream.obs))
    first = jnp.asarray(False)
    part, learner = _frame_part(gate.state), learner_of(gate.state)
    out = []
    for _ in range(calls):
        t0 = time.perf_counter()
        _, o = gate._observe(gate.hp, part, learner, obs, first, a, risk, initial=False)
        jax.device_get(o)
        out.append(time.perf_counter() - t0)
    return float(np.median(np.asarray(out[10:]) * 1e3))


def run(args) -> int:
    import jax

    from experiments.benchmark import device_name, versions
    from experiments.runner import host_results, presets
    from rnd_dagger_jax.host_gate import HostGate, external_session

    spec = presets.ENV_SPECS[args.env]
    env, _ = spec.build()
    obs_size = int(env.observation_size)
    rows = []
    for method in args.methods:
        for via in args.via:
            overrides = {} if args.rounds is None else {"n_iterations": args.rounds}
            cfg, hp, _, _ = host_results.settings(args.env, method, args.preset, args.seed, overrides)
            stream = Stream(obs_size, cfg.action_space.size, spec.episode_length, args.seed)
            gate = HostGate(external_session(cfg, obs_size), hp, jax.random.key(args.seed), person=False)
            if via == "local":
                row = measure(gate, stream, method, args.frames)
                row["jit_ms"] = jit_floor(gate, stream)
            else:
                from rnd_dagger_jax.gate_client import GateClient
                from rnd_dagger_jax.gate_server import GateServer
                with GateServer(gate, log=None).start() as server, GateClient(server.address[1]) as client:
                    row = measure(client, stream, method, args.frames)
            row.update(method=method, via=via)
            rows.append(row)
            extra = f", the compiled call alone {row['jit_ms']:.2f} ms" if "jit_ms" in row else ""
            print(f"{method:16s} {via:6s} {row['median_ms']:.2f} ms a frame (p90 {row['p90_ms']:.2f}, "
                  f"p99 {row['p99_ms']:.2f}){extra}; {row['frames']} frames, {row['labels']} labels", flush=True)
    res = {"env": args.env, "preset": args.preset, "seed": args.seed, "frames": args.frames,
           "rounds": cfg.n_iterations, "dataset_capacity": int(gate.state.buffer.obs.shape[0]),
           "obs_size": obs_size, "device": device_name(), "versions": versions(), "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=1))
    print(f"wrote {args.out}")
    return 0


def main(argv=None) -> int:
    return cli_main(parse_args, run, argv)


if __name__ == "__main__":
    raise SystemExit(main())
