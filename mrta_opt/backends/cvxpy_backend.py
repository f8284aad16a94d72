"""cvxpy in sparse-matrix form: HiGHS by default, SCIP / GLPK_MI / CBC when installed."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.sparse as sp

from mrta_opt.backends.base import Session, SolveRequest, SolveResult, row_senses
from mrta_opt.backends.capabilities import DEFAULT_SOLVERS
from mrta_opt.backends.scip import SCIP_MAX_TIME_LIMIT
from mrta_opt.errors import SolverUnavailableError
from mrta_opt.formulation.model import MilpModel

__all__ = ["GLPK_MAX_TM_LIM", "CvxpySession", "build_cvxpy"]

#: the largest GLPK ``tm_lim`` (a C int of milliseconds, about 24.8 days); a longer
#: ``time_limit`` is passed as this
GLPK_MAX_TM_LIM = 2**31 - 1


def build_cvxpy(model: MilpModel, relax: bool = False) -> tuple[Any, dict[str, Any]]:
    """``(cvxpy.Problem, variables)`` of ``model``, built in matrix form.

    ``variables["z"]`` is the full column vector; ``"x"`` (agents x tasks),
    ``"y"`` and the other groups are slices of it. A model without columns
    (a world without tasks) is the constant problem ``min 0``, its ``"z"``
    and ``"x"`` empty constants.
    """
    import cvxpy as cp

    n = model.n_cols
    if n == 0:
        z0 = cp.Constant(np.zeros(0))
        shape = model.x_col.shape
        return cp.Problem(cp.Minimize(cp.Constant(0.0))), {
            "z": z0,
            "x": cp.Constant(np.zeros(shape)),
        }
    ints = np.flatnonzero(model.integer)
    conts = np.flatnonzero(~model.integer)
    parts = []
    variables: dict[str, Any] = {}
    cons = []
    if ints.size:
        zi = cp.Variable(ints.size, boolean=not relax, name="zi")
        P = sp.csr_matrix((np.ones(ints.size), (ints, np.arange(ints.size))), shape=(n, ints.size))
        parts.append(P @ zi)
        variables["zi"] = zi
        if relax:
            cons += [zi >= model.col_lo[ints], zi <= model.col_hi[ints]]
    if conts.size:
        zc = cp.Variable(conts.size, name="zc")
        P = sp.csr_matrix(
            (np.ones(conts.size), (conts, np.arange(conts.size))), shape=(n, conts.size)
        )
        parts.append(P @ zc)
        variables["zc"] = zc
        lo, hi = model.col_lo[conts], model.col_hi[conts]
        if np.isfinite(lo).all():
            cons.append(zc >= lo)
        if np.isfinite(hi).all():
            cons.append(zc <= hi)
    z = parts[0] if len(parts) == 1 else parts[0] + parts[1]
    variables["z"] = z
    for g in model.groups.values():
        if g.size:
            variables[g.name] = z[g.start : g.start + g.size]
    if (model.x_col >= 0).all() and model.x_col.size:
        variables["x"] = cp.reshape(z[model.x_col.ravel()], model.x_col.shape, order="C")
    cons += _row_constraints(z, model.A, model.row_lo, model.row_hi)
    problem = cp.Problem(cp.Minimize(model.c @ z), cons)
    return problem, variables


def _row_constraints(z: Any, A: sp.csr_matrix, lo: Any, hi: Any) -> list[Any]:
    eq, upper, lower = row_senses(lo, hi)
    cons = []
    if eq.any():
        cons.append(A[eq] @ z == lo[eq])
    if upper.any():
        cons.append(A[upper] @ z <= hi[upper])
    if lower.any():
        cons.append(A[lower] @ z >= lo[lower])
    return cons


class CvxpySession(Session):
    """Rebuilds the (cheap, matrix-form) cvxpy problem for every solve.

    ``threads`` and ``presolve`` reach HiGHS, ``presolve`` SCIP; ``mip_gap``
    reaches every solver, ``time_limit`` all but CBC; cvxpy gives none of
    its solvers a start point (:mod:`mrta_opt.backends.capabilities`).
    """

    backend = "cvxpy"
    default_solver = DEFAULT_SOLVERS["cvxpy"]
    solvers = ("HIGHS", "SCIP", "GLPK_MI", "CBC")

    def _open(self) -> None:
        import cvxpy as cp

        if self.solver not in cp.installed_solvers():
            need = {"SCIP": "pyscipopt", "GLPK_MI": "cvxopt", "CBC": "cylp"}.get(self.solver, "?")
            raise SolverUnavailableError(
                f"cvxpy solver {self.solver!r} is not installed (pip install {need}); "
                f"installed: {', '.join(cp.installed_solvers())}"
            )

    @property
    def version(self) -> str:
        import cvxpy as cp

        return f"{self.solver} via cvxpy {cp.__version__}"

    def _options(self, request: SolveRequest) -> dict[str, Any]:
        """The keywords ``Problem.solve`` passes on to the solver for ``request``."""
        relax, time_limit, mip_gap = request.relax, request.time_limit, float(request.mip_gap)
        opts: dict[str, Any] = {}
        if self.solver == "HIGHS":
            if time_limit is not None:
                opts["time_limit"] = float(time_limit)
            if not relax:
                opts["mip_rel_gap"] = mip_gap
            if self.threads is not None:
                from mrta_opt.backends.highs import sync_scheduler

                opts["threads"] = sync_scheduler(self.threads)  # the scheduler is global
            if self.presolve is not None:
                opts["presolve"] = "on" if self.presolve else "off"
        elif self.solver == "SCIP":
            params: dict[str, Any] = {"limits/gap": mip_gap}
            if time_limit is not None:
                params["limits/time"] = min(float(time_limit), SCIP_MAX_TIME_LIMIT)
            if self.presolve is not None:
                params["presolving/maxrounds"] = -1 if self.presolve else 0
            opts["scip_params"] = params
        elif self.solver == "GLPK_MI":
            # cvxpy copies these into cvxopt.glpk.options, which glpk.ilp reads into
            # GLPK's glp_iocp (for LPs too): mip_gap a float, tm_lim int milliseconds
            if not relax:
                opts["mip_gap"] = mip_gap
            if time_limit is not None:
                ms = 1000.0 * float(time_limit)
                opts["tm_lim"] = GLPK_MAX_TM_LIM if ms >= GLPK_MAX_TM_LIM else max(1, math.ceil(ms))
        elif self.solver == "CBC" and not relax:
            # set on CyLP's CbcModel: its relative gap (allowableGap is the absolute one)
            opts["allowableFractionGap"] = mip_gap
        return opts

    def _solve(self, request: SolveRequest) -> SolveResult:
        import cvxpy as cp

        problem, variables = build_cvxpy(self.model, relax=request.relax)
        opts = self._options(request)
        try:
            problem.solve(solver=self.solver, **opts)
        except cp.error.SolverError:
            return self.result(request, "error", None)
        st = problem.status
        status = {
            cp.OPTIMAL: "optimal",
            cp.INFEASIBLE: "infeasible",
            cp.USER_LIMIT: "time_limit",
            cp.OPTIMAL_INACCURATE: "time_limit",
        }.get(st, "error")
        values = None
        if self.model.n_cols == 0 and status == "optimal":
            values = np.zeros(0)
        elif problem.variables() and all(v.value is not None for v in problem.variables()):
            values = np.asarray(variables["z"].value, dtype=np.float64).ravel()
        stats = problem.solver_stats
        extra = getattr(stats, "extra_stats", None) if stats is not None else None
        return self.result(request, status, values, getattr(extra, "mip_dual_bound", None))
