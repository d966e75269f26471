"""The benchmark's defaults: Table 4 (``OVERRIDES`` says where and why not), and the
collection protocol of every preset (whole episodes, a derived step cap)."""

import pytest

from experiments import presets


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
    """B <= T / episode length (DAgger's T labels are whole episodes) and the step cap is
    STEP_CAP_FACTOR x T / B frames per env."""
    static, _ = presets.method_settings(env, "dagger", preset)
    b, t = static["n_envs"], static["samples_per_iteration"]
    assert b * presets.ENV_SPECS[env].episode_length <= t
    assert static["max_steps_per_iteration"] == presets.STEP_CAP_FACTOR * -(-t // b)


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
