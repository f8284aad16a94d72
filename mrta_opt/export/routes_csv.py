"""CSV of routes.

:func:`write_routes_csv` writes one row per stop, columns ``agent, order,
task, x, y``: order 0 is the agent's start (``task`` empty), then its tasks
in route order from 1.
"""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from mrta_opt.errors import (
    DataFormatError,
    InvalidSolutionError,
)
from mrta_opt.export.instance import split_instance
from mrta_opt.files import atomic_write, read_regular_text
from mrta_opt.problem import Problem

__all__ = ["read_routes_csv", "write_routes_csv"]

PathLike = str | os.PathLike[str]


def write_routes_csv(
    obj: Any,
    path: PathLike,
    *,
    problem: Problem | None = None,
    sources: Iterable[PathLike] = (),
) -> Path:
    """Write the routes as CSV: ``agent, order, task, x, y``, one row per stop.

    Order 0 is the agent's start (``task`` empty), then its tasks in route
    order. Agents without tasks keep their start row.

    Raises
    ------
    InvalidSolutionError
        When ``obj`` holds no solution.
    PathError
        For an output that is not a regular file or new name, or one of
        ``sources``.
    """
    prob, sol = split_instance(obj, problem)
    if sol is None:
        raise InvalidSolutionError("a CSV of routes needs a solution; solve the problem first")
    rows = ["agent,order,task,x,y"]
    for a, route in enumerate(sol.routes):
        x, y = prob.agents[a]
        rows.append(f"{a},0,,{float(x)!r},{float(y)!r}")
        for k, j in enumerate(route, start=1):
            x, y = prob.tasks[j]
            rows.append(f"{a},{k},{j},{float(x)!r},{float(y)!r}")
    text = "\n".join(rows) + "\n"
    atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), sources=sources)
    return Path(os.fspath(path))


def read_routes_csv(path: PathLike) -> dict[int, list[int]]:
    """The routes of a CSV written by :func:`write_routes_csv`: agent -> task list.

    Raises
    ------
    DataFormatError
        When a column is missing, an agent, order or task is not a
        non-negative integer written in digits, a start row (order 0) holds
        a task or a stop (order >= 1) none, an (agent, order) pair repeats,
        or a task is visited twice (and :class:`PathError` for a path that is
        not a regular file).
    """
    text = read_regular_text(path, "routes CSV")
    routes: dict[int, list[tuple[int, int]]] = {}
    seen_stops: set[tuple[int, int]] = set()
    visited: dict[int, int] = {}
    reader = csv.DictReader(io.StringIO(text, newline=""), strict=True)
    try:
        missing = {"agent", "order", "task"} - set(reader.fieldnames or ())
        if missing:
            raise DataFormatError(f"{path}: no column {', '.join(sorted(missing))} in the header")
        for line, row in enumerate(reader, start=2):
            cells = [row.get(k) for k in ("agent", "order", "task")]
            if any(isinstance(c, str) and c[:1] == "-" and c[1:].isdigit() for c in cells):
                raise DataFormatError(f"{path}: line {line}: negative agent, order or task")
            if not all(isinstance(c, str) and (c == "" or c.isdigit()) for c in cells) or (
                cells[0] == "" or cells[1] == ""
            ):
                raise DataFormatError(
                    f"{path}: line {line}: agent, order and task must be integers written in "
                    f"digits (task empty on a start row), got {cells[0]!r}, {cells[1]!r}, "
                    f"{cells[2]!r}"
                )
            a, order = int(cells[0]), int(cells[1])
            task = None if cells[2] == "" else int(cells[2])
            if (order == 0) != (task is None):
                raise DataFormatError(f"{path}: line {line}: order 0 is the start row (no task), "
                                      "every later order a task")  # fmt: skip
            if (a, order) in seen_stops:
                raise DataFormatError(f"{path}: line {line}: agent {a} has order {order} twice")
            seen_stops.add((a, order))
            routes.setdefault(a, [])
            if task is not None:
                if task in visited:
                    raise DataFormatError(f"{path}: line {line}: task {task} is visited twice "
                                          f"(agents {visited[task]} and {a})")  # fmt: skip
                visited[task] = a
                routes[a].append((order, task))
    except csv.Error as exc:
        raise DataFormatError(f"{path}: not a readable CSV ({exc})") from None
    return {a: [j for _, j in sorted(stops)] for a, stops in routes.items()}
