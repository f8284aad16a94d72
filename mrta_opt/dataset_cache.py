"""The record cache of a dataset build: reading records, whether one serves, conflicts.

A build (:func:`mrta_opt.dataset_builder.build_dataset`) keeps each finished
world as one JSON record, ``<cache_dir>/<name>/worlds/NNNNNN.json``
(:func:`record_path`), the solution with its problem and the request it was
solved for. This module reads such records (:func:`read_record`), says whether
one serves a request (:func:`record_serves`) or may be replaced by it
(:func:`record_superseded`), and words the refusal of a build that would
replace results made otherwise (:class:`CacheConflictError`,
:func:`conflict_message`, :func:`check_dataset_file`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mrta_opt.errors import DataFormatError, PathError
from mrta_opt.files import read_regular_text
from mrta_opt.io import from_dict, to_dict
from mrta_opt.problem import Problem
from mrta_opt.solution import Solution, Status

__all__ = [
    "CacheConflictError",
    "check_dataset_file",
    "conflict_message",
    "describe_record",
    "plain_options",
    "read_record",
    "record_path",
    "record_serves",
    "record_superseded",
]

#: options that change how fast a record is made, never how strong it is
_SPEED_ONLY = ("threads",)

#: worlds named in a refusal's message, at most
_SHOWN = 5


class CacheConflictError(PathError):
    """A build would replace cached results made with another method or options.

    Raised before anything is solved or written: the records (or the
    dataset file) stay as they are. Build under another dataset name or in
    another ``cache_dir``, or delete the records named to solve them again.
    """


def plain_options(options: dict[str, Any]) -> dict[str, Any]:
    """``options`` as they read back from JSON (so stored and asked options compare)."""
    return json.loads(json.dumps(options, allow_nan=False, default=str))


def _time_limits(solved_with: Any, method: str, options: dict[str, Any]) -> tuple[Any, Any] | None:
    """The time limits of a record's request and of ``(method, options)``, when the two
    are of the same method with the same options but for ``time_limit`` and ``threads``;
    ``None`` otherwise (or when the record's options are unknown)."""
    if not isinstance(solved_with, dict) or solved_with.get("method") != method:
        return None
    had = solved_with.get("options")
    if not isinstance(had, dict):
        return None
    want = plain_options(options)
    rest = ("time_limit", *_SPEED_ONLY)
    if {k: v for k, v in had.items() if k not in rest} != {
        k: v for k, v in want.items() if k not in rest
    }:
        return None
    return had.get("time_limit"), want.get("time_limit")


def record_serves(
    solution: Solution, solved_with: Any, method: str, options: dict[str, Any]
) -> bool:
    """Whether a cached record is at least as strong as the request ``(method, options)``.

    A proven optimum of ``method`` serves any request of ``method``. Any other
    record serves only a request whose options (``threads`` aside) equal the
    ones it was solved with (``solved_with``, the record's ``"request"``),
    except for ``time_limit``: a record made under a limit serves only a
    request with a limit no longer than it; one made without a limit serves
    any limit. A record whose options are unknown (written before records
    kept them) serves only as a proven optimum.
    """
    if solution.method != method:
        return False
    if solution.status == Status.OPTIMAL:
        return True
    limits = _time_limits(solved_with, method, options)
    if limits is None:
        return False
    had_limit, want_limit = limits
    if had_limit is None:
        return True
    return want_limit is not None and want_limit <= had_limit


def record_superseded(solved_with: Any, method: str, options: dict[str, Any]) -> bool:
    """Whether a record solved for the request ``(method, options)`` replaces one solved for
    ``solved_with`` (a record's ``"request"``) without losing anything.

    True when the new record serves every request the old one served
    (:func:`record_serves`): the same method and options (``threads`` and
    ``time_limit`` aside), and no time limit or a longer one. A build
    replaces only such records; a record of another method, of other
    options or whose options are unknown is never replaced.
    """
    limits = _time_limits(solved_with, method, options)
    if limits is None:
        return False
    had_limit, want_limit = limits
    if want_limit is None:
        return True
    return had_limit is not None and want_limit >= had_limit


def describe_record(solved_with: Any, solution: Solution) -> str:
    """What a record was solved with, in words, for a message."""
    if isinstance(solved_with, dict) and isinstance(solved_with.get("options"), dict):
        return f"{solved_with.get('method')!s} with options {solved_with['options']}"
    return f"{solution.method or 'an unnamed method'} with options not recorded"


def conflict_message(
    cache: Path, conflicts: dict[str, list[int]], method: str, options: dict[str, Any], name: str
) -> str:
    """The refusal of a build whose records ``conflicts`` (what each was solved with ->
    its worlds) do not serve this request and may not be replaced by it."""
    groups = "; ".join(
        f"{len(ks)} solved with {what} (worlds "
        f"{', '.join(str(k) for k in ks[:_SHOWN])}{', ...' if len(ks) > _SHOWN else ''})"
        for what, ks in conflicts.items()
    )
    return (
        f"{cache}: holds records this build ({method} with options {plain_options(options)}) would "
        f"replace: {groups}. Nothing was solved or written. Build under another name "
        f"(e.g. {name}-{method}) or another cache_dir (mrta-opt dataset build --cache DIR), "
        f"or delete those records ({cache / 'worlds'}/NNNNNN.json) to solve them again"
    )


def check_dataset_file(path: Path, method: str) -> None:
    """Refuse to write the dataset file over solutions of another method.

    A file that cannot be read as a dataset document is left to the writer
    (it is this build's named output).
    """
    try:
        doc = json.loads(read_regular_text(path))
    except (OSError, ValueError, RecursionError):  # missing, unreadable, not JSON
        return
    if not isinstance(doc, dict) or doc.get("kind") != "dataset":
        return
    sols = doc.get("solutions")
    others = sorted(str(m) for m in sols if m != method) if isinstance(sols, dict) else []
    if others:
        raise CacheConflictError(
            f"{path}: holds solutions of {', '.join(others)}, which this {method} build "
            f"would replace. Nothing was solved or written. Build under another name "
            f"or another cache_dir, or move that file away to replace it"
        )


def record_path(cache: Any, index: int) -> Any:
    """Where world ``index``'s record of the cache folder ``cache`` is kept."""
    return cache / "worlds" / f"{index:06d}.json"


def read_record(path: Any, problem: Problem) -> tuple[Solution, Any] | None:
    """A finished world from the cache and the request it was solved for.

    ``None`` if the record is missing, unreadable, corrupt in any way (not
    UTF-8, not JSON, ``null``, a list, nested too deeply, a bad solution)
    or for another world: such a world is solved again.

    Raises
    ------
    PathError
        If the record's path is a FIFO, device, socket, folder or dangling
        symlink: it is neither read (a FIFO would block) nor replaced.
    """
    try:
        text = read_regular_text(path, "cache record")
    except PathError as exc:
        raise PathError(
            f"{exc}; a cache record must be a regular file (remove it to solve that world again)"
        ) from None
    except (OSError, DataFormatError):  # missing, unreadable, not UTF-8
        return None
    try:
        doc = json.loads(text)
        if not isinstance(doc, dict) or doc.get("problem") != to_dict(problem)["problem"]:
            return None
        sol = from_dict(doc, where=str(path))
    except (ValueError, RecursionError, DataFormatError):
        return None
    if not isinstance(sol, Solution):
        return None
    return sol, doc.get("request")
