"""experiments.tools.floor_curves and experiments.tools.floors: the rows' arithmetic on the
toy env's tiny preset, the FLOP count, and bad input."""

import json
import re

import pytest

from experiments.runner import presets
from experiments.tools import floor_curves, floors


def test_sgd_step_flops_counts_the_three_matmul_passes():
    # RaceCar's BC: 22 -> 256 -> 256 -> 4, batch 256: 72,192 multiply-adds a sample
    assert floors.mlp_macs(22, (256, 256), 4) == 22 * 256 + 256 * 256 + 256 * 4 == 72_192
    assert floors.sgd_step_flops(22, (256, 256), 4, 256) == 6 * 72_192 * 256 == 110_886_912
    assert floors.mlp_macs(3, (), 2) == 6


def test_tiny_run_rows_agree_with_their_seconds(tmp_path, capsys):
    out = tmp_path / "curves.json"
    assert floor_curves.main(["--env", "pointreach", "--preset", "tiny", "--lanes", "1,3",
                              "--env-steps", "5", "--sgd-steps", "4", "--precision", "default,float32",
                              "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    got = json.loads(out.read_text())
    assert got["env"] == "pointreach" and got["method"] == "rnd_dagger"
    # the tiny preset: 4 envs a lane, BC (32, 32) from 4 observations to 4 keys' outputs
    flops = got["flops_per_lane_step"]
    cfg, _, _ = presets.method_batch("pointreach", ["rnd_dagger"], "tiny")
    assert got["session_bc_steps"] == (cfg.bc_updates_initial or cfg.bc_updates) + cfg.n_iterations * cfg.bc_updates
    assert int(re.search(r"(\d+) BC steps a session", printed).group(1)) == got["session_bc_steps"]
    assert flops == floors.sgd_step_flops(4, (32, 32), 4, cfg.bc_batch_size)  # 4 observations
    env = [r for r in got["rows"] if r["what"] == "env"]
    sgd = [r for r in got["rows"] if r["what"] == "sgd"]
    assert [(r["lanes"], r["batch"]) for r in env] == [(1, 4), (3, 12)]
    assert [(r["precision"], r["lanes"]) for r in sgd] == [("default", 1), ("default", 3), ("float32", 1),
                                                           ("float32", 3)]
    for r in env:
        assert r["seconds"] > 0
        assert r["env_steps_per_s"] == pytest.approx(r["batch"] * 5 / r["seconds"])
        assert r["ms_per_step"] == pytest.approx(1e3 * r["seconds"] / 5)
    for r in sgd:
        per_step = r["seconds"] / 4
        assert r["tflops"] == pytest.approx(r["lanes"] * flops / per_step / 1e12)
        assert r["session_bc_s"] == pytest.approx(per_step * got["session_bc_steps"])
        assert r["sessions_per_s"] == pytest.approx(r["lanes"] / r["session_bc_s"])
    assert printed.count("\n| 3 | default |") == 1 and printed.count("\n| 3 | 12 |") == 1


@pytest.mark.parametrize("argv, message", [
    (["--lanes", "8,x"], "--lanes '8,x': allowed: comma-separated integers >= 1"),
    (["--lanes", "0"], "--lanes '0': allowed: comma-separated integers >= 1"),
    (["--precision", "int8"], "--precision: 'int8' not allowed; allowed: default, float32, tensorfloat32, bfloat16"),
    (["--what", "gpu"], "--what: 'gpu' not allowed; allowed: env, sgd"),
    (["--method", "expert"], "--method: 'expert' not allowed; allowed: bc, dagger, lazy_dagger, "
     "ensemble_dagger, hg_dagger, rnd_dagger"),
    (["--env-steps", "0"], "--env-steps 0: allowed values are integers >= 1"),
])
def test_bad_input_exits_2_with_a_message(argv, message, capsys):
    assert floor_curves.main(argv) == 2
    assert capsys.readouterr().err.strip() == f"error: {message}"
