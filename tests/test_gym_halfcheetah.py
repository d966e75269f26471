"""The Gymnasium HalfCheetah demo in its tiny mode: native MuJoCo stepped from Python, the
shipped expert in the person's seat, RND-DAgger through the socket server and client."""

import json
import math

import pytest

pytest.importorskip("gymnasium")
pytest.importorskip("mujoco")
pytest.importorskip("imageio")  # Gymnasium's MuJoCo envs need both (the gym extra installs them)

from experiments import gym_halfcheetah  # noqa: E402
from experiments.benchmark import EXTRA_FIELDS, SCHEMA_FIELDS  # noqa: E402

N0, T, K = 200, 100, 2  # presets' halfcheetah tiny: D0 = 2 x 100 frames, T = 100, K = 2


def test_rnd_dagger_on_gymnasium_halfcheetah_through_the_socket(tmp_path, capsys):
    argv = ["--preset", "tiny", "--via", "socket", "--eval-episodes", "1", "--expert-episodes", "1",
            "--out", str(tmp_path)]
    assert gym_halfcheetah.main(argv) == 0
    res = json.loads((tmp_path / "rnd_dagger-socket" / "metrics.json").read_text())
    its = res["iterations"]
    assert [r["iteration"] for r in its] == list(range(K + 1))
    assert [r["dataset_size"] for r in its] == [[N0 + i * T] for i in range(K + 1)]
    assert [r["labels_added"] for r in its] == [[0]] + [[T]] * K
    last = its[-1]
    # RND-DAgger labels exactly the frames the expert drove (no label was refused)
    assert last["expert_frames"] == last["total_expert_time"] == last["watched_frames"] == [K * T]
    assert last["rejected_nonfinite"] == [0] and last["context_switches"][0] >= 1
    assert last["env_steps"][0] == sum(r["round_frames"][0] for r in its) > K * T
    for r, info in zip(its[1:], res["round_info"][1:]):
        assert r["round_frames"] == [info["frames"]] and r["alarm_frames"][0] >= 1
        assert r["episodes_started"] == [info["episodes"]]
    for r in its:
        for k in SCHEMA_FIELDS + EXTRA_FIELDS:
            assert len(r[k]) == 1 and math.isfinite(r[k][0]), (r["iteration"], k)
        assert r["thresholds"]["lam"][0] > 0 and math.isfinite(r["bc_loss"][0])
    assert res["warnings"] == [] and res["versions"]["gymnasium"] is not None
    assert res["via"] == "socket" and res["config"]["lambda_factor"] == 1.0
    assert res["config"]["not_table4"]["lambda_factor"] == "set by the command"
    # the shipped expert runs in Gymnasium: its first 100 frames score as in MJX (405 +- 27)
    assert 300 < res["expert"]["gym_return_mean"] < 500
    out = capsys.readouterr().out
    assert f"round {K}: dataset {N0 + K * T}, labels {T}," in out


def test_bad_flags_exit_2_with_the_allowed_values(capsys):
    assert gym_halfcheetah.main(["--method", "bc"]) == 2
    assert capsys.readouterr().err == ("error: --method: 'bc' not allowed; allowed: rnd_dagger, dagger, "
                                       "lazy_dagger, ensemble_dagger, hg_dagger, expert\n")
    assert gym_halfcheetah.main(["--via", "pipe"]) == 2
    assert "allowed: local, socket" in capsys.readouterr().err
