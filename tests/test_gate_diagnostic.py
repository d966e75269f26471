"""experiments.tools.gate_diagnostic: its numbers on hand-made frames, and its bad-input messages."""

import jax.numpy as jnp
import numpy as np
import pytest

from experiments.tools import gate_diagnostic as gd
from rnd_dagger_jax import spaces


def test_auc_is_the_mann_whitney_probability():
    assert gd.auc(np.array([3.0, 4.0]), np.array([1.0, 2.0])) == 1.0
    assert gd.auc(np.array([1.0]), np.array([2.0])) == 0.0
    assert gd.auc(np.array([1.0, 1.0]), np.array([1.0, 1.0])) == 0.5  # all tied
    # pairs (2,1) (2,0) (1,0) win, (1,1) ties: 3.5 / 4
    assert gd.auc(np.array([2.0, 1.0]), np.array([1.0, 0.0])) == 0.875
    assert np.isnan(gd.auc(np.array([]), np.array([1.0])))


def test_episode_stats_count_failures_and_the_alarms_before_them():
    T, B = 10, 2
    z = np.zeros((T, B), bool)
    done, success, alarm = z.copy(), z.copy(), z.copy()
    done[3, 0] = True  # env 0: a failure at frame 3, alarm at frame 0 (4 frames before: too early)
    alarm[0, 0] = True
    done[9, 0] = True  # env 0: a failure at frame 9, alarm at frame 8 (caught)
    alarm[8, 0] = True
    done[5, 1] = success[5, 1] = True  # env 1: a success, then a failure at 9 with no alarm
    done[9, 1] = True
    risk = np.zeros((T, B))
    risk[8, 0] = risk[2, 1] = 2.0  # two risky frames, one alarmed
    error = np.where(alarm, 2.0, 0.5)
    s = gd.episode_stats({"alarm": alarm, "done": done, "success": success, "risk": risk,
                          "error": error}, before=3)
    assert s["failed_episodes"] == 3
    assert s["fail_per_1000"] == pytest.approx(1000 * 3 / 20)
    assert s["fail_recall"] == pytest.approx(1 / 3)
    assert s["alarm"] == pytest.approx(2 / 20)
    assert s["risk_recall"] == pytest.approx(0.5)
    assert (s["risk_onsets"], s["onset_recall"], s["alarm_precision"]) == (2, 0.5, 0.5)
    assert s["calm_alarm"] == pytest.approx(1 / 18)
    assert s["risky_frames"] == pytest.approx(0.1)
    # risky errors {2.0, 0.5} against 17 calm 0.5 and one calm 2.0
    assert s["auc"] == pytest.approx((17 * 1.0 + 0.5 + 0.5 * 17 + 0) / (2 * 18))


def test_a_risk_onset_is_warned_only_by_an_alarm_of_its_episode_within_the_window():
    T = 12
    col = lambda *on: np.isin(np.arange(T), on)[:, None]
    done = col(4)  # episode 0: frames 0-4, episode 1: frames 5-11
    risk = np.where(col(5, 6, 10), 2.0, 0.0)  # 5: an episode's first frame, not an onset; 10: one
    base = {"done": done, "success": np.zeros((T, 1), bool), "risk": risk, "error": np.zeros((T, 1))}
    stats = lambda alarm, before: gd.episode_stats({**base, "alarm": col(*alarm)}, before)
    assert stats([], 3)["risk_onsets"] == 1
    assert stats([8], 3)["onset_recall"] == 1.0  # frames 8-10 count
    assert stats([7], 3)["onset_recall"] == 0.0  # too early
    assert stats([3], 20)["onset_recall"] == 0.0  # the previous episode's alarm does not count
    assert stats([5], 20)["onset_recall"] == 1.0


def test_disagreement_numbers():
    alarm = np.array([[True, True, False, False, False]]).T
    dis = np.array([[True, False, True, False, False]]).T
    error = np.array([[3.0, 2.0, 1.0, 0.5, 0.5]]).T
    disc = np.array([[0.9, 0.1, 0.4, 0.0, 0.05]]).T
    s = gd.disagreement_stats({"alarm": alarm, "disagree": dis, "error": error, "discrepancy": disc})
    assert (s["disagree"], s["disagree_recall"], s["disagree_precision"]) == (0.4, 0.5, 0.5)
    # disagreeing errors {3, 1} above agreeing {2, 0.5, 0.5}: pairs won 3 + 2 of 6
    assert s["disagree_auc"] == pytest.approx(5 / 6)
    # ranks of the error 5 4 3 1.5 1.5 against those of the discrepancy 5 3 4 1 2
    assert s["discrepancy_rho"] == pytest.approx(np.corrcoef([5, 4, 3, 1.5, 1.5], [5, 3, 4, 1, 2])[0, 1])


def test_disagree_reads_keys_exactly_and_continuous_parts_within_a_tolerance():
    space = spaces.Composite((spaces.Keys(2), spaces.Box(1)))
    a_exp = jnp.array([[1.0, 0.0, 0.5]] * 3)
    a_pi = jnp.array([[1.0, 0.0, 0.7], [1.0, 0.0, 0.9], [0.0, 0.0, 0.5]])
    assert gd.disagree(space, a_pi, a_exp, 0.25).tolist() == [False, True, True]


def test_rnd_flags_become_session_config_fields():
    args = gd.parse_args(["--rnd-floor", "absolute", "--rnd-groups", "0:2,3:5,6:137/8",
                          "--rnd-goal-relative", "on"])
    assert args.rnd == {"rnd_std_floor": "absolute", "rnd_groups": ((0, 2, 0), (3, 5, 0), (6, 137, 8)),
                        "rnd_goal_relative": True}
    assert gd.parse_args([]).rnd == {}
    assert gd.parse_groups("none") is None


@pytest.mark.parametrize("argv, message", [
    (["--rnd-groups", "0-2"], "--rnd-groups: '0-2' not allowed; allowed: start:stop or start:stop/bins, "
                              "comma-separated, or none"),
    (["--rnd-goal-relative", "yes"], "--rnd-goal-relative: 'yes' not allowed; allowed: on, off"),
    (["--env", "halfcheetah"], "--env: 'halfcheetah' not allowed; allowed: racecar, maze"),
    (["--preset", "huge"], "--preset: 'huge' not allowed; allowed: tiny, quick, paper"),
    (["--methods", "rnd_dagger,bc"], "--methods: bc not allowed; allowed: dagger, lazy_dagger, hg_dagger, rnd_dagger"),
    (["--seeds", "0"], "--seeds 0: allowed values are integers >= 1"),
    (["--frames", "-5"], "--frames -5: allowed values are integers >= 1"),
])
def test_bad_input_exits_2_with_a_message(argv, message, capsys):
    assert gd.main(argv) == 2
    assert capsys.readouterr().err.strip() == f"error: {message}"
