"""Maze: goal-conditioned navigation with a shortest-path (NavMesh-style) oracle."""

from envs.maze.env import Maze, MazeParams, MazeState
from envs.maze.oracle import make_expert
from envs.maze.render import render_session

__all__ = ["Maze", "MazeParams", "MazeState", "make_expert", "render_session"]
