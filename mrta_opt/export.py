"""Formats other tools read: VRPLIB (routing solvers such as PyVRP) and CSV of routes.

VRPLIB, the way PyVRP reads it
------------------------------
:func:`write_vrplib` writes the open multi-depot problem as a VRPLIB
instance that ``pyvrp.read(path, round_func="exact")`` turns into the same
problem:

* location ``a`` (1-based ``a + 1``) is agent ``a``'s start, a depot
  (``DEPOT_SECTION`` lists ``1 .. N_a``); location ``N_a + j`` is task
  ``j``, a client with unit demand (``DEMAND_SECTION``);
* ``VEHICLES = N_a``, one per depot (``VEHICLES_DEPOT_SECTION``), each with
  ``CAPACITY = L_t`` (the capacity: at most ``L_t`` tasks per route);
* open routes: ``EDGE_WEIGHT_TYPE: EXPLICIT``, a ``FULL_MATRIX`` of the
  Euclidean distances except that every leg *into a depot costs 0*, so the
  return trip PyVRP's closed routes make is free. ``NODE_COORD_SECTION``
  holds the coordinates. Distances are written with 10 significant digits;
  PyVRP's ``round_func="exact"`` scales them by 1000 to integers.
  ``MRTA_CAPACITY`` keeps the problem's own capacity (``none``: unlimited)
  for :func:`read_vrplib`; other readers ignore it.

With a solution, a VRPLIB solution file (``.sol``) is written beside it:
one ``Route #k:`` line per agent, in agent order and empty lines kept, so
``pyvrp.read_solution`` gives route ``k`` to vehicle ``k`` (agent ``k``).
Visits are location numbers as PyVRP counts them (``N_a + j`` for task
``j``), and ``Cost`` is the total distance.

:func:`read_vrplib` reads such files back, and also plain VRPLIB instances
where they fit this problem: node coordinates, unit (or zero) demands at
the clients, one or more depots. A depot with ``VEHICLES`` but no
``VEHICLES_DEPOT_SECTION`` gives that many agents at the (first) depot.
Closed-route instances (``CVRP``) are read as *open* routes: the return
leg is not part of the cost here.

CSV of routes
-------------
:func:`write_routes_csv` writes one row per stop, columns ``agent, order,
task, x, y``: order 0 is the agent's start (``task`` empty), then its tasks
in route order from 1.
"""

from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from mrta_opt.errors import DataFormatError
from mrta_opt.io import SolvedInstance, atomic_write_text
from mrta_opt.problem import Problem
from mrta_opt.solution import Solution

__all__ = [
    "read_routes_csv",
    "read_vrplib",
    "split_instance",
    "vrplib_instance",
    "write_routes_csv",
    "write_vrplib",
]


def split_instance(obj: Any, problem: Problem | None = None) -> tuple[Problem, Solution | None]:
    """``(problem, solution or None)`` from a Problem, a SolvedInstance or a Solution + problem."""
    if isinstance(obj, SolvedInstance):
        return obj.problem, obj.solution
    if isinstance(obj, Problem):
        return obj, None
    if isinstance(obj, Solution):
        if problem is None:
            raise ValueError("a Solution needs its problem: pass problem=, or a SolvedInstance")
        obj.verify(problem)
        return problem, obj
    raise TypeError(f"expected a Problem, Solution or SolvedInstance, got {type(obj).__name__}")


def vrplib_instance(problem: Problem, name: str = "mrta") -> dict[str, Any]:
    """The VRPLIB instance of ``problem`` as the dict ``vrplib.write_instance`` takes."""
    n_a, n_t = problem.n_agents, problem.n_tasks
    points = np.vstack([problem.agents, problem.tasks])
    diff = points[:, None, :] - points[None, :, :]
    weights = np.sqrt((diff**2).sum(axis=-1))
    weights[:, :n_a] = 0.0  # legs into a depot are free: open routes
    demand = np.r_[np.zeros(n_a, dtype=np.int64), np.ones(n_t, dtype=np.int64)]
    return {
        "NAME": name,
        "COMMENT": (
            "mrta-opt open multi-depot ST-SR-TA: depots 1..N_a are the agents' starts, one vehicle "
            "each; legs into a depot cost 0 (open routes); read with pyvrp.read(path, "
            "round_func='exact')"
        ),
        "TYPE": "CVRP",
        "DIMENSION": n_a + n_t,
        "VEHICLES": n_a,
        "CAPACITY": problem.max_route_length,
        "MRTA_CAPACITY": "none" if problem.capacity is None else int(problem.capacity),
        "EDGE_WEIGHT_TYPE": "EXPLICIT",
        "EDGE_WEIGHT_FORMAT": "FULL_MATRIX",
        "NODE_COORD_SECTION": points,
        "DEMAND_SECTION": demand,
        "DEPOT_SECTION": np.arange(1, n_a + 1),
        "VEHICLES_DEPOT_SECTION": np.arange(1, n_a + 1),
        "EDGE_WEIGHT_SECTION": np.vectorize(lambda v: float(f"{v:.10g}"))(weights)
        if weights.size
        else weights,
    }


def write_vrplib(
    obj: Any, path: str | os.PathLike[str], *, problem: Problem | None = None
) -> list[Path]:
    """Write a problem (and its solution, if any) in VRPLIB; see the module docstring.

    Parameters
    ----------
    obj : Problem, SolvedInstance or Solution
        A solution needs ``problem=`` (or comes as a SolvedInstance).
    path : path-like
        The instance file (``.vrp``); a solution goes to the same name with
        ``.sol``.

    Returns
    -------
    list of Path
        The files written.
    """
    import vrplib

    prob, sol = split_instance(obj, problem)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    vrplib.write_instance(path, vrplib_instance(prob, name=path.stem))
    written = [path]
    if sol is not None:
        n_a = prob.n_agents
        lines = [
            f"Route #{a + 1}:" + "".join(f" {n_a + j}" for j in route)
            for a, route in enumerate(sol.routes)
        ]
        lines.append(f"Cost {sol.cost:.10g}")
        sol_path = path.with_suffix(".sol")
        atomic_write_text(sol_path, "\n".join(lines) + "\n")
        written.append(sol_path)
    return written


