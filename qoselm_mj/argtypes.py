"""argparse value types shared by the command modules: numbers with a range, one message."""

from __future__ import annotations

import argparse
import math


def integer(lo: int | None = None, hi: int | None = None):
    """An int type for argparse, optionally bounded (lo <= v <= hi)."""

    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
        _check(v, text, lo, hi)
        return v

    return parse


def number(lo: float | None = None, hi: float | None = None, lo_open: bool = False):
    """A finite float type for argparse, optionally bounded (lo <= v <= hi, or lo < v)."""

    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
        if lo_open and lo is not None and v <= lo:
            raise argparse.ArgumentTypeError(f"must be > {lo:g}: {text!r}")
        _check(v, text, None if lo_open else lo, hi)
        return v

    return parse


def _check(v, text, lo, hi):
    if lo is not None and hi is not None and not lo <= v <= hi:
        raise argparse.ArgumentTypeError(f"must be in [{lo:g}, {hi:g}]: {text!r}")
    if lo is not None and v < lo:
        raise argparse.ArgumentTypeError(f"must be >= {lo:g}: {text!r}")
    if hi is not None and v > hi:
        raise argparse.ArgumentTypeError(f"must be <= {hi:g}: {text!r}")
