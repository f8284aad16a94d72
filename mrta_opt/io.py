"""Versioned JSON for problems, solutions and datasets, with atomic writes."""

from __future__ import annotations

import json
import math
import os
import sys
from typing import Any, NamedTuple

import numpy as np

from mrta_opt.datasets import Dataset
from mrta_opt.errors import DataFormatError, InvalidOptionError, MrtaError
from mrta_opt.files import atomic_write_text, read_regular_text
from mrta_opt.problem import Problem, require_problem
from mrta_opt.solution import Solution, Status, bound_gap_error, normalize_routes

__all__ = [
    "SCHEMA_VERSION",
    "ProblemMismatchError",
    "SolvedInstance",
    "atomic_write_text",
    "from_dict",
    "load",
    "loads",
    "save",
    "to_dict",
]

FORMAT = "mrta-opt"
SCHEMA_VERSION = 1


class ProblemMismatchError(InvalidOptionError, ValueError):
    """A :class:`SolvedInstance` was given to :func:`save` or :func:`to_dict` with
    another ``problem``: the instance carries its own."""


class SolvedInstance(NamedTuple):
    """A problem and its solution, as :func:`load` returns a file that holds both.

    A named tuple, so ``problem, solution = mrta_opt.load(path)`` works;
    ``save(instance, path)`` writes it back. Other attributes read through
    to the solution (``instance.cost``, ``instance.routes``), so code that
    treated the loaded object as a solution keeps working.
    """

    problem: Problem
    solution: Solution

    def __getattr__(self, name: str) -> Any:
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self.solution, name)

    def plot(self, ax: Any = None, **kwargs: Any) -> Any:
        """The solution's route plot (see :meth:`Solution.plot`)."""
        return self.solution.plot(self.problem, ax=ax, **kwargs)


Saveable = Problem | Solution | Dataset | SolvedInstance


# -- encoding --------------------------------------------------------------
def _problem_dict(p: Problem) -> dict[str, Any]:
    doc = {"agents": p.agents.tolist(), "tasks": p.tasks.tolist(), "capacity": p.capacity}
    if p.capacities is not None:  # per-agent capacities (optional field)
        doc["capacities"] = p.capacities.tolist()
    return doc


def _solution_dict(s: Solution) -> dict[str, Any]:
    return {
        "routes": [list(r) for r in s.routes],
        "cost": s.cost,
        "status": s.status.value,
        "method": s.method,
        "bound": s.bound,
        "gap": s.gap,
        "iterations": s.iterations,
        "messages": s.messages,
        "runtime_s": s.runtime_s,
        "info": s.info,
    }


def to_dict(obj: Saveable, problem: Problem | None = None) -> dict[str, Any]:
    """The JSON document (as a dict) for a problem, solution or dataset.

    A solution may carry its ``problem``, so that loading can verify it; a
    :class:`SolvedInstance` always does.

    Raises
    ------
    InvalidOptionError
        If ``obj`` is none of the kinds the format holds (a ``TypeError``).
    ProblemMismatchError
        If ``obj`` is a :class:`SolvedInstance` and ``problem`` another
        problem (an :class:`InvalidOptionError` and a ``ValueError``).
    InvalidSolutionError
        If a solution does not fit the ``problem`` given.
    """
    head: dict[str, Any] = {"format": FORMAT, "schema_version": SCHEMA_VERSION}
    if isinstance(obj, SolvedInstance):
        if problem is not None and problem != obj.problem:
            raise ProblemMismatchError(
                "a SolvedInstance carries its own problem, and the problem= given is another; "
                "leave problem= out (or save instance.solution with problem=...)"
            )
        obj, problem = obj.solution, obj.problem
    if isinstance(obj, Problem):
        return {**head, "kind": "problem", "problem": _problem_dict(obj)}
    if isinstance(obj, Solution):
        doc = {**head, "kind": "solution", "solution": _solution_dict(obj)}
        if problem is not None:
            obj.verify(problem)
            doc["problem"] = _problem_dict(problem)
        return doc
    if isinstance(obj, Dataset):
        return {
            **head,
            "kind": "dataset",
            "name": obj.name,
            "metadata": obj.metadata,
            "problems": [_problem_dict(p) for p in obj.problems],
            "optimal_costs": obj.optimal_costs,
            "solutions": {
                m: [None if s is None else _solution_dict(s) for s in sols]
                for m, sols in obj.solutions.items()
            },
        }
    raise InvalidOptionError(
        f"cannot save {type(obj).__name__}; expected Problem, Solution, SolvedInstance or Dataset"
    )


