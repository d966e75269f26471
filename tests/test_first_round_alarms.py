"""experiments.tools.first_round_alarms: both threshold readings on the toy env, and bad input."""

import re

import pytest

from experiments.tools import first_round_alarms


def test_both_readings_report_a_threshold_and_alarm_rates(capsys):
    assert first_round_alarms.main(["--env", "pointreach", "--preset", "tiny", "--seeds", "2",
                                    "--frames", "32"]) == 0
    out = capsys.readouterr().out
    rows = re.findall(r"^\| (heldout|train) \| ([\d.e-]+) \| ([\d.]+) \| ([\d.]+) \| (\d+) / (\d+) \| \d+ \|$", out, re.M)
    assert [r[0] for r in rows] == ["heldout", "train"]
    for _, lam, expert_alarm, alarm, labels, frames in rows:
        assert float(lam) > 0 and 0 <= float(expert_alarm) <= 1 and 0 < float(alarm) <= 1
        assert int(labels) == 40 and int(frames) >= 40  # T = 40, the gate labels expert frames
    assert rows[0][1] != rows[1][1]  # the two readings are different thresholds


@pytest.mark.parametrize("argv, message", [
    (["--rows", "all"], "--rows: 'all' not allowed; allowed: heldout, train"),
    (["--rows", ""], "--rows: '' not allowed; allowed: heldout, train"),
    (["--frames", "0"], "--frames 0: allowed values are integers >= 1"),
    (["--seed", "-1"], "--seed -1: allowed values are integers >= 0"),
])
def test_bad_input_exits_2_with_a_message(argv, message, capsys):
    assert first_round_alarms.main(argv) == 2
    assert capsys.readouterr().err.strip() == f"error: {message}"
