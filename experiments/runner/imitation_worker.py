"""The peer's side of ``experiments.bench_vs_imitation``: DAgger sessions of the ``imitation``
library, timed. It runs in the peer's own virtual environment (torch, imitation, gymnasium
with MuJoCo; see ``bench_vs_imitation.PEER_REQUIREMENTS``), never in the project's, and
imports nothing of the project: everything it needs comes in a JSON spec.

    .peer-venv/bin/python experiments/runner/imitation_worker.py SPEC.json OUT.json

``SPEC.json`` is ``bench_vs_imitation.peer_spec(...)`` plus ``seeds`` (run one after
another in this process), ``torch_threads`` (None: torch's default) and ``scratch_dir``
(DAgger's demonstration files go there, one folder per seed). Every key of the spec is
read (``SPEC_KEYS``); a missing or unknown one is an error, so that no part of the matched
workload is silently dropped. ``OUT.json`` gets, per seed, the session's wall time (setup:
venv, policies and trainer; train: ``SimpleDAggerTrainer.train``), the labels each round
saved and the gradient steps each round's ``BC.train`` took (counted, not assumed), the time
of each round's update (reading its demonstration files back, then BC), and the versions.
"""

from __future__ import annotations

import json
import os
import sys
import time

# Every key a spec must have (and may have): the matched workload, then how to run it.
SPEC_KEYS = (
    "env_id", "n_envs", "episode_length", "frame_skip", "timestep",
    "rounds", "labels_per_round", "grad_steps_per_round", "batch_size", "learning_rate",
    "policy_net_arch", "policy_activation", "expert_net_arch", "expert_activation",
    "beta_schedule", "rollout_round_min_timesteps", "rollout_round_min_episodes",
    "evaluation", "seeds", "torch_threads", "scratch_dir",
)


def check_spec(spec: dict) -> None:
    missing = [k for k in SPEC_KEYS if k not in spec]
    unknown = [k for k in spec if k not in SPEC_KEYS]
    if missing or unknown:
        raise ValueError(f"imitation_worker: spec keys missing {missing}, unknown {unknown}; "
                         f"allowed: {', '.join(SPEC_KEYS)}")
    if spec["beta_schedule"].get("kind") != "exponential":
        raise ValueError(f"imitation_worker: beta_schedule = {spec['beta_schedule']!r}; allowed: "
                         "{'kind': 'exponential', 'decay': d} (imitation's ExponentialBetaSchedule)")
    if spec["evaluation"] != "off":
        raise ValueError(f"imitation_worker: evaluation = {spec['evaluation']!r}; allowed: 'off'")


