"""The window: the game from above (RaceCar's track or the maze), who drives, the gate's
measure against its threshold as a strip chart, and the session's counters.

``Scene`` is everything one picture shows, as plain values; ``View.draw(scene)`` draws it.
The static map is drawn once per env (``TrackMap`` / ``MazeMap``) and blitted every frame.
Colours say who is in control: blue the policy, orange-red the person, amber the
countdown before a hand-over.
"""

from __future__ import annotations

import dataclasses
import math
from typing import List, Optional, Sequence, Tuple

import numpy as np

from experiments.runner.play.controls import pygame_module

WINDOW = (1120, 680)
MAP_SIZE = 680
COLOURS = {
    "policy": (52, 120, 220), "person": (226, 78, 36), "countdown": (240, 170, 0),
    "paused": (120, 120, 120), "retrain": (140, 90, 200), "over": (40, 150, 90),
}
CHART_FRAMES = 200  # frames the strip chart shows
BG, PANEL, INK, DIM = (24, 26, 30), (36, 38, 44), (235, 235, 235), (150, 150, 160)


@dataclasses.dataclass
class Scene:
    title: str
    mode: str  # a key of COLOURS
    banner: str
    pos: np.ndarray  # [2] world
    heading: float
    goal: Optional[np.ndarray]  # [2] world (Maze) or None
    trail: Sequence[Tuple[float, float, bool]]  # recent (x, y, the person drove)
    chart: Tuple[np.ndarray, np.ndarray, np.ndarray]  # measure [n], threshold [n], person [n]
    chart_label: str
    lines: List[str]
    progress: Optional[Tuple[Optional[float], str]] = None  # (fraction or None: busy, text)
    messages: List[str] = dataclasses.field(default_factory=list)
    help: List[str] = dataclasses.field(default_factory=list)
    clock_s: float = 0.0  # for the busy bar's motion


class _Frame:
    """World -> screen in a square map area (y up in the world, down on screen)."""

    def __init__(self, xmin, xmax, ymin, ymax, size: int, margin: int = 12):
        span = max(xmax - xmin, ymax - ymin)
        self.scale = (size - 2 * margin) / span
        self.ox = margin + ((size - 2 * margin) - (xmax - xmin) * self.scale) / 2 - xmin * self.scale
        self.oy = margin + ((size - 2 * margin) + (ymax - ymin) * self.scale) / 2 + ymin * self.scale

    def __call__(self, x, y) -> Tuple[int, int]:
        return int(round(self.ox + x * self.scale)), int(round(self.oy - y * self.scale))

    def array(self, xy) -> np.ndarray:
        """[n, 2] world -> [n, 2] screen."""
        xy = np.asarray(xy, np.float64)
        return np.round(np.stack([self.ox + xy[:, 0] * self.scale, self.oy - xy[:, 1] * self.scale], 1))

    def points(self, xy) -> List[Tuple[int, int]]:
        return [self(float(p[0]), float(p[1])) for p in xy]


def _rect(c, u, half):
    n = np.array([-u[1], u[0]])
    return [c + sx * half[0] * u + sy * half[1] * n for sx, sy in ((1, 1), (-1, 1), (-1, -1), (1, -1))]


class TrackMap:
    """RaceCar's circuit (``envs.racecar.track``): tarmac between the walls, bumps, the
    ramp, the boost walls, the pillar and the checkpoint lines (the start line bold)."""

    def __init__(self, track, size: int = MAP_SIZE):
        pygame = pygame_module()
        xmin, xmax, ymin, ymax = (float(v) for v in track.bounds)
        self.f = f = _Frame(xmin - 3, xmax + 3, ymin - 3, ymax + 3, size)
        self.surface = s = pygame.Surface((size, size))
        s.fill((58, 92, 58))
        pygame.draw.polygon(s, (88, 88, 92), f.points(track.left_wall))
        pygame.draw.polygon(s, (58, 92, 58), f.points(track.right_wall))
        for c, u, h in zip(track.bump_c, track.bump_u, track.bump_half):
            pygame.draw.polygon(s, (200, 160, 40), f.points(_rect(c, u, h)))
        for c, u, h in zip(track.ramp_c, track.ramp_u, track.ramp_half):
            pygame.draw.polygon(s, (70, 170, 90), f.points(_rect(c, u, h)))
        for c, u, h in zip(track.strip_c, track.strip_u, track.strip_half):
            pygame.draw.polygon(s, (190, 60, 50), f.points(_rect(c, u, h)))
        for k, (p, t) in enumerate(zip(track.cp_point, track.cp_tangent)):
            n = np.array([-t[1], t[0]]) * track.width / 2.0
            a, b = f(*(p - n)), f(*(p + n))
            pygame.draw.line(s, (250, 250, 250) if k == 0 else (120, 120, 126), a, b, 3 if k == 0 else 1)
        pygame.draw.lines(s, (20, 20, 20), True, f.points(track.left_wall), 2)
        pygame.draw.lines(s, (20, 20, 20), True, f.points(track.right_wall), 2)
        pygame.draw.polygon(s, (15, 15, 15), f.points(track.pillar))

    def draw_agent(self, screen, pos, heading, goal, colour):
        pygame = pygame_module()
        x, y = self.f(float(pos[0]), float(pos[1]))
        c, s_ = math.cos(heading), math.sin(heading)
        length, width = max(4.5 * self.f.scale, 14), max(2.2 * self.f.scale, 8)
        pts = [(x + c * length / 2, y - s_ * length / 2),
               (x - c * length / 2 - s_ * width / 2, y + s_ * length / 2 - c * width / 2),
               (x - c * length / 2 + s_ * width / 2, y + s_ * length / 2 + c * width / 2)]
        pygame.draw.polygon(screen, colour, pts)
        pygame.draw.polygon(screen, (255, 255, 255), pts, 2)


