"""Bad input: a ValueError naming the field, the value and what is allowed, before compiling."""

import jax.numpy as jnp
import pytest

from envs.toy import PointReach, make_expert
from rnd_dagger_jax import spaces
from rnd_dagger_jax.config import HyperParams, SessionConfig
from rnd_dagger_jax.session import make_session

ENV = PointReach("box")
EXPERT = make_expert(ENV)


def cfg(**kw):
    base = dict(method="rnd_dagger", action_space=spaces.Box(2), n_envs=4,
                samples_per_iteration=50, n_iterations=2, initial_steps=10)
    base.update(kw)
    return SessionConfig(**base)


def error_of(config=None, hp=None, env=ENV, expert=EXPERT):
    with pytest.raises(ValueError) as e:
        make_session(env, expert, config or cfg(), hp)
    return str(e.value)


def test_unknown_method():
    assert error_of(cfg(method="rnd-dagger")) == (
        "SessionConfig.method = 'rnd-dagger' is not a known method; allowed: bc, dagger, "
        "lazy_dagger, ensemble_dagger, hg_dagger, rnd_dagger, any")


@pytest.mark.parametrize("value", [0, -5])
def test_non_positive_T(value):
    assert error_of(cfg(samples_per_iteration=value)) == (
        f"SessionConfig.samples_per_iteration = {value} is invalid; allowed: an int > 0")


@pytest.mark.parametrize("value", [0, 2.0, True])
def test_scan_unroll_is_a_positive_int(value):
    assert error_of(cfg(scan_unroll=value)) == (
        f"SessionConfig.scan_unroll = {value!r} is invalid; allowed: an int > 0")


@pytest.mark.parametrize("name", ["bc_updates_initial", "rnd_updates_initial"])
def test_first_fit_updates(name):
    assert error_of(cfg(**{name: 0})) == (
        f"SessionConfig.{name} = 0 is invalid; allowed: None or an int > 0")


def test_negative_W():
    assert error_of(hp=HyperParams.create(min_expert_time=-1)) == (
        "HyperParams.min_expert_time = -1 is invalid; allowed: an int >= 0")


@pytest.mark.parametrize("value", [-1.0, float("nan")])
def test_negative_or_nan_factor(value):
    msg = error_of(hp=HyperParams.create(lambda_factor=value))
    assert msg.startswith("HyperParams.lambda_factor = ")
    assert msg.endswith("is invalid; allowed: finite values >= 0")


def test_grid_with_one_bad_point_is_refused():
    hp = HyperParams.create(ensemble_tau_factor=jnp.array([1.0, -2.0]))
    assert error_of(hp=hp) == (
        "HyperParams.ensemble_tau_factor = [1.0, -2.0] is invalid; allowed: finite values >= 0")


def test_lazy_divider_below_one():
    assert "HyperParams.lazy_divider = 0.5 is invalid" in error_of(hp=HyperParams.create(lazy_divider=0.5))


def test_capacity_too_small():
    assert error_of(cfg(capacity=100)) == (
        "SessionConfig.capacity = 100 is too small; allowed: an int >= initial dataset + "
        "K x T = 40 + 2 x 50 = 140")


def test_expert_action_of_wrong_shape():
    bad = lambda state, key: jnp.zeros((3,))
    assert error_of(expert=bad) == (
        "expert(state, key) returned an action of shape (3,); expected (2,) for "
        "action_space Box(size=2)")


def test_observation_size_mismatch():
    assert error_of(cfg(obs_size=17)) == (
        "SessionConfig.obs_size = 17 does not match the env's observation size 4; allowed: 4 or None")


def test_action_space_size_mismatch():
    assert error_of(cfg(action_space=spaces.Keys(4))) == (
        "SessionConfig.action_space has size 4 but env.action_size is 2")


def test_unknown_hyperparameter():
    with pytest.raises(ValueError, match=r"HyperParams: unknown field\(s\) \['lamda_factor'\]"):
        HyperParams.create(lamda_factor=2.0)


