"""The person's controls: the key map (``experiments/play_keys.toml``), a gamepad, and the
action vector of what is held, per env.

RaceCar's action is ``spaces.Keys(4)``: forward, backward, left, right, pressed together as
on a keyboard (> 0.5 pressed). Maze's is ``Composite((Keys(4), Box(1)))``: forward,
backward, strafe left, strafe right, and a rotation in [-1, 1] (counter-clockwise
positive), which two keys (or a stick) turn. ``action_vector`` is that map, a pure function.
``Input`` keeps what is held from the events it is given (so that injected events drive it
exactly as real ones do) and turns commands into names.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import tomllib
import warnings
from typing import Dict, FrozenSet, Iterable, List, Optional, Tuple

import numpy as np

os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

DEFAULT_KEYS = pathlib.Path(__file__).resolve().parents[2] / "play_keys.toml"
ENV_ACTIONS = {
    "racecar": ("forward", "backward", "left", "right"),
    "maze": ("forward", "backward", "strafe_left", "strafe_right", "turn_left", "turn_right"),
}
COMMANDS = ("takeover", "pause", "mark_success", "mark_failed", "quit")
GAMEPAD_AXES = ("throttle_axis", "steer_axis", "turn_axis")
GAMEPAD_FIELDS = ("deadzone",) + GAMEPAD_AXES + COMMANDS


def pygame_module():
    """pygame, or an error that says how to install it (an optional dependency)."""
    try:
        import pygame
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ImportError("python -m experiments.play needs pygame: pip install -e \".[play]\"") from e
    return pygame


def action_vector(env: str, pressed: FrozenSet[str], turn: float = 0.0) -> np.ndarray:
    """The env's action for the actions held (``pressed``: names of ``ENV_ACTIONS[env]``).
    RaceCar: ``[4]`` keys as 0/1. Maze: ``[5]``, the four movement keys and the rotation
    ``turn_left - turn_right + turn`` clipped to [-1, 1] (``turn``: a stick's value)."""
    if env == "racecar":
        return np.array([float(k in pressed) for k in ENV_ACTIONS[env]], np.float32)
    if env == "maze":
        keys = [float(k in pressed) for k in ENV_ACTIONS[env][:4]]
        rot = float("turn_left" in pressed) - float("turn_right" in pressed) + float(turn)
        return np.array(keys + [float(np.clip(rot, -1.0, 1.0))], np.float32)
    raise ValueError(f"env {env!r} is invalid; allowed: {', '.join(ENV_ACTIONS)}")


@dataclasses.dataclass(frozen=True)
class Gamepad:
    deadzone: float = 0.5
    throttle_axis: int = 1
    steer_axis: int = 0
    turn_axis: int = 2
    buttons: Tuple[Tuple[int, str], ...] = ((0, "takeover"), (1, "mark_failed"), (3, "mark_success"),
                                            (6, "quit"), (7, "pause"))

    def pressed(self, env: str, axes: Dict[int, float], hat: Tuple[int, int]) -> Tuple[FrozenSet[str], float]:
        """(actions held, continuous turn) from the stick axes and the d-pad."""
        dz = self.deadzone
        y = axes.get(self.throttle_axis, 0.0)
        x = axes.get(self.steer_axis, 0.0)
        out = set()
        if y < -dz or hat[1] > 0:
            out.add("forward")
        if y > dz or hat[1] < 0:
            out.add("backward")
        side = ("left", "right") if env == "racecar" else ("strafe_left", "strafe_right")
        if x < -dz or hat[0] < 0:
            out.add(side[0])
        if x > dz or hat[0] > 0:
            out.add(side[1])
        turn = 0.0
        if env == "maze":
            v = axes.get(self.turn_axis, 0.0)
            turn = -float(v) if abs(v) > dz else 0.0  # stick right: turn right (clockwise)
        return frozenset(out), turn


@dataclasses.dataclass(frozen=True)
class Bindings:
    """One env's key map: key code -> action or command name; ``names``: name -> key names
    (for the help line)."""

    env: str
    keys: Dict[int, str]
    commands: Dict[int, str]
    names: Dict[str, Tuple[str, ...]]
    gamepad: Gamepad

    def help(self, name: str) -> str:
        return "/".join(self.names.get(name, ())) or "-"


def _key_code(pygame, name: str, where: str) -> int:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # key_code warns before pygame.init; the codes are the same
        try:
            return pygame.key.key_code(name)
        except ValueError:
            raise ValueError(f"{where}: unknown key name {name!r}; allowed: pygame's key names "
                             "(pygame.key.name), such as 'up', 'w', 'space', 'escape', 'return'") from None


def load_bindings(env: str, path=DEFAULT_KEYS) -> Bindings:
    """Read ``env``'s key map from the TOML file at ``path``; every mistake is a ValueError
    naming the table, the field and what is allowed."""
    pygame = pygame_module()
    if env not in ENV_ACTIONS:
        raise ValueError(f"--env {env!r} is invalid; allowed: {', '.join(ENV_ACTIONS)}")
    path = pathlib.Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"--keys {path}: no such file") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"--keys {path}: not a TOML file ({e})") from None
    allowed_tables = tuple(ENV_ACTIONS) + ("commands", "gamepad")
    for table in data:
        if table not in allowed_tables:
            raise ValueError(f"{path}: unknown table [{table}]; allowed: {', '.join(allowed_tables)}")
    keys: Dict[int, str] = {}
    commands: Dict[int, str] = {}
    names: Dict[str, Tuple[str, ...]] = {}
    owner: Dict[int, str] = {}
    for table, fields, target in ((env, ENV_ACTIONS[env], keys), ("commands", COMMANDS, commands)):
        section = data.get(table)
        if not isinstance(section, dict):
            raise ValueError(f"{path}: lacks the table [{table}] (fields: {', '.join(fields)})")
        for field in section:
            if field not in fields:
                raise ValueError(f"{path}: [{table}] {field}: unknown field; allowed: {', '.join(fields)}")
        for field in fields:
            if field not in section:
                raise ValueError(f"{path}: [{table}] lacks {field!r}; needed: {', '.join(fields)}")
            value = section[field]
            value = [value] if isinstance(value, str) else value
            if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
                raise ValueError(f"{path}: [{table}] {field} = {section[field]!r} is invalid; allowed: "
                                 "a key name or a non-empty list of key names")
            for name in value:
                code = _key_code(pygame, name, f"{path}: [{table}] {field}")
                if code in owner:
                    raise ValueError(f"{path}: [{table}] {field}: key {name!r} is bound twice "
                                     f"(also to {owner[code]}); allowed: a key bound once")
                owner[code] = f"[{table}] {field}"
                target[code] = field
            names[field] = tuple(value)
    return Bindings(env, keys, commands, names, _gamepad(data.get("gamepad", {}), path))


