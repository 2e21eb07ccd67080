"""argparse value types for counts and limits: a bad value is a usage error (exit 2) naming
the flag, the rule and the value, before any work starts."""

from __future__ import annotations

import argparse
import math


def count(minimum: int = 1):
    """An integer type accepting values ``>= minimum`` (``count(1)``: episodes, epochs, steps)."""

    def parse(text: str) -> int:
        try:
            val = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if val < minimum:
            raise argparse.ArgumentTypeError(f"must be at least {minimum}, got {val}")
        return val

    parse.__name__ = "count"  # argparse names the type in its messages
    return parse


def number(minimum: float = 0.0, strict: bool = False):
    """A finite float type accepting values ``>= minimum`` (``> minimum`` when ``strict``)."""

    def parse(text: str) -> float:
        try:
            val = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(val):
            raise argparse.ArgumentTypeError(f"must be a finite number, got {text!r}")
        if val < minimum or (strict and val == minimum):
            raise argparse.ArgumentTypeError(f"must be {'above' if strict else 'at least'} {minimum:g}, got {val:g}")
        return val

    parse.__name__ = "number"
    return parse


positive_count = count(1)
non_negative_count = count(0)
positive_number = number(0.0, strict=True)
non_negative_number = number(0.0)
