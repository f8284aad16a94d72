"""Reading VRPLIB instances and solutions into problems (:func:`read_vrplib`).

It reads back what :func:`mrta_opt.export.vrplib.write_vrplib` writes, and
also plain VRPLIB instances where they fit this problem: node coordinates,
unit (or zero) demands at the clients, one or more depots. A depot with
``VEHICLES`` but no ``VEHICLES_DEPOT_SECTION`` gives that many agents at the
(first) depot. Closed-route instances (``CVRP``) are read as *open* routes:
the return leg is not part of the cost here.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np

from mrta_opt.errors import (
    DataFormatError,
    SolverUnavailableError,
)
from mrta_opt.files import read_regular_text
from mrta_opt.io import SolvedInstance
from mrta_opt.problem import Problem
from mrta_opt.solution import Solution

__all__ = ["VRPLIB_MAX_LOCATIONS", "read_vrplib", "vrplib_package"]

PathLike = str | os.PathLike[str]

#: the most locations (depots and clients) or vehicles :func:`read_vrplib` builds a
#: problem of; checked before anything that size is allocated
VRPLIB_MAX_LOCATIONS = 100_000


def vrplib_package() -> Any:
    """The optional ``vrplib`` package, or an error saying how to install it."""
    try:
        import vrplib
        import vrplib.parse
    except ImportError:
        raise SolverUnavailableError(
            "VRPLIB files need the vrplib package: pip install 'mrta-opt[vrplib]'"
        ) from None
    return vrplib


def _number(inst: dict[str, Any], key: str, where: str) -> float:
    value = inst[key]
    try:
        return float(np.asarray(value, dtype=float).reshape(-1)[0])
    except (TypeError, ValueError, IndexError):
        raise DataFormatError(f"{where}: {key.upper()} is {value!r}, not a number") from None


def _count(inst: dict[str, Any], key: str, where: str, limit: int) -> int:
    """A non-negative integer field, at most ``limit``, checked before it sizes anything."""
    value = inst[key]
    try:
        number = float(value)
    except (TypeError, ValueError, OverflowError):
        raise DataFormatError(f"{where}: {key.upper()} is {value!r}, not a count") from None
    if not (number.is_integer() and 0 <= number <= limit):
        raise DataFormatError(
            f"{where}: {key.upper()} is {value!r}; a count from 0 to {limit} is read"
        )
    return int(number)


def _capacity(inst: dict[str, Any], demand: np.ndarray, clients: np.ndarray, where: str) -> int:
    cap = inst.get("capacity")
    unit = demand[clients]
    if unit.size and np.all(unit == unit[0]) and unit[0] <= 0:
        raise DataFormatError(
            f"{where}: every client demand is {unit[0]:g} (no DEMAND_SECTION, or zeros); "
            "mrta-opt's tasks have unit demand: give each client the same positive demand"
        )
    if unit.size and not np.all(unit == unit[0]):
        raise DataFormatError(
            f"{where}: client demands differ ({sorted(set(unit.tolist()))[:5]}); mrta-opt's tasks "
            "have unit demand, so only instances with equal demands fit"
        )
    if cap is None:
        return int(clients.size)
    try:
        cap = np.atleast_1d(np.asarray(cap, dtype=float))
    except (TypeError, ValueError):
        raise DataFormatError(f"{where}: CAPACITY is {cap!r}, not a number") from None
    if not (cap.size and np.all(np.isfinite(cap)) and np.all(cap > 0)):
        raise DataFormatError(f"{where}: CAPACITY must be a positive number, got {cap.tolist()}")
    if not np.all(cap == cap[0]):
        raise DataFormatError(f"{where}: vehicles have different capacities; one capacity fits")
    per = float(cap[0]) / float(unit[0]) if unit.size else float(cap[0])
    if not math.isfinite(per):
        raise DataFormatError(f"{where}: CAPACITY {cap[0]:g} over a demand of {unit[0]:g} "
                              "each is not a number of tasks a vehicle can do")  # fmt: skip
    if per > VRPLIB_MAX_LOCATIONS:  # more than any instance read has clients: not binding
        return max(1, int(clients.size))
    return max(1, math.floor(per + 1e-9))


def _mrta_capacity(raw: Any, where: str) -> int | None:
    text = str(raw).strip()
    if text.lower() == "none":
        return None
    try:
        value = int(text)
    except ValueError:
        raise DataFormatError(
            f"{where}: MRTA_CAPACITY is {text!r}; a positive integer or 'none' is read"
        ) from None
    if value < 1:
        raise DataFormatError(f"{where}: MRTA_CAPACITY is {value}; at least 1 is read")
    return value


def _locations(value: Any, name: str, n: int, where: str, *, one_based: bool) -> np.ndarray:
    """Location indices (0-based) of a section, each checked to lie in ``0 .. n-1``."""
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise DataFormatError(f"{where}: {name} holds {value!r}, not location numbers") from None
    if arr.size > VRPLIB_MAX_LOCATIONS:
        raise DataFormatError(
            f"{where}: {name} lists {arr.size} entries; at most {VRPLIB_MAX_LOCATIONS} are read"
        )
    shift = 1 if one_based else 0
    bad = ~np.isfinite(arr) | (arr != np.round(arr)) | (arr - shift < 0) | (arr - shift >= n)
    if bad.any():
        first = arr[np.flatnonzero(bad)[0]]
        shown = int(first) if np.isfinite(first) and first == round(first) else first
        raise DataFormatError(
            f"{where}: {name} names location {shown + (0 if one_based else 1)}, "
            f"outside the {n} locations 1..{n}"
        )
    return arr.astype(np.intp) - shift


def read_vrplib(path: PathLike, solution: PathLike | None = None) -> Problem | SolvedInstance:
    """Read a VRPLIB instance (and optionally its solution file) as a Problem.

    Depots become agents (``VEHICLES_DEPOT_SECTION`` gives their count per
    depot; otherwise ``VEHICLES`` agents at the first depot, or one per
    depot), clients become tasks; the capacity is ``CAPACITY`` over the
    (equal) client demand. A ``.sol`` beside ``path`` from
    :func:`write_vrplib` is read when ``solution`` names it. Only regular
    files are opened.

    Returns
    -------
    Problem, or SolvedInstance when a solution is read.

    Raises
    ------
    DataFormatError
        When the instance does not fit: no coordinates, a depot or vehicle
        location outside the locations, unequal demands or capacities, a
        field that is not a number, more than :data:`VRPLIB_MAX_LOCATIONS`
        locations or vehicles, too few vehicles for the tasks.
    PathError
        For a folder, FIFO or device given as a file.
    """
    parse = vrplib_package().parse
    parse_solution, parse_vrplib = parse.parse_solution, parse.parse_vrplib
    where = str(path)
    text = read_regular_text(path, "VRPLIB instance")
    try:
        inst = parse_vrplib(text, compute_edge_weights=False)
    except Exception as exc:  # the parser raises whatever its numpy calls raise
        raise DataFormatError(f"{where}: not a readable VRPLIB instance: {exc!r}") from None
    if "node_coord" not in inst:
        raise DataFormatError(f"{where}: no NODE_COORD_SECTION; mrta-opt needs coordinates")
    try:
        coords = np.asarray(inst["node_coord"], dtype=float)
    except (TypeError, ValueError):
        raise DataFormatError(
            f"{where}: NODE_COORD_SECTION holds entries that are not numbers"
        ) from None
    if coords.ndim != 2 or coords.shape[1] != 2:
        raise DataFormatError(
            f"{where}: NODE_COORD_SECTION must hold two coordinates per location, "
            f"got shape {coords.shape}"
        )
    n = coords.shape[0]
    if n > VRPLIB_MAX_LOCATIONS:
        raise DataFormatError(f"{where}: {n} locations; at most {VRPLIB_MAX_LOCATIONS} are read")
    depots = _locations(inst.get("depot", [0]), "DEPOT_SECTION", n, where, one_based=False)
    if depots.size == 0:
        raise DataFormatError(f"{where}: DEPOT_SECTION lists no depot")
    is_depot = np.zeros(n, dtype=bool)
    is_depot[depots] = True
    clients = np.flatnonzero(~is_depot)
    try:
        demand = np.asarray(inst.get("demand", np.zeros(n)), dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise DataFormatError(
            f"{where}: DEMAND_SECTION holds entries that are not numbers"
        ) from None
    if demand.size != n:
        demand = np.ones(n)
    if "vehicles_depot" in inst:
        agent_loc = _locations(
            inst["vehicles_depot"], "VEHICLES_DEPOT_SECTION", n, where, one_based=True
        )
    elif "vehicles" in inst and depots.size == 1:
        count = _count(inst, "vehicles", where, VRPLIB_MAX_LOCATIONS)
        agent_loc = np.full(count, depots[0], dtype=np.intp)
    else:
        agent_loc = depots
    capacity_arg: int | None = _capacity(inst, demand, clients, where)
    if "mrta_capacity" in inst:  # written by write_vrplib: the exact capacity (or none)
        capacity_arg = _mrta_capacity(inst["mrta_capacity"], where)
    try:
        problem = Problem(coords[agent_loc], coords[clients], capacity_arg)
    except Exception as exc:
        raise DataFormatError(f"{where}: does not fit an mrta-opt problem: {exc}") from None
    if solution is None:
        return problem
    sol_text = read_regular_text(solution, "VRPLIB solution")
    try:
        routes_raw = parse_solution(sol_text)["routes"]
    except Exception as exc:  # int() of a visit that is not a number, ...
        raise DataFormatError(f"{solution}: not a readable VRPLIB solution: {exc!r}") from None
    task_of = {int(loc): j for j, loc in enumerate(clients)}
    routes: list[list[int]] = [[] for _ in range(problem.n_agents)]
    if len(routes_raw) > problem.n_agents:
        raise DataFormatError(
            f"{solution}: {len(routes_raw)} routes for {problem.n_agents} vehicles (agents)"
        )
    for a, route in enumerate(routes_raw):
        try:
            routes[a] = [task_of[int(v)] for v in route]
        except KeyError as exc:
            raise DataFormatError(f"{solution}: route {a + 1} visits {exc}, not a client") from None
    try:
        sol = Solution.from_routes(problem, routes, method="vrplib")
    except Exception as exc:
        raise DataFormatError(f"{solution}: does not fit its instance: {exc}") from None
    return SolvedInstance(problem, sol)
