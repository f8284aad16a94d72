"""Backends: one small module per modelling layer / solver.

Each translates a :class:`mrta_opt.formulation.MilpModel` into its native
form and solves it; :func:`open_session` picks one by name. The native
objects are available to users who want to add their own constraints:
:func:`to_pyomo`, :func:`to_cvxpy`, :func:`write_model` (MPS / LP file).

Exported models are complete
----------------------------
What these three functions export is, by default, a *complete* model: its
optimum is the true optimum of the problem, whatever solver reads it.

* ``formulation="flow"`` (the default): single-commodity flow; polynomial
  size, subtours and over-long routes cannot occur. On
  ``random_problem(20, 60, seed=1)`` plain HiGHS solves the exported file
  to the optimum 223.767 in 8 s (``mtz``: 5 s; ``load``: not within 60 s).
* ``"mtz"``: Miller-Tucker-Zemlin loads, polynomial, weaker LP bound.
* ``"load"``: capacity-indexed arcs; best when the capacity is tight.
* ``"dfj"``: the DFJ model *with every subtour / rounded-capacity row*
  (one per subset of at least 3 tasks), so only for worlds of at most
  :data:`DFJ_COMPLETE_MAX_TASKS` tasks; larger worlds raise
  :class:`~mrta_opt.errors.InvalidOptionError` naming the alternatives.

``cut_loop=True`` exports the DFJ model *without* its subtour rows, the
model ``solve(method="milp")`` starts its cut loop from. **It is a
relaxation**: a solver that reads it without adding subtour and capacity
cuts returns routes with subtours and a cost below the optimum (222.44
against 223.77 on ``random_problem(20, 60, seed=1)``). Written files say so
in their header comment.

Exported models are in mission units
------------------------------------
The costs are written in *mission units*, the unit ``solve(method="milp")``
solves in: the greedy start costs 1000 of them
(:func:`mrta_opt.formulation.scale.milp_unit`). A model in the world's
own units is ill-conditioned at small or large scales -- with coordinates
near 1e-9 every cost is below the solvers' absolute tolerances and plain
HiGHS returns routes 30-80 % above the optimum. **Multiply the objective by
the scale to get the total distance**: the scale is in the file's header
comment (``objective x SCALE = total distance``), ``m.mrta_scale`` of a
Pyomo model, ``problem.mrta_scale`` and ``variables["scale"]`` of a cvxpy
one, and ``model.scale`` of :func:`export_model`'s result.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp

from mrta_opt.backends.base import (
    BACKENDS,
    Session,
    SolveResult,
    available_backends,
    open_session,
)
from mrta_opt.errors import InvalidOptionError, PathError, SolverUnavailableError

__all__ = [
    "BACKENDS",
    "DFJ_COMPLETE_MAX_TASKS",
    "EXPORT_FORMULATIONS",
    "MODEL_SUFFIXES",
    "Session",
    "SolveResult",
    "available_backends",
    "export_model",
    "model_header",
    "open_session",
    "to_cvxpy",
    "to_pyomo",
    "write_model",
]

#: formulations exported complete (their optimum is the true optimum); the first is the default
EXPORT_FORMULATIONS: tuple[str, ...] = ("flow", "mtz", "load", "dfj")
#: the file suffixes :func:`write_model` writes (any case): MPS and CPLEX LP
MODEL_SUFFIXES: tuple[str, ...] = (".mps", ".lp")
#: the largest world whose complete DFJ model (every subset's row: 2^N_t rows) is exported
DFJ_COMPLETE_MAX_TASKS = 12

_RELAXATION_WARNING = (
    "WARNING: this is the DFJ model WITHOUT its subtour and capacity rows, a RELAXATION: "
    "its optimum can be below the true optimum and its routes can hold subtours. "
    "Solve it only inside a loop that separates subtour / rounded-capacity cuts "
    "(as mrta_opt's milp method does), or export a complete model (flow, mtz, load)."
)


def _all_subset_rows(model: Any) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
    """Rounded-capacity rows ``y(S) <= |S| - ceil(|S|/L)`` for every task set, ``|S| >= 3``.

    With them the DFJ model is complete: an integer point that keeps them
    has no subtour (``S`` = the cycle) and no route of more than ``L`` tasks
    (``S`` = ``L + 1`` consecutive tasks); sets of 2 are the model's own
    two-cycle rows, strengthened here when ``L = 1``.
    """
    from mrta_opt.formulation import cut_rows

    n_t = model.problem.n_tasks
    L = model.problem.max_route_length
    sets = [
        S
        for size in range(2, n_t + 1)
        for S in combinations(range(n_t), size)
        if size >= 3 or math.ceil(size / L) > 1
    ]
    return cut_rows(model, sets)


def _in_mission_units(model: Any) -> Any:
    """``model`` with its costs in mission units (a copy where they are not yet)."""
    from mrta_opt.formulation.scale import milp_unit

    scale = milp_unit(model.problem)
    if model.scale == scale:
        return model
    out = model.copy()
    out.c = model.c * (model.scale / scale)
    out.scale = scale
    return out


def export_model(obj: Any, formulation: str = "flow", *, cut_loop: bool = False) -> Any:
    """The :class:`~mrta_opt.formulation.MilpModel` that the export functions write.

    Its costs are in mission units (see the module docstring): the objective
    times ``model.scale`` is the total distance.

    Parameters
    ----------
    obj : Problem or MilpModel
        A problem is built in ``formulation``; a ``MilpModel`` is taken as
        given (a ``dfj`` one gets every subset's row on a copy, unless
        ``cut_loop``; its costs are rescaled on a copy).
    formulation : {'flow', 'mtz', 'load', 'dfj'}
        See the module docstring; ``dfj`` is complete only up to
        :data:`DFJ_COMPLETE_MAX_TASKS` tasks.
    cut_loop : bool
        Only with ``dfj``: leave the subtour rows out. **The result is a
        relaxation** that needs a cut loop to give the true optimum.

    Returns
    -------
    MilpModel
        The model, its ``scale`` the length of one cost unit.

    Raises
    ------
    InvalidOptionError
        For an unknown formulation, ``cut_loop`` not a bool or with a
        formulation that has no cut loop, or a complete ``dfj`` model of a
        world too large for it.
    """
    from mrta_opt.formulation import MilpModel, build_model
    from mrta_opt.problem import Problem
    from mrta_opt.registry import check_bool

    cut_loop = check_bool("export", "cut_loop", cut_loop)
    if isinstance(obj, MilpModel):
        model = obj
        formulation = model.formulation
    elif isinstance(obj, Problem):
        if not isinstance(formulation, str) or formulation not in EXPORT_FORMULATIONS:
            raise InvalidOptionError(
                f"unknown formulation {formulation!r} for export; complete formulations: "
                f"{', '.join(EXPORT_FORMULATIONS)} (dfj with cut_loop=True: the relaxation "
                "its cut loop starts from)"
            )
        model = build_model(obj, formulation)
    else:
        raise InvalidOptionError(f"export takes a Problem or a MilpModel, got {type(obj).__name__}")
    if cut_loop:
        if formulation != "dfj":
            raise InvalidOptionError(
                f"cut_loop=True applies to formulation 'dfj' only; {formulation!r} is complete"
            )
        return _in_mission_units(model)
    if formulation == "dfj" and model.n_cuts == 0:
        n_t = model.problem.n_tasks
        if n_t > DFJ_COMPLETE_MAX_TASKS:
            raise InvalidOptionError(
                f"a complete dfj model of {n_t} tasks needs a row per task subset (2^{n_t}); it "
                f"is exported up to {DFJ_COMPLETE_MAX_TASKS} tasks. Export formulation 'flow' "
                "(default), 'mtz' or 'load' instead, or dfj with cut_loop=True (a relaxation "
                "that needs a cut loop)"
            )
        model = model.copy()
        if n_t >= 2 and model.problem.max_route_length >= 2:
            model.add_rows(*_all_subset_rows(model))
    return _in_mission_units(model)


def _is_relaxation(model: Any) -> bool:
    return model.formulation == "dfj" and model.n_cuts == 0 and model.problem.n_tasks >= 3


def _unit_line(model: Any) -> str:
    return (
        f"objective in mission units: objective x {model.scale!r} = total distance "
        "(the greedy start costs 1000 units)"
    )


def model_header(model: Any) -> list[str]:
    """The comment lines written at the top of an exported model file.

    The fourth line says whether the model is complete; the fifth gives the
    scale: ``objective x SCALE = total distance``.
    """
    from importlib.metadata import PackageNotFoundError, version

    try:
        __version__ = version("mrta-opt")
    except PackageNotFoundError:  # pragma: no cover - a source tree not installed
        __version__ = "unknown"
    p = model.problem
    lines = [
        f"mrta-opt {__version__}: min-sum ST-SR-TA MILP, formulation {model.formulation!r}",
        f"{p.n_agents} agents, {p.n_tasks} tasks, capacity {p.capacity} "
        f"(at most {p.max_route_length} tasks per route); "
        f"{model.n_cols} columns, {model.n_rows} rows",
        "x(a,j) = 1: agent a starts its open route at task j; y(i,j) = 1: task j follows task i",
    ]
    if _is_relaxation(model):
        lines.append(_RELAXATION_WARNING)
    else:
        lines.append("complete model: its optimum is the true optimum (in mission units)")
    lines.append(_unit_line(model))
    return lines


def _need(module: str, package: str) -> None:
    """Import ``module`` or raise :class:`SolverUnavailableError` naming ``package``."""
    import importlib

    try:
        importlib.import_module(module)
    except ImportError:
        raise SolverUnavailableError(
            f"this export needs {package}, which is not installed: pip install {package}"
        ) from None


def _mark(native: Any, model: Any) -> None:
    """Attach the scale (``.mrta_scale``) and any relaxation warning (``.mrta_warning``)."""
    try:
        native.mrta_scale = model.scale
        if _is_relaxation(model):
            native.mrta_warning = _RELAXATION_WARNING
    except AttributeError:  # pragma: no cover - objects that refuse attributes
        pass


def to_pyomo(
    obj: Any, formulation: str = "flow", relax: bool = False, *, cut_loop: bool = False
) -> Any:
    """A Pyomo ``ConcreteModel`` of a Problem (or MilpModel), complete by default.

    Variables are indexed like the formulation: ``m.x[a, j]``, ``m.y[i, j]``
    (and ``m.f``, ``m.g``, ``m.u`` where the variant has them); the rows are
    ``m.rows`` (a ``ConstraintList``), the objective ``m.obj``. Add your own
    constraints and solve with any Pyomo solver.

    The objective is in mission units: ``pyo.value(m.obj) * m.mrta_scale``
    is the total distance (see the module docstring).

    ``formulation`` is ``"flow"`` (default), ``"mtz"``, ``"load"`` or
    ``"dfj"`` (every subtour row: small worlds only); see :func:`export_model`.
    **Warning:** ``cut_loop=True`` (dfj only) gives a relaxation without
    subtour rows; its optimum is below the true optimum unless you add cuts.
    """
    from mrta_opt.backends.pyomo_backend import build_pyomo
    from mrta_opt.registry import check_bool

    relax = check_bool("to_pyomo", "relax", relax)
    model = export_model(obj, formulation, cut_loop=cut_loop)
    _need("pyomo", "pyomo")
    native = build_pyomo(model, relax=relax)
    _mark(native, model)
    return native


def to_cvxpy(
    obj: Any, formulation: str = "flow", relax: bool = False, *, cut_loop: bool = False
) -> Any:
    """A ``cvxpy.Problem`` of a Problem (or MilpModel) and its variables, complete by default.

    ``formulation`` is ``"flow"`` (default), ``"mtz"``, ``"load"`` or
    ``"dfj"`` (every subtour row: small worlds only); see :func:`export_model`.
    **Warning:** ``cut_loop=True`` (dfj only) gives a relaxation without
    subtour rows; its optimum is below the true optimum unless you add cuts.

    The objective is in mission units: ``problem.value * problem.mrta_scale``
    (also ``variables["scale"]``) is the total distance.

    Returns
    -------
    problem : cvxpy.Problem
    variables : dict of str to cvxpy.Expression
        ``"x"`` (shape ``(n_agents, n_tasks)``), ``"y"`` (one entry per arc, in
        ``model.groups['y'].keys`` order), ``"z"`` (all columns) and the
        auxiliary blocks; build extra constraints on them and re-solve. Also
        ``"scale"`` (a float, the length of one objective unit) and, for
        the relaxation, ``"warning"`` (a str).
    """
    from mrta_opt.backends.cvxpy_backend import build_cvxpy
    from mrta_opt.registry import check_bool

    relax = check_bool("to_cvxpy", "relax", relax)
    model = export_model(obj, formulation, cut_loop=cut_loop)
    _need("cvxpy", "cvxpy")
    problem, variables = build_cvxpy(model, relax=relax)
    _mark(problem, model)
    variables["scale"] = model.scale
    if _is_relaxation(model):
        variables["warning"] = _RELAXATION_WARNING
    return problem, variables


def _model_suffix(path: str | os.PathLike[str]) -> str:
    """``".mps"`` or ``".lp"``: the format a model file's name asks for.

    Raises
    ------
    PathError
        If the name has no suffix or another one.
    """
    from mrta_opt.files import check_output_path

    suffix = Path(os.fspath(path)).suffix.lower() if isinstance(path, (str, os.PathLike)) else ""
    if suffix not in MODEL_SUFFIXES:
        check_output_path(path)  # an empty name, a folder, ... are named first
        what = f"suffix {Path(os.fspath(path)).suffix!r}" if suffix else "no suffix"
        raise PathError(
            f"{path}: has {what}; a model is written as MPS ('.mps') or LP ('.lp'), "
            "chosen by the suffix"
        )
    return suffix


def write_model(
    obj: Any,
    path: str | os.PathLike[str],
    formulation: str = "flow",
    *,
    cut_loop: bool = False,
    sources: Iterable[str | os.PathLike[str]] = (),
) -> Path:
    """Write the MILP as an MPS (``.mps``) or LP (``.lp``) file, for any external solver.

    The model is complete by default (``formulation`` ``"flow"``, ``"mtz"``,
    ``"load"``, or ``"dfj"`` with every subtour row on small worlds; see
    :func:`export_model`), and the file starts with a comment naming the
    problem, the formulation, the variables and the scale: **the objective
    is in mission units**, ``objective x SCALE = total distance``.

    **Warning:** ``cut_loop=True`` (dfj only) writes the relaxation without
    subtour rows; the file's header comment says so, and a solver that reads
    it alone returns a cost below the optimum.

    Parameters
    ----------
    obj : Problem or MilpModel
        What to write.
    path : path-like
        The file; its suffix (``.mps`` or ``.lp``, any case) picks the
        format. Missing parent folders are created; the file is replaced
        atomically.
    formulation, cut_loop
        See :func:`export_model`.
    sources : iterable of path-like
        Files the model was read from; writing over one is refused.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    PathError
        For a name without ``.mps`` / ``.lp``, a folder, FIFO or device, a
        path under a regular file, or one of ``sources``.
    InvalidOptionError
        For a bad ``formulation`` or ``cut_loop`` (see :func:`export_model`).
    """
    from mrta_opt.backends.highs import write_model as _write
    from mrta_opt.files import check_output_path

    suffix = _model_suffix(path)
    check_output_path(path, sources=sources)
    model = export_model(obj, formulation, cut_loop=cut_loop)
    mark = "\\" if suffix == ".lp" else "*"
    head = "".join(f"{mark} {line}\n" for line in model_header(model))
    return _write(model, path, header=head, sources=sources)
