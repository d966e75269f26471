"""What the experiments' small command-line tools share: the common flags, the checks of
their values (a ``ValueError`` naming the flag and the allowed values) and exit code 2."""

from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

EXIT_BAD_INPUT = 2


def parser(doc: str, seeds: int, seed: int = 0) -> argparse.ArgumentParser:
    """``--env`` (racecar), ``--preset`` (quick), ``--seeds`` and ``--seed`` (the first seed:
    seeds N..N+seeds-1; a tool that chooses hyperparameters defaults to 1000, seeds the
    benchmark does not report); the tool adds its own."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--env", default="racecar")
    ap.add_argument("--preset", default="quick")
    ap.add_argument("--seeds", type=int, default=seeds)
    ap.add_argument("--seed", type=int, default=seed, help=f"first seed (default {seed})")
    return ap


def check_seed(value: int) -> None:
    if value < 0:
        raise ValueError(f"--seed {value}: allowed values are integers >= 0")


def check_choice(flag: str, value, allowed: Sequence[str]) -> None:
    if value not in allowed:
        raise ValueError(f"{flag}: {value!r} not allowed; allowed: {', '.join(allowed)}")


def check_positive(flag: str, value: int) -> None:
    if value < 1:
        raise ValueError(f"{flag} {value}: allowed values are integers >= 1")


def main(parse_args: Callable, body: Callable, argv) -> int:
    """``body(parse_args(argv))``, or ``error: ...`` on stderr and exit code 2 for bad input."""
    try:
        args = parse_args(argv)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return body(args)
