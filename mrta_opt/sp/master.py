"""The route master on HiGHS: columns are (agent, route) pairs.

Rows, in this order:

* ``cover[j]``: ``sum of the columns through task j == 1`` (a column that
  visits ``j`` twice, an ng-route, counts 2);
* ``agent[a]``: ``sum of agent a's columns <= 1``;
* ``cut[S]``: ``sum of (arcs of the column into S) >= ceil(|S| / L_t)``, the
  rounded capacity cuts, and ``sr[T]``: ``sum of floor(|column & T| / 2) <= 1``,
  the subset-row cuts on task triples, both added as they are found.

The LP is one ``highspy.Highs`` object kept for the whole column generation:
columns and rows are added to it and it is re-solved from its last basis.
:func:`solve_route_mip` builds a separate binary model over a chosen set of
columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mrta_opt.backends.highs import model_status, new_highs, use_threads
from mrta_opt.sp.columns import Columns, CutRows, column_matrix
from mrta_opt.sp.cuts import inflow_coefficients, subset_row_coefficients

__all__ = ["LpResult", "MipResult", "RouteMaster", "solve_route_mip"]

Route = tuple[int, ...]


@dataclass(frozen=True)
class LpResult:
    """One LP solve of the master.

    Attributes
    ----------
    status : str
        ``"optimal"``, ``"time_limit"``, ``"infeasible"`` or ``"error"``.
    objective : float
    values : ndarray
        Column values.
    task_duals, agent_duals, cut_duals, sr_duals : ndarray
        Row duals, clipped to their valid signs (agent <= 0, capacity cut
        >= 0, subset-row cut <= 0).
    dual_objective : float
        ``sum(task_duals) + sum(agent_duals) + sum(cut_duals * k) +
        sum(sr_duals)``: with the clipped duals, the value a Lagrangian bound
        starts from.
    """

    status: str
    objective: float
    values: NDArray[np.float64]
    task_duals: NDArray[np.float64]
    agent_duals: NDArray[np.float64]
    cut_duals: NDArray[np.float64]
    sr_duals: NDArray[np.float64]
    dual_objective: float


class RouteMaster:
    """The LP master: add columns and cuts, re-solve warm.

    Parameters
    ----------
    n_agents, n_tasks, length : int
        Sizes and ``L_t``.
    threads : int, optional
        HiGHS threads.
    """

    def __init__(self, n_agents: int, n_tasks: int, length: int, threads: int | None) -> None:
        import highspy

        self.n_agents, self.n_tasks, self.length = n_agents, n_tasks, length
        self.columns = Columns(length)
        self.cuts = CutRows.empty(n_tasks)
        self.n_rows = n_tasks + n_agents
        self.threads = threads
        self.h: Any = new_highs()
        self._inf = highspy.kHighsInf
        lo = np.concatenate([np.ones(n_tasks), np.full(n_agents, -self._inf)])
        hi = np.ones(n_tasks + n_agents)
        self.h.addRows(
            n_tasks + n_agents, lo, hi, 0, np.zeros(n_tasks + n_agents, np.int32),
            np.zeros(0, np.int32), np.zeros(0),
        )  # fmt: skip
        self._in_lp = 0  # columns already passed to HiGHS
        self.lp_solves = 0

    @property
    def n_cuts(self) -> int:
        """Capacity cuts in the model."""
        return int(self.cuts.cap_sets.shape[0])

    @property
    def n_sr(self) -> int:
        """Subset-row cuts in the model."""
        return int(self.cuts.sr_sets.shape[0])

    def add_columns(self, routes: list[tuple[int, Route, float]]) -> int:
        """Add ``(agent, route, cost)`` columns (duplicates skipped); how many were new."""
        before = len(self.columns)
        for a, r, c in routes:
            self.columns.add(a, r, c)
        self._flush()
        return len(self.columns) - before

    def _flush(self) -> None:
        n = len(self.columns)
        if n == self._in_lp:
            return
        sel = np.arange(self._in_lp, n, dtype=np.intp)
        A = column_matrix(self.columns, sel, self.n_tasks, self.n_agents, self.cuts, self.n_rows)
        _, _, cost = self.columns.arrays()
        self.h.addCols(
            sel.size, cost[sel], np.zeros(sel.size), np.full(sel.size, self._inf),
            int(A.nnz), A.indptr.astype(np.int32), A.indices.astype(np.int32), A.data,
        )  # fmt: skip
        self._in_lp = n

    def _add_rows(
        self, member: NDArray[np.bool_], coef: NDArray[np.int64], lo: NDArray[np.float64],
        hi: NDArray[np.float64],
    ) -> NDArray[np.intp]:  # fmt: skip
        rows = sp.csr_matrix(coef.astype(np.float64))
        self.h.addRows(
            member.shape[0], lo, hi, int(rows.nnz), rows.indptr.astype(np.int32),
            rows.indices.astype(np.int32), rows.data,
        )  # fmt: skip
        where = self.n_rows + np.arange(member.shape[0], dtype=np.intp)
        self.n_rows += member.shape[0]
        return where

    def _members(self, sets: list[tuple[int, ...]]) -> NDArray[np.bool_]:
        member = np.zeros((len(sets), self.n_tasks), dtype=bool)
        for k, S in enumerate(sets):
            member[k, list(S)] = True
        return member

    def add_cuts(self, sets: list[tuple[int, ...]]) -> None:
        """Add the rows ``inflow(S) >= ceil(|S| / L_t)`` for each set."""
        if not sets:
            return
        member = self._members(sets)
        rhs = np.array([math.ceil(len(S) / self.length) for S in sets], dtype=np.float64)
        _, tasks, _ = self.columns.arrays()
        coef = inflow_coefficients(member, tasks)
        where = self._add_rows(member, coef, rhs, np.full(len(sets), self._inf))
        c = self.cuts
        c.cap_sets = np.vstack([c.cap_sets, member])
        c.cap_rhs = np.concatenate([c.cap_rhs, rhs])
        c.cap_rows = np.concatenate([c.cap_rows, where])

    def add_subset_rows(self, triples: list[tuple[int, ...]]) -> None:
        """Add the rows ``sum of floor(|route & T| / 2) <= 1`` for each triple ``T``."""
        if not triples:
            return
        member = self._members(triples)
        _, tasks, _ = self.columns.arrays()
        coef = subset_row_coefficients(member, tasks)
        n = len(triples)
        where = self._add_rows(member, coef, np.full(n, -self._inf), np.ones(n))
        c = self.cuts
        c.sr_sets = np.vstack([c.sr_sets, member])
        c.sr_rows = np.concatenate([c.sr_rows, where])

    def solve(self, time_limit: float | None) -> LpResult:
        """Re-solve the LP from its last basis."""

        h = self.h
        use_threads(h, self.threads)
        h.setOptionValue("time_limit", math.inf if time_limit is None else float(time_limit))
        h.run()
        self.lp_solves += 1
        status = model_status(h)
        sol = h.getSolution()
        n_t, n_a = self.n_tasks, self.n_agents
        y = np.asarray(sol.row_dual, dtype=np.float64)
        if status != "optimal" or y.size != self.n_rows:
            empty = np.zeros(0)
            return LpResult(status, math.nan, empty, empty, empty, empty, empty, -math.inf)
        pi = y[:n_t]
        mu = np.minimum(y[n_t : n_t + n_a], 0.0)
        sigma = np.maximum(y[self.cuts.cap_rows], 0.0)
        sr = np.minimum(y[self.cuts.sr_rows], 0.0)
        dual_obj = float(pi.sum() + mu.sum() + sigma @ self.cuts.cap_rhs + sr.sum())
        return LpResult(
            status,
            float(h.getInfo().objective_function_value),
            np.asarray(sol.col_value, dtype=np.float64),
            pi,
            mu,
            sigma,
            sr,
            dual_obj,
        )

    def reduced_costs(self) -> NDArray[np.float64]:
        """HiGHS's reduced costs of the columns at the last solve."""
        return np.asarray(self.h.getSolution().col_dual, dtype=np.float64)