def test_env_rejects_wrong_action_shape():
    import jax
    s = ENV.reset(jax.random.key(0))
    with pytest.raises(ValueError, match=r"PointReach.step: action has shape \(3,\), expected \(2,\)"):
        ENV.step(s, jnp.zeros(3))


def test_bad_space():
    assert error_of(cfg(action_space="box")).startswith("action_space = 'box' is not an action space")


def test_any_method_needs_a_method_index():
    assert error_of(cfg(method="any"), hp=HyperParams.create()) == (
        "HyperParams.method = -1 is invalid for SessionConfig.method = 'any'; allowed: indices "
        "0..5 of bc, dagger, lazy_dagger, ensemble_dagger, hg_dagger, rnd_dagger")
    with pytest.raises(ValueError, match="HyperParams.method = 'rnd' is not a known method"):
        HyperParams.create(method="rnd")


def test_any_methods_are_checked():
    assert error_of(cfg(any_methods=("dagger",))) == (
        "SessionConfig.any_methods = ('dagger',) is invalid for method 'rnd_dagger'; allowed: "
        "None (any_methods is for method = 'any')")
    assert error_of(cfg(method="any", any_methods=("dagger", "rnd"))) == (
        "SessionConfig.any_methods = ('dagger', 'rnd') is invalid; allowed: None or a non-empty "
        "tuple of distinct names from bc, dagger, lazy_dagger, ensemble_dagger, hg_dagger, rnd_dagger")
    assert error_of(cfg(method="any", any_methods=("dagger", "ensemble_dagger")),
                    hp=HyperParams.create(method="rnd_dagger")) == (
        "HyperParams.method = 5 is invalid for SessionConfig.any_methods = ('dagger', 'ensemble_dagger'); "
        "allowed: indices [1, 3] of bc, dagger, lazy_dagger, ensemble_dagger, hg_dagger, rnd_dagger")


def test_a_program_without_rnd_dagger_computes_no_rnd():
    """``any_methods`` without RND-DAgger: no window in the dataset, the RND predictor left
    at its init, the RND measure 0; with it, all three are there."""
    import jax
    from rnd_dagger_jax import seed_keys
    hp = HyperParams.create(method="dagger")
    sizes = {}
    for methods in (("dagger", "ensemble_dagger"), ("dagger", "rnd_dagger")):
        c = cfg(method="any", any_methods=methods, history_length=2, bc_updates=20, rnd_updates=20,
                n_eval_episodes=2, eval_steps=10, ensemble_size=2)
        session = make_session(ENV, EXPERT, c, hp)
        s0, m0 = jax.jit(session.init)(hp, seed_keys(0, 1)[0])
        s1, _ = jax.jit(session.iterate)(hp, s0)
        sizes[methods] = s1.buffer.rnd_input.shape[-1]
        moved = any(bool(jnp.any(a != b)) for a, b in zip(jax.tree.leaves(s0.rnd.predictor.params),
                                                          jax.tree.leaves(s1.rnd.predictor.params)))
        assert moved == ("rnd_dagger" in methods)
        assert (float(s1.thresholds.lam) > 0) == ("rnd_dagger" in methods)
    assert sizes == {("dagger", "ensemble_dagger"): 0, ("dagger", "rnd_dagger"): 3 * 4}


def test_goal_slices_are_checked():
    assert error_of(cfg(goal_slice=(0, 2))) == (
        "SessionConfig.goal_slice and achieved_slice must be given together; got goal_slice = "
        "(0, 2), achieved_slice = None")
    assert error_of(cfg(goal_slice=(2, 4), achieved_slice=(0, 1))) == (
        "SessionConfig.goal_slice = (2, 4) and achieved_slice = (0, 1) must have the same length")
    assert error_of(cfg(goal_slice=(2, 6), achieved_slice=(0, 4))) == (
        "SessionConfig.goal_slice = (2, 6) / achieved_slice = (0, 4) reach past the observation size 4")
    assert error_of(hp=HyperParams.create(hindsight_prob=1.5)) == (
        "HyperParams.hindsight_prob = 1.5 is invalid; allowed: 0 <= p <= 1")
