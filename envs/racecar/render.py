"""Top-down pictures of the RaceCar track with driving sessions on it (matplotlib, Agg)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from envs.racecar.track import Track, build_track  # noqa: E402

POLICY_COLOR = "tab:blue"
EXPERT_COLOR = "tab:red"


def _rect_corners(c, u, half):
    n = np.array([-u[1], u[0]])
    return np.array([c + sx * half[0] * u + sy * half[1] * n for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))])


def draw_track(ax, track: Track | None = None, racing_line: bool = False) -> None:
    """Walls, checkpoints, bumps, ramp, boost walls and the pillar, on ``ax``."""
    tr = build_track() if track is None else track
    outer = np.concatenate([tr.left_wall, tr.left_wall[:1]])
    inner = np.concatenate([tr.right_wall, tr.right_wall[:1]])
    ax.fill(outer[:, 0], outer[:, 1], color="0.93", zorder=0)
    ax.fill(inner[:, 0], inner[:, 1], color="white", zorder=0)
    ax.plot(outer[:, 0], outer[:, 1], color="0.15", lw=1.5, zorder=2)
    ax.plot(inner[:, 0], inner[:, 1], color="0.15", lw=1.5, zorder=2)
    for c, u, h in zip(tr.bump_c, tr.bump_u, tr.bump_half):
        ax.add_patch(Polygon(_rect_corners(c, u, h), color="goldenrod", alpha=0.8, lw=0, zorder=1))
    for c, u, h in zip(tr.ramp_c, tr.ramp_u, tr.ramp_half):
        ax.add_patch(Polygon(_rect_corners(c, u, h), color="tab:green", alpha=0.6, lw=0, zorder=1))
        ax.annotate("", xy=c + u * h[0], xytext=c - u * h[0], zorder=1,
                    arrowprops=dict(arrowstyle="->", color="darkgreen", lw=1.2))
    for c, u, h in zip(tr.strip_c, tr.strip_u, tr.strip_half):
        ax.add_patch(Polygon(_rect_corners(c, u, h), color="firebrick", alpha=0.45, lw=0, zorder=1))
    ax.add_patch(Polygon(tr.pillar, color="0.2", zorder=3))
    for k, (p, t) in enumerate(zip(tr.cp_point, tr.cp_tangent)):
        n = np.array([-t[1], t[0]]) * tr.width / 2.0
        style = dict(color="k", lw=2.0) if k == 0 else dict(color="0.6", lw=0.5, ls=":")
        ax.plot([p[0] - n[0], p[0] + n[0]], [p[1] - n[1], p[1] + n[1]], zorder=1, **style)
    if racing_line:
        ax.plot(tr.line_xy[:, 0], tr.line_xy[:, 1], color="tab:purple", lw=0.8, ls="--", zorder=2)
    xmin, xmax, ymin, ymax = tr.bounds
    ax.set_xlim(xmin - 4, xmax + 4)
    ax.set_ylim(ymin - 4, ymax + 4)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def _runs(mask: np.ndarray):
    """(start, end) index pairs of the maximal True runs of a 1-d bool array (end exclusive)."""
    m = np.concatenate([[False], mask, [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def render_session(pos, expert_control, done, path, title=None, env=None) -> None:
    """Draw trajectories on the track and save a PNG.

    pos: [T, B, 2] car positions; expert_control: [T, B] bool, who drove each frame
    (policy blue, expert red); done: [T, B] bool, the episode ended at that frame (lines
    break after it). Dots mark learner-to-expert take-overs.
    """
    pos = np.asarray(pos, np.float32)
    expert = np.asarray(expert_control, bool)
    done = np.asarray(done, bool)
    if pos.ndim == 2:
        pos, expert, done = pos[:, None], expert[:, None], done[:, None]
    if pos.shape[:2] != expert.shape or expert.shape != done.shape or pos.shape[-1] != 2:
        raise ValueError(
            f"render_session: pos {pos.shape}, expert_control {expert.shape}, done {done.shape}: "
            "expected [T, B, 2], [T, B], [T, B]"
        )
    track = getattr(env, "track", None)
    fig, ax = plt.subplots(figsize=(9, 6.5))
    draw_track(ax, track)
    n_takeovers = 0
    for b in range(pos.shape[1]):
        # Episode boundaries: a new episode starts the frame after a done.
        ends = np.flatnonzero(done[:, b])
        starts = np.concatenate([[0], ends + 1])
        stops = np.concatenate([ends + 1, [pos.shape[0]]])
        for e0, e1 in zip(starts, stops):
            if e1 - e0 < 1:
                continue
            p, ex = pos[e0:e1, b], expert[e0:e1, b]
            for value, color in ((False, POLICY_COLOR), (True, EXPERT_COLOR)):
                for r0, r1 in _runs(ex == value):
                    # Join each run to the next frame so that the line has no gaps.
                    seg = p[r0:min(r1 + 1, len(p))]
                    ax.plot(seg[:, 0], seg[:, 1], color=color, lw=0.9, alpha=0.75, zorder=4)
            take = np.flatnonzero(ex[1:] & ~ex[:-1]) + 1
            n_takeovers += len(take)
            if len(take):
                ax.scatter(p[take, 0], p[take, 1], s=14, color=EXPERT_COLOR, edgecolors="k",
                           linewidths=0.4, zorder=5)
    handles = [plt.Line2D([], [], color=POLICY_COLOR, label="policy"),
               plt.Line2D([], [], color=EXPERT_COLOR, label="expert"),
               plt.Line2D([], [], marker="o", ls="", color=EXPERT_COLOR, markeredgecolor="k",
                          label=f"take-over ({n_takeovers})")]
    ax.legend(handles=handles, loc="center", fontsize=9, frameon=False)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
