"""Flag values of the ``mrta-opt`` command: parsed, checked, refused by name.

The argparse ``type=`` converters and the checks every command shares
(methods, ``-O METHOD.KEY=VALUE``, comma lists, ``-o``), each raising
:class:`~mrta_opt.errors.MrtaError` with a one-line message.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mrta_opt.algorithms import methods
from mrta_opt.compare import DEFAULT_COMPARE_METHODS
from mrta_opt.errors import InvalidOptionError, MrtaError
from mrta_opt.files import check_output_path
from mrta_opt.studies.config import capacity_policy, check_method_options

__all__ = [
    "capacity",
    "chosen_methods",
    "command_line",
    "csv_items",
    "int_items",
    "method_options",
    "output_file",
    "parse_capacity",
    "parse_option",
]


def capacity(text: str, where: str = "--capacity") -> Any:
    text = text.strip()
    return capacity_policy(int(text) if text.lstrip("-").isdigit() else text, where)


def parse_capacity(text: str) -> Any:
    try:
        return capacity(text)
    except InvalidOptionError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def parse_option(text: str) -> tuple[str, Any]:
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"options are KEY=VALUE, got {text!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key, value


def csv_items(flag: str, text: str, what: str) -> list[str]:
    """The non-empty entries of a comma-separated flag; none at all is refused."""
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items:
        raise InvalidOptionError(f"{flag} {text!r} names no {what}; give a comma-separated list")
    return items


def int_items(flag: str, text: str, what: str, minimum: int = 1) -> list[int]:
    out = []
    for item in csv_items(flag, text, what):
        try:
            value = int(item)
        except ValueError:
            value = None
        if value is None or value < minimum:
            raise InvalidOptionError(
                f"{flag} {text!r}: {item!r} is not an integer >= {minimum}"
            )
        out.append(value)
    return out


def chosen_methods(text: str | None) -> list[str]:
    """``--methods``: known names, at least one, no repeats; default the compare set."""
    available = set(methods())
    if text is None:
        return [m for m in DEFAULT_COMPARE_METHODS if m in available]
    chosen = [m.strip() for m in text.split(",") if m.strip()]
    if not chosen:
        raise MrtaError(
            f"--methods {text!r} names no method; give a comma-separated list of: "
            f"{', '.join(sorted(available))}"
        )
    for m in chosen:
        if m not in available:
            raise MrtaError(
                f"unknown method {m!r} in --methods; available methods: "
                f"{', '.join(sorted(available))}"
            )
    if len(set(chosen)) != len(chosen):
        raise MrtaError(f"--methods {text!r} names a method twice")
    return chosen


def method_options(
    pairs: Sequence[tuple[str, Any]], chosen: Sequence[str]
) -> dict[str, dict[str, Any]]:
    """``-O METHOD.KEY=VALUE``: the method must be in the run and take the option."""
    opts: dict[str, dict[str, Any]] = {}
    for key, value in pairs:
        method, dot, name = key.partition(".")
        if not dot or not method or not name:
            raise InvalidOptionError(f"-O options are METHOD.KEY=VALUE, got {key!r}")
        if method not in chosen:
            where = "an unknown method" if method not in methods() else "a method not in this run"
            raise InvalidOptionError(
                f"-O {key}: {method!r} is {where}; the run's methods are: {', '.join(chosen)}"
            )
        check_method_options(method, [name], f"-O {key}")
        opts.setdefault(method, {})[name] = value
    return opts


def output_file(args: argparse.Namespace, sources: Sequence[str] = ()) -> Path | None:
    """``-o FILE`` checked before any work (an empty name, a folder, FIFO or device
    is refused by name); None when not given."""
    if args.output is None:
        return None
    check_output_path(args.output, sources=sources)
    return Path(args.output)


def command_line(args: argparse.Namespace) -> str:
    """The full command that ran, as a shell line."""
    return shlex.join(["mrta-opt", *getattr(args, "argv", sys.argv[1:])])
