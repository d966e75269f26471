"""experiments.report's protocol and equal-dataset-size tables on hand-made results."""

from experiments import report


def result(method, sizes, labels, perf, quota=40, frames=None, switches=None):
    """``sizes``/``perf``: per iteration, per seed (two seeds); ``labels``: per round."""
    its = []
    for i, (sz, p) in enumerate(zip(sizes, perf)):
        row = {"iteration": i, "dataset_size": sz, "task_performance": p,
               "context_switches": switches[i] if switches else [0, 0],
               "expert_frames": [0, 0], "total_expert_time": [s - sizes[0][0] for s in sz]}
        if i:
            row.update(labels_added=labels[i - 1], round_frames=frames[i - 1] if frames else [80, 80],
                       episodes_finished=[2, 2], frame_reached=[40, 40], alarm_frames=[20, 40],
                       nonfinite_measures=[0, 1], nonfinite_returns=[0, 0], nonfinite_obs=[1, 0],
                       labels_out_of_bounds=[0, 3])
        its.append(row)
    return {"env": "pointreach", "method": method, "seeds": 2, "device": "cpu", "jax_version": "x",
            "config": {"samples_per_iteration": quota}, "iterations": its}


def test_short_quota_is_marked_and_sets_no_equal_size():
    full = result("rnd_dagger", [[20, 20], [60, 60], [100, 100]], [[40, 40], [40, 40]],
                  [[0.1, 0.1], [0.3, 0.5], [0.5, 0.7]], switches=[[0, 0], [2, 4], [4, 6]])
    short = result("lazy_dagger", [[20, 20], [30, 60], [40, 100]], [[10, 40], [10, 40]],
                   [[0.1, 0.1], [0.2, 0.2], [0.4, 0.4]])
    bc = result("bc", [[20, 20]] * 3, [[0, 0], [0, 0]], [[0.1, 0.1]] * 3)
    results = {("pointreach", m["method"]): m for m in (full, short, bc)}
    table = report.table_markdown(results, "tiny")
    assert "| BC | 0.100 ± 0.000 |" in table  # BC collects nothing: no quota to fall short of
    assert "| Lazy-DAgger | <u>0.400 ± 0.000</u> † |" in table
    # 2 rounds x (non-finite observations 1 + 0, labels out of bounds 0 + 3)
    assert "| pointreach | Lazy-DAgger | 40 | 10 | 2 | 2.0 | 40 | 80 | 38 / 38 | 2 | 0 | 2 | 6 |" in table
    assert "| pointreach | RND-DAgger | 40 | 40 | 0 | 2.0 | 40 | 80 | 38 / 38 | 2 | 0 | 2 | 6 |" in table
    # the full method sets the size (100); the short one reached 40 in its worst seed
    assert "**pointreach** at dataset size 100:" in table
    assert "| RND-DAgger | 0.600 ± 0.100 | 5 ± 1 | 80 ± 0 |" in table
    assert "| Lazy-DAgger (reached only 40: its last value) | 0.400 ± 0.000 |" in table
    assert "Episodes cut" not in table  # none in these results


def test_cut_episodes_are_named():
    r = result("dagger", [[20, 20], [60, 60]], [[40, 40]], [[0.1, 0.1], [0.2, 0.2]])
    r["iterations"][1]["episodes_cut"] = [3, 1]
    table = report.table_markdown({("pointreach", "dagger"): r}, "tiny")
    assert ("Episodes cut at `SessionConfig.episode_limit` before the env ended them (all rounds and "
            "seeds; not counted as finished): pointreach DAgger: 4.") in table


def test_equal_size_interpolates_between_rounds():
    a = result("rnd_dagger", [[20, 20], [60, 60], [100, 100]], [[40, 40], [40, 40]],
               [[0.0, 0.0], [0.4, 0.4], [0.8, 0.8]])
    b = result("dagger", [[20, 20], [60, 60], [80, 80]], [[40, 40], [20, 20]],
               [[0.0, 0.0], [0.2, 0.2], [0.6, 0.6]], quota=20)
    table = report.table_markdown({("pointreach", "rnd_dagger"): a, ("pointreach", "dagger"): b}, "tiny")
    assert "**pointreach** at dataset size 80:" in table
    assert "| RND-DAgger | 0.600 ± 0.000 |" in table  # halfway between 0.4 (60) and 0.8 (100)
