"""``python -m experiments.tools.play_pace``: the pace a play session's frames reached."""


import pytest

from experiments.runner.play.records import round_file, write_json, write_jsonl
from experiments.tools import play_pace


def frame(rnd, ep, t_s, pace, countdown=0.0, slip=0.0):
    return {"round": rnd, "episode": ep, "t_s": t_s, "pace": pace, "countdown_s": countdown, "slip_s": slip}


def test_the_pace_reached_per_round_and_pace(tmp_path, capsys):
    # round 1: fast frames every 6 ms (one of them slipped), then a countdown and the person at 0.1 s
    fast = [frame(1, 3, 0.006 * i, "fast", slip=0.004 if i == 2 else 0.0) for i in range(5)]
    real = [frame(1, 3, 1.6, "real", countdown=1.5), frame(1, 3, 1.7, "real"), frame(1, 3, 1.8, "real"),
            frame(1, 4, 1.95, "real")]  # a new episode: not an interval
    write_jsonl(round_file(tmp_path, 1), fast + real)
    write_json(tmp_path / "metrics.json", {"play": {"clock": "real", "speedup": 20.0}})
    rows = play_pace.pace_rows(fast + real, 20.0)
    assert [(r["round"], r["pace"], r["intervals"], r["slips"]) for r in rows] == [(1, "real", 2, 0),
                                                                                    (1, "fast", 4, 1)]
    assert rows[0]["mean_ms"] == pytest.approx(100.0) and rows[0]["reached_x"] == pytest.approx(1.0)
    assert rows[1]["median_ms"] == pytest.approx(6.0) and rows[1]["reached_x"] == pytest.approx(100 / 6)
    assert rows[1]["asked_x"] == pytest.approx(20.0)
    assert play_pace.main([str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"{tmp_path}: clock real, --speedup 20, 9 frames"
    assert lines[3].split() == ["1", "fast", "4", "6.000", "6.000", "6.000", "16.67", "20.00", "1"]


def test_a_folder_without_a_session_exits_2(tmp_path, capsys):
    assert play_pace.main([str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip() == (
        f"play_pace: {tmp_path} has no frames/round_NN.jsonl and metrics.json (a play session's --out)")
