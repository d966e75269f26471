"""experiments.tools.lambda_sweep: one program over threshold factors, and bad input."""

import re

import pytest

from experiments.tools import lambda_sweep


def test_factors_run_in_one_program_and_differ(capsys):
    assert lambda_sweep.main(["--env", "pointreach", "--preset", "tiny", "--factors", "0.5,8",
                              "--seeds", "2"]) == 0
    out = capsys.readouterr().out
    rows = re.findall(r"^\| ([\d.]+) \| .* \| (\d+) ± \d+ \| (\d+) ± \d+ \|$", out, re.M)
    assert [r[0] for r in rows] == ["0.5", "8"]
    # T = 40 labelled (expert-driven) frames a round over K = 2 rounds, whatever the factor
    assert all(int(r[2]) >= 80 for r in rows)
    # the factor reaches the gate: the two rows are not the same session
    lines = [l for l in out.splitlines() if l.startswith(("| 0.5 |", "| 8 |"))]
    assert len(lines) == 2 and lines[0].split("|")[2:] != lines[1].split("|")[2:]


@pytest.mark.parametrize("argv, message", [
    (["--env", "mars"], "--env: 'mars' not allowed; allowed: racecar, maze, halfcheetah, pointreach"),
    (["--preset", "huge"], "--preset: 'huge' not allowed; allowed: quick, paper, tiny"),
    (["--factors", "2,x"], "--factors: allowed values are comma-separated numbers > 0"),
    (["--factors", "0"], "--factors: allowed values are comma-separated numbers > 0"),
    (["--seeds", "0"], "--seeds 0: allowed values are integers >= 1"),
])
def test_bad_input_exits_2_with_a_message(argv, message, capsys):
    assert lambda_sweep.main(argv) == 2
    assert capsys.readouterr().err.strip() == f"error: {message}"
