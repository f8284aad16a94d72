"""SCIP through PySCIPOpt: a branch-and-cut with lazy subtour / rounded-capacity cuts.

The solver-neutral model is loaded as it stands (base rows and the cuts so
far). For MILP solves a constraint handler (:class:`RoundedCapacityHandler`)
enforces what the 2-index rows leave out, inside SCIP's search:

* ``conscheck`` rejects every candidate solution with a subtour or a route
  longer than ``L_t`` (so SCIP never accepts an infeasible allocation);
* ``consenfolp`` / ``consenfops`` add the violated subtour / rounded-capacity
  inequalities of an integral LP (or pseudo) solution as constraints
  (lazy constraints), and SCIP re-solves the node;
* ``conssepalp`` separates them on fractional LP points with the shared
  separation of :func:`mrta_opt.formulation.separate_fractional` (all of it at
  the root, the cheap heuristics deeper in the tree), so the bound rises
  inside the tree instead of in solve / add rows / re-solve rounds;
* ``conslock`` locks the ``x``/``y`` columns both ways (the cuts bound them
  from both sides), so SCIP's dual reductions stay valid.

One MILP solve therefore returns a valid allocation (status ``optimal``) or,
at the time limit, the best one with SCIP's dual bound.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mrta_opt.backends.base import RowBlock, Session, SolveRequest, SolveResult, row_senses
from mrta_opt.backends.capabilities import DEFAULT_SOLVERS
from mrta_opt.errors import InvalidSolutionError
from mrta_opt.formulation.cuts import cut_rows, integer_cut_sets, separate_fractional
from mrta_opt.formulation.decode import decode
from mrta_opt.formulation.model import MilpModel

__all__ = ["SCIP_MAX_TIME_LIMIT", "RoundedCapacityHandler", "ScipSession", "build_scip"]

#: the largest ``limits/time`` SCIP accepts (its infinity, 1e20 s); a longer
#: ``time_limit`` is no limit at all, so it is passed as this
SCIP_MAX_TIME_LIMIT = 1e20

_STATUS = {
    "optimal": "optimal",
    "gaplimit": "optimal",  # mip_gap reached, as HiGHS reports it
    "timelimit": "time_limit",
    "userinterrupt": "time_limit",
    "nodelimit": "time_limit",
    "infeasible": "infeasible",
}


def _add_rows(scip: Any, cols: list[Any], rows: RowBlock, prefix: str, **flags: Any) -> None:
    """Add ``lo <= A x <= hi`` as SCIP linear constraints on ``cols``."""
    from pyscipopt import quicksum

    A, lo, hi = sp.csr_matrix(rows[0]), np.asarray(rows[1]), np.asarray(rows[2])
    eq, upper, lower = row_senses(lo, hi)
    for r in range(A.shape[0]):
        a, b = A.indptr[r], A.indptr[r + 1]
        expr = quicksum(float(v) * cols[j] for j, v in zip(A.indices[a:b], A.data[a:b]))
        name = f"{prefix}{r}"
        if eq[r]:
            scip.addCons(expr == float(lo[r]), name=name, **flags)
            continue
        if upper[r] and lower[r]:
            scip.addCons(float(lo[r]) <= (expr <= float(hi[r])), name=name, **flags)
        elif upper[r]:
            scip.addCons(expr <= float(hi[r]), name=name, **flags)
        elif lower[r]:
            scip.addCons(expr >= float(lo[r]), name=name, **flags)


def build_scip(model: MilpModel, relax: bool = False) -> tuple[Any, list[Any]]:
    """A silent ``pyscipopt.Model`` of ``model`` and its variables, one per column."""
    from pyscipopt import Model

    scip = Model(f"mrta-{model.formulation}")
    scip.hideOutput()
    cols = []
    for k in range(model.n_cols):
        lo, hi = model.col_lo[k], model.col_hi[k]
        if model.integer[k] and not relax:
            vtype = "B" if lo >= 0 and hi <= 1 else "I"
        else:
            vtype = "C"
        cols.append(
            scip.addVar(
                name=f"c{k}",
                vtype=vtype,
                lb=float(lo) if np.isfinite(lo) else None,
                ub=float(hi) if np.isfinite(hi) else None,
                obj=float(model.c[k]),
            )
        )
    _add_rows(scip, cols, (model.A, model.row_lo, model.row_hi), "r")
    return scip, cols


def _handler_class() -> type:
    """:class:`RoundedCapacityHandler`, defined once pyscipopt is importable."""
    global RoundedCapacityHandler
    if RoundedCapacityHandler is not None:
        return RoundedCapacityHandler
    from pyscipopt import SCIP_RESULT, Conshdlr

    class _Handler(Conshdlr):  # type: ignore[misc]
        """Lazy subtour / rounded-capacity constraints on the ``x``/``y`` columns.

        Parameters
        ----------
        model : MilpModel
            The solver-neutral model (its ``x_col``/``y_col`` maps and problem).
        cols : list of pyscipopt.Variable
            SCIP variables, one per model column.
        deep_exact : bool
            Run the max-flow subtour separation below the root too.
        """

        def __init__(self, model: MilpModel, cols: list[Any], deep_exact: bool = False):
            self.milp = model
            self.cols = cols
            arcs = np.r_[model.x_col.ravel(), model.y_col.ravel()]
            self.arc_cols = np.sort(arcs[arcs >= 0])
            self.L = model.problem.max_route_length
            self.deep_exact = deep_exact
            self.lazy_cuts = 0
            self.sepa_cuts = 0

        def _values(self, solution: Any = None) -> NDArray[np.float64]:
            v = np.zeros(self.milp.n_cols)
            get = self.model.getSolVal
            for k in self.arc_cols:
                v[k] = get(solution, self.cols[k])
            return v

        def _integer_sets(self, values: NDArray[np.float64]) -> list[tuple[int, ...]] | None:
            """Violated sets of an integral point (``None`` if it does not decode)."""
            try:
                return integer_cut_sets(decode(self.milp, values), self.L)
            except InvalidSolutionError:
                return None

        def _add(self, sets: list[tuple[int, ...]], name: str) -> None:
            _add_rows(self.model, self.cols, cut_rows(self.milp, sets), name, removable=False)

        def _enforce(self) -> dict[str, Any]:
            values = self._values()
            sets = self._integer_sets(values)
            if sets is None:  # not a clean integral point: separate as fractional
                sets = separate_fractional(self.milp, values)
                if not sets:
                    return {"result": SCIP_RESULT.FEASIBLE}
            if not sets:
                return {"result": SCIP_RESULT.FEASIBLE}
            self._add(sets, f"lazy{self.lazy_cuts}_")
            self.lazy_cuts += len(sets)
            return {"result": SCIP_RESULT.CONSADDED}

        def conscheck(
            self, constraints, solution, checkintegrality, checklprows, printreason, completely
        ):
            sets = self._integer_sets(self._values(solution))
            ok = sets is not None and not sets
            return {"result": SCIP_RESULT.FEASIBLE if ok else SCIP_RESULT.INFEASIBLE}

        def consenfolp(self, constraints, nusefulconss, solinfeasible):
            return self._enforce()

        def consenfops(self, constraints, nusefulconss, solinfeasible, objinfeasible):
            return self._enforce()

        def conssepalp(self, constraints, nusefulconss):
            root = self.model.getDepth() == 0
            sets = separate_fractional(
                self.milp, self._values(), exact_subtours=root or self.deep_exact,
                max_cuts=100 if root else 20,
            )
            if not sets:
                return {"result": SCIP_RESULT.DIDNOTFIND}
            self._add(sets, f"sepa{self.sepa_cuts}_")
            self.sepa_cuts += len(sets)
            return {"result": SCIP_RESULT.CONSADDED}

        def conslock(self, constraint, locktype, nlockspos, nlocksneg):
            for k in self.arc_cols:
                self.model.addVarLocksType(
                    self.cols[k], locktype, nlockspos + nlocksneg, nlockspos + nlocksneg
                )

    _Handler.__name__ = _Handler.__qualname__ = "RoundedCapacityHandler"
    RoundedCapacityHandler = _Handler
    return _Handler


#: the handler class (a ``pyscipopt.Conshdlr``), set on first use
RoundedCapacityHandler: Any = None


class ScipSession(Session):
    """SCIP solves of one model; MILP solves are a branch-and-cut with lazy cuts.

    SCIP's tree search runs in one thread: ``threads=1`` holds, a larger
    count is refused when the session opens
    (:mod:`mrta_opt.backends.capabilities`). ``presolve`` sets
    ``presolving/maxrounds`` (0: off, -1: SCIP's unlimited rounds). The SCIP
    model is rebuilt for every solve from the rows so far (SCIP takes no
    rows once solving has started).
    """

    backend = "scip"
    default_solver = DEFAULT_SOLVERS["scip"]
    solvers = ("scip",)

    def _open(self) -> None:
        #: SCIP parameters set before every solve, e.g. ``{"presolving/maxrounds": 0}``
        self.options: dict[str, Any] = {}
        if self.presolve is not None:
            self.options["presolving/maxrounds"] = -1 if self.presolve else 0
        #: lazy and separated cuts of the last MILP solve
        self.last_cuts: dict[str, int] = {}

    @property
    def version(self) -> str:
        from pyscipopt import Model

        m = Model()
        return f"SCIP {m.version()} via PySCIPOpt"

    def _solve(self, request: SolveRequest) -> SolveResult:
        scip, cols = build_scip(self.model, relax=request.relax)
        has_arcs = (self.model.y_col >= 0).any()
        handler = None
        if not request.relax and has_arcs:
            handler = _handler_class()(self.model, cols)
            scip.includeConshdlr(
                handler,
                "rounded_capacity",
                "lazy subtour and rounded-capacity cuts",
                sepapriority=100,
                enfopriority=-100,
                chckpriority=-100,
                sepafreq=1,
                propfreq=-1,
                eagerfreq=-1,
                maxprerounds=0,
                needscons=False,
            )
        if request.time_limit is not None:
            scip.setParam("limits/time", min(float(request.time_limit), SCIP_MAX_TIME_LIMIT))
        if not request.relax:
            scip.setParam("limits/gap", float(request.mip_gap))
        for key, value in self.options.items():
            scip.setParam(key, value)
        if request.warm_start is not None and not request.relax:
            sol = scip.createSol()
            for var, val in zip(cols, np.asarray(request.warm_start, dtype=np.float64)):
                if val != 0.0:
                    scip.setSolVal(sol, var, float(val))
            scip.addSol(sol, free=True)
        scip.optimize()
        status = _STATUS.get(scip.getStatus(), "error")
        values = None
        if scip.getNSols() > 0:
            best = scip.getBestSol()
            values = np.array([scip.getSolVal(best, v) for v in cols])
        nodes = None if request.relax else int(scip.getNNodes())
        bound = None if request.relax else scip.getDualbound()
        if handler is not None:
            self.last_cuts = {"lazy": handler.lazy_cuts, "separated": handler.sepa_cuts}
        return self.result(request, status, values, bound, nodes)
