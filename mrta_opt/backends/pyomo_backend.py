"""Pyomo: the formulation as a ConcreteModel, solved by appsi_highs, highs, cbc, glpk or scip."""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from mrta_opt.backends.base import NativeModelSession, RowBlock, SolveRequest, SolveResult
from mrta_opt.backends.capabilities import DEFAULT_SOLVERS
from mrta_opt.errors import SolverUnavailableError
from mrta_opt.formulation.model import MilpModel

__all__ = ["PyomoSession", "build_pyomo"]


def _linear(coefs: Any, variables: list[Any]) -> Any:
    from pyomo.core.expr.numeric_expr import LinearExpression

    return LinearExpression(
        constant=0.0, linear_coefs=[float(c) for c in coefs], linear_vars=variables
    )


def _add_rows(m: Any, rows: sp.csr_matrix, lo: Any, hi: Any) -> None:
    cols = m._mrta_cols
    for r in range(rows.shape[0]):
        a, b = rows.indptr[r], rows.indptr[r + 1]
        expr = _linear(rows.data[a:b], [cols[j] for j in rows.indices[a:b]])
        low = float(lo[r]) if np.isfinite(lo[r]) else None
        up = float(hi[r]) if np.isfinite(hi[r]) else None
        m.rows.add((low, expr, up))


def build_pyomo(model: MilpModel, relax: bool = False) -> Any:
    """A Pyomo ``ConcreteModel``: ``m.x[a, j]``, ``m.y[i, j]``, ... ``m.rows``, ``m.obj``."""
    import pyomo.environ as pyo

    m = pyo.ConcreteModel(name=f"mrta-{model.formulation}")
    cols: list[Any] = [None] * model.n_cols
    for g in model.groups.values():
        keys = [tuple(int(v) for v in k) if len(k) > 1 else int(k[0]) for k in g.keys]
        if not keys:
            continue
        integer = bool(model.integer[g.start]) and not relax
        lo, hi = model.col_lo[g.start : g.start + g.size], model.col_hi[g.start : g.start + g.size]
        bounds = {key: (float(lo[k]), float(hi[k])) for k, key in enumerate(keys)}
        var = pyo.Var(
            keys,
            domain=pyo.Binary if integer else pyo.Reals,
            bounds=lambda _m, *key, b=bounds: b[key if len(key) > 1 else key[0]],
        )
        m.add_component(g.name, var)
        for k, key in enumerate(keys):
            cols[g.start + k] = var[key]
    m._mrta_cols = cols
    nz = np.flatnonzero(model.c)
    m.obj = pyo.Objective(expr=_linear(model.c[nz], [cols[j] for j in nz]), sense=pyo.minimize)
    m.rows = pyo.ConstraintList()
    _add_rows(m, model.A, model.row_lo, model.row_hi)
    return m


#: the shell solvers' own name of the thread count
_SHELL_THREADS = {"cbc": "threads", "gurobi": "Threads", "cplex": "threads"}
#: the shell solvers' own presolve option: (name, value for off, value for on)
_SHELL_PRESOLVE: dict[str, tuple[str, Any, Any]] = {
    "cbc": ("presolve", "off", "on"),
    "gurobi": ("Presolve", 0, -1),
    "cplex": ("preprocessing_presolve", 0, 1),
    "scip": ("presolving/maxrounds", 0, -1),
}
#: the shell solvers' own relative MIP gap option (CPLEX's ``mipgap`` shortcut skips 0)
_SHELL_GAP = {
    "cbc": "ratioGap",
    "glpk": "mipgap",
    "scip": "limits/gap",
    "gurobi": "MIPGap",
    "cplex": "mip_tolerances_mipgap",
}
#: the shell solvers whose Pyomo plugins never pass ``solve(timelimit=)`` on: their own option
_SHELL_TIME_LIMIT = {"gurobi": "TimeLimit"}


