"""The library's public entry points called from other code: ``run_seeds`` checks its
HyperParams (one point, ranges, integer fields) and keys before compiling, ``seed_keys``
refuses an empty batch, and a round that went wrong is never silent (``warnings.warn``)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.toy import PointReach, make_expert
from rnd_dagger_jax import HyperParams, SessionConfig, make_session, run_seeds, seed_keys, spaces
from rnd_dagger_jax.config import strong

ENV = PointReach("box")
EXPERT = make_expert(ENV)


def config(method="dagger", **kw):
    base = dict(method=method, action_space=spaces.Box(2), n_envs=4, samples_per_iteration=50,
                n_iterations=1, initial_steps=10, policy_hidden=(16,), bc_updates=10, rnd_updates=10,
                bc_batch_size=32, rnd_batch_size=32, n_eval_episodes=4, eval_steps=20)
    return SessionConfig(**{**base, **kw})


SESSION = make_session(ENV, EXPERT, config("rnd_dagger"))


def run_error(hp=None, keys=None):
    with pytest.raises(ValueError) as e:
        run_seeds(SESSION, HyperParams.create() if hp is None else hp,
                  seed_keys(0, 2) if keys is None else keys)
    return str(e.value)


GRID = ("allowed: a scalar (one point). For a grid of points, call "
        "rnd_dagger_jax.grid.run_grid(session, grid.stack(points), keys)")


def test_a_grid_shaped_hyperparams_is_refused():
    hp = HyperParams.create(lambda_factor=jnp.array([1.0, 2.0, 3.0]))
    assert run_error(hp) == f"run_seeds: HyperParams.lambda_factor has shape (3,); {GRID}"
    # of the size of n_envs (4): it would have broadcast against the envs, silently
    hp = HyperParams.create(min_expert_time=jnp.array([0, 1, 2, 3]))
    assert run_error(hp) == f"run_seeds: HyperParams.min_expert_time has shape (4,); {GRID}"


def test_ranges_and_integer_fields_are_checked():
    assert run_error(HyperParams(lambda_factor=-1.0)) == (
        "HyperParams.lambda_factor = -1.0 is invalid; allowed: finite values >= 0")
    assert run_error(HyperParams(min_expert_time=-2)) == (
        "HyperParams.min_expert_time = -2 is invalid; allowed: an int >= 0")
    message = "HyperParams.min_expert_time = 2.7 is invalid; allowed: an int (a non-integer value would be truncated)"
    assert run_error(HyperParams(min_expert_time=2.7)) == message
    with pytest.raises(ValueError) as e:
        HyperParams.create(min_expert_time=2.7)
    assert str(e.value) == message
    with pytest.raises(ValueError) as e:
        make_session(ENV, EXPERT, config(), HyperParams(hg_reaction_delay=1.5))
    assert str(e.value) == ("HyperParams.hg_reaction_delay = 1.5 is invalid; allowed: an int "
                            "(a non-integer value would be truncated)")
    assert run_error(HyperParams(lambda_factor=0.0)).startswith(
        "HyperParams.lambda_factor = 0 turns every trigger of 'rnd_dagger' off")
    # an integral float is a count: cast, strong
    hp = strong(HyperParams(min_expert_time=3.0))
    assert hp.min_expert_time.dtype == jnp.int32 and int(hp.min_expert_time) == 3
    assert not hp.lambda_factor.weak_type


def test_keys_are_checked():
    assert run_error(keys=jnp.arange(2)) == (
        "run_seeds: keys must be typed PRNG keys (jax.random.key / seed_keys), got dtype int32")
    assert run_error(keys=jax.random.key(0)) == (
        "run_seeds: keys have shape (); allowed: [S] with S >= 1 (seed_keys(seed, n_seeds))")
    assert run_error(keys=seed_keys(0, 4).reshape(2, 2)) == (
        "run_seeds: keys have shape (2, 2); allowed: [S] with S >= 1 (seed_keys(seed, n_seeds))")
    with pytest.raises(ValueError) as e:
        seed_keys(0, 0)
    assert str(e.value) == "seed_keys: n_seeds = 0 is invalid; allowed: an int >= 1"


def test_box_bounds():
    box = spaces.Box(2, -2.0, (0.0, 4.0))
    out = jnp.array([[0.0, 0.0], [50.0, -50.0]])
    np.testing.assert_allclose(box.mean_action(out), [[-1.0, 1.0], [0.0, -2.0]], atol=1e-6)
    assert box.in_bounds(jnp.array([[-2.0, 4.0], [-2.1, 1.0], [0.0, 4.5]])).tolist() == [True, False, False]
    # [-1, 1] is plain tanh, bit for bit
    assert np.array_equal(spaces.Box(2).mean_action(out), jnp.tanh(out))
    assert spaces.Composite((spaces.Keys(1), spaces.Box(1, 0.0, 2.0))).in_bounds(
        jnp.array([[1.0, 2.0], [0.5, 2.5]])).tolist() == [True, False]
    for bad, msg in ((spaces.Box(2, 1.0, -1.0), "bounds low = (1.0, 1.0) and high = (-1.0, -1.0) are invalid; "
                      "allowed: finite values with low < high in every dimension"),
                     (spaces.Box(2, (0.0,), 1.0), "Box.low = (0.0,) is invalid; allowed: a float or a tuple of 2 floats")):
        with pytest.raises(ValueError) as e:
            make_session(ENV, EXPERT, config(action_space=bad))
        assert str(e.value) == f"action_space part {bad!r}: {msg}"


def test_a_round_that_falls_short_is_warned():
    """An expert that returns NaN has every label refused: D0 (2 seeds x 4 envs x 10 steps)
    is empty, and DAgger's round 1 stops at the 5-step cap with 0 of its 50 labels. The NaN
    action makes the envs' observations NaN after their first frame (8 of 80, 8 of 40
    are finite). Each is a warning with its count; nothing is silent."""
    cfg = config("dagger", max_steps_per_iteration=5)
    expert = lambda state, key: jnp.full((2,), jnp.nan)
    with pytest.warns(RuntimeWarning) as w:
        _, hist = run_seeds(make_session(ENV, expert, cfg), HyperParams.create(), seed_keys(0, 2))
    assert [m.labels_added.tolist() for m in hist] == [[0, 0], [0, 0]]
    assert [m.rejected_nonfinite.tolist() for m in hist] == [[40, 40], [60, 60]]
    refused = "labels refused as non-finite (NaN/inf observation or expert action; rejected_nonfinite)"
    nan_obs = "frames with a non-finite observation (nonfinite_obs, in 2 of 2 seeds)"
    assert [m.nonfinite_obs.tolist() for m in hist] == [[36, 36], [16, 16]]
    assert [str(x.message) for x in w] == [
        f"round 0: 72 {nan_obs}",
        f"round 0: 80 {refused}",
        "round 1: 2 of 2 seeds stopped at the step cap (5 steps per env, SessionConfig.max_steps_per_iteration) "
        "with 0/50 labels",
        f"round 1: 32 {nan_obs}",
        f"round 1: 40 {refused}"]
