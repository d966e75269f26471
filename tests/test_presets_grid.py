"""The benchmark's defaults: Table 4, except where our grid search replaced a value."""

import pytest

from experiments import presets


def test_racecar_rnd_lambda_comes_from_our_grid_search():
    _, dyn = presets.method_settings("racecar", "rnd_dagger", "paper")
    assert dyn["lambda_factor"] == 6.0  # Table 4 gives 2.0
    assert presets.ENV_SPECS["racecar"].table4["rnd_dagger"]["lambda_factor"] == 2.0
    src = presets.hyperparameter_sources("racecar", "rnd_dagger")
    assert list(src) == ["lambda_factor"] and src["lambda_factor"].endswith("lambda_racecar_paper.log")


def test_other_envs_and_methods_keep_table4():
    for env in ("maze", "halfcheetah"):
        assert presets.method_settings(env, "rnd_dagger", "paper")[1]["lambda_factor"] == 2.0
        assert presets.hyperparameter_sources(env, "rnd_dagger") == {}
    assert presets.hyperparameter_sources("racecar", "lazy_dagger") == {}
    _, dyn = presets.method_settings("racecar", "lazy_dagger", "paper")
    assert dyn["lazy_beta_h_factor"] == 1.5 and dyn["min_expert_time"] == 0


def test_method_groups():
    methods = ["bc", "dagger", "ensemble_dagger", "rnd_dagger"]
    assert presets.method_groups(methods) == [["bc", "dagger", "rnd_dagger"], ["ensemble_dagger"]]
    assert presets.method_groups(methods, "per-env") == [methods]
    assert presets.method_groups(["ensemble_dagger"]) == [["ensemble_dagger"]]
    with pytest.raises(ValueError, match=r"^programs 'all': allowed: split, per-env$"):
        presets.method_groups(methods, "all")