@dataclass(frozen=True)
class MipResult:
    """A binary solve over chosen columns.

    Attributes
    ----------
    status : str
        ``"optimal"``, ``"time_limit"``, ``"infeasible"`` or ``"error"``
        (including a result HiGHS calls optimal whose objective is not that
        of its point).
    chosen : list of int
        Indices (into the columns given) of the columns set to 1, or empty.
    objective : float
        Cost of the chosen columns (``inf`` if none).
    bound : float
        HiGHS's dual bound over these columns (``-inf`` if none).
    nodes : int
    """

    status: str
    chosen: list[int]
    objective: float
    bound: float
    nodes: int


def solve_route_mip(
    columns: Columns,
    sel: NDArray[np.intp],
    n_agents: int,
    n_tasks: int,
    cuts: CutRows,
    *,
    time_limit: float | None,
    mip_gap: float,
    threads: int | None,
    warm: NDArray[np.intp] | None = None,
    presolve: bool | None = None,
) -> MipResult:
    """Solve the binary master over columns ``sel`` (and the cuts) with HiGHS.

    Parameters
    ----------
    columns : Columns
        The column store.
    sel : ndarray of intp
        Columns of the model (elementary ones).
    n_agents, n_tasks : int
        Sizes.
    cuts : CutRows
        Capacity and subset-row cuts, valid for every allocation, kept to
        tighten the relaxation.
    time_limit : float, optional
        Seconds.
    mip_gap : float
        HiGHS ``mip_rel_gap``.
    threads : int, optional
        HiGHS threads.
    warm : ndarray of intp, optional
        Positions in ``sel`` of a feasible allocation's columns. With
        presolve on, HiGHS 1.16 can return the start as "optimal" with the
        objective of its reduced space (seen on a 50 x 120 world): a result
        whose reported objective is not the returned point's comes back as
        ``"error"`` with no bound.
    presolve : bool, optional
        HiGHS presolve (``None``: its default).
    """
    import highspy

    rows = cuts.stacked(n_tasks + n_agents)
    n_cap, n_sr = rows.cap_sets.shape[0], rows.sr_sets.shape[0]
    m = n_tasks + n_agents + n_cap + n_sr
    A = column_matrix(columns, sel, n_tasks, n_agents, rows, m)
    _, _, cost = columns.arrays()
    inf = highspy.kHighsInf
    n = sel.size
    lo = np.concatenate(
        [np.ones(n_tasks), np.full(n_agents, -inf), rows.cap_rhs, np.full(n_sr, -inf)]
    )
    hi = np.concatenate([np.ones(n_tasks + n_agents), np.full(n_cap, inf), np.ones(n_sr)])
    h = new_highs()
    use_threads(h, threads)
    h.passModel(
        n, m, int(A.nnz), 1, 1, 0.0, cost[sel], np.zeros(n), np.ones(n), lo, hi,
        A.indptr.astype(np.int32), A.indices.astype(np.int32), A.data,
        np.ones(n, dtype=np.int32),
    )  # fmt: skip
    h.setOptionValue("time_limit", math.inf if time_limit is None else float(time_limit))
    h.setOptionValue("mip_rel_gap", float(mip_gap))
    if presolve is not None:
        h.setOptionValue("presolve", "on" if presolve else "off")
    if warm is not None and len(warm):
        x = np.zeros(n)
        x[warm] = 1.0
        h.setSolution(n, np.arange(n, dtype=np.int32), x)
    h.run()
    status = model_status(h)
    info = h.getInfo()
    bound = float(info.mip_dual_bound) if math.isfinite(info.mip_dual_bound) else -math.inf
    if status == "infeasible":
        bound = math.inf
    chosen: list[int] = []
    obj = math.inf
    if int(info.primal_solution_status) == 2:
        x = np.asarray(h.getSolution().col_value)
        chosen = [int(k) for k in np.flatnonzero(x > 0.5)]
        obj = float(cost[sel[chosen]].sum())
    reported = float(info.objective_function_value)
    if status == "optimal" and not math.isclose(obj, reported, rel_tol=1e-7, abs_tol=1e-7):
        # the objective HiGHS reports is not that of the point it returns (seen
        # with presolve and a MIP start, HiGHS 1.16): trust neither its bound
        # nor its optimality, only the point
        status, bound = "error", -math.inf
    return MipResult(status, chosen, obj, bound, int(info.mip_node_count))
