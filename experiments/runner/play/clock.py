"""The game's clock: decisions at 10 a second while the person plays or watches, faster
while the policy drives alone (RND-DAgger), and a virtual clock for unattended runs and
tests that sleeps no time but keeps the same account of what the real clock would do.

``pace`` and ``frame_seconds`` are the rule, as pure functions; ``RealClock`` and
``VirtualClock`` only tell the time and wait.
"""

from __future__ import annotations

import time

DECISION_HZ = 10.0  # the envs' decision rate (RaceCar: one action every 0.1 s; Maze alike)
REAL, FAST = "real", "fast"


def pace(method: str, person_drives: bool, initial: bool) -> str:
    """The pace of a frame: ``"real"`` (10 decisions a second) whenever the person has to
    look at the game, ``"fast"`` otherwise. RND-DAgger: the person is called only when the
    gate hands over, so the game runs fast while the policy drives alone. HG-DAgger: the
    person watches every frame to decide when to take over, so it is always real time.
    D0 (``initial``): the person drives every frame."""
    if initial or person_drives or method == "hg_dagger":
        return REAL
    return FAST


def frame_seconds(frame_pace: str, speedup: float) -> float:
    """Wall time of one decision at ``frame_pace``: 0.1 s real, 0.1 / speedup fast."""
    if frame_pace == REAL:
        return 1.0 / DECISION_HZ
    if frame_pace == FAST:
        return 1.0 / (DECISION_HZ * speedup)
    raise ValueError(f"pace {frame_pace!r} is invalid; allowed: {REAL}, {FAST}")


class RealClock:
    """Seconds of the session (``now``), starting at ``offset`` (a resumed session goes on
    from its saved time); ``sleep_until`` waits for real."""

    virtual = False

    def __init__(self, offset: float = 0.0):
        self._t0 = time.perf_counter() - offset

    def now(self) -> float:
        return time.perf_counter() - self._t0

    def sleep_until(self, t: float) -> None:
        dt = t - self.now()
        if dt > 0:
            time.sleep(dt)


class VirtualClock:
    """A clock that never sleeps: ``sleep_until(t)`` moves its time to ``t`` at once. The
    game runs as fast as the computer allows while every frame's wall time is what the real
    clock would have given it (its scheduled time at its pace)."""

    virtual = True

    def __init__(self, offset: float = 0.0):
        self._now = float(offset)

    def now(self) -> float:
        return self._now

    def sleep_until(self, t: float) -> None:
        self._now = max(self._now, float(t))


CLOCKS = {"real": RealClock, "virtual": VirtualClock}
