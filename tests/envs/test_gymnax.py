"""Real gymnax envs (as pip installs gymnax: the range pinned in pyproject's ``test`` extra)
through ``GymnaxAdapter`` and the public API: episodes end at the time limit, Discrete
actions are keys, a Box keeps its bounds, signals the env lacks are errors, datasets grow by
exactly T a round, and each program compiles once."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnax = pytest.importorskip("gymnax")

from envs.protocol import GymnaxAdapter  # noqa: E402
from rnd_dagger_jax import HyperParams, SessionConfig, make_session, run_seeds, seed_keys, spaces  # noqa: E402


def pendulum(steps=20):
    env, params = gymnax.make("Pendulum-v1")
    return GymnaxAdapter(env, params.replace(max_steps_in_episode=steps))


def cartpole(steps=15):
    env, params = gymnax.make("CartPole-v1")
    return GymnaxAdapter(env, params.replace(max_steps_in_episode=steps))


def pendulum_expert(s, key):
    """Energy swing-up, PD hold near the top; torque in [-2, 2] (gymnax's own state)."""
    th = ((s.theta + jnp.pi) % (2 * jnp.pi)) - jnp.pi
    energy = 0.5 * s.theta_dot ** 2 + 15.0 * (jnp.cos(th) - 1.0)
    swing = -0.5 * energy * jnp.sign(s.theta_dot + 1e-3)
    hold = -(12.0 * th + 2.5 * s.theta_dot)
    return jnp.clip(jnp.where(jnp.cos(th) > 0.9, hold, swing), -2.0, 2.0)[None]


def cartpole_expert(s, key):
    return (s.theta + 0.5 * s.theta_dot + 0.05 * s.x + 0.2 * s.x_dot > 0).astype(jnp.int32)


def small(method, space, **kw):
    base = dict(method=method, action_space=space, n_envs=4, samples_per_iteration=80, n_iterations=2,
                initial_steps=20, policy_hidden=(32,), bc_updates=30, rnd_updates=30, bc_batch_size=64,
                rnd_batch_size=64, n_eval_episodes=4, eval_steps=30, task_metric="return")
    return SessionConfig(**{**base, **kw})


def counted(session):
    """The session with its ``init``/``iterate`` counting their traces."""
    n = {"init": 0, "iterate": 0}

    def wrap(name, f):
        def g(*a):
            n[name] += 1
            return f(*a)
        return g
    return session._replace(init=wrap("init", session.init), iterate=wrap("iterate", session.iterate)), n


def test_episodes_end_at_the_time_limit():
    """gymnax 1.x applies the time limit in ``step``, not ``step_env``: the adapter ends the
    episode there itself, and does not auto-reset."""
    env = pendulum(steps=25)
    s = env.reset(jax.random.key(0))

    def body(s, _):
        s = env.step(s, jnp.zeros(1))
        return s, (s.done, s.pipeline_state.env_state.time)
    _, (done, time) = jax.jit(lambda s: jax.lax.scan(body, s, None, length=27))(s)
    assert np.flatnonzero(np.asarray(done)).tolist() == [24, 25, 26]  # from step 25 on
    assert np.asarray(time)[-1] == 27  # no reset inside the adapter
    # gymnax's reset has weak-typed leaves (Python scalars); the adapter's are strong
    raw_env, params = gymnax.make("Pendulum-v1")
    _, raw = raw_env.reset(jax.random.key(0), params)
    assert raw.time.weak_type and raw.last_u.weak_type
    leaves = jax.tree.leaves(jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), 2)))
    assert not any(getattr(x, "weak_type", False) for x in leaves)


