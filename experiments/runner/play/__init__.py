"""The machinery of ``python -m experiments.play`` (play the expert): the loop (``app``),
its clock, the person's controls, the game stepped on the host, the window, the beep, the
session's files and figures."""
