"""CBC through PuLP (the reference paper's solver; our speed baseline), or HiGHS via PuLP."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp

from mrta_opt.backends.base import (
    NativeModelSession,
    RowBlock,
    SolveRequest,
    SolveResult,
    row_senses,
)
from mrta_opt.backends.capabilities import DEFAULT_SOLVERS
from mrta_opt.formulation.model import MilpModel

__all__ = ["PulpSession", "build_pulp"]


def _add_rows(prob: Any, cols: list[Any], rows: sp.csr_matrix, lo: Any, hi: Any, k0: int) -> None:
    import pulp

    eq, upper, lower = row_senses(lo, hi)
    for r in range(rows.shape[0]):
        a, b = rows.indptr[r], rows.indptr[r + 1]
        expr = pulp.LpAffineExpression(
            [(cols[j], float(v)) for j, v in zip(rows.indices[a:b], rows.data[a:b])]
        )
        name = f"r{k0 + r}"
        if eq[r]:
            prob.addConstraint(pulp.LpConstraint(expr, pulp.LpConstraintEQ, rhs=float(lo[r])), name)
            continue
        if upper[r]:
            prob.addConstraint(pulp.LpConstraint(expr, pulp.LpConstraintLE, rhs=float(hi[r])), name)
        if lower[r]:
            prob.addConstraint(
                pulp.LpConstraint(expr, pulp.LpConstraintGE, rhs=float(lo[r])), name + "l"
            )


def build_pulp(model: MilpModel, relax: bool = False) -> tuple[Any, list[Any]]:
    """A ``pulp.LpProblem`` of ``model`` and its variables, one per column."""
    import pulp

    prob = pulp.LpProblem("mrta", pulp.LpMinimize)
    make = getattr(prob, "add_variable", None) or pulp.LpVariable  # PuLP >= 3.3 / older
    cols = []
    for k in range(model.n_cols):
        lo, hi = model.col_lo[k], model.col_hi[k]
        cat = "Integer" if model.integer[k] and not relax else "Continuous"
        cols.append(
            make(
                f"c{k}",
                lowBound=float(lo) if np.isfinite(lo) else None,
                upBound=float(hi) if np.isfinite(hi) else None,
                cat=cat,
            )
        )
    prob += pulp.LpAffineExpression([(v, float(c)) for v, c in zip(cols, model.c) if c != 0.0])
    _add_rows(prob, cols, model.A, model.row_lo, model.row_hi, 0)
    return prob, cols


class PulpSession(NativeModelSession):
    """PuLP models (integer and relaxed) kept in sync; CBC's command line or HiGHS solves them.

    ``threads`` and ``presolve`` reach both solvers; a warm start reaches CBC
    only (PuLP's HiGHS API gives HiGHS no start point, see
    :mod:`mrta_opt.backends.capabilities`).
    """

    backend = "pulp"
    default_solver = DEFAULT_SOLVERS["pulp"]
    solvers = ("CBC", "HiGHS")

    @property
    def version(self) -> str:
        import pulp

        return f"{self.solver} via PuLP {pulp.__version__}"

    def _build(self, relax: bool) -> tuple[Any, list[Any]]:
        return build_pulp(self.model, relax=relax)

    def _append(self, native: tuple[Any, list[Any]], rows: RowBlock, first: int) -> None:
        _add_rows(*native, *rows, first)

    def _solve(self, request: SolveRequest) -> SolveResult:
        import pulp

        relax, time_limit, warm_start = request.relax, request.time_limit, request.warm_start
        prob, cols = self.native(relax)
        kwargs: dict[str, Any] = {"msg": False, "gapRel": request.mip_gap}
        if time_limit is not None:
            kwargs["timeLimit"] = float(time_limit)
        if self.threads is not None:
            kwargs["threads"] = int(self.threads)
        if self.solver == "CBC":
            if self.presolve is not None:
                kwargs["presolve"] = bool(self.presolve)  # "-presolve on|off"
            if warm_start is not None and not relax:
                for v, x in zip(cols, warm_start):
                    v.setInitialValue(float(x))
                kwargs["warmStart"] = True
            with warnings.catch_warnings():  # PuLP 3.3 deprecates the bundled CBC
                warnings.simplefilter("ignore", DeprecationWarning)
                solver = pulp.PULP_CBC_CMD(**kwargs)
        else:
            from mrta_opt.backends.highs import sync_scheduler

            if self.threads is not None:
                sync_scheduler(self.threads)  # HiGHS's scheduler is process-global
            if self.presolve is not None:
                # extra keywords of pulp.HiGHS go to Highs.setOptionValue
                kwargs["presolve"] = "on" if self.presolve else "off"
            solver = pulp.HiGHS(**kwargs)
        prob.solve(solver)
        sol = prob.sol_status
        if sol == pulp.LpSolutionOptimal:
            status = "optimal"
        elif sol == pulp.LpSolutionIntegerFeasible:
            status = "time_limit"
        elif sol == pulp.LpSolutionInfeasible:
            status = "infeasible"
        else:
            status = "time_limit" if time_limit is not None else "error"
        has_point = sol in (pulp.LpSolutionOptimal, pulp.LpSolutionIntegerFeasible)
        values = np.array([v.varValue or 0.0 for v in cols]) if has_point else None
        # CBC's best bound is not exposed by PuLP: only a proof at gap 0 gives a bound
        return self.result(request, status, values)
