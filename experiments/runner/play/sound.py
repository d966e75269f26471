"""The hand-over beep: a short tone made with numpy, played through pygame.mixer. Without
an audio device the game goes on silently and says so once."""

from __future__ import annotations

import sys
from typing import Optional

import numpy as np

from experiments.runner.play.controls import pygame_module

NO_SOUND = "play: no sound ({why}); hand-overs are shown by the countdown and the colour"


def tone(freq_hz: float, seconds: float, rate: int, channels: int, volume: float = 0.4) -> np.ndarray:
    """int16 samples ``[n]`` (mono) or ``[n, channels]`` of a sine with 10 ms fades."""
    n = max(1, int(rate * seconds))
    t = np.arange(n) / rate
    fade = np.minimum(1.0, np.minimum(t, t[::-1]) / 0.01)
    wave = (volume * 32767 * np.sin(2 * np.pi * freq_hz * t) * fade).astype(np.int16)
    return wave if channels == 1 else np.repeat(wave[:, None], channels, axis=1)


class Beeper:
    """``beep()`` plays the hand-over tone; ``message`` says why there is none (reported
    once on stderr, on the first beep, and kept for the screen)."""

    def __init__(self, enabled: bool = True, stream=None):
        self.message: Optional[str] = None
        self._sound = None
        self._reported = False
        self._stream = stream
        if not enabled:
            self.message = NO_SOUND.format(why="--no-sound")
            self._reported = True  # asked for: nothing to report
            return
        pygame = pygame_module()
        try:
            if not pygame.mixer.get_init():
                pygame.mixer.init(frequency=44100, size=-16, channels=1)
            rate, size, channels = pygame.mixer.get_init()
            if size != -16:
                raise pygame.error(f"mixer sample format {size}; the beep is made for int16")
            self._sound = pygame.sndarray.make_sound(tone(880.0, 0.18, rate, channels))
        except (pygame.error, ImportError, ValueError) as e:
            self.message = NO_SOUND.format(why=f"pygame.mixer: {e}")

    def beep(self) -> bool:
        """Play the tone; False (and the one report) when there is no sound."""
        if self._sound is not None:
            self._sound.play()
            return True
        if not self._reported:
            print(self.message, file=self._stream or sys.stderr)
            self._reported = True
        return False
