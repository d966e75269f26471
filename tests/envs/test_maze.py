"""Tests of the Maze env, its raycasts, motion, planner, oracle and pictures."""

from __future__ import annotations

import heapq
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs.maze import Maze, MazeParams, make_expert, render_session
from envs.maze import layout as layout_lib
from envs.maze.motion import move_disc
from envs.maze.planner import distance_field, move_masks, nav_free_mask, next_hops, MOVE_COST
from envs.maze.raycast import cast_rays


@pytest.fixture(scope="module")
def env():
    return Maze()


@pytest.fixture(scope="module")
def expert(env):
    return make_expert(env)


# -- brute-force references ------------------------------------------------------------


def ray_reference(walls: np.ndarray, pos: np.ndarray, angle: float, max_range: float) -> float:
    """Slab test of the ray against every wall block; nearest entry, clipped."""
    blocks = np.argwhere(walls).astype(np.float64)  # [N, 2]
    d = np.array([math.cos(angle), math.sin(angle)])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (blocks - pos) / d
        t2 = (blocks + 1.0 - pos) / d
    # a ray parallel to an axis: inside the slab -> (-inf, inf), outside -> empty
    for ax in range(2):
        if abs(d[ax]) < 1e-12:
            inside = (pos[ax] >= blocks[:, ax]) & (pos[ax] <= blocks[:, ax] + 1.0)
            t1[:, ax] = np.where(inside, -np.inf, np.inf)
            t2[:, ax] = np.where(inside, np.inf, np.inf)
    t_near = np.minimum(t1, t2).max(axis=1)
    t_far = np.maximum(t1, t2).min(axis=1)
    hit = (t_far >= np.maximum(t_near, 0.0)) & (t_near <= max_range)
    if not hit.any():
        return max_range
    return float(min(max(t_near[hit].min(), 0.0), max_range))


