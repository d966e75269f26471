"""RaceCar: geometry, physics invariants, lap rules, oracle success, protocol conformance."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from matplotlib.path import Path

from envs.racecar import RaceCar, make_expert, render_session
from envs.racecar.env import RAY_ANGLES_DEG
from envs.racecar.physics import CarState

ENV = RaceCar()
TRACK = ENV.track
K = len(TRACK.cp_s)
WALL_A = TRACK.walls_a[:-1].astype(np.float64)  # without the far dummy
WALL_B = TRACK.walls_b[:-1].astype(np.float64)
STEP = jax.jit(ENV.step)
VSTEP = jax.jit(jax.vmap(ENV.step))


def _place(state, pos, yaw, speed=0.0, next_cp=None):
    """The state with the car moved (position, heading, speed along the heading)."""
    car: CarState = state.pipeline_state
    vel = speed * jnp.array([np.cos(yaw), np.sin(yaw)], jnp.float32)
    car = car.replace(pos=jnp.asarray(pos, jnp.float32), yaw=jnp.float32(yaw), vel=vel)
    if next_cp is not None:
        car = car.replace(next_cp=jnp.int32(next_cp))
    return state.replace(pipeline_state=car)


def _min_wall_distance(pos: np.ndarray) -> np.ndarray:
    """[P] distance from points [P, 2] to the nearest wall or pillar side (float64)."""
    e = WALL_B - WALL_A
    rel = pos[:, None, :] - WALL_A[None]
    t = np.clip(np.sum(rel * e, -1) / np.sum(e * e, -1), 0.0, 1.0)
    return np.linalg.norm(rel - t[..., None] * e, axis=-1).min(axis=1)


def _keys(*pressed: str) -> jax.Array:
    return jnp.array([k in pressed for k in ("fwd", "back", "left", "right")], jnp.float32)


# --- geometry -------------------------------------------------------------------------
def test_raycasts_equal_brute_force_reference():
    key = jax.random.key(0)
    states = jax.jit(jax.vmap(ENV.reset_perturbed))(jax.random.split(key, 64))
    pos = np.asarray(states.pipeline_state.pos, np.float64)
    yaw = np.asarray(jax.random.uniform(jax.random.key(1), (64,), minval=-np.pi, maxval=np.pi), np.float64)
    got = np.asarray(jax.jit(jax.vmap(ENV.raycasts))(jnp.asarray(pos, jnp.float32), jnp.asarray(yaw, jnp.float32)))
    # Reference: solve [d, -e] [t, u]^T = a - p for every (pose, ray, segment), float64.
    ang = yaw[:, None] + np.deg2rad(RAY_ANGLES_DEG)[None]  # [P, R]
    d = np.stack([np.cos(ang), np.sin(ang)], -1)  # [P, R, 2]
    e = WALL_B - WALL_A  # [M, 2]
    mat = np.stack([np.broadcast_to(d[:, :, None, :], d.shape[:2] + e.shape),
                    np.broadcast_to(-e[None, None], d.shape[:2] + e.shape)], axis=-1)  # [P, R, M, 2, 2]
    rhs = np.broadcast_to(WALL_A[None, None] - pos[:, None, None, :], mat.shape[:-1])
    det = np.linalg.det(mat)
    ok = np.abs(det) > 1e-9
    sol = np.zeros(rhs.shape)
    sol[ok] = np.linalg.solve(mat[ok], rhs[ok][..., None])[..., 0]
    t, u = sol[..., 0], sol[..., 1]
    hit = ok & (t >= 0) & (u >= 0) & (u <= 1)
    want = np.minimum(np.where(hit, t, np.inf).min(axis=-1), ENV.params.ray_range)
    np.testing.assert_allclose(got, want, atol=2e-3, rtol=1e-4)
    assert (want < ENV.params.ray_range).mean() > 0.5  # the poses do see walls


def test_reset_perturbed_is_on_track_and_clear():
    states = jax.jit(jax.vmap(ENV.reset_perturbed))(jax.random.split(jax.random.key(3), 256))
    pos = np.asarray(states.pipeline_state.pos, np.float64)
    assert _min_wall_distance(pos).min() > ENV.params.radius + 0.1
    assert Path(TRACK.left_wall).contains_points(pos).all()
    assert not Path(TRACK.right_wall).contains_points(pos).any()
    assert not Path(TRACK.pillar).contains_points(pos).any()
    s = np.asarray(states.pipeline_state.s)
    nxt = np.asarray(states.pipeline_state.next_cp)
    want = np.array([np.argmax(TRACK.cp_s > x) if (TRACK.cp_s > x).any() else 0 for x in s])
    np.testing.assert_array_equal(nxt, want)
    assert np.ptp(s) > 0.8 * TRACK.length  # spread over the whole lap


# --- physics invariants ---------------------------------------------------------------
def test_car_never_passes_through_walls_or_pillar():
    """Fuzz: random poses, velocities up to 3 x v_cap in any direction, random keys."""
    n, horizon = 256, 30
    p = ENV.params

    def run(key):
        ks = jax.random.split(key, 5)
        st = jax.vmap(ENV.reset_perturbed)(jax.random.split(ks[0], n))
        ang = jax.random.uniform(ks[1], (n,), maxval=2 * jnp.pi)
        speed = jax.random.uniform(ks[2], (n,), maxval=3.0 * p.v_cap)
        car = st.pipeline_state.replace(
            vel=jnp.stack([speed * jnp.cos(ang), speed * jnp.sin(ang)], -1),
            yaw=jax.random.uniform(ks[3], (n,), minval=-jnp.pi, maxval=jnp.pi),
            yaw_rate=3.0 * jax.random.normal(ks[4], (n,)))
        st = st.replace(pipeline_state=car)

        def body(st, k):
            a = (jax.random.uniform(k, (n, 4)) < 0.5).astype(jnp.float32)
            st = jax.vmap(ENV.step)(st, a)
            return st, st.pipeline_state.pos

        _, pos = jax.lax.scan(body, st, jax.random.split(key, horizon))
        return pos

    pos = np.asarray(jax.jit(run)(jax.random.key(7)), np.float64).reshape(-1, 2)
    assert Path(TRACK.left_wall).contains_points(pos).all(), "a car left the circuit"
    assert not Path(TRACK.right_wall).contains_points(pos).any(), "a car crossed the inner wall"
    assert not Path(TRACK.pillar).contains_points(pos).any(), "a car went into the pillar"
    # The disc may overlap a wall by a few centimetres during a contact, never more.
    assert _min_wall_distance(pos).min() > p.radius - 0.15


def test_ramp_launches_toward_the_pillar_and_the_pillar_is_solid():
    st = _place(ENV.reset(jax.random.key(0)), TRACK.start_point, np.pi / 2)  # centre of the start line
    airborne, speeds, ys = [], [], []
    for _ in range(60):
        st = STEP(st, _keys("fwd"))
        airborne.append(float(st.pipeline_state.airborne))
        speeds.append(float(st.metrics["speed"]))
        ys.append(float(st.pipeline_state.pos[1]))
    assert sum(airborne) >= 5  # a jump of half a second or more off the ramp's lip
    pillar_face = TRACK.pillar[:, 1].min()
    assert max(ys) <= pillar_face - ENV.params.radius + 0.1  # stopped by the pillar
    assert max(speeds) > 15.0 and speeds[-1] < 3.0
    assert float(st.pipeline_state.wall_hits) > 0


def test_speed_bumps_slow_the_car():
    def coast(i: int) -> float:
        """Speed after coasting 1 s at 20 m/s from 12 m before track coordinate ``i``."""
        yaw = float(np.arctan2(TRACK.ref_tangent[i, 1], TRACK.ref_tangent[i, 0]))
        st = _place(ENV.reset(jax.random.key(0)), TRACK.ref_xy[i - 12], yaw, speed=20.0)
        for _ in range(10):
            st = STEP(st, _keys())
        return float(st.metrics["speed"])

    bump = 508  # a bump on the bottom straight (track.BUMPS)
    flat = 200  # the flat middle of the top straight
    assert coast(flat) - coast(bump) > 1.5


def test_too_much_steering_at_speed_spins_the_car():
    st = _place(ENV.reset(jax.random.key(0)), (40.0, 118.0), 0.0, speed=25.0)
    for _ in range(12):
        st = STEP(st, _keys("fwd", "left"))
    car = st.pipeline_state
    c, s = np.cos(float(car.yaw)), np.sin(float(car.yaw))
    lateral = -float(car.vel[0]) * s + float(car.vel[1]) * c
    assert abs(lateral) > 8.0  # sliding sideways
    assert float(car.yaw) > 1.0  # and rotated past 57 degrees in 1.2 s


# --- lap rules ------------------------------------------------------------------------
def _drive_over_finish(next_cp: int, steps: int = 12):
    t = TRACK.start_tangent
    pos = TRACK.start_point - 8.0 * t
    st = _place(ENV.reset(jax.random.key(0)), pos, float(np.arctan2(t[1], t[0])), speed=10.0, next_cp=next_cp)
    succ, done = [], []
    for _ in range(steps):
        st = STEP(st, _keys("fwd"))
        succ.append(float(st.info["success"]))
        done.append(float(st.done))
    return st, np.array(succ), np.array(done)


def test_lap_counts_when_all_checkpoints_were_crossed_in_order():
    st, succ, done = _drive_over_finish(next_cp=0)
    assert succ.sum() == 1.0 and done[np.argmax(succ)] == 1.0  # success on the step that ends it
    assert float(st.pipeline_state.next_cp) == 1


@pytest.mark.parametrize("missing", [K - 1, 5])
def test_lap_does_not_count_with_a_checkpoint_missing(missing):
    st, succ, done = _drive_over_finish(next_cp=missing)
    assert succ.sum() == 0.0 and done.sum() == 0.0
    assert int(st.pipeline_state.next_cp) == missing


def test_checkpoints_out_of_order_and_backwards_do_not_count():
    base = ENV.reset(jax.random.key(0))
    # Skipping ahead: crossing checkpoint 5 while checkpoint 1 is next does nothing.
    k = 5
    p5, t5 = TRACK.cp_point[k], TRACK.cp_tangent[k]
    st = _place(base, p5 - 6.0 * t5, float(np.arctan2(t5[1], t5[0])), speed=12.0, next_cp=1)
    for _ in range(10):
        st = STEP(st, _keys("fwd"))
    assert int(st.pipeline_state.next_cp) == 1 and float(st.metrics["checkpoints"]) == 0.0
    # Backwards: reversing over the finish line is no crossing, even when it is the next one.
    yaw0 = float(np.arctan2(TRACK.start_tangent[1], TRACK.start_tangent[0]))
    ahead = TRACK.start_point + 3.0 * TRACK.start_tangent
    st = _place(base, ahead, yaw0, next_cp=0)
    for _ in range(25):
        st = STEP(st, _keys("back"))
        assert float(st.info["success"]) == 0.0
    assert float(np.dot(np.asarray(st.pipeline_state.pos) - TRACK.start_point, TRACK.start_tangent)) < -3.0
    assert int(st.pipeline_state.next_cp) == 0
    # A fresh lap (checkpoint 1 next): back over the line and forward over it again: no lap.
    st = _place(base, ahead, yaw0, next_cp=1)
    for keys in [_keys("back")] * 25 + [_keys("fwd")] * 30:
        st = STEP(st, keys)
        assert float(st.info["success"]) == 0.0
    assert float(np.dot(np.asarray(st.pipeline_state.pos) - TRACK.start_point, TRACK.start_tangent)) > 3.0
    assert int(st.pipeline_state.next_cp) == 1


def test_stuck_and_timeout_end_the_episode_failed():
    st = ENV.reset(jax.random.key(0))
    done_at = None
    for t in range(ENV.params.stuck_steps + 5):
        st = STEP(st, _keys())  # nobody drives: no checkpoint
        if float(st.done) == 1.0:
            done_at = t + 1
            break
    assert done_at == ENV.params.stuck_steps and float(st.info["success"]) == 0.0
    # Timeout: a car driven well (by the oracle) but 3 decisions short of the time limit.
    expert = make_expert(ENV)
    st = ENV.reset(jax.random.key(0))
    st = st.replace(pipeline_state=st.pipeline_state.replace(t=jnp.int32(ENV.params.max_steps - 3)))
    for t in range(3):
        st = STEP(st, expert(st, jax.random.key(t)))
        assert float(st.done) == (1.0 if t == 2 else 0.0)
    assert float(st.info["success"]) == 0.0


# --- oracle ---------------------------------------------------------------------------
N_ORACLE = 64  # episodes from each start distribution


def _oracle_episodes(n: int):
    """n episodes from reset, n from reset_perturbed, each to its first done.

    Returns [2n] arrays: success, length, frames with risk > 1, checkpoints crossed.
    """
    expert = make_expert(ENV)

    def run(key):
        keys = jax.random.split(key, 2 * n)
        st0 = jax.vmap(ENV.reset)(keys[:n])
        st1 = jax.vmap(ENV.reset_perturbed)(keys[n:])
        st = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), st0, st1)
        zeros = jnp.zeros(2 * n, jnp.float32)

        def cond(carry):
            _, alive, t, *_ = carry
            return jnp.any(alive) & (t < ENV.params.max_steps)

        def body(carry):
            st, alive, t, succ, length, risky = carry
            ns = jax.vmap(ENV.step)(st, jax.vmap(expert)(st, keys))
            ns = jax.tree.map(lambda a, b: jnp.where(alive.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), ns, st)
            succ = succ + ns.info["success"] * alive
            length = length + alive
            risky = risky + ((ns.info["risk"] > 1.0) & alive)
            return ns, alive & (ns.done < 0.5), t + 1, succ, length, risky

        init = (st, jnp.ones(2 * n, bool), jnp.int32(0), zeros, zeros, zeros)
        st, _, _, succ, length, risky = jax.lax.while_loop(cond, body, init)
        return succ, length, risky, st.metrics["checkpoints"]

    return tuple(np.asarray(x) for x in jax.jit(run)(jax.random.key(11)))


@pytest.fixture(scope="module")
def oracle_runs():
    return _oracle_episodes(N_ORACLE)


def test_oracle_completes_laps_from_the_start_line(oracle_runs):
    succ, length, risky, cps = (x[:N_ORACLE] for x in oracle_runs)
    assert succ.mean() >= 0.95  # target 0.97
    # A full lap crosses the K checkpoints once each, and takes a few hundred decisions.
    assert (cps[succ > 0] == K).all()
    assert 200 <= length[succ > 0].mean() <= 450
    # The oracle drives calmly: the simulated human rarely wants to take over.
    assert risky.sum() / length.sum() < 0.05


def test_oracle_recovers_from_perturbed_states(oracle_runs):
    succ, length, _, _ = (x[N_ORACLE:] for x in oracle_runs)
    assert succ.mean() >= 0.88  # target 0.90


# --- protocol -------------------------------------------------------------------------
def test_reset_and_step_trace_once_give_finite_outputs_with_fixed_structure():
    env = RaceCar()

    @jax.jit
    @chex.assert_max_traces(n=1)
    def reset(key):
        return env.reset(key)

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(state, action):
        return env.step(state, action)

    st0 = reset(jax.random.key(0))
    st = st0
    for t in range(8):
        st = step(st, (jax.random.uniform(jax.random.key(t), (4,)) < 0.5).astype(jnp.float32))
        chex.assert_tree_all_finite(st)
    st = reset(jax.random.key(1))  # no re-trace
    assert jax.tree.structure(st0) == jax.tree.structure(st)
    chex.assert_trees_all_equal_shapes_and_dtypes(st0, st)
    assert st.obs.shape == (22,) and st.obs.dtype == jnp.float32
    assert env.observation_size == 22 and env.action_size == 4
    for k, shape in (("success", ()), ("risk", ()), ("pos", (2,))):
        assert st.info[k].shape == shape and st.info[k].dtype == jnp.float32
    assert st.done.dtype == jnp.float32 and st.reward.dtype == jnp.float32


def test_observation_is_normalised_on_an_oracle_lap():
    expert = make_expert(ENV)

    def run(key):
        st = ENV.reset(key)

        def body(st, _):
            st = ENV.step(st, expert(st, key))
            return st, st.obs

        return jax.lax.scan(body, st, None, length=300)[1]

    obs = np.asarray(jax.jit(run)(jax.random.key(5)))
    assert obs.shape == (300, 22)
    assert np.abs(obs).max() <= 1.6
    rays = obs[:, 15:]
    assert rays.min() >= 0.0 and rays.max() <= 1.0
    np.testing.assert_allclose(obs[:, 9:15:2] ** 2 + obs[:, 10:15:2] ** 2, 1.0, atol=1e-5)  # cos^2 + sin^2


def test_risk_flags_danger():
    base = ENV.reset(jax.random.key(0))
    t = TRACK.start_tangent
    yaw = float(np.arctan2(t[1], t[0]))
    backwards = _place(base, TRACK.start_point + 20 * t, yaw + np.pi)
    backwards = STEP(backwards, _keys())
    assert float(backwards.info["risk"]) > 1.0
    n = np.array([-t[1], t[0]])
    wall_side = _place(base, TRACK.start_point + 20 * t + (TRACK.width / 2 - 1.1) * n, yaw, speed=5.0)
    wall_side = STEP(wall_side, _keys())
    assert float(wall_side.info["risk"]) > 1.0
    calm = STEP(_place(base, TRACK.start_point + 20 * t - 3.0 * n, yaw, speed=8.0), _keys("fwd"))
    assert float(calm.info["risk"]) < 1.0


def test_wrong_action_shape_is_a_clear_error():
    st = ENV.reset(jax.random.key(0))
    with pytest.raises(ValueError, match=r"^RaceCar\.step: action has shape \(3,\), expected \(4,\) "
                                         r"\(one env; vmap for a batch\)$"):
        ENV.step(st, jnp.zeros(3))
    with pytest.raises(ValueError, match=r"action has shape \(2, 4\)"):
        ENV.step(st, jnp.zeros((2, 4)))


def test_render_session_writes_a_png(tmp_path):
    t_len, b = 50, 3
    pos = np.broadcast_to(TRACK.ref_xy[:t_len, None, :], (t_len, b, 2))
    expert = np.zeros((t_len, b), bool)
    expert[10:20] = True
    done = np.zeros((t_len, b), bool)
    done[30] = True
    path = tmp_path / "session.png"
    render_session(pos, expert, done, str(path), title="test", env=ENV)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match="expected"):
        render_session(pos, expert[:, :2], done, str(path))


def test_substeps_in_a_loop_drive_the_laps_the_unrolled_substeps_drive():
    """``RaceCarParams.substep_loop`` changes how XLA compiles a decision, not the game:
    oracle laps from perturbed starts end on the same frames with the same rewards, and the
    observations agree to float rounding (grown over 200 decisions: under 1e-3)."""
    from envs.racecar import RaceCarParams
    runs = []
    for loop in (True, False):
        env = RaceCar(RaceCarParams(substep_loop=loop))
        expert = make_expert(env)

        def run(key, env=env, expert=expert):
            s = jax.vmap(env.reset_perturbed)(jax.random.split(key, 16))

            def frame(s, k):
                s = jax.vmap(env.step)(s, jax.vmap(expert)(s, jax.random.split(k, 16)))
                return s, (s.obs, s.done, s.reward)
            return jax.lax.scan(frame, s, jax.random.split(key, 200))[1]
        runs.append(jax.jit(run)(jax.random.key(3)))
    (obs_l, done_l, rew_l), (obs_u, done_u, rew_u) = runs
    assert np.asarray(done_l).sum() > 0  # the comparison covers episode ends
    np.testing.assert_array_equal(done_l, done_u)
    np.testing.assert_array_equal(rew_l, rew_u)
    np.testing.assert_allclose(obs_l, obs_u, atol=1e-3)
    # the default: the loop on a CPU backend (one substep in the step's jaxpr), unrolled elsewhere
    assert RaceCar().params.substep_loop is None
    state = ENV.reset(jax.random.key(0))
    scans = lambda env: str(jax.make_jaxpr(env.step)(state, jnp.zeros(4))).count("scan[")
    assert scans(RaceCar(RaceCarParams(substep_loop=True))) == 1
    assert scans(RaceCar(RaceCarParams(substep_loop=False))) == 0
    assert scans(ENV) == (1 if jax.default_backend() == "cpu" else 0)
