"""experiments.tools.hg_labels_probe: its label statistics and buffer surgery (the probe's
sessions run in BENCHMARKS.md's measurement, not here)."""

import numpy as np
import pytest

from experiments.tools import hg_labels_probe as probe
from rnd_dagger_jax import buffer as buffer_lib


def test_label_stats_measures_distance_range_frame_and_saturation():
    d0 = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 2.0], [2.0, 2.0]])  # std 1 per feature
    labels = np.array([[0.0, 0.0], [3.0, 0.0], [1.0, 1.0]])
    actions = np.array([[0.99, 0.0], [0.5, -0.97], [0.1, 0.2]])
    s = probe.label_stats(d0, labels, np.array([5, 10, 40]), actions, 1.0)
    # nearest D0 rows: 0 (itself), 1 (from [2, 0]), sqrt(2) (from any corner)
    assert s["n"] == 3
    assert s["nn_distance_median"] == pytest.approx(1.0)
    assert s["nn_distance_p90"] == pytest.approx(1.0 + 0.8 * (np.sqrt(2) - 1.0))
    assert s["outside_d0_range"] == pytest.approx(1 / 3)
    assert s["frame_median"] == 10.0
    assert s["saturated_actions"] == pytest.approx(2 / 6)
    assert probe.label_stats(d0, labels, np.array([1, 2, 3]), actions, None)["saturated_actions"] is None
    assert probe.label_stats(d0, labels[:0], np.array([]), actions[:0], 1.0) == {"n": 0}


def test_with_rows_puts_the_first_n_rows_after_d0_and_sets_the_count():
    buf = buffer_lib.init(8, 2, 1, 0)
    buf = buf.replace(obs=buf.obs.at[:3].set(1.0), count=np.int32(5))
    rows = np.arange(20, dtype=np.float32).reshape(10, 2)
    src = buffer_lib.init(13, 2, 1, 0)  # its rows 3.. are the rows above
    src = src.replace(obs=src.obs.at[3:].set(rows), action=src.action.at[3:].set(rows[:, :1]),
                      t=src.t.at[3:].set(np.arange(10)), episode=src.episode.at[3:].set(np.arange(10)))
    out = probe.with_rows(buf, src, 3, 2)
    assert int(out.count) == 5
    np.testing.assert_array_equal(np.asarray(out.obs[:5]), [[1, 1], [1, 1], [1, 1], [0, 1], [2, 3]])
    np.testing.assert_array_equal(np.asarray(out.action[3:5, 0]), [0, 2])
    np.testing.assert_array_equal(np.asarray(out.t[3:6]), [0, 1, 0])


def test_bad_counts_exit_2_naming_the_flag(capsys):
    with pytest.raises(SystemExit) as e:
        probe.main(["--rounds", "0"])
    assert e.value.code == 2
    assert "--rounds 0: allowed: an int >= 1" in capsys.readouterr().err


def test_the_means_leave_out_seeds_without_hg_labels():
    row = lambda n, perf: {"seed": 0, "labels": {"n": n}, "where": {"HG-DAgger": {"n": n}, "RND-DAgger (first n)": {"n": n}},
                           "refit": dict(zip(probe.VARIANTS, perf))}
    out = {"seeds": [row(10, (1.0, 2.0, 4.0)), row(0, (5.0, 5.0, 5.0)), row(20, (3.0, 2.0, 8.0))]}
    last = probe.summary_lines(out)[-1]
    assert last == ("mean over 2 seeds 2 / 2 / 6; HG labels minus as many RND labels: -4 ± 2 (mean ± SE) "
                    "(1 seed(s) without HG labels left out)")
    assert probe.summary_lines({"seeds": [row(0, (1.0, 1.0, 1.0))]})[-1] == \
        "no seed has HG labels: nothing to compare (1 seed(s) without HG labels left out)"