def _capacity(inst: dict[str, Any], demand: np.ndarray, clients: np.ndarray, where: str) -> int:
    cap = inst.get("capacity")
    unit = demand[clients]
    if unit.size and not (np.all(unit == unit[0]) and unit[0] > 0):
        raise DataFormatError(
            f"{where}: client demands differ ({sorted(set(unit.tolist()))[:5]}); mrta-opt's tasks "
            "have unit demand, so only instances with equal demands fit"
        )
    if cap is None:
        return int(clients.size)
    cap = np.atleast_1d(np.asarray(cap, dtype=float))
    if not np.all(cap == cap[0]):
        raise DataFormatError(f"{where}: vehicles have different capacities; one capacity fits")
    per = float(cap[0]) / float(unit[0]) if unit.size else float(cap[0])
    return max(1, math.floor(per + 1e-9))


def read_vrplib(
    path: str | os.PathLike[str], solution: str | os.PathLike[str] | None = None
) -> Problem | SolvedInstance:
    """Read a VRPLIB instance (and optionally its solution file) as a Problem.

    Depots become agents (``VEHICLES_DEPOT_SECTION`` gives their count per
    depot; otherwise ``VEHICLES`` agents at the first depot, or one per
    depot), clients become tasks; the capacity is ``CAPACITY`` over the
    (equal) client demand. A ``.sol`` beside ``path`` from
    :func:`write_vrplib` is read when ``solution`` names it.

    Returns
    -------
    Problem, or SolvedInstance when a solution is read.

    Raises
    ------
    DataFormatError
        When the instance does not fit: no coordinates, unequal demands,
        unequal capacities, too few vehicles for the tasks.
    """
    import vrplib

    where = str(path)
    try:
        inst = vrplib.read_instance(str(path), compute_edge_weights=False)
    except (OSError, RuntimeError, ValueError, IndexError) as exc:
        raise DataFormatError(f"{where}: not a readable VRPLIB instance: {exc}") from None
    if "node_coord" not in inst:
        raise DataFormatError(f"{where}: no NODE_COORD_SECTION; mrta-opt needs coordinates")
    coords = np.asarray(inst["node_coord"], dtype=float)
    n = coords.shape[0]
    depots = np.atleast_1d(np.asarray(inst.get("depot", [0]), dtype=np.intp))
    is_depot = np.zeros(n, dtype=bool)
    is_depot[depots] = True
    clients = np.flatnonzero(~is_depot)
    demand = np.asarray(inst.get("demand", np.r_[np.zeros(n)]), dtype=float).reshape(-1)
    if demand.size != n:
        demand = np.ones(n)
    if "vehicles_depot" in inst:
        agent_loc = np.asarray(inst["vehicles_depot"], dtype=np.intp).reshape(-1) - 1
    elif "vehicles" in inst and depots.size == 1:
        agent_loc = np.full(int(inst["vehicles"]), depots[0], dtype=np.intp)
    else:
        agent_loc = depots
    capacity_arg: int | None = _capacity(inst, demand, clients, where)
    if "mrta_capacity" in inst:  # written by write_vrplib: the exact capacity (or none)
        raw = inst["mrta_capacity"]
        capacity_arg = None if str(raw).lower() == "none" else int(raw)
    try:
        problem = Problem(coords[agent_loc], coords[clients], capacity_arg)
    except Exception as exc:
        raise DataFormatError(f"{where}: does not fit an mrta-opt problem: {exc}") from None
    if solution is None:
        return problem
    try:
        routes_raw = vrplib.read_solution(str(solution))["routes"]
    except (OSError, RuntimeError, ValueError, KeyError) as exc:
        raise DataFormatError(f"{solution}: not a readable VRPLIB solution: {exc}") from None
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


def write_routes_csv(
    obj: Any, path: str | os.PathLike[str], *, problem: Problem | None = None
) -> Path:
    """Write the routes as CSV: ``agent, order, task, x, y``, one row per stop.

    Order 0 is the agent's start (``task`` empty), then its tasks in route
    order. Agents without tasks keep their start row.
    """
    prob, sol = split_instance(obj, problem)
    if sol is None:
        raise ValueError("a CSV of routes needs a solution; solve the problem first")
    rows = ["agent,order,task,x,y"]
    for a, route in enumerate(sol.routes):
        x, y = prob.agents[a]
        rows.append(f"{a},0,,{float(x)!r},{float(y)!r}")
        for k, j in enumerate(route, start=1):
            x, y = prob.tasks[j]
            rows.append(f"{a},{k},{j},{float(x)!r},{float(y)!r}")
    path = Path(path)
    atomic_write_text(path, "\n".join(rows) + "\n")
    return path


def read_routes_csv(path: str | os.PathLike[str]) -> dict[int, list[int]]:
    """The routes of a CSV written by :func:`write_routes_csv`: agent -> task list."""
    routes: dict[int, list[tuple[int, int]]] = {}
    with open(path, newline="", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            a = int(row["agent"])
            routes.setdefault(a, [])
            if row["task"] != "":
                routes[a].append((int(row["order"]), int(row["task"])))
    return {a: [j for _, j in sorted(stops)] for a, stops in routes.items()}