class MazeMap:
    """The maze's blocks (``walls[x, y]``, y up), the agent as a disc with its facing, the
    goal as a ring of the success radius."""

    def __init__(self, walls: np.ndarray, radius: float, success_radius: float, size: int = MAP_SIZE):
        pygame = pygame_module()
        w, h = walls.shape
        self.f = f = _Frame(0, w, 0, h, size)
        self.radius, self.success_radius = radius, success_radius
        self.surface = s = pygame.Surface((size, size))
        s.fill(BG)
        for i in range(w):
            for j in range(h):
                a, b = f(i, j + 1), f(i + 1, j)
                colour = (70, 72, 80) if walls[i, j] else (205, 205, 200)
                pygame.draw.rect(s, colour, pygame.Rect(a[0], a[1], b[0] - a[0] + 1, b[1] - a[1] + 1))

    def draw_agent(self, screen, pos, heading, goal, colour):
        pygame = pygame_module()
        if goal is not None and np.all(np.isfinite(goal)):
            g = self.f(float(goal[0]), float(goal[1]))
            pygame.draw.circle(screen, (40, 160, 70), g, max(int(self.success_radius * self.f.scale), 6), 3)
        p = self.f(float(pos[0]), float(pos[1]))
        r = max(int(self.radius * self.f.scale), 6)
        pygame.draw.circle(screen, colour, p, r)
        tip = (p[0] + math.cos(heading) * 2.2 * r, p[1] - math.sin(heading) * 2.2 * r)
        pygame.draw.line(screen, (20, 20, 20), p, tip, 3)


def make_map(game):
    """The static map of ``game`` (a ``play.game.Game``)."""
    if game.name == "racecar":
        return TrackMap(game.env.track)
    p = game.env.params
    return MazeMap(game.env.walls_np, p.radius, p.success_radius)