class PyomoSession(NativeModelSession):
    """Pyomo models (integer and relaxed) kept in sync; any Pyomo MIP solver.

    ``threads``, ``presolve``, MIP warm starts, ``mip_gap`` and
    ``time_limit`` reach each solver as its Pyomo interface takes them
    (:mod:`mrta_opt.backends.capabilities`); what a solver cannot take is
    refused when the session opens or solves, before a model is built.
    """

    backend = "pyomo"
    default_solver = DEFAULT_SOLVERS["pyomo"]
    solvers = ("appsi_highs", "highs", "cbc", "glpk", "scip", "gurobi", "cplex")

    def _open(self) -> None:
        super()._open()
        import pyomo.environ as pyo

        self._opt = pyo.SolverFactory(self.solver)
        if self._opt is None or not self._opt.available(exception_flag=False):
            raise SolverUnavailableError(
                f"Pyomo solver {self.solver!r} is not available here (appsi_highs/highs need "
                "highspy; cbc/glpk need the coinor-cbc / glpk-utils executables)"
            )

    @property
    def version(self) -> str:
        import pyomo

        try:
            v = ".".join(str(x) for x in self._opt.version())
        except Exception:  # some shell solvers cannot report it
            v = "?"
        return f"{self.solver} {v} via Pyomo {pyomo.version.version}"

    def _build(self, relax: bool) -> Any:
        return build_pyomo(self.model, relax=relax)

    def _append(self, native: Any, rows: RowBlock, first: int) -> None:
        _add_rows(native, *rows)

    def _highs_options(self, options: Any) -> None:
        """Put ``threads`` and ``presolve`` into a HiGHS option mapping of Pyomo's."""
        if self.threads is not None:
            from mrta_opt.backends.highs import sync_scheduler

            options["threads"] = sync_scheduler(self.threads)  # the scheduler is global
        if self.presolve is not None:
            options["presolve"] = "on" if self.presolve else "off"

    def _options(self, request: SolveRequest, start: bool) -> dict[str, Any]:
        """Set the options of ``request`` on the solver; the keywords of its ``solve``."""
        time_limit, mip_gap = request.time_limit, float(request.mip_gap)
        opt = self._opt
        kwargs: dict[str, Any] = {"load_solutions": False}
        if self.solver == "appsi_highs":
            # its legacy solve() resets config.time_limit and config.warmstart from
            # these keywords, so they are passed here rather than set on the config
            kwargs["timelimit"] = time_limit
            kwargs["warmstart"] = start
            opt.config.mip_gap = mip_gap
            self._highs_options(opt.highs_options)
        elif self.solver == "highs":
            opt.config.time_limit = time_limit
            opt.config.rel_gap = mip_gap
            opt.config.warmstart_discrete_vars = start
            if self.threads is not None:
                from mrta_opt.backends.highs import sync_scheduler

                opt.config.threads = sync_scheduler(self.threads)
            if self.presolve is not None:
                opt.config.solver_options["presolve"] = "on" if self.presolve else "off"
        else:  # shell solvers
            if self.solver in _SHELL_TIME_LIMIT:
                key = _SHELL_TIME_LIMIT[self.solver]
                if time_limit is None:
                    opt.options.pop(key, None)  # the options persist between solves
                else:
                    opt.options[key] = float(time_limit)
            elif time_limit is not None:
                kwargs["timelimit"] = max(1, int(np.ceil(time_limit)))
            opt.options[_SHELL_GAP[self.solver]] = mip_gap  # 0 too: Gurobi's and CPLEX's is 1e-4
            if self.threads is not None and self.solver in _SHELL_THREADS:
                opt.options[_SHELL_THREADS[self.solver]] = int(self.threads)
            if self.presolve is not None and self.solver in _SHELL_PRESOLVE:
                key, off, on = _SHELL_PRESOLVE[self.solver]
                opt.options[key] = on if self.presolve else off
            if start:
                kwargs["warmstart"] = True
        return kwargs

    def _solve(self, request: SolveRequest) -> SolveResult:
        import pyomo.environ as pyo
        from pyomo.opt import SolutionStatus, TerminationCondition

        m = self.native(request.relax)
        start = request.warm_start is not None and not request.relax
        if start:
            for var, x in zip(m._mrta_cols, np.asarray(request.warm_start, dtype=np.float64)):
                var.set_value(float(x), skip_validation=True)
        kwargs = self._options(request, start)
        res = self._opt.solve(m, **kwargs)
        tc = res.solver.termination_condition
        if tc == TerminationCondition.optimal:
            status = "optimal"
        elif tc in (TerminationCondition.maxTimeLimit, TerminationCondition.maxIterations):
            status = "time_limit"
        elif tc == TerminationCondition.infeasible:
            status = "infeasible"
        else:
            status = "error"
        values = None
        if (
            (len(res.solution) > 0
            and res.solution(0).status
            in (
                SolutionStatus.optimal,
                SolutionStatus.feasible,
                SolutionStatus.stoppedByLimit,
            ))
            or status == "optimal"
        ):
            try:
                m.solutions.load_from(res)
                values = np.array([pyo.value(v, exception=False) or 0.0 for v in m._mrta_cols])
            except Exception:  # no point to load after a limit
                values = None
        return self.result(request, status, values, res.problem.lower_bound)
