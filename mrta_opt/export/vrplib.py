"""VRPLIB, the way PyVRP reads it.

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
  holds the coordinates (exactly, in the world's units).
* **distances are integers in a unit of the mission**: a weight ``w`` is
  the distance ``w x U``, where ``U`` (:func:`vrplib_unit`) makes the greedy
  start cost 10^9 units, so every leg is exact to 5e-10 of it at any
  coordinate scale (distances written as decimals rounded to 0 in a world at
  1e-9). ``U`` is in the ``COMMENT`` and in ``MRTA_DISTANCE_UNIT``; PyVRP's
  ``round_func="exact"`` multiplies the weights by 1000 (a route costs
  ``distance x 1000 x U``), ``"none"`` keeps them. A world whose longest leg
  would exceed :data:`VRPLIB_MAX_WEIGHT` units is refused.
* ``MRTA_CAPACITY`` keeps the problem's own capacity (``none``: unlimited)
  for :func:`read_vrplib`; other readers ignore both ``MRTA_`` fields.

With a solution, a VRPLIB solution file is written too: beside it (the same
name with ``.sol``), or where ``solution_path=`` names it. The file beside it
is derived, not named by the user, so it never replaces an existing file
(:class:`SolutionFileExistsError`); a ``solution_path`` given is named
output and may. The solution file holds one ``Route #k:`` line per agent,
in agent order and empty lines kept, so ``pyvrp.read_solution`` gives
route ``k`` to vehicle ``k`` (agent ``k``). Visits are location numbers
as PyVRP counts them (``N_a + j`` for task ``j``); ``Cost`` is the routes'
cost in the instance's integer weights, and ``Distance`` the total distance
in the world's units.

:func:`read_vrplib` (:mod:`mrta_opt.export.vrplib_read`, re-exported here)
reads such files back.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np

from mrta_opt.errors import (
    DataFormatError,
    InvalidOptionError,
    InvalidProblemError,
    PathError,
    ProblemTooLargeError,
)
from mrta_opt.export.instance import split_instance
from mrta_opt.export.vrplib_read import VRPLIB_MAX_LOCATIONS, read_vrplib, vrplib_package
from mrta_opt.files import atomic_write, check_output_path, check_sources, same_file
from mrta_opt.problem import Problem

__all__ = [
    "VRPLIB_MAX_LOCATIONS",
    "VRPLIB_MAX_MATRIX_LOCATIONS",
    "VRPLIB_MAX_WEIGHT",
    "VRPLIB_RESOLUTION",
    "SolutionFileExistsError",
    "read_vrplib",
    "vrplib_instance",
    "vrplib_unit",
    "write_vrplib",
]

PathLike = str | os.PathLike[str]

#: integer VRPLIB weight units per mission unit: the greedy start costs 10^9 weight units
VRPLIB_RESOLUTION = 1e6
#: the longest leg written, in weight units (PyVRP's ``round_func="exact"`` makes it
#: 10^15, so routes of thousands of legs still fit its 64-bit distances)
VRPLIB_MAX_WEIGHT = 10**12
#: the most locations (agents and tasks) :func:`write_vrplib` writes: its ``FULL_MATRIX``
#: holds the square of this many weights
VRPLIB_MAX_MATRIX_LOCATIONS = 10_000


class SolutionFileExistsError(PathError):
    """The solution file :func:`write_vrplib` would write beside the instance exists.

    The user named the instance only, so the file beside it is not replaced;
    ``solution_path=`` names it as output (or it can be removed).
    ``path`` is the existing file.
    """

    def __init__(self, message: str, path: Path) -> None:
        super().__init__(message)
        self.path = path


def vrplib_unit(problem: Problem) -> float:
    """The length of one VRPLIB weight unit: the greedy start costs 10^9 of them.

    ``milp_unit(problem) / VRPLIB_RESOLUTION``; unit-free, so the
    integer weights of a world are the same at any coordinate scale.
    """
    from mrta_opt.formulation.scale import milp_unit

    return milp_unit(problem) / VRPLIB_RESOLUTION


def _weights(problem: Problem, unit: float) -> np.ndarray:
    """The integer ``FULL_MATRIX``: distances in ``unit``, legs into a depot 0."""
    n_a = problem.n_agents
    points = np.vstack([problem.agents, problem.tasks])
    diff = points[:, None, :] - points[None, :, :]
    dist = np.hypot(diff[..., 0], diff[..., 1]) / unit
    dist[:, :n_a] = 0.0  # legs into a depot are free: open routes
    longest = float(dist.max()) if dist.size else 0.0
    if not longest <= VRPLIB_MAX_WEIGHT:
        raise DataFormatError(
            f"cannot write this world as VRPLIB integer distances exact to 5e-10 of a route: "
            f"its longest leg is {longest * unit:.6g}, {longest / 1e9:.3g} times the greedy "
            f"route cost, more than the {VRPLIB_MAX_WEIGHT:.0e} weight units VRPLIB readers "
            "hold (remove far-away agents or tasks, or export the model as MPS / LP)"
        )
    return np.rint(dist).astype(np.int64)


def _breaks_line(text: str) -> bool:
    """Whether ``text`` holds a line break (``\\n``, ``\\r``, ...) a header line cannot."""
    return "".join(text.splitlines()) != text


def vrplib_instance(problem: Problem, name: str = "mrta") -> dict[str, Any]:
    """The VRPLIB instance of ``problem`` as the dict ``vrplib.write_instance`` takes.

    Distances are integers in :func:`vrplib_unit` units (see the module
    docstring).

    Raises
    ------
    DataFormatError
        If the longest leg exceeds :data:`VRPLIB_MAX_WEIGHT` units.
    ProblemTooLargeError
        Above :data:`VRPLIB_MAX_MATRIX_LOCATIONS` locations, before the
        matrix is allocated.
    InvalidOptionError
        If ``name`` is not a str on one line (it is the ``NAME`` header line).
    """
    if not isinstance(name, str) or _breaks_line(name):
        raise InvalidOptionError(
            f"vrplib_instance: name={name!r} is invalid; accepted: a str without line breaks"
        )
    n_a, n_t = problem.n_agents, problem.n_tasks
    if n_a + n_t > VRPLIB_MAX_MATRIX_LOCATIONS:
        raise ProblemTooLargeError(
            f"a VRPLIB FULL_MATRIX of {n_a + n_t} locations holds {(n_a + n_t) ** 2:.3g} "
            f"weights; at most {VRPLIB_MAX_MATRIX_LOCATIONS} locations (agents + tasks) are "
            "written"
        )
    if not problem.uniform_capacity:
        raise InvalidProblemError(
            "VRPLIB gives every vehicle one CAPACITY; this problem has per-agent capacities"
        )
    unit = vrplib_unit(problem)
    points = np.vstack([problem.agents, problem.tasks])
    demand = np.r_[np.zeros(n_a, dtype=np.int64), np.ones(n_t, dtype=np.int64)]
    return {
        "NAME": name,
        "COMMENT": (
            "mrta-opt open multi-depot ST-SR-TA: depots 1..N_a are the agents' starts, one vehicle "
            "each; legs into a depot cost 0 (open routes); integer distances, distance = weight x "
            f"{unit!r} (MRTA_DISTANCE_UNIT); read with pyvrp.read(path, round_func='exact')"
        ),
        "TYPE": "CVRP",
        "DIMENSION": n_a + n_t,
        "VEHICLES": n_a,
        "CAPACITY": problem.max_route_length,
        "MRTA_CAPACITY": "none" if problem.capacity is None else int(problem.capacity),
        "MRTA_DISTANCE_UNIT": repr(unit),
        "EDGE_WEIGHT_TYPE": "EXPLICIT",
        "EDGE_WEIGHT_FORMAT": "FULL_MATRIX",
        "NODE_COORD_SECTION": points,
        "DEMAND_SECTION": demand,
        "DEPOT_SECTION": np.arange(1, n_a + 1),
        "VEHICLES_DEPOT_SECTION": np.arange(1, n_a + 1),
        "EDGE_WEIGHT_SECTION": _weights(problem, unit),
    }


def write_vrplib(
    obj: Any,
    path: PathLike,
    *,
    problem: Problem | None = None,
    sources: Iterable[PathLike] = (),
    solution_path: PathLike | None = None,
) -> list[Path]:
    """Write a problem (and its solution, if any) in VRPLIB; see the module docstring.

    Parameters
    ----------
    obj : Problem, SolvedInstance or Solution
        A solution needs ``problem=`` (or comes as a SolvedInstance).
    path : path-like
        The instance file (``.vrp``).
    problem : Problem, optional
        The problem of a Solution given as ``obj``.
    sources : iterable of path-like
        Files ``obj`` was read from; writing over one of them is refused.
    solution_path : path-like, optional
        The solution file, named as output: an existing regular file there
        is replaced. Default ``path`` with ``.sol``, a file beside the
        instance the user did not name, so one that exists is never
        replaced (:class:`SolutionFileExistsError`). Only with a solution.

    Returns
    -------
    list of Path
        The files written.

    Raises
    ------
    PathError
        If either file would replace a folder, FIFO or device, lies under a
        regular file, is one of ``sources``, or the two are the same file
        (an instance named ``.sol``, or a link to it), or if the solution
        file is a symlink (it is never written through one). Both are
        checked before either is written. Also if ``sources`` is not a
        list of file names (a single str, say), or the instance's file name
        (its ``NAME`` line) holds a line break.
    SolutionFileExistsError
        A :class:`PathError`: without ``solution_path``, if the ``.sol``
        beside the instance exists; nothing is written.
    InvalidOptionError
        If ``solution_path`` is given with ``obj`` a Problem (no solution to
        write).
    DataFormatError
        If the distances do not fit VRPLIB's integer weights (see
        :func:`vrplib_instance`).
    """
    prob, sol = split_instance(obj, problem)
    vrplib = vrplib_package()
    sources = check_sources(path, sources)
    target = check_output_path(path, sources=sources)
    path = Path(os.fspath(path))
    if _breaks_line(path.stem):
        raise PathError(
            f"{str(path)!r}: the file name is the instance's NAME line and holds a line break; "
            "give a name without one"
        )
    if solution_path is not None and sol is None:
        raise InvalidOptionError(
            f"write_vrplib: solution_path={solution_path!r} names the solution file, but a "
            "Problem has no solution to write; give a SolvedInstance (or a Solution with "
            "problem=), or leave solution_path out"
        )
    named = solution_path is not None
    sol_path = path.with_suffix(".sol")
    if sol is not None:
        if not named and path.suffix.lower() == ".sol":
            raise PathError(
                f"{path}: the instance would be overwritten by its solution (same name with "
                "'.sol'); name the instance '.vrp'"
            )
        if solution_path is not None:
            check_output_path(solution_path, sources=sources)  # a str or path-like, first
            sol_path = Path(os.fspath(solution_path))
        check_output_path(sol_path, sources=sources)
        if sol_path.is_symlink():  # the solution file is never written through a link
            beside = "the solution file" if named else f"the solution beside {path.name}"
            other = "another solution_path" if named else "another instance"
            raise PathError(f"{sol_path}: is a link; {beside} is never written through one "
                            f"(remove it or name {other})")  # fmt: skip
        if check_output_path(sol_path) == target or same_file(sol_path, path):
            raise PathError(f"{sol_path}: is the instance file {path} (the same file or a "
                            "link to it); name another solution file")  # fmt: skip
        if not named and sol_path.exists():  # a regular file: the checks above refuse the rest
            raise SolutionFileExistsError(
                f"{sol_path}: exists, and only the instance {path} is named as output; "
                f"pass solution_path={str(sol_path)!r} to name it as output (it is then "
                "replaced), or remove it",
                sol_path,
            )
    data = vrplib_instance(prob, name=path.stem)
    atomic_write(path, lambda tmp: vrplib.write_instance(tmp, data), sources=sources)
    written = [path]
    if sol is not None:
        n_a = prob.n_agents
        weights = data["EDGE_WEIGHT_SECTION"]
        units = 0
        for a, route in enumerate(sol.routes):
            stops = [a, *(n_a + j for j in route)]
            units += sum(int(weights[i, j]) for i, j in pairwise(stops))
        lines = [
            f"Route #{a + 1}:" + "".join(f" {n_a + j}" for j in route)
            for a, route in enumerate(sol.routes)
        ]
        lines.append(f"Cost {units}")
        lines.append(f"Distance {sol.cost!r}")
        atomic_write(
            sol_path,
            lambda tmp: tmp.write_text("\n".join(lines) + "\n", encoding="utf-8"),
            sources=[*sources, path],
        )
        written.append(sol_path)
    return written