def versions() -> dict:
    import platform
    from importlib import metadata
    out = {"python": platform.python_version()}
    for name in ("torch", "imitation", "stable-baselines3", "gymnasium", "mujoco", "numpy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _activation(name: str):
    import torch.nn as nn
    table = {"relu": nn.ReLU, "swish": nn.SiLU, "tanh": nn.Tanh}
    if name not in table:
        raise ValueError(f"imitation_worker: activation {name!r}; allowed: {', '.join(table)}")
    return table[name]


def _check_env(venv, spec: dict) -> None:
    """The Gymnasium env must step as ours does: ``frame_skip`` physics steps of
    ``timestep`` s, episodes of ``episode_length``, 17 observations, 6 actions in [-1, 1]."""
    import numpy as np
    env = venv.envs[0]
    base = env.unwrapped
    got = {"frame_skip": int(base.frame_skip), "timestep": float(base.model.opt.timestep),
           "episode_length": int(env.spec.max_episode_steps),
           "obs": tuple(venv.observation_space.shape), "act": tuple(venv.action_space.shape),
           "act_bounds": (float(np.min(venv.action_space.low)), float(np.max(venv.action_space.high)))}
    want = {"frame_skip": spec["frame_skip"], "timestep": spec["timestep"],
            "episode_length": spec["episode_length"], "obs": (17,), "act": (6,), "act_bounds": (-1.0, 1.0)}
    bad = {k: (got[k], want[k]) for k in want if got[k] != want[k]}
    if bad:
        raise ValueError(f"imitation_worker: {spec['env_id']} differs from the matched workload "
                         f"(got, wanted): {bad}")


def run_session(spec: dict, seed: int) -> dict:
    """One DAgger session of ``imitation``: ``rounds`` rounds of ``labels_per_round`` expert
    labels, ``grad_steps_per_round`` BC steps after each."""
    import numpy as np
    import torch
    from imitation.algorithms import bc, dagger
    from imitation.util import util
    from stable_baselines3.common.policies import ActorCriticPolicy

    t0 = time.perf_counter()
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    venv = util.make_vec_env(spec["env_id"], rng=rng, n_envs=spec["n_envs"], parallel=False,
                             max_episode_steps=spec["episode_length"])
    _check_env(venv, spec)
    lr = spec["learning_rate"]
    # The expert: an SB3 policy of the shipped expert's shape, random weights (timing only).
    expert = ActorCriticPolicy(venv.observation_space, venv.action_space, lambda _: lr,
                               net_arch=dict(pi=list(spec["expert_net_arch"]), vf=[]),
                               activation_fn=_activation(spec["expert_activation"]))
    # The learner: the 2x256 MLP; vf=[] so that the value head SB3 always builds is one
    # linear layer (imitation's BC computes it in evaluate_actions but never trains on it).
    learner = ActorCriticPolicy(venv.observation_space, venv.action_space, lambda _: lr,
                                net_arch=dict(pi=list(spec["policy_net_arch"]), vf=[]),
                                activation_fn=_activation(spec["policy_activation"]))
    trainer_bc = bc.BC(observation_space=venv.observation_space, action_space=venv.action_space,
                       rng=rng, policy=learner, batch_size=spec["batch_size"],
                       optimizer_kwargs={"lr": lr})
    scratch = os.path.join(spec["scratch_dir"], f"seed-{seed}")
    trainer = dagger.SimpleDAggerTrainer(
        venv=venv, scratch_dir=scratch, expert_policy=expert, rng=rng, bc_trainer=trainer_bc,
        beta_schedule=dagger.ExponentialBetaSchedule(spec["beta_schedule"]["decay"]))

    steps = []
    update_s = []
    original = trainer.extend_and_update

    def timed_update(kwargs):  # a round's update (read its demonstrations back, BC), timed
        steps.append(0)
        t = time.perf_counter()
        out = original(kwargs)
        update_s.append(time.perf_counter() - t)
        return out

    def count_step():
        steps[-1] += 1

    trainer.extend_and_update = timed_update
    t1 = time.perf_counter()
    trainer.train(
        total_timesteps=spec["rounds"] * spec["labels_per_round"],
        rollout_round_min_episodes=spec["rollout_round_min_episodes"],
        rollout_round_min_timesteps=spec["rollout_round_min_timesteps"],
        # evaluation off: by default DAgger hands BC its venv, which then rolls out 5
        # episodes every 500 batches
        bc_train_kwargs=dict(n_batches=spec["grad_steps_per_round"], log_rollouts_venv=None,
                             progress_bar=False, on_batch_end=count_step),
    )
    t2 = time.perf_counter()
    labels = _labels_per_round(scratch)
    venv.close()
    return {"seed": seed, "setup_s": t1 - t0, "train_s": t2 - t1, "session_s": t2 - t0,
            "labels_per_round": labels, "grad_steps_per_round": steps, "update_s_per_round": update_s,
            "rounds": len(steps)}


def _labels_per_round(scratch: str) -> list:
    """Expert-labelled transitions DAgger saved per round (its demonstration files)."""
    from imitation.data import serialize
    demos = os.path.join(scratch, "demos")
    out = []
    for name in sorted(os.listdir(demos)):
        folder = os.path.join(demos, name)
        n = 0
        for f in sorted(os.listdir(folder)):
            if f.endswith(".npz"):
                n += sum(len(t) for t in serialize.load(os.path.join(folder, f)))
        out.append(n)
    return out


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print("usage: imitation_worker.py SPEC.json OUT.json", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    with open(argv[0]) as f:
        spec = json.load(f)
    check_spec(spec)
    # What the sessions would otherwise import lazily, the first of them paying for all:
    # time reported apart (``import_s``); the processes mode's wall time includes it.
    import datasets  # noqa: F401  (DAgger saves its demonstrations through it)
    import imitation.algorithms.bc  # noqa: F401
    import imitation.algorithms.dagger  # noqa: F401
    import imitation.data.serialize  # noqa: F401
    import stable_baselines3.common.policies  # noqa: F401
    import torch
    torch.optim.Adam([torch.zeros(1, requires_grad=True)])  # its first call imports torch._dynamo
    if spec["torch_threads"] is not None:
        torch.set_num_threads(int(spec["torch_threads"]))
    import_s = time.perf_counter() - t0
    sessions = [run_session(spec, int(s)) for s in spec["seeds"]]
    out = {"versions": versions(), "torch_threads": torch.get_num_threads(), "import_s": import_s,
           "sessions": sessions, "pid": os.getpid()}
    with open(argv[1], "w") as f:
        json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
