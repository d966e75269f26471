"""The game the person plays: one env of the benchmark stepped one decision at a time on
the host, and the session (config, hyperparameters) its ``HostGate`` runs.

``Game.reset`` / ``step`` / ``look`` are jitted and return the env state with a ``Look``:
the few host values a frame needs (observation, position, heading, goal, done, success,
the env's risk signal, the oracle's action at this state), fetched in one transfer.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from experiments.runner import presets

ENVS = ("racecar", "maze")
METHODS = ("rnd_dagger", "hg_dagger")
EXPERTS = ("keyboard", "oracle")
_FIELDS = ("obs", "pos", "heading", "goal", "reward", "done", "success", "risk", "oracle", "speed")


class Look(NamedTuple):
    """Host values of one env state (numpy)."""

    obs: np.ndarray  # [obs_dim]
    pos: np.ndarray  # [2] world position (m for RaceCar, blocks for Maze)
    heading: float  # radians, counter-clockwise from +x
    goal: np.ndarray  # [2] Maze's goal (NaN for RaceCar)
    reward: float
    done: bool
    success: bool
    risk: float  # the env's privileged risk (> 1: a simulated human would take over)
    oracle: np.ndarray  # [action_size] the oracle's action in this state
    speed: float  # RaceCar: m/s; Maze: shortest-path distance to the goal (blocks)


class Game:
    """One env of ``presets.ENV_SPECS`` with its oracle, for a host loop."""

    def __init__(self, env_name: str):
        if env_name not in ENVS:
            raise ValueError(f"--env {env_name!r} is invalid; allowed: {', '.join(ENVS)}")
        self.name = env_name
        self.spec = presets.ENV_SPECS[env_name]
        self.env, self.expert = self.spec.build()
        env, expert = self.env, self.expert
        k_oracle = jax.random.key(0)  # both oracles are deterministic; the key is unused

        def look(state):
            ps = state.pipeline_state
            if env_name == "racecar":
                heading, goal = ps.yaw, jnp.full((2,), jnp.nan, jnp.float32)
                speed = state.metrics["speed"]
            else:
                heading, goal, speed = ps.facing, ps.goal, state.info["path_dist"]
            parts = dict(obs=state.obs, pos=state.info["pos"], heading=heading, goal=goal, reward=state.reward,
                         done=state.done, success=state.info["success"], risk=state.info["risk"],
                         oracle=expert(state, k_oracle), speed=speed)
            # one vector, one transfer to the host a frame
            return state, jnp.concatenate([jnp.ravel(parts[k]).astype(jnp.float32) for k in _FIELDS])

        state0 = jax.eval_shape(env.reset, jax.random.key(0))
        sizes = {"obs": state0.obs.shape[0], "pos": 2, "goal": 2,
                 "oracle": jax.eval_shape(expert, state0, k_oracle).shape[0]}
        self._slices, i = {}, 0
        for k in _FIELDS:
            self._slices[k] = slice(i, i + sizes.get(k, 1))
            i += sizes.get(k, 1)
        self._look = jax.jit(look)
        self._reset = jax.jit(lambda key: look(env.reset(key)))
        self._step = jax.jit(lambda state, action: look(env.step(state, action)))

    def _host(self, out) -> Tuple[Any, Look]:
        state, v = out
        v = np.asarray(v)
        g = {k: v[sl] for k, sl in self._slices.items()}
        return state, Look(obs=g["obs"], pos=g["pos"], heading=float(g["heading"][0]), goal=g["goal"],
                           reward=float(g["reward"][0]), done=bool(g["done"][0] > 0.5),
                           success=bool(g["success"][0] > 0.5), risk=float(g["risk"][0]), oracle=g["oracle"],
                           speed=float(g["speed"][0]))

    def reset(self, key) -> Tuple[Any, Look]:
        return self._host(self._reset(key))

    def step(self, state, action) -> Tuple[Any, Look]:
        return self._host(self._step(state, np.asarray(action, np.float32)))

    def look(self, state) -> Tuple[Any, Look]:
        return self._host(self._look(state))

    def state_template(self):
        """The env state's structure (for restoring a saved state)."""
        return jax.eval_shape(self.env.reset, jax.random.key(0))


_GAMES = {}


def shared_game(env_name: str) -> Game:
    """One ``Game`` per env and process: it holds only pure jitted functions, so sessions
    of the same env share its compiled steps."""
    if env_name not in _GAMES:
        _GAMES[env_name] = Game(env_name)
    return _GAMES[env_name]


@dataclasses.dataclass(frozen=True)
class Sizes:
    """A session's size: K rounds of T labels after D0's N0."""

    rounds: int
    labels: int
    initial_labels: int


def preset_sizes(env: str, method: str, preset: str) -> Sizes:
    static, _ = presets.method_settings(env, method, preset)
    n0 = (static.get("initial_envs") or static["n_envs"]) * static["initial_steps"]
    return Sizes(static["n_iterations"], static["samples_per_iteration"], n0)


def build_session(game: Game, method: str, preset: str, seed: int, sizes: Sizes,
                  session_overrides: Optional[dict] = None, hyper_overrides: Optional[dict] = None):
    """``(SessionConfig, HyperParams, HyperParams kwargs, not_table4, Session)``: the
    benchmark's settings for (env, method, preset), as every host-side command takes them
    (``host_results.settings``: Table 4, ``presets.OVERRIDES``, the grid search's choices),
    for one env stepped by the host: D0 is ``initial_labels`` frames of it, then ``rounds``
    rounds of ``labels``. ``session_overrides`` / ``hyper_overrides`` set fields on top
    (the tests' tiny fits)."""
    from experiments.runner import host_results
    from rnd_dagger_jax import make_session
    if method not in METHODS:
        raise ValueError(f"--method {method!r} is invalid; allowed: {', '.join(METHODS)}")
    overrides = dict(n_envs=1, initial_envs=1, initial_steps=sizes.initial_labels, samples_per_iteration=sizes.labels,
                     n_iterations=sizes.rounds, max_steps_per_iteration=None, **(session_overrides or {}))
    cfg, hp, dynamic, not_table4 = host_results.settings(game.name, method, preset, seed, overrides, hyper_overrides)
    session = make_session(game.env, game.expert, cfg, hp)
    return cfg, hp, dynamic, not_table4, session
