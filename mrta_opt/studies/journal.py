"""The study journal, ``rows.jsonl``: one finished row a line, read back on resume.

A line that is not a complete row of the right kinds (cut by a kill, or
damaged: a cost that is negative or not a number, a status that is not one,
a capacity policy that is not a policy's name, ...) is reported on ``log``
by file and line number, dropped from the journal (rewritten atomically)
and its row is recomputed: a row is cheap to solve again and is
deterministic, so nothing is lost by not refusing.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from mrta_opt.files import atomic_write_text
from mrta_opt.solution import Status
from mrta_opt.studies.worlds import is_policy_name

__all__ = ["ROWS", "read_journal"]

ROWS = "rows.jsonl"
#: what a journal line must hold to be served again (every field a row of a study holds)
_ROW_FIELDS = frozenset({
    "_key", "world", "block", "agents", "tasks", "capacity", "capacity_policy", "label",
    "variant", "method", "options", "stored_optimum", "status", "error", "cost", "bound",
    "rounds", "messages", "runtime_s",
})  # fmt: skip


def _number(x: Any, *, minimum: float | None = 0.0, whole: bool = False) -> bool:
    """``x`` is None or a finite number (an int if ``whole``) of at least ``minimum``."""
    if x is None:
        return True
    if isinstance(x, bool) or not isinstance(x, int if whole else (int, float)):
        return False
    return math.isfinite(x) and (minimum is None or x >= minimum)


_STATUSES = frozenset({*(s.value for s in Status), "skipped"})


def _is_row(row: Any) -> bool:
    """A journal line's object holds a whole row of the right kinds."""
    if not (isinstance(row, dict) and _ROW_FIELDS <= set(row)):
        return False
    texts = ("_key", "world", "block", "label", "variant", "method", "options")
    return (
        all(isinstance(row[k], str) for k in texts)
        and row["status"] in _STATUSES
        and is_policy_name(row["capacity_policy"])
        and all(_number(row[k], minimum=0, whole=True) for k in ("agents", "tasks", "capacity"))
        and all(_number(row[k], minimum=0, whole=True) for k in ("rounds", "messages"))
        and all(_number(row[k]) for k in ("cost", "stored_optimum", "runtime_s"))
        and _number(row["bound"], minimum=None)
        and (row["cost"] is not None or row["status"] in ("skipped", "error"))
        and (row["error"] is None or isinstance(row["error"], str))
    )


def read_journal(path: Path, log: Any) -> dict[str, dict[str, Any]]:
    """The complete rows of ``rows.jsonl`` by key; bad lines reported and dropped."""
    from mrta_opt.files import read_regular_text

    if not (path.exists() or path.is_symlink()):
        return {}
    text = read_regular_text(path, "study journal")
    lines = text.splitlines()
    good: list[str] = []
    done: dict[str, dict[str, Any]] = {}
    for n, line in enumerate(lines, start=1):
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            why = f"not JSON ({exc.msg})"
        else:
            if _is_row(row):
                done[row["_key"]] = row
                good.append(line)
                continue
            why = "not a study row"
        if line.strip():
            print(f"{path}: line {n}: {why}; its row is recomputed", file=log)
    if len(good) != len(lines) or (text and not text.endswith("\n")):
        atomic_write_text(path, "".join(g + "\n" for g in good))
    return done