class View:
    """The window (or the surface given, for tests) and its fonts."""

    def __init__(self, map_, screen=None, caption: str = "RND-DAgger: play the expert"):
        pygame = pygame_module()
        pygame.display.init()
        pygame.font.init()
        if screen is None:
            screen = pygame.display.set_mode(WINDOW)
            pygame.display.set_caption(caption)
        self.screen, self.map = screen, map_
        self.fonts = {k: pygame.font.Font(None, s) for k, s in (("big", 40), ("mid", 26), ("small", 21))}

    def _text(self, text, pos, font="small", colour=INK):
        surf = self.fonts[font].render(text, True, colour)
        self.screen.blit(surf, pos)
        return surf.get_height()

    def draw(self, scene: Scene) -> None:
        pygame = pygame_module()
        scr, m = self.screen, self.map
        colour = COLOURS[scene.mode]
        scr.fill(BG)
        scr.blit(m.surface, (0, 0))
        if len(scene.trail) >= 2:
            t = np.asarray(scene.trail, np.float64)
            xy, who, n = m.f.array(t[:, :2]), t[:, 2] > 0.5, len(t)
            jump = np.abs(np.diff(xy, axis=0)).sum(1) >= 60  # an episode's reset: no line across
            change = who[1:] != who[:-1]  # the driver changes: the line goes on in the new colour
            start = 0
            for c in list(np.flatnonzero(jump | change) + 1) + [n]:
                end = c + 1 if c < n and not jump[c - 1] else c
                if end - start >= 2:
                    line = COLOURS["person" if who[start] else "policy"]
                    pygame.draw.lines(scr, line, False, xy[start:end].tolist(), 3)
                start = c
        m.draw_agent(scr, scene.pos, scene.heading, scene.goal, colour)
        pygame.draw.rect(scr, colour, pygame.Rect(0, 0, MAP_SIZE, MAP_SIZE), 8)

        x0, w = MAP_SIZE + 16, WINDOW[0] - MAP_SIZE - 32
        pygame.draw.rect(scr, PANEL, pygame.Rect(MAP_SIZE, 0, WINDOW[0] - MAP_SIZE, WINDOW[1]))
        y = 12
        y += self._text(scene.title, (x0, y), "mid") + 8
        pygame.draw.rect(scr, colour, pygame.Rect(x0, y, w, 52), border_radius=6)
        self._text(scene.banner, (x0 + 12, y + 12), "big", (255, 255, 255))
        y += 64
        y = self._chart(scene, x0, y, w, 120) + 10
        for line in scene.lines:
            y += self._text(line, (x0, y), "small") + 4
        if scene.progress is not None:
            frac, text = scene.progress
            y += 6
            box = pygame.Rect(x0, y, w, 22)
            pygame.draw.rect(scr, (60, 62, 70), box, border_radius=4)
            if frac is None:  # busy: a block that moves, no claim of progress
                t = (scene.clock_s * 0.8) % 1.0
                pygame.draw.rect(scr, COLOURS["retrain"], pygame.Rect(x0 + int(t * (w - 60)), y, 60, 22),
                                 border_radius=4)
            else:
                pygame.draw.rect(scr, COLOURS["retrain"], pygame.Rect(x0, y, int(w * min(frac, 1.0)), 22),
                                 border_radius=4)
            y += 26
            y += self._text(text, (x0, y), "small") + 4
        wrapped = [(line, (250, 210, 120)) for m in scene.messages for line in self._wrap(m, w)]
        wrapped += [(line, DIM) for h in scene.help for line in self._wrap(h, w)]
        y = max(y + 6, WINDOW[1] - 20 * len(wrapped) - 8)
        for line, col in wrapped:
            y += self._text(line, (x0, y), "small", col) + 3

    def _wrap(self, text: str, width: int) -> List[str]:
        """``text`` cut at spaces into lines that fit ``width`` pixels."""
        font, lines, cur = self.fonts["small"], [], ""
        for word in text.split(" "):
            trial = f"{cur} {word}" if cur else word
            if cur and font.size(trial)[0] > width:
                lines.append(cur)
                cur = "  " + word
            else:
                cur = trial
        return lines + [cur] if cur else lines

    def _chart(self, scene: Scene, x0, y0, w, h) -> int:
        """The measure (white) and its threshold (amber) over the last frames; the frames
        the person drove shaded in its colour. Returns the y below it."""
        pygame = pygame_module()
        scr = self.screen
        y0 += self._text(scene.chart_label, (x0, y0), "small", DIM) + 2
        box = pygame.Rect(x0, y0, w, h)
        pygame.draw.rect(scr, (28, 30, 34), box)
        m, thr, person = (np.asarray(a, np.float64) for a in scene.chart)
        n = len(m)
        if n:
            finite = np.concatenate([m[np.isfinite(m)], thr[np.isfinite(thr)]])
            top = max(float(finite.max()) * 1.15, 1e-6) if finite.size else 1.0
            dx = w / (CHART_FRAMES - 1)
            xs = x0 + w - 1 - (n - 1 - np.arange(n)) * dx
            ys = lambda v: y0 + h - 2 - (np.clip(v, 0, top) / top) * (h - 4)
            for i in np.flatnonzero(person > 0.5):
                pygame.draw.line(scr, (110, 50, 30), (xs[i], y0), (xs[i], y0 + h - 1), int(math.ceil(dx)) + 1)
            for series, col in ((thr, (240, 170, 0)), (m, (245, 245, 245))):
                ok = np.flatnonzero(np.isfinite(series))
                if len(ok) >= 2:
                    pygame.draw.lines(scr, col, False, np.stack([xs[ok], ys(series[ok])], 1).tolist(), 2)
        pygame.draw.rect(scr, (80, 82, 90), box, 1)
        self._text("white: measure, amber: threshold, shaded: you drove", (x0, y0 + h + 2), "small", DIM)
        return y0 + h + 20

    def flip(self) -> None:
        pygame_module().display.flip()

    def save(self, path) -> None:
        pygame_module().image.save(self.screen, str(path))
