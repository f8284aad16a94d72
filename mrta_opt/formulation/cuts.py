"""Subtour and rounded-capacity cuts: separation and rows.

For a set ``S`` of tasks, every route enters ``S`` at least
``k(S) = ceil(|S| / L_t)`` times, so

``sum_{i, j in S} y[i, j] <= |S| - k(S)``          (inside form), or
``sum_a x[a, S] + sum_{i not in S, j in S} y[i, j] >= k(S)``   (inflow form),

equal under the in-degree rows. ``k = 1`` is the DFJ subtour inequality.
Each cut is written in whichever form has fewer nonzeros.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import breadth_first_order, connected_components, maximum_flow

from mrta_opt.formulation.decode import Decoded, arc_values
from mrta_opt.formulation.model import INF, MilpModel

__all__ = [
    "cut_rows",
    "integer_cut_sets",
    "separate_fractional",
    "set_violation",
]

_FLOW_SCALE = 1_000_000


def _k(size: int, L: int) -> int:
    return math.ceil(size / L)


def set_violation(Y: NDArray[np.float64], S: Sequence[int], L: int) -> float:
    """``y(S) - (|S| - ceil(|S|/L))``: positive when the cut on ``S`` is violated."""
    idx = np.asarray(S, dtype=np.intp)
    inside = float(Y[np.ix_(idx, idx)].sum() - Y[idx, idx].sum())
    return inside - (idx.size - _k(idx.size, L))


def cut_rows(
    model: MilpModel, sets: Iterable[Sequence[int]]
) -> tuple[sp.csr_matrix, NDArray[np.float64], NDArray[np.float64]]:
    """Rows of the rounded-capacity cuts on ``sets`` for ``model``.

    Returns
    -------
    rows : scipy.sparse.csr_matrix, shape (n_sets, n_cols)
    lo, hi : ndarray
        Row bounds.
    """
    n_a, n_t = model.x_col.shape
    L = model.problem.max_route_length
    r_idx: list[NDArray[np.intp]] = []
    c_idx: list[NDArray[np.intp]] = []
    lo: list[float] = []
    hi: list[float] = []
    for k, S in enumerate(sets):
        idx = np.unique(np.asarray(S, dtype=np.intp))
        s, need = idx.size, _k(idx.size, L)
        if s * (s - 1) <= s * (n_a + n_t - s):  # inside form
            cols = model.y_col[np.ix_(idx, idx)].ravel()
            lo.append(-INF)
            hi.append(float(s - need))
        else:  # inflow form
            mask = np.ones(n_t, dtype=bool)
            mask[idx] = False
            outside = np.flatnonzero(mask)
            cols = np.concatenate(
                [model.x_col[:, idx].ravel(), model.y_col[np.ix_(outside, idx)].ravel()]
            )
            lo.append(float(need))
            hi.append(INF)
        cols = cols[cols >= 0]
        r_idx.append(np.full(cols.size, k, dtype=np.intp))
        c_idx.append(cols)
    n = len(lo)
    rows = sp.csr_matrix(
        (
            np.ones(sum(c.size for c in c_idx)),
            (
                np.concatenate(r_idx) if r_idx else np.zeros(0, np.intp),
                np.concatenate(c_idx) if c_idx else np.zeros(0, np.intp),
            ),
        ),
        shape=(n, model.n_cols),
    )
    return rows, np.asarray(lo), np.asarray(hi)


def integer_cut_sets(decoded: Decoded, L: int) -> list[tuple[int, ...]]:
    """Sets to cut off an integer point: each subtour, and each over-long route
    together with every window of ``L + 1`` consecutive tasks on it."""
    sets: list[tuple[int, ...]] = [tuple(c) for c in decoded.cycles]
    for a in decoded.long_routes:
        route = decoded.routes[a]
        sets.append(tuple(route))
        for q in range(len(route) - L):
            sets.append(tuple(route[q : q + L + 1]))
    return sets


def _components(W: NDArray[np.float64], eps: float) -> list[NDArray[np.intp]]:
    graph = sp.csr_matrix(W > eps)
    n, labels = connected_components(graph, directed=False)
    return [np.flatnonzero(labels == c) for c in range(n)]


def _min_cut_sets(
    X: NDArray[np.float64], Y: NDArray[np.float64], tol: float
) -> list[NDArray[np.intp]]:
    """Exact subtour separation: sets ``S`` with inflow < 1 (one max-flow per task)."""
    n_t = Y.shape[0]
    inflow_root = X.sum(axis=0)
    cap = np.zeros((n_t + 1, n_t + 1))
    cap[0, 1:] = inflow_root
    cap[1:, 1:] = Y
    cap = np.round(np.clip(cap, 0.0, None) * _FLOW_SCALE)
    cap[cap < 1] = 0
    capd = cap.astype(np.int64)
    C = sp.csr_matrix(capd.astype(np.int32))
    covered = np.zeros(n_t, dtype=bool)
    found: list[NDArray[np.intp]] = []
    threshold = (1.0 - tol) * _FLOW_SCALE
    for t in range(n_t):
        if covered[t]:
            continue
        res = maximum_flow(C, 0, t + 1)
        if res.flow_value >= threshold:
            continue
        residual = capd - res.flow.toarray()  # reverse arcs get the flow back
        order = breadth_first_order(
            sp.csr_matrix(residual > 0), 0, directed=True, return_predecessors=False
        )
        reach = np.zeros(n_t + 1, dtype=bool)
        reach[order] = True
        S = np.flatnonzero(~reach[1:])
        if S.size:
            covered[S] = True
            found.append(S)
    return found


def _greedy_sets(
    W: NDArray[np.float64], L: int, max_size: int, tol: float
) -> list[NDArray[np.intp]]:
    """Grow a set from every seed, adding the task most tied to it; keep the most violated."""
    n_t = W.shape[0]
    found: list[NDArray[np.intp]] = []
    for seed in range(n_t):
        in_set = np.zeros(n_t, dtype=bool)
        in_set[seed] = True
        order = [seed]
        gain = W[seed].copy()
        gain[seed] = -INF
        inside = 0.0
        best, best_size = tol, 0
        for size in range(2, max_size + 1):
            j = int(np.argmax(gain))
            if gain[j] <= 0:
                break
            inside += gain[j]
            in_set[j] = True
            order.append(j)
            gain += W[j]
            gain[in_set] = -INF
            viol = inside - (size - _k(size, L))
            if viol > best:
                best, best_size = viol, size
        if best_size:
            found.append(np.sort(np.asarray(order[:best_size], dtype=np.intp)))
    return found


def separate_fractional(
    model: MilpModel,
    values: NDArray[np.float64],
    *,
    tol: float = 1e-6,
    max_cuts: int = 300,
    exact_subtours: bool = True,
) -> list[tuple[int, ...]]:
    """Violated subtour / rounded-capacity sets at a (fractional) point.

    Heuristics, strongest first: connected components of the support graph;
    exact subtour separation by max-flow (inflow < 1); when the capacity
    binds, greedy set growth from every task (CVRPSEP-style). Integer points
    are separated exactly (their components are the routes and cycles).

    Returns
    -------
    list of tuple of int
        Distinct violated sets, most violated first, at most ``max_cuts``.
    """
    problem = model.problem
    n_t, L = problem.n_tasks, problem.max_route_length
    if n_t < 2 or L < 2:
        return []
    X, Y = arc_values(model, values)
    W = Y + Y.T
    candidates: list[NDArray[np.intp]] = [c for c in _components(W, 1e-9) if c.size >= 2]
    if exact_subtours:
        candidates += [s for s in _min_cut_sets(X, Y, tol) if s.size >= 2]
    if problem.capacity_binding:
        candidates += _greedy_sets(W, L, min(n_t, 3 * L + 1), tol)
    scored: dict[tuple[int, ...], float] = {}
    for S in candidates:
        key = tuple(int(v) for v in np.sort(S))
        if key in scored:
            continue
        v = set_violation(Y, key, L)
        if v > tol:
            scored[key] = v
    ranked = sorted(scored, key=lambda k: -scored[k])
    return ranked[:max_cuts]