def distance_to_walls(walls: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Distance from each point ``pos: [N, 2]`` to the nearest wall block."""
    blocks = np.argwhere(walls).astype(np.float64)
    dx = np.maximum(np.maximum(blocks[None, :, 0] - pos[:, None, 0], pos[:, None, 0] - blocks[None, :, 0] - 1), 0)
    dy = np.maximum(np.maximum(blocks[None, :, 1] - pos[:, None, 1], pos[:, None, 1] - blocks[None, :, 1] - 1), 0)
    return np.hypot(dx, dy).min(axis=1)


def dijkstra(free: np.ndarray, seeds: dict) -> np.ndarray:
    """Plain-Python shortest paths on an 8-connected grid, no corner cutting."""
    n_x, n_y = free.shape
    dist = np.full(free.shape, np.inf)
    heap = [(v, c) for c, v in seeds.items()]
    for v, c in heap:
        dist[c] = v
    heapq.heapify(heap)
    while heap:
        d, (i, j) = heapq.heappop(heap)
        if d > dist[i, j]:
            continue
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                if di == 0 and dj == 0:
                    continue
                a, b = i + di, j + dj
                if not (0 <= a < n_x and 0 <= b < n_y) or not free[a, b]:
                    continue
                if di and dj and not (free[i + di, j] and free[i, j + dj]):
                    continue
                nd = d + (math.sqrt(2.0) if di and dj else 1.0)
                if nd < dist[a, b] - 1e-9:
                    dist[a, b] = nd
                    heapq.heappush(heap, (nd, (a, b)))
    return dist


SMALL_GRIDS = [
    # free cells '.', blocked '#'; x is the column, y the row (orientation does not matter here)
    """
    .....
    .###.
    .#...
    .#.#.
    ...#.
    """,
    """
    ..#.....
    ..#.###.
    ..#...#.
    ..###.#.
    ......#.
    ####..#.
    ......#.
    .######.
    """,
    """
    .#..
    #...
    ..#.
    .#.#
    """,  # diagonal-only contacts: corner cutting is forbidden, so some cells are cut off
]


def _grid(text: str) -> np.ndarray:
    rows = [r.strip() for r in text.strip().splitlines()]
    return np.array([[c == "." for c in r] for r in rows], bool)


# -- raycasts ---------------------------------------------------------------------------


def test_raycasts_equal_brute_force_on_the_maze(env):
    rng = np.random.default_rng(0)
    walls = env.walls_np
    free_blocks = np.argwhere(~walls)
    pos = free_blocks[rng.integers(len(free_blocks), size=40)] + rng.uniform(0.2, 0.8, (40, 2))
    angles = rng.uniform(-np.pi, np.pi, (40, 24))
    angles[0] = np.arange(24) * (np.pi / 2)  # axis-parallel rays
    angles[1] = np.pi / 4 + np.arange(24) * (np.pi / 2)  # exact diagonals
    got = jax.jit(jax.vmap(cast_rays, in_axes=(None, 0, 0, None)), static_argnums=3)(
        jnp.asarray(walls), jnp.asarray(pos, jnp.float32), jnp.asarray(angles, jnp.float32), 6.0
    )
    want = np.array([[ray_reference(walls, p, a, 6.0) for a in row] for p, row in zip(pos, angles.astype(np.float32))])
    np.testing.assert_allclose(np.asarray(got), want, atol=2e-4)
    assert (want < 6.0).mean() > 0.5 and (want == 6.0).any()  # both hits and misses were checked


def test_raycasts_on_a_hand_made_grid():
    walls = np.ones((5, 4), bool)
    walls[1:4, 1:3] = False  # a 3 x 2 room, x in [1, 4], y in [1, 3]
    pos = jnp.array([1.5, 1.25], jnp.float32)
    angles = jnp.array([0.0, np.pi / 2, np.pi, -np.pi / 2, np.arctan2(1.75, 2.5)], jnp.float32)
    got = np.asarray(cast_rays(jnp.asarray(walls), pos, angles, 10.0))
    np.testing.assert_allclose(got, [2.5, 1.75, 0.5, 0.25, np.hypot(2.5, 1.75)], atol=1e-5)
    np.testing.assert_allclose(np.asarray(cast_rays(jnp.asarray(walls), pos, angles[:1], 1.0)), [1.0])


def test_observation_layout(env):
    state = jax.jit(env.reset)(jax.random.key(3))
    s = state.pipeline_state
    obs = np.asarray(state.obs)
    assert obs.shape == (137,) == (env.observation_size,)
    assert env.action_size == 5
    w, h = env.walls_np.shape
    np.testing.assert_allclose(obs[env.achieved_slice], [s.pos[0] / w, s.pos[1] / h, 0.5], rtol=1e-6)
    np.testing.assert_allclose(obs[env.goal_slice], [s.goal[0] / w, s.goal[1] / h, 0.5], rtol=1e-6)
    rays = obs[6:]
    assert rays.min() >= 0.0 and rays.max() <= 1.0
    angles = np.float32(s.facing) + np.asarray(env.ray_offsets)
    want = [ray_reference(env.walls_np, np.asarray(s.pos, np.float64), a, 6.0) / 6.0 for a in angles]
    np.testing.assert_allclose(rays, want, atol=1e-4)
    # the middle ray looks straight ahead, the fan spans the field of view
    assert abs(float(env.ray_offsets[65])) < 1e-7
    np.testing.assert_allclose(float(env.ray_offsets[-1] - env.ray_offsets[0]), env.params.fov, rtol=1e-6)


# -- motion -----------------------------------------------------------------------------


def test_disc_never_ends_inside_a_wall_fuzz(env):
    """Random key mashing from random free places, also straight into walls and corners."""
    n, steps = 256, 120
    keys = jax.random.split(jax.random.key(11), n)
    state = jax.vmap(env.reset)(keys)

    def body(s, k):
        k1, k2 = jax.random.split(k)
        keys_ = jax.random.bernoulli(k1, 0.5, (n, 4)).astype(jnp.float32)
        rot = jax.random.uniform(k2, (n, 1), minval=-1.0, maxval=1.0)
        s = jax.vmap(env.step)(s, jnp.concatenate([keys_, rot], axis=1))
        return s, s.pipeline_state.pos

    _, pos = jax.jit(lambda s: jax.lax.scan(body, s, jax.random.split(jax.random.key(12), steps)))(state)
    pos = np.asarray(pos).reshape(-1, 2)
    d = distance_to_walls(env.walls_np, pos.astype(np.float64))
    assert d.min() >= env.params.radius - 1e-4, d.min()
    assert (d < env.params.radius + 0.01).mean() > 0.05  # the fuzz did press against walls


def test_disc_slides_along_a_wall_and_around_a_corner():
    walls = np.ones((6, 6), bool)
    walls[1:5, 1:5] = False
    walls[3, 3] = True  # a pillar in the room
    w = jnp.asarray(walls)
    # pushing diagonally into the south wall slides east at the tangential speed
    p = move_disc(w, jnp.array([1.5, 1.2]), jnp.array([0.3, -0.3]), 0.2, 4)
    np.testing.assert_allclose(np.asarray(p), [1.8, 1.2], atol=1e-5)
    # walking straight at the pillar's corner slides around it, never into it
    pts = []
    p = jnp.array([2.5, 2.5])
    for _ in range(20):
        p = move_disc(w, p, jnp.array([0.1, 0.1]) * np.sqrt(0.5) * 3, 0.2, 3)
        pts.append(np.asarray(p))
    d = distance_to_walls(walls, np.array(pts, np.float64))
    assert d.min() >= 0.2 - 1e-5


# -- planner ----------------------------------------------------------------------------


@pytest.mark.parametrize("text", SMALL_GRIDS)
def test_distance_field_is_the_shortest_path(text):
    free = _grid(text)
    allowed = move_masks(free)
    cells = np.argwhere(free)
    reached = []
    for goal in (tuple(cells[0]), tuple(cells[-1]), tuple(cells[len(cells) // 2])):
        seed = np.full(free.shape, np.inf, np.float32)
        seed[goal] = 0.0
        got = np.asarray(jax.jit(distance_field)(jnp.asarray(allowed), jnp.asarray(seed)))
        want = dijkstra(free, {goal: 0.0})
        np.testing.assert_array_equal(np.isinf(got), np.isinf(want))
        fin = np.isfinite(want)
        np.testing.assert_allclose(got[fin], want[fin], atol=1e-4)
        reached.append(fin.sum())
    assert max(reached) >= 0.8 * len(cells)  # the comparison covered most of the grid


def test_corner_cutting_is_forbidden():
    free = _grid(SMALL_GRIDS[2])
    seed = np.full(free.shape, np.inf, np.float32)
    seed[0, 0] = 0.0
    got = np.asarray(distance_field(jnp.asarray(move_masks(free)), jnp.asarray(seed)))
    # (0, 0) touches the rest only through the corner between (0, 1) and (1, 0): cut off
    assert np.isfinite(got[0, 0]) and np.isinf(got[1, 1]) and np.isinf(got[2, 0])


def test_distance_field_with_several_seeds():
    free = _grid(SMALL_GRIDS[1])
    seeds = {(0, 0): 0.5, (7, 7): 0.0}
    seed = np.full(free.shape, np.inf, np.float32)
    for c, v in seeds.items():
        seed[c] = v
    got = np.asarray(distance_field(jnp.asarray(move_masks(free)), jnp.asarray(seed)))
    want = dijkstra(free, seeds)
    np.testing.assert_allclose(got[np.isfinite(want)], want[np.isfinite(want)], atol=1e-4)


def test_next_hops_descend_along_shortest_paths():
    free = _grid(SMALL_GRIDS[1])
    allowed = move_masks(free)
    want = dijkstra(free, {(7, 0): 0.0})
    hops = next_hops(want[None].astype(np.float32), allowed, MOVE_COST)[0]
    n_y = free.shape[1]
    for i, j in np.argwhere(free):
        nxt = hops[i * n_y + j]
        a, b = divmod(int(nxt), n_y)
        if (i, j) == (7, 0):
            assert (a, b) == (i, j)
            continue
        step = math.hypot(a - i, b - j)
        assert abs(want[a, b] + step - want[i, j]) < 1e-4  # the hop lies on a shortest path


def test_nav_grid_of_the_maze(env):
    free = nav_free_mask(env.walls_np, env.params.nav_subdiv, env.params.radius)
    k = env.params.nav_subdiv
    # every nav cell inside a free block is walkable with these params: any place the disc
    # can be has a finite distance to every goal
    np.testing.assert_array_equal(free, np.repeat(np.repeat(~env.walls_np, k, 0), k, 1))
    fields = np.asarray(env.nav.fields).reshape(-1, *free.shape)
    assert np.isfinite(fields[:, free]).all() and np.isinf(fields[:, ~free]).all()
    # the field of a goal block is 0.354 (the seed offset) inside it and grows away from it
    g = 17
    bi, bj = np.asarray(env.goal_blocks[g])
    inside = fields[g, bi * k : (bi + 1) * k, bj * k : (bj + 1) * k]
    np.testing.assert_allclose(inside, math.sqrt(2) / 4, rtol=1e-5)
    assert fields[g, free].max() > 40.0  # far goals are far: the maze needs a plan


# -- episodes -----------------------------------------------------------------------------


def _run(env, policy, state, steps):
    """Run a batch to the end (finished episodes frozen); returns per-step info and final state."""

    def body(carry, _):
        s, fin = carry
        nxt = jax.vmap(env.step)(s, jax.vmap(policy)(s))
        out = {"risk": nxt.info["risk"], "success": nxt.info["success"], "done": nxt.done,
               "live": ~fin, "pos": nxt.info["pos"]}
        keep = fin
        nxt = jax.tree.map(lambda a, b: jnp.where(keep.reshape((-1,) + (1,) * (a.ndim - 1)), b, a), nxt, s)
        return (nxt, fin | (out["done"] > 0)), out

    @jax.jit
    def run(state):
        n = state.done.shape[0]
        return jax.lax.scan(body, (state, jnp.zeros(n, bool)), None, steps)

    (final, _), out = run(state)
    return jax.tree.map(np.asarray, out), final


def test_oracle_success_from_the_spawn_distribution(env, expert):
    n = 128
    state = jax.vmap(env.reset)(jax.random.split(jax.random.key(21), n))
    policy = lambda s: expert(s, jax.random.key(0))  # noqa: E731
    out, _ = _run(env, policy, state, env.params.max_steps)
    success = (out["success"] * out["live"]).sum(0)
    assert success.mean() >= 0.98, success.mean()
    assert ((out["success"] > 0) <= (out["done"] > 0)).all()
    lengths = out["live"].sum(0)
    assert 40 <= np.median(lengths) <= 200 and lengths.max() >= 150  # far goals take 100s of steps
    # the oracle makes steady progress: the simulated human never needs to take over
    assert (out["risk"][out["live"]] <= 1.0).all()


def test_oracle_recovers_from_any_free_state(env, expert):
    """Spawn anywhere, facing anywhere, pressed into walls and corners."""
    n = 128
    keys = jax.random.split(jax.random.key(31), 3)
    state = jax.vmap(env.reset)(jax.random.split(keys[0], n))
    free_blocks = np.argwhere(~env.walls_np)
    rng = np.random.default_rng(5)
    blocks = free_blocks[rng.integers(len(free_blocks), size=n)]
    # places against walls: offsets hugging the block's sides and corners
    off = rng.choice([0.2, 0.5, 0.8], size=(n, 2)) + rng.uniform(-0.0, 0.01, (n, 2))
    pos = jnp.asarray(blocks + np.clip(off, 0.2, 0.8), jnp.float32)
    facing = jnp.asarray(rng.uniform(-np.pi, np.pi, n), jnp.float32)
    ps = state.pipeline_state
    dist = jax.vmap(env.path_dist)(ps.goal_id, pos)
    ps = ps.replace(pos=pos, facing=facing, best_dist=dist)
    state = state.replace(pipeline_state=ps)
    policy = lambda s: expert(s, jax.random.key(0))  # noqa: E731
    out, _ = _run(env, policy, state, env.params.max_steps)
    success = (out["success"] * out["live"]).sum(0)
    assert success.mean() >= 0.98, success.mean()


def test_reset_spawn_and_goal(env):
    n = 512
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(41), n))
    ps = state.pipeline_state
    pos = np.asarray(ps.pos, np.float64)
    assert distance_to_walls(env.walls_np, pos).min() >= env.params.radius - 1e-5
    path = np.asarray(state.info["path_dist"])
    assert path.min() >= env.params.min_goal_dist
    goal = np.asarray(ps.goal)
    block = np.asarray(env.goal_blocks)[np.asarray(ps.goal_id)]
    assert (np.abs(goal - block - 0.5) <= env.params.goal_jitter + 1e-6).all()
    assert len(np.unique(np.asarray(ps.goal_id))) > 150  # goals spread over the whole maze
    assert float(state.done.sum()) == 0.0 and float(state.info["success"].sum()) == 0.0


def test_timeout_success_reward_and_risk(env):
    state = jax.jit(env.reset)(jax.random.key(51))
    stand = jnp.array([0.0, 0.0, 0.0, 0.0, 0.0])
    step = jax.jit(env.step)
    risks, s = [], state
    for t in range(env.params.max_steps):
        s = step(s, stand)
        risks.append(float(s.info["risk"]))
        assert float(s.done) == (1.0 if t == env.params.max_steps - 1 else 0.0)
    assert float(s.info["success"]) == 0.0 and float(s.reward) == 0.0
    # standing still: risk crosses 1 once patience runs out
    patience = env.params.risk_patience
    assert risks[patience - 2] < 1.0 <= risks[patience]
    # put the agent on its goal: the step succeeds, ends and pays 1
    ps = state.pipeline_state
    near = state.replace(pipeline_state=ps.replace(pos=ps.goal))
    s = step(near, stand)
    assert float(s.done) == 1.0 and float(s.info["success"]) == 1.0 and float(s.reward) == 1.0
    # at success the achieved position is within the success radius of the goal, in obs units
    size = np.array(env.walls_np.shape, np.float32)
    gap = (np.asarray(s.obs[env.achieved_slice]) - np.asarray(s.obs[env.goal_slice]))[:2] * size
    assert np.hypot(*gap) < env.params.success_radius


def test_risk_rises_when_walking_away(env, expert):
    state = jax.jit(env.reset)(jax.random.key(61))
    step = jax.jit(env.step)
    oracle = jax.jit(expert)
    s = state
    for _ in range(10):  # a few oracle steps establish progress
        s = step(s, oracle(s, jax.random.key(0)))
    assert float(s.info["risk"]) < 1.0
    risks = []
    for _ in range(env.params.risk_patience + 2):  # now walk the opposite way of the oracle
        a = oracle(s, jax.random.key(0))
        s = step(s, jnp.concatenate([a[jnp.array([1, 0, 3, 2])], a[4:]]))
        risks.append(float(s.info["risk"]))
    assert max(risks) > 1.0


def test_info_keys_are_stable_and_finite(env, expert):
    state = env.reset(jax.random.key(71))
    nxt = env.step(state, expert(state, jax.random.key(0)))
    spec = lambda t: jax.tree.map(lambda x: (x.shape, x.dtype), t)  # noqa: E731
    assert spec(state.info) == spec(nxt.info)
    assert set(state.info) >= {"success", "risk", "pos"}
    assert state.info["pos"].shape == (2,) and state.info["risk"].dtype == jnp.float32
    assert spec(state) == spec(nxt)
    chex.assert_tree_all_finite((state.obs, nxt.obs, nxt.info, nxt.reward, nxt.done))


def test_reset_and_step_trace_once(env, expert):
    @jax.jit
    @chex.assert_max_traces(n=1)
    def reset(k):
        return jax.vmap(env.reset)(jax.random.split(k, 8))

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(s):
        return jax.vmap(env.step)(s, jax.vmap(expert, in_axes=(0, None))(s, jax.random.key(0)))

    chex.clear_trace_counter()
    s = reset(jax.random.key(0))
    for _ in range(3):
        s = step(s)
    s = reset(jax.random.key(1))
    s = step(s)
    chex.assert_tree_all_finite(s.obs)


def test_wrong_action_shape_is_a_clear_error(env):
    state = env.reset(jax.random.key(0))
    with pytest.raises(ValueError, match=r"Maze.step: action has shape \(4,\), expected \(5,\)"):
        env.step(state, jnp.zeros(4))
    with pytest.raises(ValueError, match=r"expected \(5,\) \(one env; vmap for a batch\)"):
        jax.jit(env.step)(state, jnp.zeros((2, 5)))


def test_params_and_layout_validation():
    with pytest.raises(ValueError, match="radius must be in"):
        Maze(MazeParams(radius=0.6))
    with pytest.raises(ValueError, match="goal_jitter must be in"):
        Maze(MazeParams(goal_jitter=0.4))
    with pytest.raises(ValueError, match="the border must be walls"):
        layout_lib.parse_layout("###\n#..\n###")
    with pytest.raises(ValueError, match="not all connected"):
        layout_lib.parse_layout("#####\n#.#.#\n#####")
    with pytest.raises(ValueError, match="unknown characters"):
        layout_lib.parse_layout("###\n#x#\n###")
    walls = layout_lib.parse_layout(layout_lib.MAZE_12X12)
    assert walls.shape == (25, 25) and (~walls).sum() > 300
    # y is up: the text's first row is the top (largest y)
    text = "####\n#..#\n##.#\n####"
    w = layout_lib.parse_layout(text)
    assert not w[1, 2] and w[1, 1] and not w[2, 1]


# -- pictures -----------------------------------------------------------------------------


def test_render_session_writes_a_png(env, expert, tmp_path):
    n, steps = 4, 60
    state = jax.vmap(env.reset)(jax.random.split(jax.random.key(81), n))
    policy = lambda s: expert(s, jax.random.key(0))  # noqa: E731
    out, _ = _run(env, policy, state, steps)
    expert_control = np.zeros((steps, n), bool)
    expert_control[20:35] = True
    path = render_session(out["pos"], expert_control, out["done"] > 0, tmp_path / "s.png", title="t", env=env)
    data = open(path, "rb").read()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    with pytest.raises(ValueError, match=r"pos must be \[T, B, 2\]"):
        render_session(out["pos"][..., :1], expert_control, out["done"] > 0, tmp_path / "x.png")


def test_the_benchmarks_8x8_maze_and_its_oracle():
    """The benchmark runs on MAZE_8X8 (experiments.runner.presets.MAZE_LAYOUT): 17 x 17 blocks,
    connected, and the oracle solves it from the spawn distribution."""
    from experiments.runner import presets

    walls = layout_lib.parse_layout(layout_lib.LAYOUTS["8x8"])
    assert walls.shape == (17, 17) and presets.MAZE_LAYOUT == "8x8"
    env8, expert8 = presets.ENV_SPECS["maze"].build()
    np.testing.assert_array_equal(env8.walls_np, walls)
    state = jax.vmap(env8.reset)(jax.random.split(jax.random.key(5), 64))
    out, _ = _run(env8, lambda s: expert8(s, jax.random.key(0)), state, env8.params.max_steps)
    assert (out["success"] * out["live"]).sum(0).mean() >= 0.98
    assert np.median(out["live"].sum(0)) < 100  # a shorter horizon than the 12x12 maze
