"""experiments.bench_vs_imitation: the two sides' workloads match (built as plain data, the
peer never run), the peer's worker reads every field it is given, and the command's tiny
mode times ours alone. Nothing here needs the peer's venv, the network or a GPU."""

import dataclasses
import json
import pathlib
import sys

import pytest

from experiments import bench_vs_imitation as bvi
from experiments.runner import imitation_worker


def test_the_two_sides_match_on_the_issue_workload():
    w = bvi.Workload()
    ours, peer = bvi.workload_plans(w)
    assert bvi.mismatches(ours, peer) == {}
    # the issue's numbers, on both sides
    for plan in (ours, peer):
        assert plan["rounds"] == 8
        assert plan["labels_per_round"] == 2000
        assert plan["grad_steps_per_round"] == 250
        assert plan["batch_size"] == 256
        assert plan["policy_hidden"] == [256, 256]
        assert plan["expert_hidden"] == [32, 32, 32, 32]
        assert plan["expert_activation"] == "swish"
        assert plan["envs_per_seed"] == 2 and plan["episode_length"] == 1000
        assert plan["env_step_s"] == pytest.approx(0.05)
        # our beta0^(i-1) for collection round i = imitation's decay^r for round r = i - 1
        assert plan["beta_per_round"] == pytest.approx([0.7 ** r for r in range(8)])
        assert plan["beta_per_round"][0] == 1.0
    # the expert's shape is the shipped checkpoint's, not a copy of the number
    from envs.halfcheetah import load_config
    assert ours["expert_hidden"] == load_config()["hidden"]
    # what only ours does, as the docstring states it
    assert (ours["initial_dataset_labels"], ours["initial_grad_steps"], ours["evaluation_env_steps_per_round"]) == (1, 1, 1)
    assert (peer["initial_dataset_labels"], peer["initial_grad_steps"], peer["evaluation_env_steps_per_round"]) == (0, 0, 0)
    assert set(bvi.MATCHED) | set(bvi.DIFFERENCES) == set(ours) == set(peer)


def test_plans_follow_the_workload_and_catch_a_mismatch():
    w = dataclasses.replace(bvi.Workload(), rounds=3, labels_per_round=4000, grad_steps_per_round=40,
                            batch_size=64, policy_hidden=(64, 64, 64), beta0=0.5)
    ours, peer = bvi.workload_plans(w)
    assert bvi.mismatches(ours, peer) == {}
    assert ours["rounds"] == peer["rounds"] == 3
    assert ours["labels_per_round"] == peer["labels_per_round"] == 4000
    assert ours["grad_steps_per_round"] == peer["grad_steps_per_round"] == 40
    assert ours["policy_hidden"] == peer["policy_hidden"] == [64, 64, 64]
    assert ours["beta_per_round"] == peer["beta_per_round"] == [1.0, 0.5, 0.25]
    # a spec whose rollout minimums collect more than T per round is caught field by field
    spec = {**bvi.peer_spec(w), "rollout_round_min_episodes": 6}
    bad = bvi.mismatches(ours, bvi.peer_plan(spec))
    assert bad["labels_per_round"] == (4000, 6000)
    assert bad["rounds"] == (3, 2)  # imitation stops once K x T labels are in


@pytest.mark.parametrize("min_timesteps, min_episodes, n_envs, length, labels", [
    (2000, 2, 2, 1000, 2000),  # the workload: one wave of 2 envs x 1000 steps
    (2001, 2, 2, 1000, 4000),  # one more step needs a whole second wave
    (500, 3, 2, 1000, 4000),  # 3 episodes need 2 waves of 2
    (256, 1, 1, 40, 280),
])
def test_whole_episode_labels_is_imitations_rule(min_timesteps, min_episodes, n_envs, length, labels):
    assert bvi.whole_episode_labels(min_timesteps, min_episodes, n_envs, length) == labels


def test_the_worker_reads_every_field_of_the_spec():
    given = set(bvi.peer_spec(bvi.Workload())) | {"seeds", "torch_threads", "scratch_dir"}
    assert given == set(imitation_worker.SPEC_KEYS)
    import inspect
    source = inspect.getsource(imitation_worker)
    assert [k for k in imitation_worker.SPEC_KEYS if f'spec["{k}"]' not in source] == []
    full = {k: None for k in imitation_worker.SPEC_KEYS}
    full.update(beta_schedule={"kind": "exponential", "decay": 0.7}, evaluation="off")
    imitation_worker.check_spec(full)
    with pytest.raises(ValueError, match=r"missing \['batch_size'\], unknown \['epochs'\]"):
        imitation_worker.check_spec({**{k: v for k, v in full.items() if k != "batch_size"}, "epochs": 4})
    with pytest.raises(ValueError, match="allowed: 'off'"):
        imitation_worker.check_spec({**full, "evaluation": "every 500 batches"})
    with pytest.raises(ValueError, match="ExponentialBetaSchedule"):
        imitation_worker.check_spec({**full, "beta_schedule": {"kind": "linear", "rampdown_rounds": 5}})


