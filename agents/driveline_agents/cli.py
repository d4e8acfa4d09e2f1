"""What the package's command lines share: argument types that refuse bad values while parsing,
and the entry point that turns the library's ``ValueError`` into argparse's usage error. A bad
argument is then ``error: ...`` and exit status 2, not a traceback, nor a run that trains for
no steps."""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable


def count(minimum: int = 1) -> Callable[[str], int]:
    """An argparse type: an integer of at least ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {value}")
        return value

    return parse


def finite(minimum: float = -math.inf) -> Callable[[str], float]:
    """An argparse type: a finite number of at least ``minimum``."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value) or value < minimum:
            raise argparse.ArgumentTypeError(f"must be a finite number of at least {minimum}, got {text}")
        return value

    return parse


def run(main: Callable[[list[str] | None], int], prog: str) -> int:
    """``main()`` as a command: a ``ValueError`` (the library's bad input: an unknown task, a bad
    option, a bad hyper-parameter) is printed as ``prog: error: ...`` with exit status 2."""
    try:
        return main(None)
    except ValueError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