def test_spaces_from_the_env():
    pend, cart = pendulum(), cartpole()
    assert spaces.for_env(pend) == spaces.Box(1, (-2.0,), (2.0,))
    assert spaces.for_env(cart) == spaces.Keys(2)
    # Discrete(2): one key per choice, the env gets the argmax; the expert's int -> one-hot
    expert = cart.expert(cartpole_expert)
    s = cart.reset(jax.random.key(3))
    a = expert(s, jax.random.key(0))
    assert a.tolist() in ([1.0, 0.0], [0.0, 1.0])
    assert int(cart.env_action(a)) == int(cartpole_expert(GymnaxAdapter.env_state(s), None))
    # the expert balances the pole until the time limit: return 15 in a 30-step evaluation
    session = make_session(cart, expert, small("dagger", spaces.Keys(2)))
    assert float(session.evaluate_expert(jax.random.key(1))) == 15.0


def test_misuses_name_the_problem():
    pend, cart = pendulum(), cartpole()
    p_exp, c_exp = pend.expert(pendulum_expert), cart.expert(cartpole_expert)

    def error(env, expert, cfg):
        with pytest.raises(ValueError) as e:
            make_session(env, expert, cfg)
        return str(e.value)
    assert error(pend, p_exp, small("dagger", spaces.Box(1))) == (
        "SessionConfig.action_space = Box(size=1) does not have GymnaxAdapter's action bounds low = (-2.0,), "
        "high = (2.0,); allowed: Box(size=1, low=(-2.0,), high=(2.0,)) (spaces.for_env(env))")
    assert error(pend, p_exp, small("dagger", spaces.Keys(1))) == (
        "SessionConfig.action_space = Keys(size=1) has key (Keys) parts but GymnaxAdapter has continuous "
        "actions; allowed: Box(size=1, low=(-2.0,), high=(2.0,)) (spaces.for_env(env))")
    assert error(cart, c_exp, small("dagger", spaces.Box(2))) == (
        "SessionConfig.action_space = Box(size=2) has continuous (Box) parts but GymnaxAdapter has discrete "
        "actions; allowed: Keys(size=2) (spaces.for_env(env))")
    # gymnax envs report neither success nor risk: the adapter does not invent a 0
    assert error(cart, c_exp, small("dagger", spaces.Keys(2), task_metric="success")) == (
        "SessionConfig.task_metric = 'success' needs state.info['success'] from the env; "
        "allowed for this env: 'return'")
    assert error(cart, c_exp, small("hg_dagger", spaces.Keys(2))) == (
        "method 'hg_dagger' needs the env to provide state.info['risk']")


def test_pendulum_dagger_grows_by_T_and_compiles_once():
    """Continuous torque in [-2, 2]: T = 80 labels a round are one 20-step episode of each of
    the 4 envs; one trace of init and of iterate. The expert's torque, scaled by 3, leaves
    [-2, 2]: labels the policy cannot reach, counted per round (D0's in iteration 0) and
    warned."""
    env = pendulum(steps=20)
    expert = env.expert(lambda s, k: 3.0 * pendulum_expert(s, k))  # up to +-6
    session, traces = counted(make_session(env, expert, small("dagger", spaces.for_env(env))))
    with pytest.warns(RuntimeWarning) as w:
        _, hist = run_seeds(session, HyperParams.create(), seed_keys(0, 2))
    assert traces == {"init": 1, "iterate": 1}
    assert [m.dataset_size.tolist() for m in hist] == [[80, 80], [160, 160], [240, 240]]
    assert [m.episodes_finished.tolist() for m in hist[1:]] == [[4, 4], [4, 4]]
    assert np.all(np.isfinite([m.task_performance for m in hist]))
    counts = [m.labels_out_of_bounds.tolist() for m in hist]
    assert all(0 < c <= 80 for cs in counts for c in cs)
    assert [str(x.message) for x in w] == [
        f"round {i}: {sum(c)} labels outside the action space Box(size=1, low=(-2.0,), high=(2.0,)) (the "
        f"policy cannot reach them) (labels_out_of_bounds, in 2 of 2 seeds)" for i, c in enumerate(counts)]
