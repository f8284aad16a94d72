"""The column store of the route master and its coefficients in every row.

A column is an (agent, route) pair; routes are kept padded to ``L_t`` with
-1. The rows are the cover rows (one per task, the count of visits), the
agent rows, and the capacity and subset-row cuts (:mod:`mrta_opt.sp.cuts`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mrta_opt.sp.cuts import inflow_coefficients, subset_row_coefficients

__all__ = ["Columns", "CutRows", "column_matrix"]

Route = tuple[int, ...]


class Columns:
    """A growing store of (agent, route) columns with their distances.

    Routes are kept padded to ``L_t`` with -1 in :attr:`tasks`.
    """

    def __init__(self, length: int) -> None:
        self.length = max(1, length)
        self._n = 0
        self._agent = np.zeros(64, dtype=np.intp)
        self._tasks = np.full((64, self.length), -1, dtype=np.intp)
        self._cost = np.zeros(64)
        self._routes: list[tuple[int, Route]] = []
        self.index: dict[tuple[int, Route], int] = {}

    def __len__(self) -> int:
        return self._n

    def add(self, agent: int, route: Route, cost: float) -> int:
        """Add a column unless present; its index either way."""
        key = (int(agent), tuple(int(t) for t in route))
        k = self.index.get(key)
        if k is not None:
            return k
        k = self._n
        if k == self._agent.size:  # grow geometrically: amortised O(1) per column
            self._agent = np.concatenate([self._agent, np.zeros(k, dtype=np.intp)])
            self._tasks = np.vstack([self._tasks, np.full((k, self.length), -1, dtype=np.intp)])
            self._cost = np.concatenate([self._cost, np.zeros(k)])
        self._agent[k] = key[0]
        self._tasks[k, : len(route)] = key[1]
        self._cost[k] = cost
        self._routes.append(key)
        self.index[key] = k
        self._n += 1
        return k

    def arrays(self) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64]]:
        """``(agent, tasks (n, L) padded with -1, cost)`` of every column (views)."""
        n = self._n
        return self._agent[:n], self._tasks[:n], self._cost[:n]

    def route(self, k: int) -> tuple[int, Route]:
        """Agent and route of column ``k``."""
        return self._routes[k]

    def elementary(self) -> NDArray[np.bool_]:
        """True for the columns that visit no task twice."""
        _, tasks, _ = self.arrays()
        s = np.sort(tasks, axis=1)
        dup = (s[:, 1:] == s[:, :-1]) & (s[:, 1:] >= 0)
        return ~dup.any(axis=1)


def column_matrix(
    columns: Columns,
    sel: NDArray[np.intp],
    n_tasks: int,
    n_agents: int,
    cuts: CutRows,
    n_rows: int,
) -> sp.csc_matrix:
    """Column-wise coefficients of columns ``sel`` in the cover, agent and cut rows."""
    agent, tasks, _ = columns.arrays()
    T = tasks[sel]
    n = sel.size
    col, pos = np.nonzero(T >= 0)
    rows = [T[col, pos]]
    cols = [col]
    vals = [np.ones(col.size)]
    rows.append(n_tasks + agent[sel])
    cols.append(np.arange(n))
    vals.append(np.ones(n))
    for member, where, coefficients in (
        (cuts.cap_sets, cuts.cap_rows, inflow_coefficients),
        (cuts.sr_sets, cuts.sr_rows, subset_row_coefficients),
    ):
        if member.shape[0]:
            coef = coefficients(member, T)  # (n_cuts, n)
            ci, cj = np.nonzero(coef)
            rows.append(where[ci])
            cols.append(cj)
            vals.append(coef[ci, cj].astype(np.float64))
    A = sp.csc_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n_rows, n)
    )
    A.sum_duplicates()
    return A


@dataclass
class CutRows:
    """The cuts of a master and the rows they hold.

    Attributes
    ----------
    cap_sets : ndarray of bool, shape (n_cap, n_tasks)
        Rounded capacity cuts ``inflow(S) >= cap_rhs``.
    cap_rhs : ndarray
        ``ceil(|S| / L_t)``.
    cap_rows : ndarray of intp
        Their rows.
    sr_sets : ndarray of bool, shape (n_sr, n_tasks)
        Subset-row triples (``<= 1``).
    sr_rows : ndarray of intp
        Their rows.
    """

    cap_sets: NDArray[np.bool_]
    cap_rhs: NDArray[np.float64]
    cap_rows: NDArray[np.intp]
    sr_sets: NDArray[np.bool_]
    sr_rows: NDArray[np.intp]

    @classmethod
    def empty(cls, n_tasks: int) -> CutRows:
        """No cuts."""
        none = np.zeros((0, n_tasks), dtype=bool)
        idx = np.zeros(0, dtype=np.intp)
        return cls(none, np.zeros(0), idx, none.copy(), idx.copy())

    def stacked(self, first_row: int) -> CutRows:
        """The same cuts on consecutive rows from ``first_row`` (capacity, then subset-row)."""
        n_cap = self.cap_sets.shape[0]
        return CutRows(
            self.cap_sets,
            self.cap_rhs,
            first_row + np.arange(n_cap, dtype=np.intp),
            self.sr_sets,
            first_row + n_cap + np.arange(self.sr_sets.shape[0], dtype=np.intp),
        )
