"""Backends: one small module per modelling layer / solver.

Each translates a :class:`mrta_opt.formulation.MilpModel` into its native
form and solves it; :func:`open_session` picks one by name. The native
objects are available to users who want to add their own constraints:
:func:`to_pyomo`, :func:`to_cvxpy`, :func:`write_model` (MPS / LP file).
"""

from __future__ import annotations

from typing import Any

from mrta_opt.backends.base import (
    BACKENDS,
    Session,
    SolveResult,
    available_backends,
    open_session,
)

__all__ = [
    "BACKENDS",
    "Session",
    "SolveResult",
    "available_backends",
    "open_session",
    "to_cvxpy",
    "to_pyomo",
    "write_model",
]


def _model(obj: Any, formulation: str) -> Any:
    from mrta_opt.formulation import MilpModel, build_model

    return obj if isinstance(obj, MilpModel) else build_model(obj, formulation)


def to_pyomo(obj: Any, formulation: str = "dfj", relax: bool = False) -> Any:
    """A Pyomo ``ConcreteModel`` of a Problem (or MilpModel).

    Variables are indexed like the formulation: ``m.x[a, j]``, ``m.y[i, j]``
    (and ``m.f``, ``m.g``, ``m.u`` where the variant has them); the rows are
    ``m.rows`` (a ``ConstraintList``), the objective ``m.obj``. Add your own
    constraints and solve with any Pyomo solver.
    """
    from mrta_opt.backends.pyomo_backend import build_pyomo

    return build_pyomo(_model(obj, formulation), relax=relax)


def to_cvxpy(obj: Any, formulation: str = "dfj", relax: bool = False) -> Any:
    """A ``cvxpy.Problem`` of a Problem (or MilpModel) and its variables.

    Returns
    -------
    problem : cvxpy.Problem
    variables : dict of str to cvxpy.Expression
        ``"x"`` (shape ``(n_agents, n_tasks)``), ``"y"`` (one entry per arc, in
        ``model.groups['y'].keys`` order), ``"z"`` (all columns) and the
        auxiliary blocks; build extra constraints on them and re-solve.
    """
    from mrta_opt.backends.cvxpy_backend import build_cvxpy

    return build_cvxpy(_model(obj, formulation), relax=relax)


def write_model(obj: Any, path: Any, formulation: str = "dfj") -> None:
    """Write the MILP as an MPS (``.mps``) or LP (``.lp``) file, for any external solver."""
    from mrta_opt.backends.highs import write_model as _write

    _write(_model(obj, formulation), path)
