"""Argparse ``type=`` converters for the repository's scripts (``benchmarks/``).

Each converter checks one flag's value when the command line is read, so a
bad value is refused by argparse in one line (``error: argument --sizes:
...``, exit status 2) before any world is solved, not by a traceback from
deep inside the run. Comma lists keep their order; an empty entry or an
empty list is refused.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Iterable
from typing import Any

__all__ = ["GRAPHS", "comma_integers", "comma_items", "count", "int_list", "milp_configs", "names",
           "probability", "run_or_refuse", "seconds"]

#: the communication graphs a script may name (``communication_graph``'s names)
GRAPHS = ("complete", "line", "ring", "star", "geometric")


def comma_items(text: str, what: str) -> list[str]:
    """The entries of a comma-separated list, stripped, in order.

    Raises
    ------
    ValueError
        If the text holds no entry, or an empty one (``"5,,10"``, ``"5,"``):
        a list is never read with an entry silently left out. The message
        says why, without the text itself (the caller names the flag).
    """
    items = [t.strip() for t in text.split(",")]
    if not text.strip() or all(not t for t in items):
        raise ValueError(f"names no {what}; give a comma-separated list")
    if any(not t for t in items):
        raise ValueError(f"has an empty entry; give a comma-separated list of {what}")
    return items


def comma_integers(text: str, what: str, minimum: int = 1) -> list[int]:
    """The integers of a comma-separated list, each at least ``minimum``.

    Raises
    ------
    ValueError
        As :func:`comma_items`, or naming the first entry that is not such an integer.
    """
    out = []
    for item in comma_items(text, what):
        try:
            value = int(item)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise ValueError(f"{item!r} is not an integer >= {minimum} ({what})")
        out.append(value)
    return out


def int_list(what: str, minimum: int = 1) -> Callable[[str], list[int]]:
    """A converter of comma-separated integers, each at least ``minimum``."""

    def convert(text: str) -> list[int]:
        try:
            return comma_integers(text, what, minimum)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None

    return convert


def names(what: str, choices: Iterable[str] | None = None) -> Callable[[str], list[str]]:
    """A converter of comma-separated names; with ``choices``, each must be one of them."""
    known = None if choices is None else tuple(choices)

    def convert(text: str) -> list[str]:
        try:
            items = comma_items(text, what)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None
        if known is not None:
            unknown = [t for t in items if t not in known]
            if unknown:
                raise argparse.ArgumentTypeError(
                    f"unknown {what} {', '.join(map(repr, unknown))}; known: {', '.join(known)}"
                )
        return items

    return convert


def count(minimum: int = 0) -> Callable[[str], int]:
    """A converter of one integer of at least ``minimum`` (a count of worlds, repeats...)."""

    def convert(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer >= {minimum}")
        return value

    return convert


def seconds(text: str) -> float:
    """A converter of a finite, non-negative number of seconds."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number of seconds >= 0")
    return value


def milp_configs(text: str) -> list[str]:
    """A converter of comma-separated ``BACKEND:FORMULATION`` pairs of ``solve(p, "milp")``."""
    from mrta_opt.backends.base import BACKENDS
    from mrta_opt.milp_options import FORMULATION_CHOICES

    out = names("BACKEND:FORMULATION pairs")(text)
    for item in out:
        backend, sep, formulation = item.partition(":")
        if not sep or backend not in BACKENDS or formulation not in FORMULATION_CHOICES:
            raise argparse.ArgumentTypeError(
                f"{item!r} is not BACKEND:FORMULATION with a backend of "
                f"{', '.join(BACKENDS)} and a formulation of {', '.join(FORMULATION_CHOICES)}"
            )
    return out


def probability(text: str) -> float:
    """A converter of a message-loss probability in ``[0, 1)``."""
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a probability in [0, 1)")
    return value


def run_or_refuse(parser: argparse.ArgumentParser, run: Callable[..., int], *args: Any) -> int:
    """``run(*args)``; an :class:`~mrta_opt.errors.MrtaError` it raises (a solver missing
    from this machine, an option a method refuses) is reported by ``parser`` in one line."""
    from mrta_opt.errors import MrtaError

    try:
        return run(*args)
    except MrtaError as exc:
        parser.error(str(exc))
