"""Top-down pictures of Maze sessions (paper Fig. 8): who drove where, and the takeovers."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from envs.maze import layout as layout_lib  # noqa: E402

POLICY_COLOUR = "tab:blue"
EXPERT_COLOUR = "tab:red"


def _segments(pos: np.ndarray, expert: np.ndarray, done: np.ndarray):
    """Split ``[T, B, 2]`` trajectories into coloured segments, cut where episodes end.

    The segment from frame t to t + 1 belongs to whoever drove frame t; no segment leaves
    a frame whose ``done`` is set (the next frame is a fresh episode).
    """
    a, b = pos[:-1], pos[1:]  # [T-1, B, 2]
    keep = ~done[:-1]
    segs = np.stack([a, b], axis=-2)[keep]  # [N, 2, 2]
    who = expert[:-1][keep]
    return segs, who


def render_session(pos, expert_control, done, path, title=None, env=None):
    """Draw a session on the maze and save it as a PNG at ``path``.

    pos: [T, B, 2] world positions; expert_control: [T, B] bool (expert drove that
    frame); done: [T, B] bool (an episode ended at that frame). Policy segments are blue,
    expert segments red, and a dot marks each learner-to-expert takeover. ``env``
    (a ``Maze``) picks the map; the default maze otherwise. Returns ``path``.
    """
    pos = np.asarray(pos, np.float32)
    expert_control = np.asarray(expert_control, bool)
    done = np.asarray(done, bool)
    if pos.ndim != 3 or pos.shape[-1] != 2:
        raise ValueError(f"render_session: pos must be [T, B, 2], got {pos.shape}")
    if expert_control.shape != pos.shape[:2] or done.shape != pos.shape[:2]:
        raise ValueError(
            f"render_session: expert_control {expert_control.shape} and done {done.shape} "
            f"must be [T, B] = {pos.shape[:2]}"
        )
    walls = env.walls_np if env is not None else layout_lib.parse_layout(layout_lib.MAZE_12X12)
    width, height = walls.shape

    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    ax.imshow(
        walls.T, origin="lower", extent=(0, width, 0, height), cmap="Greys", vmin=0, vmax=1.6,
        interpolation="nearest",
    )
    segs, who = _segments(pos, expert_control, done)
    for mask, colour, label in ((~who, POLICY_COLOUR, "policy"), (who, EXPERT_COLOUR, "expert")):
        if mask.any():
            ax.add_collection(LineCollection(segs[mask], colors=colour, linewidths=1.2, alpha=0.8, label=label))
    # takeover: the expert drives frame t, the policy drove frame t - 1 of the same episode
    takeover = expert_control[1:] & ~expert_control[:-1] & ~done[:-1]
    pts = pos[1:][takeover]
    if len(pts):
        ax.scatter(pts[:, 0], pts[:, 1], s=22, c=EXPERT_COLOUR, edgecolors="black", linewidths=0.5,
                   zorder=3, label=f"takeovers ({len(pts)})")
    ax.set_xlim(0, width)
    ax.set_ylim(0, height)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title)
    if len(segs) or len(pts):
        ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
