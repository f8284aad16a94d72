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

from mrta_opt._script_args import comma_integers, comma_items
from mrta_opt.algorithms import methods
from mrta_opt.compare import DEFAULT_COMPARE_METHODS, LEARNED_COMPARE_METHODS, method_of
from mrta_opt.errors import InvalidOptionError, MrtaError, SolverUnavailableError
from mrta_opt.files import check_output_path
from mrta_opt.studies.config import capacity_policy, check_method_options

__all__ = [
    "capacity",
    "chosen_methods",
    "command_line",
    "csv_items",
    "default_compare_methods",
    "int_items",
    "method_options",
    "output_file",
    "parse_capacity",
    "parse_option",
    "split_methods",
    "variant_options",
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
    except ValueError:  # not JSON (or an integer beyond Python's digit limit): the text itself
        value = raw
    return key, value


def unique_options(pairs: Sequence[tuple[str, Any]]) -> dict[str, Any]:
    """``-O KEY=VALUE`` pairs as a dict; a key given twice is refused, not overwritten."""
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise InvalidOptionError(f"-O {key} is given twice ({out[key]!r} and {value!r}); "
                                     "give it once")  # fmt: skip
        out[key] = value
    return out


def csv_items(flag: str, text: str, what: str) -> list[str]:
    """The entries of a comma-separated flag (:func:`~mrta_opt._script_args.comma_items`);
    none at all, or an empty one, is refused."""
    try:
        return comma_items(text, what)
    except ValueError as exc:
        raise InvalidOptionError(f"{flag} {text!r}: {exc}") from None


def int_items(flag: str, text: str, what: str, minimum: int = 1) -> list[int]:
    """The integers of a comma-separated flag, each at least ``minimum``."""
    try:
        return comma_integers(text, what, minimum)
    except ValueError as exc:
        raise InvalidOptionError(f"{flag} {text!r}: {exc}") from None


def default_compare_methods() -> list[str]:
    """The default ``compare`` rows: the compare set, with the default learned bidder's
    rows beside warped CBBA's (bids alone after ``cbba[improve=none]``, with trade
    after ``cbba``; each alone and in a portfolio) when it can run."""
    from importlib.util import find_spec

    from mrta_opt.bidders.shipped import LEARNED, shipped_models

    available = set(methods())
    rows = [m for m in DEFAULT_COMPARE_METHODS if method_of(m) in available]
    if "cbba" in available and LEARNED in shipped_models() and find_spec("torch") is not None:
        alone = [m for m in LEARNED_COMPARE_METHODS if "improve=none" in m]
        at = rows.index("cbba[improve=none]") + 1
        rows[at:at] = alone
        rows.extend(m for m in LEARNED_COMPARE_METHODS if m not in alone)
    return rows


def split_methods(text: str) -> list[str]:
    """``--methods``: the comma-separated entries, stripped, a comma inside ``[...]`` kept
    (an empty entry stays, as ``""``, for :func:`chosen_methods` to refuse)."""
    out, depth, start = [], 0, 0
    for k, ch in enumerate(text):
        depth += {"[": 1, "]": -1}.get(ch, 0)
        if ch == "," and depth == 0:
            out.append(text[start:k])
            start = k + 1
    out.append(text[start:])
    return [m.strip() for m in out]


def variant_options(label: str) -> dict[str, Any]:
    """The options written in a row label: ``cbba[bidder=learned,improve=none]`` gives
    ``{"bidder": "learned", "improve": "none"}`` (values parsed as JSON if they can be)."""
    method, bracket, rest = label.partition("[")
    if not bracket:
        return {}
    if not method or not rest.endswith("]") or "[" in rest or "]" in rest[:-1]:
        raise MrtaError(f"--methods entry {label!r}: write a variant as METHOD[KEY=VALUE,...]")
    out: dict[str, Any] = {}
    for item in (t.strip() for t in rest[:-1].split(",")):
        key, sep, _ = item.partition("=")
        if not sep or not key.strip():
            raise MrtaError(f"--methods entry {label!r}: {item!r} is not KEY=VALUE")
        key, value = parse_option(item)
        if key.strip() in out:
            raise MrtaError(f"--methods entry {label!r} sets {key.strip()!r} twice")
        out[key.strip()] = value
    if not out:
        raise MrtaError(f"--methods entry {label!r} sets no option")
    return out


def chosen_methods(text: str | None) -> list[str]:
    """``--methods``: row labels, each a known method or a variant of one
    (``cbba[bidder=learned]``) taking the options it sets; at least one, no
    repeats; default :func:`default_compare_methods`."""
    available = set(methods())
    if text is None:
        return default_compare_methods()
    chosen = split_methods(text)
    if not any(chosen):
        raise MrtaError(
            f"--methods {text!r} names no method; give a comma-separated list of: "
            f"{', '.join(sorted(available))}"
        )
    if not all(chosen):
        raise MrtaError(f"--methods {text!r} has an empty entry; give a comma-separated list")
    for m in chosen:
        if method_of(m) not in available:
            raise MrtaError(
                f"unknown method {method_of(m)!r} in --methods; available methods: "
                f"{', '.join(sorted(available))}"
            )
        check_method_options(method_of(m), variant_options(m), f"--methods {m}")
    if len(set(chosen)) != len(chosen):
        raise MrtaError(f"--methods {text!r} names a method twice")
    return chosen


def method_options(
    pairs: Sequence[tuple[str, Any]], chosen: Sequence[str]
) -> dict[str, dict[str, Any]]:
    """Each row's options: ``-O METHOD.KEY=VALUE`` for every row of that method (the
    method must be in the run and take the option), then the row's own
    ``METHOD[KEY=VALUE]`` options, which win.

    Raises
    ------
    InvalidOptionError
        For a malformed pair, a method not in the run, an option it does not
        take, a key given twice, or an ``-O`` that no row uses (every row of
        its method sets that option itself).
    """
    run_methods = {method_of(m) for m in chosen}
    given: dict[str, dict[str, Any]] = {}
    for key, value in unique_options(pairs).items():
        method, dot, name = key.partition(".")
        if not dot or not method or not name:
            raise InvalidOptionError(f"-O options are METHOD.KEY=VALUE, got {key!r}")
        if method not in run_methods:
            where = "an unknown method" if method not in methods() else "a method not in this run"
            raise InvalidOptionError(
                f"-O {key}: {method!r} is {where}; the run's methods are: "
                f"{', '.join(sorted(run_methods))}"
            )
        check_method_options(method, [name], f"-O {key}")
        given.setdefault(method, {})[name] = value
    for method, table in given.items():
        rows = [m for m in chosen if method_of(m) == method]
        for name in table:
            if all(name in variant_options(m) for m in rows):
                raise InvalidOptionError(
                    f"-O {method}.{name} is not used: every {method} row sets {name} itself "
                    f"({', '.join(rows)}); leave the -O out or add a row without it"
                )
    opts: dict[str, dict[str, Any]] = {}
    for label in chosen:
        merged = {**given.get(method_of(label), {}), **variant_options(label)}
        if merged:
            opts[label] = merged
    return opts


def output_file(args: argparse.Namespace, sources: Sequence[str] = ()) -> Path | None:
    """``-o FILE`` checked before any work (an empty name, a folder, FIFO or device
    is refused by name); None when not given."""
    if args.output is None:
        return None
    check_output_path(args.output, sources=sources)
    return Path(args.output)


def dask_client(address: str) -> Any:
    """A Dask ``distributed`` client of the scheduler at ``address``, or one line naming why not."""
    try:
        from distributed import Client
    except ModuleNotFoundError:
        raise SolverUnavailableError(
            "--scheduler needs dask.distributed: pip install 'mrta-opt[dask]'"
        ) from None
    try:
        return Client(address)
    except (OSError, ValueError, TypeError) as exc:
        raise MrtaError(f"--scheduler {address}: cannot reach the Dask scheduler: {exc}") from None


def command_line(args: argparse.Namespace) -> str:
    """The full command that ran, as a shell line."""
    return shlex.join(["mrta-opt", *getattr(args, "argv", sys.argv[1:])])
