"""RaceCar: a physics-based racing game in JAX with a scripted driving oracle (issue 3)."""

from envs.racecar.env import RaceCar
from envs.racecar.oracle import OracleParams, make_expert
from envs.racecar.physics import CarState, RaceCarParams
from envs.racecar.render import render_session
from envs.racecar.track import Track, build_track

__all__ = ["CarState", "OracleParams", "RaceCar", "RaceCarParams", "Track", "build_track",
           "make_expert", "render_session"]
