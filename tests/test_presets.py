"""The benchmark's defaults: Table 4 (``OVERRIDES`` says where and why not), and the
collection protocol of every preset (whole episodes, a derived step cap)."""

import pytest

from experiments.runner import presets


def test_table4_except_the_overrides():
    for env in ("racecar", "maze", "halfcheetah"):
        assert presets.method_settings(env, "rnd_dagger", "paper")[1]["lambda_factor"] == 2.0
        assert presets.hyperparameter_sources(env, "rnd_dagger") == {}
    _, dyn = presets.method_settings("racecar", "lazy_dagger", "paper")
    assert dyn["lazy_beta_h_factor"] == 1.5 and dyn["min_expert_time"] == 0
    # Table 4's 0 would turn Lazy-DAgger's only trigger off on HalfCheetah
    assert presets.ENV_SPECS["halfcheetah"].table4["lazy_dagger"]["lazy_beta_h_factor"] == 0.0
    _, dyn = presets.method_settings("halfcheetah", "lazy_dagger", "paper")
    assert dyn["lazy_beta_h_factor"] == 1.0 and dyn["lazy_divider"] == 1.5
    src = presets.hyperparameter_sources("halfcheetah", "lazy_dagger")
    assert list(src) == ["lazy_beta_h_factor"] and "smallest non-zero" in src["lazy_beta_h_factor"]
    # Ensemble-DAgger keeps chi factor 0: under zero_factor 'off' it gates on tau alone
    assert presets.method_settings("halfcheetah", "ensemble_dagger", "paper")[1]["ensemble_chi_factor"] == 0.0


@pytest.mark.parametrize("env", presets.ENVS)
@pytest.mark.parametrize("preset", ["quick", "paper"])
def test_presets_collect_whole_episodes(env, preset):
    """B <= T / episode length (DAgger's T labels are whole episodes); the step cap is
    STEP_CAP_FACTOR x T / B frames per env (HalfCheetah: 10 x at paper, 2 x at quick). The
    paper preset runs one env's episodes in turn (B = 1), computed side by side."""
    static, _ = presets.method_settings(env, "dagger", preset)
    b, t = static["n_envs"], static["samples_per_iteration"]
    length = presets.ENV_SPECS[env].episode_length
    assert b * length <= t and static["episode_limit"] == length
    factor = {"paper": 10, "quick": 2}[preset] if env == "halfcheetah" else presets.STEP_CAP_FACTOR
    cap = static["max_steps_per_iteration"]
    assert cap == factor * -(-t // b)
    if preset == "paper":
        assert b == 1 and 1 <= static["wave_width"] == min(presets.WAVE_WIDTH, cap // length)
    else:
        assert static.get("wave_width", 0) == 0


def test_protocol_overrides_reach_the_config():
    static, _ = presets.method_settings("racecar", "rnd_dagger", "quick",
                                        {"zero_factor": "literal", "threshold_rows": "train"})
    assert (static["zero_factor"], static["threshold_rows"]) == ("literal", "train")


def test_method_groups():
    methods = ["bc", "dagger", "ensemble_dagger", "rnd_dagger"]
    assert presets.method_groups(methods) == [["bc", "dagger", "rnd_dagger"], ["ensemble_dagger"]]
    assert presets.method_groups(methods, "per-env") == [methods]
    assert presets.method_groups(["ensemble_dagger"]) == [["ensemble_dagger"]]
    with pytest.raises(ValueError, match=r"^programs 'all': allowed: split, per-env$"):
        presets.method_groups(methods, "all")


def test_dagger_finishes_episodes_at_the_paper_presets_collection():
    """RaceCar at the paper preset's collection (small fits, one round, one seed): DAgger's
    round labels whole laps, one after another, computed side by side."""
    import numpy as np
    from rnd_dagger_jax import HyperParams, SessionConfig, make_session, metrics_to_numpy, run_seeds, seed_keys
    static, dyn = presets.method_settings("racecar", "dagger", "paper")
    # 8 episodes side by side instead of the preset's 64: the same round (the width changes
    # no result: tests/core/test_protocol_fair.py), less work for a CPU
    static.update(n_iterations=1, bc_updates_initial=50, bc_updates=50, n_eval_episodes=2,
                  eval_steps=10, policy_hidden=(32,), wave_width=8)
    env, expert = presets.ENV_SPECS["racecar"].build()
    hp = HyperParams.create(**dyn)
    session = make_session(env, expert, SessionConfig(method="dagger", **static), hp)
    _, hist = run_seeds(session, hp, seed_keys(0, 1))
    m = metrics_to_numpy(hist)
    t = static["samples_per_iteration"]
    assert static["n_envs"] == 1
    assert int(m["labels_added"][1, 0]) == t and int(m["collection_steps"][1, 0]) == t
    # round 1 drives with beta0^0 = 1 (the expert): laps of ~380 decisions end in success,
    # one after another: T = 2,000 labels are 5 whole laps and part of a sixth
    assert int(m["episodes_finished"][1, 0]) >= 3
    assert int(m["episodes_started"][1, 0]) - int(m["episodes_finished"][1, 0]) in (0, 1)
    assert 300 < int(m["frame_reached"][1, 0]) <= presets.ENV_SPECS["racecar"].episode_length
    assert np.all(m["episodes_started"][1] >= m["episodes_finished"][1])