@pytest.mark.parametrize("change, message", [
    (dict(labels_per_round=1500), "labels_per_round = 1500 is not a multiple of envs_per_seed x "
                                  "episode_length = 2000; allowed: multiples of 2000"),
    (dict(env="pointreach"), "Workload.env = 'pointreach' has no peer counterpart"),
    (dict(beta0=0.0), r"Workload.beta0 = 0.0; allowed: 0 < beta0 <= 1"),
    (dict(rounds=0), "Workload.rounds = 0 is invalid; allowed: an int >= 1"),
    (dict(env="racecar"), "Workload.env = 'racecar'; allowed: halfcheetah, pointreach"),
])
def test_a_workload_that_cannot_match_is_refused(change, message):
    with pytest.raises(ValueError, match=message):
        bvi.validate_workload(dataclasses.replace(bvi.Workload(), **change), peer=True)


@pytest.mark.parametrize("argv, message", [
    (["--rounds", "0"], "Workload.rounds = 0 is invalid"),
    (["--peer-modes", "threads"], "--peer-modes: 'threads' not allowed; allowed: sequential, processes"),
    (["--seeds-list", "1,x"], "--seeds-list '1,x': allowed: comma-separated ints >= 1"),
    (["--seeds", "0"], "--seeds 0: allowed values are integers >= 1"),
    (["--peer-torch-threads", "-1"], "--peer-torch-threads -1: allowed: an int >= 0 (0: torch's own count)"),
    (["--no-peer", "--peer-modes", ""], None),  # ours alone needs no peer mode: accepted
])
def test_bad_flags_exit_2_before_anything_runs(argv, message, capsys):
    if message is None:
        assert bvi.parse_args(argv).peer is False
        return
    assert bvi.main(argv) == 2
    assert message in capsys.readouterr().err


def test_ratios_are_the_peers_seconds_per_session_over_ours():
    w = bvi.Workload()
    recs = [
        {"kind": "ours", "repetition": 1, "before_peer": "sequential", "wall_s": 40.0, "seeds": 8,
         "first_call": True, "with_compile_s": 200.0},
        {"kind": "peer", "repetition": 1, "mode": "sequential", "wall_s": 800.0, "seeds": 8},
        {"kind": "ours", "repetition": 1, "before_peer": "processes", "wall_s": 50.0, "seeds": 8},
        {"kind": "peer", "repetition": 1, "mode": "processes", "wall_s": 400.0, "seeds": 8},
        {"kind": "ours", "repetition": 0, "before_peer": None, "wall_s": 300.0, "seeds": 64,
         "first_call": True, "with_compile_s": 500.0},  # another seed count: in no ratio
    ]
    rows = {(r["peer_mode"], r["ours"]): r["ratio"] for r in bvi.ratio_rows(recs, w)}
    assert rows == {("sequential", "run"): pytest.approx(20.0),
                    ("sequential", "with compilation"): pytest.approx(4.0),
                    ("processes", "run"): pytest.approx(8.0),
                    ("processes", "with compilation"): pytest.approx(2.0)}
    assert bvi.per_session(recs[1], w) == {"s_per_session": 100.0, "labels_per_s": pytest.approx(160.0)}


def test_tiny_mode_times_ours_alone(tmp_path, capsys):
    import jax
    cache_before = jax.config.jax_enable_compilation_cache
    argv = ["--tiny", "--seeds", "4", "--out", str(tmp_path), "--compiler-options", "none"]
    assert bvi.main(argv) == 0
    assert jax.config.jax_enable_compilation_cache == cache_before  # the command restores it
    res = json.loads((tmp_path / "results.json").read_text())
    w = bvi.TINY
    assert res["plans"]["peer"] is None and res["ratios"] == []
    assert res["command"][1:] == ["-m", "experiments.bench_vs_imitation", *argv]
    assert res["versions"]["ours"]["jax"] == jax.__version__
    assert res["machine"]["cores"] >= 1 and res["persistent_cache"] is False
    runs = res["records"]
    assert [r["repetition"] for r in runs] == [1, 2]  # two repetitions of one compiled program
    first, second = runs
    assert first["first_call"] and "first_call" not in second
    assert first["with_compile_s"] == pytest.approx(first["lower_s"] + first["compile_s"] + first["wall_s"])
    for r in runs:
        assert r["kind"] == "ours" and r["seeds"] == 4
        assert r["labels_per_round"] == [w.labels_per_round] * w.rounds
        assert r["labels"] == 4 * w.rounds * w.labels_per_round
        assert r["dataset_size"] == [1, 1 + w.labels_per_round, 1 + 2 * w.labels_per_round]
        # round 1 drives with beta0^0 = 1: the expert drives every frame; round 2 with 0.7
        frac = r["expert_driven_fraction_per_round"]
        assert frac[0] == 1.0 and 0.45 < frac[1] < 0.95
        assert r["finite_bc_loss"] and len(r["load_before"]) == 3
    # the same program gives the same sessions: the second call's numbers equal the first's
    assert first["expert_driven_fraction_per_round"] == second["expert_driven_fraction_per_round"]
    printed = capsys.readouterr().out
    assert "ours 4 seeds, compile + first run" in printed and "labels/s" in printed


