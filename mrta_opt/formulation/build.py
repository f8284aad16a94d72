"""Build the 2-index min-sum ST-SR-TA MILP in sparse matrix form.

Columns ``x[a, j]`` (agent ``a`` starts its route at task ``j``) and
``y[i, j]`` (task ``j`` follows task ``i``); routes are open, closed by an
implicit zero-cost sink. Base rows, shared by every variant:

* ``indeg[j]``:  ``sum_a x[a, j] + sum_i y[i, j] == 1``
* ``outdeg[i]``: ``sum_j y[i, j] <= 1``
* ``agent[a]``:  ``sum_j x[a, j] <= 1``

Variants (``formulation=``):

* ``"dfj"``: plus ``y[i, j] + y[j, i] <= 1``; subtours and over-long
  routes are removed by cuts (:mod:`mrta_opt.formulation.cuts`).
* ``"flow"``: single-commodity flow: ``g[a, j]``/``f[i, j]`` carry the number
  of tasks still to do, ``1 <= g/x <= L``, ``1 <= f/y <= L - 1``.
* ``"mtz"``: Miller-Tucker-Zemlin loads ``1 <= u[j] <= L``,
  ``u[i] - u[j] + L y[i, j] <= L - 1``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from mrta_opt.errors import InvalidOptionError
from mrta_opt.formulation.model import INF, MilpModel, VarGroup
from mrta_opt.problem import Problem

__all__ = ["FORMULATIONS", "build_model"]

FORMULATIONS: tuple[str, ...] = ("dfj", "flow", "mtz", "load")


class _Rows:
    """Accumulates COO triplets row block by row block."""

    def __init__(self) -> None:
        self.r: list[NDArray[np.intp]] = []
        self.c: list[NDArray[np.intp]] = []
        self.v: list[NDArray[np.float64]] = []
        self.lo: list[NDArray[np.float64]] = []
        self.hi: list[NDArray[np.float64]] = []
        self.names: list[tuple[str, int]] = []
        self.n = 0

    def block(
        self,
        name: str,
        n_rows: int,
        rows: NDArray[np.intp],
        cols: NDArray[np.intp],
        vals: NDArray[np.float64] | float,
        lo: float,
        hi: float,
    ) -> None:
        rows = np.asarray(rows, dtype=np.intp)
        self.r.append(rows + self.n)
        self.c.append(np.asarray(cols, dtype=np.intp))
        self.v.append(np.broadcast_to(np.asarray(vals, dtype=np.float64), rows.shape).copy())
        self.lo.append(np.full(n_rows, lo))
        self.hi.append(np.full(n_rows, hi))
        self.names.append((name, n_rows))
        self.n += n_rows

    def matrix(self, n_cols: int) -> tuple[sp.csr_matrix, NDArray[np.float64], NDArray[np.float64]]:
        cat = np.concatenate
        empty_i, empty_f = np.zeros(0, np.intp), np.zeros(0)
        a = sp.csr_matrix(
            (
                cat(self.v) if self.v else empty_f,
                (cat(self.r) if self.r else empty_i, cat(self.c) if self.c else empty_i),
            ),
            shape=(self.n, n_cols),
        )
        a.sum_duplicates()
        return a, cat(self.lo) if self.lo else empty_f, cat(self.hi) if self.hi else empty_f


def build_model(
    problem: Problem,
    formulation: str = "dfj",
    *,
    starts: NDArray[np.bool_] | None = None,
    arcs: NDArray[np.bool_] | None = None,
) -> MilpModel:
    """The MILP of ``problem`` in the chosen variant.

    Parameters
    ----------
    problem : Problem
        The instance.
    formulation : {'dfj', 'flow', 'mtz', 'load'}
        Which variant (see the module docstring).
    starts, arcs : ndarray of bool, optional
        Which ``x[a, j]`` (shape ``(n_agents, n_tasks)``) and ``y[i, j]``
        (shape ``(n_tasks, n_tasks)``) columns to create; default all. Used
        to drop arcs that reduced-cost fixing proved useless.

    Returns
    -------
    MilpModel
        Solver-neutral sparse model.

    Raises
    ------
    InvalidOptionError
        For an unknown formulation, naming the available ones.
    """
    if formulation not in FORMULATIONS:
        raise InvalidOptionError(
            f"unknown formulation {formulation!r}; "
            f"available formulations: {', '.join(FORMULATIONS)}"
        )
    n_a, n_t, L = problem.n_agents, problem.n_tasks, problem.max_route_length
    has_y = L >= 2 and n_t >= 2

    # -- columns x, y -------------------------------------------------------
    start_mask = np.ones((n_a, n_t), dtype=bool) if starts is None else np.asarray(starts, bool)
    start_mask = start_mask & (problem.route_limits > 0)[:, None]  # no route: no start arc
    xa, xj = np.nonzero(start_mask)
    x_col = np.full((n_a, n_t), -1, dtype=np.intp)
    x_col[xa, xj] = np.arange(xa.size)
    if has_y:
        arc_mask = ~np.eye(n_t, dtype=bool)
        if arcs is not None:
            arc_mask &= np.asarray(arcs, dtype=bool)
        yi, yj = np.nonzero(arc_mask)
    else:
        yi = yj = np.zeros(0, dtype=np.intp)
    n_x, n_y = xa.size, yi.size
    y_col = np.full((n_t, n_t), -1, dtype=np.intp)
    y_col[yi, yj] = n_x + np.arange(n_y)
    groups = {
        "x": VarGroup("x", 0, np.column_stack([xa, xj]).astype(np.intp)),
        "y": VarGroup("y", n_x, np.column_stack([yi, yj]).astype(np.intp)),
    }
    cost = [problem.agent_task_dist[xa, xj], problem.task_task_dist[yi, yj]]
    lo = [np.zeros(n_x + n_y)]
    hi = [np.ones(n_x + n_y)]
    integer = [np.ones(n_x + n_y, dtype=bool)]
    x_cols = np.arange(n_x)
    y_cols = n_x + np.arange(n_y)

    rows = _Rows()
    rows.block(
        "indeg", n_t, np.concatenate([xj, yj]), np.concatenate([x_cols, y_cols]), 1.0, 1.0, 1.0
    )
    if has_y:
        rows.block("outdeg", n_t, yi, y_cols, 1.0, -INF, 1.0)
    rows.block("agent", n_a, xa, x_cols, 1.0, -INF, 1.0)
    n_cols = n_x + n_y

    if formulation == "dfj" and has_y:
        upper = (yi < yj) & (y_col[yj, yi] >= 0)
        k = np.arange(int(upper.sum()))
        fwd = y_col[yi[upper], yj[upper]]
        bwd = y_col[yj[upper], yi[upper]]
        rows.block(
            "twocycle", k.size, np.concatenate([k, k]), np.concatenate([fwd, bwd]), 1.0, -INF, 1.0
        )
    elif formulation == "flow":
        g_cols = n_cols + np.arange(n_x)
        f_cols = n_cols + n_x + np.arange(n_y)
        groups["g"] = VarGroup("g", n_cols, groups["x"].keys)
        groups["f"] = VarGroup("f", n_cols + n_x, groups["y"].keys)
        n_cols += n_x + n_y
        cost.append(np.zeros(n_x + n_y))
        lo.append(np.zeros(n_x + n_y))
        # a start arc carries the agent's own route limit (per-agent capacities)
        x_cap = problem.route_limits[xa].astype(np.float64)
        hi.append(np.concatenate([x_cap, np.full(n_y, float(L - 1))]))
        integer.append(np.zeros(n_x + n_y, dtype=bool))
        # conservation: inflow - outflow == 1 at every task
        rows.block(
            "flow",
            n_t,
            np.concatenate([xj, yj, yi]),
            np.concatenate([g_cols, f_cols, f_cols]),
            np.concatenate([np.ones(n_x + n_y), -np.ones(n_y)]),
            1.0,
            1.0,
        )
        for name, flow, arc, cap, n in (
            ("g", g_cols, x_cols, x_cap, n_x),
            ("f", f_cols, y_cols, np.full(n_y, float(L - 1)), n_y),
        ):
            k = np.arange(n)
            both = np.concatenate([k, k])
            cols = np.concatenate([flow, arc])
            rows.block(f"{name}cap", n, both, cols, np.r_[np.ones(n), -cap], -INF, 0.0)
            rows.block(f"{name}min", n, both, cols, np.r_[np.ones(n), -np.ones(n)], 0.0, INF)
    elif formulation == "mtz":
        u_cols = n_cols + np.arange(n_t)
        groups["u"] = VarGroup("u", n_cols, np.arange(n_t, dtype=np.intp)[:, None])
        n_cols += n_t
        cost.append(np.zeros(n_t))
        lo.append(np.ones(n_t))
        hi.append(np.full(n_t, float(L)))
        integer.append(np.zeros(n_t, dtype=bool))
        if has_y:
            k = np.arange(n_y)
            rows.block(
                "mtz",
                n_y,
                np.concatenate([k, k, k]),
                np.concatenate([u_cols[yi], u_cols[yj], y_cols]),
                np.concatenate([np.ones(n_y), -np.ones(n_y), np.full(n_y, float(L))]),
                -INF,
                float(L - 1),
            )

    elif formulation == "load":
        n_cols = _load_indexed(problem, rows, groups, cost, lo, hi, integer, n_cols, x_cols, y_cols)

    A, row_lo, row_hi = rows.matrix(n_cols)
    return MilpModel(
        problem=problem,
        formulation=formulation,
        c=np.concatenate(cost),
        col_lo=np.concatenate(lo),
        col_hi=np.concatenate(hi),
        integer=np.concatenate(integer),
        A=A,
        row_lo=row_lo,
        row_hi=row_hi,
        groups=groups,
        x_col=x_col,
        y_col=y_col,
        n_base_rows=A.shape[0],
        row_blocks=rows.names,
    )


def _load_indexed(
    problem: Problem,
    rows: _Rows,
    groups: dict[str, VarGroup],
    cost: list[NDArray[np.float64]],
    lo: list[NDArray[np.float64]],
    hi: list[NDArray[np.float64]],
    integer: list[NDArray[np.bool_]],
    n_cols: int,
    x_cols: NDArray[np.intp],
    y_cols: NDArray[np.intp],
) -> int:
    """Capacity-indexed arcs: ``xq[a, j, q]``/``yq[i, j, q]``, ``q`` = tasks left from ``j``.

    Loads strictly decrease along a route, so no subtour exists; ``x``/``y``
    are the sums over ``q`` (kept so decoding and cuts are shared).
    """
    n_t, L = problem.n_tasks, problem.max_route_length
    xk, yk = groups["x"].keys, groups["y"].keys
    n_x, n_y = xk.shape[0], yk.shape[0]
    # xq: (x column, q) for q = 1..L ; yq: (y column, q) for q = 1..L-1
    xq_base = np.repeat(np.arange(n_x), L)
    xq_q = np.tile(np.arange(1, L + 1), n_x)
    yq_base = np.repeat(np.arange(n_y), max(L - 1, 0))
    yq_q = np.tile(np.arange(1, L), n_y) if L > 1 else np.zeros(0, np.intp)
    xq_cols = n_cols + np.arange(xq_base.size)
    yq_cols = n_cols + xq_base.size + np.arange(yq_base.size)
    groups["xq"] = VarGroup("xq", n_cols, np.column_stack([xk[xq_base], xq_q]).astype(np.intp))
    groups["yq"] = VarGroup(
        "yq", int(n_cols + xq_base.size), np.column_stack([yk[yq_base], yq_q]).astype(np.intp)
    )
    n_new = xq_base.size + yq_base.size
    cost.append(np.zeros(n_new))
    lo.append(np.zeros(n_new))
    # an agent starts only routes within its own limit (per-agent capacities)
    xq_ok = xq_q <= problem.route_limits[xk[xq_base, 0]]
    hi.append(np.concatenate([xq_ok.astype(np.float64), np.ones(yq_base.size)]))
    integer.append(np.zeros(n_new, dtype=bool))
    # linking: x - sum_q xq == 0, y - sum_q yq == 0
    rows.block(
        "xlink",
        n_x,
        np.concatenate([np.arange(n_x), xq_base]),
        np.concatenate([x_cols, xq_cols]),
        np.concatenate([np.ones(n_x), -np.ones(xq_base.size)]),
        0.0,
        0.0,
    )
    if n_y:
        rows.block(
            "ylink",
            n_y,
            np.concatenate([np.arange(n_y), yq_base]),
            np.concatenate([y_cols, yq_cols]),
            np.concatenate([np.ones(n_y), -np.ones(yq_base.size)]),
            0.0,
            0.0,
        )
    if L >= 2:
        # conservation at (j, q), q = 2..L: in at level q == out at level q - 1
        def row_of(j: NDArray[np.intp], q: NDArray[np.intp]) -> NDArray[np.intp]:
            return j * (L - 1) + (q - 2)

        xin = xq_q >= 2
        yin = yq_q >= 2
        yout = yq_q <= L - 1
        r = np.concatenate(
            [
                row_of(xk[xq_base[xin], 1], xq_q[xin]),
                row_of(yk[yq_base[yin], 1], yq_q[yin]),
                row_of(yk[yq_base[yout], 0], yq_q[yout] + 1),
            ]
        )
        c = np.concatenate([xq_cols[xin], yq_cols[yin], yq_cols[yout]])
        v = np.concatenate([np.ones(xin.sum() + yin.sum()), -np.ones(yout.sum())])
        rows.block("load", n_t * (L - 1), r, c, v, 0.0, 0.0)
    return int(n_cols + n_new)
