"""Picture of a session on HalfCheetah: torso x against time, per env.

A top-down view means nothing for a runner, so the picture is progress: each env's torso
x over the frames, blue while the learner drives and red while the expert does, a dot
where the expert took over, the line broken where an episode ended.
"""

from __future__ import annotations

import numpy as np

POLICY_COLOR = "tab:blue"
EXPERT_COLOR = "tab:red"


def takeover_points(expert_control: np.ndarray, done: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t, b)`` indices of learner-to-expert switches (``expert_control: [T, B]``).

    A frame counts as a takeover when the expert drives it and the learner drove the
    previous frame of the same episode (the first frame of an episode never does).
    """
    ec = np.asarray(expert_control, bool)
    d = np.asarray(done, bool)
    prev = np.zeros_like(ec)
    prev[1:] = ec[:-1]
    same_episode = np.zeros_like(ec)
    same_episode[1:] = ~d[:-1]
    t, b = np.nonzero(ec & ~prev & same_episode)
    return t, b


def render_session(pos, expert_control, done, path, title=None, env=None):
    """Save a PNG of torso x against frame index for every env.

    ``pos: [T, B, 2]`` (torso x, torso z), ``expert_control: [T, B]`` bool (who drove
    each frame), ``done: [T, B]`` bool (the episode ended at that frame). ``env`` is
    unused (same signature as every env's ``render_session``).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.lines import Line2D

    pos = np.asarray(pos, np.float64)
    ec = np.asarray(expert_control, bool)
    d = np.asarray(done, bool)
    if pos.ndim != 3 or pos.shape[-1] != 2:
        raise ValueError(f"render_session: pos must be [T, B, 2], got {pos.shape}")
    T, B = pos.shape[:2]
    if ec.shape != (T, B) or d.shape != (T, B):
        raise ValueError(
            f"render_session: expert_control {ec.shape} and done {d.shape} must be {(T, B)}"
        )
    x = pos[..., 0]
    t = np.arange(T, dtype=np.float64)

    fig, ax = plt.subplots(figsize=(10, 5), dpi=110)
    segs, colors = [], []
    for b in range(B):
        keep = ~d[:-1, b]  # no segment from the last frame of an episode to the next start
        p0 = np.stack([t[:-1], x[:-1, b]], -1)[keep]
        p1 = np.stack([t[1:], x[1:, b]], -1)[keep]
        segs.append(np.stack([p0, p1], 1))
        colors.append(np.where(ec[:-1, b][keep], 1, 0))
    if segs:
        segs = np.concatenate(segs)
        colors = np.concatenate(colors)
        lc = LineCollection(
            segs,
            colors=np.where(colors[:, None] == 1, matplotlib.colors.to_rgba(EXPERT_COLOR),
                            matplotlib.colors.to_rgba(POLICY_COLOR)),
            linewidths=1.2,
            alpha=0.8 if B <= 16 else 0.4,
        )
        ax.add_collection(lc)
    tk, bk = takeover_points(ec, d)
    if len(tk):
        ax.scatter(t[tk], x[tk, bk], s=14, color=EXPERT_COLOR, edgecolor="black",
                   linewidth=0.5, zorder=3)
    ends_t, ends_b = np.nonzero(d)
    if len(ends_t):
        ax.scatter(t[ends_t], x[ends_t, ends_b], s=10, marker="|", color="gray", zorder=2)
    ax.set_xlim(0, max(T - 1, 1))
    lo, hi = float(np.nanmin(x)), float(np.nanmax(x))
    pad = 0.05 * max(hi - lo, 1.0)
    ax.set_ylim(lo - pad, hi + pad)
    ax.set_xlabel("frame")
    ax.set_ylabel("torso x (m)")
    ax.grid(alpha=0.3)
    handles = [
        Line2D([], [], color=POLICY_COLOR, label="learner drives"),
        Line2D([], [], color=EXPERT_COLOR, label="expert drives"),
        Line2D([], [], marker="o", linestyle="", color=EXPERT_COLOR, markeredgecolor="black",
               label=f"expert takes over ({len(tk)})"),
        Line2D([], [], marker="|", linestyle="", color="gray", label="episode end"),
    ]
    ax.legend(handles=handles, loc="upper left", fontsize=8)
    ax.set_title(title or f"HalfCheetah: torso x of {B} envs")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