def _gamepad(section, path) -> Gamepad:
    if not isinstance(section, dict):
        raise ValueError(f"{path}: [gamepad] must be a table")
    for field, v in section.items():
        if field not in GAMEPAD_FIELDS:
            raise ValueError(f"{path}: [gamepad] {field}: unknown field; allowed: {', '.join(GAMEPAD_FIELDS)}")
        if field == "deadzone":
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v < 1.0:
                raise ValueError(f"{path}: [gamepad] deadzone = {v!r} is invalid; allowed: a number in [0, 1)")
        elif isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{path}: [gamepad] {field} = {v!r} is invalid; allowed: an int >= 0 "
                             "(an axis or button number)")
    g = Gamepad()
    buttons = tuple((section[c], c) for c in COMMANDS if c in section) or g.buttons
    return Gamepad(deadzone=float(section.get("deadzone", g.deadzone)),
                   throttle_axis=section.get("throttle_axis", g.throttle_axis),
                   steer_axis=section.get("steer_axis", g.steer_axis),
                   turn_axis=section.get("turn_axis", g.turn_axis), buttons=buttons)


class Input:
    """What the person holds and asks for, from pygame events (real or posted).

    ``handle(events)`` updates the held keys, the gamepad's axes and d-pad, and returns the
    commands fired (``COMMANDS``; a window close is ``"quit"``) in order. ``pressed`` and
    ``action`` read the held state. A lost window focus releases every key (their key-up
    events go to another window)."""

    def __init__(self, bindings: Bindings):
        self.bindings = bindings
        self.held: set = set()  # key codes
        self.axes: Dict[int, float] = {}
        self.hat: Tuple[int, int] = (0, 0)
        self.joysticks: list = []
        self.messages: List[str] = []

    def open_gamepads(self) -> None:
        pygame = pygame_module()
        pygame.joystick.init()
        for i in range(pygame.joystick.get_count()):
            self._open(i)

    def _open(self, index: int) -> None:
        pygame = pygame_module()
        try:
            j = pygame.joystick.Joystick(index)
            j.init()
        except pygame.error as e:
            self.messages.append(f"gamepad {index}: could not be opened ({e})")
            return
        self.joysticks.append(j)
        self.messages.append(f"gamepad: {j.get_name()}")

    def handle(self, events: Iterable) -> List[str]:
        pygame = pygame_module()
        b = self.bindings
        fired: List[str] = []
        buttons = dict(b.gamepad.buttons)
        for e in events:
            if e.type == pygame.QUIT:
                fired.append("quit")
            elif e.type == pygame.KEYDOWN:
                if e.key in b.commands:
                    fired.append(b.commands[e.key])
                elif e.key in b.keys:
                    self.held.add(e.key)
            elif e.type == pygame.KEYUP:
                self.held.discard(e.key)
            elif e.type == pygame.WINDOWFOCUSLOST:
                self.held.clear()
            elif e.type == pygame.JOYAXISMOTION:
                self.axes[e.axis] = float(e.value)
            elif e.type == pygame.JOYHATMOTION:
                self.hat = tuple(e.value)
            elif e.type == pygame.JOYBUTTONDOWN and e.button in buttons:
                fired.append(buttons[e.button])
            elif e.type == pygame.JOYDEVICEADDED and not self.joysticks:
                self._open(e.device_index)
        return fired

    def pressed(self) -> Tuple[FrozenSet[str], float]:
        keys = frozenset(self.bindings.keys[k] for k in self.held if k in self.bindings.keys)
        pad, turn = self.bindings.gamepad.pressed(self.bindings.env, self.axes, self.hat)
        return keys | pad, turn

    def action(self) -> np.ndarray:
        pressed, turn = self.pressed()
        return action_vector(self.bindings.env, pressed, turn)

    def key_of(self, name: str) -> Optional[int]:
        """A key code bound to the action or command ``name`` (for tests and help)."""
        for table in (self.bindings.keys, self.bindings.commands):
            for code, n in table.items():
                if n == name:
                    return code
        return None