def _json_default(value: Any) -> Any:
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Status):
        return value.value
    if isinstance(value, (set, tuple)):
        return list(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")


def save(obj: Saveable, path: str | os.PathLike[str], *, problem: Problem | None = None) -> None:
    """Save a problem, solution or dataset as versioned JSON, atomically.

    Parameters
    ----------
    obj : Problem, Solution, SolvedInstance or Dataset
        What to save (a ``SolvedInstance`` saves its solution with its problem).
    path : path-like
        Destination; parent folders are created. The file is written to a
        temporary file in the same folder and renamed over the destination,
        so a reader never sees half a file. If ``path`` is a symlink, the
        link is kept and its target is replaced atomically (the write goes
        through the link, as ``open(path, "w")`` would).
    problem : Problem, optional
        For a solution: embed its problem so that ``load`` verifies the pair.

    Raises
    ------
    PathError
        If ``path`` is a folder, a FIFO, a device or anything else that is
        not a regular file (see :func:`mrta_opt.files.atomic_write`).
    DataFormatError
        If ``obj`` holds what the file format cannot (NaN or infinity,
        objects JSON cannot hold) or what :func:`load` would refuse: nothing
        is written then.
    InvalidOptionError
        If ``obj`` is not a Problem, Solution, SolvedInstance or Dataset, or
        ``problem`` is given and is not a :class:`Problem` (a ``TypeError``).
    ProblemMismatchError
        If ``obj`` is a :class:`SolvedInstance` and ``problem`` is another
        problem (an :class:`InvalidOptionError` that is also a ``ValueError``).
    InvalidSolutionError
        If a solution does not fit the ``problem`` given.
    """
    if problem is not None:
        require_problem("save(problem=...)", problem)
    doc = to_dict(obj, problem)
    try:
        text = json.dumps(doc, default=_json_default, allow_nan=False)
    except (ValueError, TypeError, RecursionError) as exc:
        raise DataFormatError(f"{path}: cannot write this {type(obj).__name__} as JSON ({exc}); "
                              "its fields, info and metadata must be finite numbers, text, "
                              "lists and objects") from None  # fmt: skip
    loads(text, where=f"{path} (not written)")  # the file load() will read back, or nothing
    atomic_write_text(path, text)


# -- decoding --------------------------------------------------------------
def _field(doc: dict[str, Any], key: str, where: str) -> Any:
    if not isinstance(doc, dict) or key not in doc:
        raise DataFormatError(f"{where}: missing field {key!r}")
    return doc[key]


def _opt_number(
    value: Any, name: str, where: str, integer: bool = False, minimum: float | None = None
) -> Any:
    if value is None:
        return None
    ok = isinstance(value, int) if integer else isinstance(value, (int, float))
    if ok and not integer:
        try:
            ok = math.isfinite(value)
        except OverflowError:  # an int too large for a float
            ok = False
    if isinstance(value, bool) or not ok:
        raise DataFormatError(f"{where}: field {name!r} must be a number, got {value!r:.60}")
    if minimum is not None and value < minimum:
        raise DataFormatError(f"{where}: field {name!r} must be >= {minimum:g}, got {value!r}")
    return value


def _points(value: Any, name: str, where: str) -> list[list[float]]:
    """A list of ``[x, y]`` pairs of numbers, exactly as the format writes them."""
    if not isinstance(value, list):
        raise DataFormatError(f"{where}: {name} must be a list of [x, y] pairs")
    for k, row in enumerate(value):
        if not (isinstance(row, list) and len(row) == 2):
            raise DataFormatError(
                f"{where}: {name} must have shape (n, 2): entry {k} is {str(row)[:40]}"
            )
        for v in row:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise DataFormatError(f"{where}: {name} entry {k} holds {v!r}, not a number")
            if isinstance(v, int) and abs(v) > sys.float_info.max:
                raise DataFormatError(f"{where}: {name} entry {k} holds {v!r}, too large")
    return value


def _json_int(value: Any) -> bool:
    """Whether ``value`` is a JSON integer as the format writes it (not ``true``, not ``2.0``)."""
    return isinstance(value, int) and not isinstance(value, bool)


def _capacity(value: Any, where: str) -> int | None:
    """The ``capacity`` field: an integer (``null``: no limit), exactly as written."""
    if value is not None and not _json_int(value):
        raise DataFormatError(
            f"{where}: field 'capacity' must be an integer or null, got {value!r:.60}"
        )
    return value


def _capacities(value: Any, where: str) -> list[int] | None:
    """The optional ``capacities`` field: a list of integers (one per agent), or ``null``."""
    if value is None:
        return None
    if not isinstance(value, list):
        raise DataFormatError(
            f"{where}: field 'capacities' must be a list of integers (one per agent) or null, "
            f"got {value!r:.60}"
        )
    for k, v in enumerate(value):
        if not _json_int(v):
            raise DataFormatError(
                f"{where}: field 'capacities' entry {k} is {v!r:.60}, not an integer"
            )
    return value


def _parse_problem(doc: Any, where: str) -> Problem:
    try:
        return Problem(
            _points(_field(doc, "agents", where), "agents", where),
            _points(_field(doc, "tasks", where), "tasks", where),
            _capacity(_field(doc, "capacity", where), where),
            capacities=_capacities(doc.get("capacities"), where),
        )
    except DataFormatError:
        raise
    except MrtaError as exc:
        raise DataFormatError(f"{where}: invalid problem: {exc}") from None


def _routes(value: Any, where: str) -> list[list[int]]:
    """The ``routes`` field: one list of integer task indices per agent, exactly as written."""
    if not isinstance(value, list):
        raise DataFormatError(f"{where}: field 'routes' must be a list of routes, got "
                              f"{value!r:.60}")  # fmt: skip
    for a, route in enumerate(value):
        if not isinstance(route, list):
            raise DataFormatError(
                f"{where}: field 'routes' entry {a} must be a list of task indices, got "
                f"{route!r:.60}"
            )
        for t in route:
            if not _json_int(t):
                raise DataFormatError(
                    f"{where}: field 'routes' entry {a} holds {t!r:.60}, not an integer task index"
                )
    return value


def _parse_solution(doc: Any, where: str, problem: Problem | None) -> Solution:
    try:
        routes = normalize_routes(_routes(_field(doc, "routes", where), where))
        status = Status(_field(doc, "status", where))
    except (MrtaError, TypeError) as exc:
        raise DataFormatError(f"{where}: {exc}") from None
    except ValueError as exc:
        raise DataFormatError(f"{where}: unknown status: {exc}") from None
    cost = _opt_number(_field(doc, "cost", where), "cost", where)
    if cost is None:
        raise DataFormatError(f"{where}: field 'cost' must be a number")
    if cost < 0:
        raise DataFormatError(f"{where}: field 'cost' must be >= 0, got {cost!r}")
    info = doc.get("info")
    info = {} if info is None else info  # absent or null: no extra information
    if not isinstance(info, dict):
        raise DataFormatError(f"{where}: field 'info' must be an object, got {info!r:.60}")
    method = doc.get("method", "")
    if not isinstance(method, str):
        raise DataFormatError(f"{where}: field 'method' must be a string, got {method!r}")
    bound = _opt_number(doc.get("bound"), "bound", where)
    gap = _opt_number(doc.get("gap"), "gap", where, minimum=0)
    _check_bound(float(cost), bound, gap, where)
    sol = Solution(
        routes=routes,
        cost=float(cost),
        status=status,
        method=method,
        bound=bound,
        gap=gap,
        iterations=_opt_number(doc.get("iterations"), "iterations", where, True, 0),
        messages=_opt_number(doc.get("messages"), "messages", where, True, 0),
        runtime_s=float(
            _opt_number(doc.get("runtime_s", 0.0), "runtime_s", where, minimum=0) or 0.0
        ),
        info=info,
    )
    if problem is not None:
        try:
            sol.verify(problem)
        except MrtaError as exc:
            raise DataFormatError(f"{where}: solution does not fit its problem: {exc}") from None
    return sol


def _check_bound(cost: float, bound: float | None, gap: float | None, where: str) -> None:
    """A stored bound is a lower bound (<= cost) and the gap is the one it gives."""
    wrong = bound_gap_error(cost, bound, gap)
    if wrong is not None:
        raise DataFormatError(f"{where}: {wrong}")


def from_dict(doc: Any, where: str = "document") -> Problem | Solution | Dataset:
    """Decode a JSON document produced by :func:`to_dict`; validates everything.

    The low-level decoder: a solution document comes back as its
    :class:`Solution` (verified against its problem where it holds one).
    :func:`load` and :func:`loads` return a :class:`SolvedInstance` then.
    """
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise DataFormatError(f"{where}: not an mrta-opt JSON document (no 'format': 'mrta-opt')")
    version = doc.get("schema_version")
    if type(version) is not int or version != SCHEMA_VERSION:  # not True, not 1.0
        raise DataFormatError(
            f"{where}: schema version {version!r} is not supported (this mrta-opt reads "
            f"version {SCHEMA_VERSION})"
        )
    kind = doc.get("kind")
    if kind == "problem":
        return _parse_problem(_field(doc, "problem", where), f"{where}: problem")
    if kind == "solution":
        problem = None
        if doc.get("problem") is not None:
            problem = _parse_problem(doc["problem"], f"{where}: problem")
        return _parse_solution(_field(doc, "solution", where), f"{where}: solution", problem)
    if kind == "dataset":
        raw = _field(doc, "problems", where)
        if not isinstance(raw, list):
            raise DataFormatError(f"{where}: 'problems' must be a list")
        problems = [_parse_problem(p, f"{where}: problem {k}") for k, p in enumerate(raw)]
        costs = doc.get("optimal_costs")
        if costs is None or costs == []:
            costs = [None] * len(problems)
        if not isinstance(costs, list) or len(costs) != len(problems):
            raise DataFormatError(f"{where}: 'optimal_costs' must list one entry per problem")
        costs = [
            _opt_number(c, "optimal_costs", f"{where}: problem {k}", minimum=0)
            for k, c in enumerate(costs)
        ]
        sols_doc = doc.get("solutions")
        sols_doc = {} if sols_doc is None else sols_doc
        if not isinstance(sols_doc, dict):
            raise DataFormatError(f"{where}: 'solutions' must be an object keyed by method")
        solutions: dict[str, list[Solution | None]] = {}
        for method, sols in sols_doc.items():
            if not isinstance(sols, list) or len(sols) != len(problems):
                raise DataFormatError(
                    f"{where}: method {method!r} must list one solution (or null) per problem"
                )
            solutions[method] = [
                None if s is None else _parse_solution(s, f"{where}: {method} solution {k}", p)
                for k, (s, p) in enumerate(zip(sols, problems))
            ]
        metadata = doc.get("metadata")
        metadata = {} if metadata is None else metadata
        if not isinstance(metadata, dict):
            raise DataFormatError(f"{where}: 'metadata' must be an object")
        name = doc.get("name", "")
        if not isinstance(name, str):
            raise DataFormatError(f"{where}: 'name' must be a string, got {name!r}")
        try:
            return Dataset(
                name=name,
                problems=problems,
                optimal_costs=costs,
                solutions=solutions,
                metadata=metadata,
            )
        except DataFormatError as exc:
            raise DataFormatError(f"{where}: {exc}") from None
    raise DataFormatError(f"{where}: unknown kind {kind!r} (expected problem, solution or dataset)")


def load(path: str | os.PathLike[str]) -> Saveable:
    """Load a problem, solution or dataset saved by :func:`save`.

    A solution saved with its problem (``save(s, path, problem=p)``, as
    ``mrta-opt solve -o`` writes) loads as ``SolvedInstance(problem,
    solution)``: ``p, s = load(path)``. A solution saved alone loads as a
    :class:`Solution`.

    Raises
    ------
    DataFormatError
        On unreadable or corrupt JSON, a wrong format or schema version, a
        solution that does not fit its problem, or a file too large for the
        machine's memory.
    """
    try:
        text = read_regular_text(path)
        return loads(text, where=str(path))
    except FileNotFoundError:
        raise
    except OSError as exc:
        raise DataFormatError(f"{path}: cannot read: {exc}") from None
    except MemoryError:
        raise DataFormatError(f"{path}: cannot read: {_size(path)} does not fit in this "
                              "machine's memory; split the dataset into smaller files") from None


def _size(path: str | os.PathLike[str]) -> str:
    """The file's size in words, for a message."""
    try:
        return f"the file ({os.stat(path).st_size / 2**20:,.0f} MiB)"
    except OSError:
        return "the file"


def loads(text: str, where: str = "document") -> Saveable:
    """Decode the JSON text of a problem, solution or dataset (see :func:`load`).

    Raises
    ------
    DataFormatError
        On corrupt JSON (nesting too deep included) or a document that
        :func:`from_dict` rejects.
    """
    try:
        doc = json.loads(text)
    except ValueError as exc:  # JSONDecodeError, or an integer beyond Python's digit limit
        raise DataFormatError(f"{where}: corrupt JSON: {exc}") from None
    except RecursionError:
        raise DataFormatError(f"{where}: corrupt JSON: nested too deeply") from None
    try:
        obj = from_dict(doc, where=where)
    except RecursionError:
        raise DataFormatError(f"{where}: corrupt document: nested too deeply") from None
    if isinstance(obj, Solution) and doc.get("problem") is not None:
        problem = from_dict({**doc, "kind": "problem"}, where=where)
        assert isinstance(problem, Problem)
        return SolvedInstance(problem, obj)
    return obj