def test_the_offline_peer_installs_its_own_wheels_and_mujoco_as_files(tmp_path):
    own, ours = tmp_path / "peer", tmp_path / "ours"
    own.mkdir(), ours.mkdir()
    for name in ("imitation-1.0.1-py3-none-any.whl", "wrapt-1.17.3-cp312-cp312-manylinux1_x86_64.whl",
                 "gymnasium-0.29.1-py3-none-any.whl"):
        (own / name).touch()
    for name in ("mujoco-4.0.1-py3-none-any.whl", "mujoco_core-4.0.1-cp312-cp312-manylinux_2_28_x86_64.whl",
                 "brax-0.14.2-py3-none-any.whl", "mujoco_mjx-3.17.0-py3-none-any.whl"):
        (ours / name).touch()
    with pytest.raises(ValueError, match=r"--peer-wheels: no glfw-\*\.whl in .*; allowed: folders holding "
                                         r"each of mujoco-\*\.whl, mujoco_core-\*\.whl, glfw-\*\.whl"):
        bvi.offline_install_args([own, ours])
    (ours / "glfw-2.11.1-py2.py3-none-manylinux_2_28_x86_64.whl").touch()
    args = bvi.offline_install_args([own, ours])
    assert args[:4] == ["install", "--no-index", "--no-deps", "--no-compile"]
    assert [pathlib.Path(a).name for a in args[4:]] == [
        "gymnasium-0.29.1-py3-none-any.whl", "imitation-1.0.1-py3-none-any.whl",
        "wrapt-1.17.3-cp312-cp312-manylinux1_x86_64.whl",
        "glfw-2.11.1-py2.py3-none-manylinux_2_28_x86_64.whl", "mujoco-4.0.1-py3-none-any.whl",
        "mujoco_core-4.0.1-cp312-cp312-manylinux_2_28_x86_64.whl"]  # ours' brax and mjx stay out
    with pytest.raises(ValueError, match=r"--peer-wheels: no mujoco-\*\.whl, mujoco_core-\*\.whl, glfw-\*\.whl in "):
        bvi.offline_install_args([own])
    with pytest.raises(ValueError, match=r"--peer-wheels: .*ours holds no imitation wheel; allowed: the peer's set"):
        bvi.offline_install_args([ours, own])


def test_the_peers_processes_run_without_our_pythonpath(monkeypatch):
    monkeypatch.setenv("PYTHONPATH", "/tmp/site")
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    env = bvi.peer_env()
    assert "PYTHONPATH" not in env and env["OMP_NUM_THREADS"] == "1"
    assert bvi.peer_env("/tmp/peer-site")["PYTHONPATH"] == "/tmp/peer-site"  # offline: the peer's folder alone
    assert env["CUDA_VISIBLE_DEVICES"] == ""  # the peer on the CPU, on a GPU machine too


def test_a_failed_worker_raises_with_its_logs_tail(tmp_path, monkeypatch):
    # a stand-in worker that prints 30 lines and fails: the error carries the last 25
    worker = tmp_path / "worker.py"
    worker.write_text("import sys\nfor i in range(30): print('line', i)\nsys.exit(1)\n")
    monkeypatch.setattr(bvi, "WORKER", worker)
    setup = {"python": sys.executable, "pythonpath": None}
    with pytest.raises(RuntimeError) as e:
        bvi.probe_peer(setup, bvi.peer_spec(bvi.Workload()), tmp_path / "probe")
    msg = str(e.value)
    assert msg.startswith(f"peer worker(s) exited with [1]; logs in {tmp_path / 'probe'}; "
                          "the last 25 lines of worker-0.log:\nline 5\n")
    assert msg.endswith("\nline 29") and "line 4\n" not in msg
    spec = json.loads((tmp_path / "probe" / "spec-0.json").read_text())
    # the probe: one round of one episode per env, two BC steps, seed 0
    assert (spec["rounds"], spec["grad_steps_per_round"], spec["seeds"]) == (1, 2, [0])
    assert spec["labels_per_round"] == spec["n_envs"] * spec["episode_length"] == 2000


def test_a_missing_wheel_folder_exits_2_naming_the_flag(tmp_path, capsys):
    assert bvi.main(["--peer-wheels", str(tmp_path / "none")]) == 2
    assert f"--peer-wheels: {tmp_path / 'none'} is not a folder; allowed: folders of wheels" in capsys.readouterr().err
