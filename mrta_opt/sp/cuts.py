"""Rounded capacity cuts for the route master.

Every allocation enters a set ``S`` of tasks at least ``k(S) = ceil(|S| / L_t)``
times (each route holds at most ``L_t`` of its tasks), so

``inflow(S) = sum of the arcs into S from a start or a task outside S >= k(S)``.

A column's coefficient is the number of its arcs entering ``S``. With every
task covered once, ``inflow(S) = |S| - y(S)`` where ``y(S)`` is the flow on
arcs inside ``S``, so the cut is violated when ``y(S) > |S| - k(S)``.
Separation is heuristic (as in CVRPSEP): connected components of the
support graph cut at several flow levels, and greedy growth of a set from
every task, adding the task most linked to it, up to ``6 L_t + 1`` tasks.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

__all__ = [
    "arc_flows",
    "inflow_coefficients",
    "separate_capacity_cuts",
    "separate_subset_rows",
    "subset_row_coefficients",
]


def _visits(member: NDArray[np.bool_], tasks: NDArray[np.intp]) -> NDArray[np.bool_]:
    """``(n_sets, n_routes, L)``: whether each route's stop lies in each set (padding never)."""
    n_sets, n_t = member.shape
    padded = np.zeros((n_sets, n_t + 1), dtype=bool)
    padded[:, :n_t] = member
    return padded[:, np.where(tasks >= 0, tasks, n_t)]


def inflow_coefficients(member: NDArray[np.bool_], tasks: NDArray[np.intp]) -> NDArray[np.int64]:
    """Arcs of each route entering each set.

    Parameters
    ----------
    member : ndarray of bool, shape (n_sets, n_tasks)
        Set membership.
    tasks : ndarray of intp, shape (n_routes, L)
        Routes padded with -1.

    Returns
    -------
    ndarray of int64, shape (n_sets, n_routes)
    """
    inside = _visits(member, tasks)
    coef = inside[:, :, 0].astype(np.int64)
    if tasks.shape[1] > 1:
        coef += (inside[:, :, 1:] & ~inside[:, :, :-1]).sum(axis=2)
    return coef


def subset_row_coefficients(
    member: NDArray[np.bool_], tasks: NDArray[np.intp]
) -> NDArray[np.int64]:
    """``floor(visits of T / 2)`` of each route for each triple ``T``.

    Parameters
    ----------
    member : ndarray of bool, shape (n_sets, n_tasks)
        The triples.
    tasks : ndarray of intp, shape (n_routes, L)
        Routes padded with -1.

    Returns
    -------
    ndarray of int64, shape (n_sets, n_routes)
    """
    return _visits(member, tasks).sum(axis=2, dtype=np.int64) // 2


def separate_subset_rows(
    tasks: NDArray[np.intp],
    values: NDArray[np.float64],
    n_tasks: int,
    *,
    tol: float = 1e-3,
    max_cuts: int = 16,
    known: set[tuple[int, ...]] | None = None,
) -> list[tuple[int, ...]]:
    """Task triples ``T`` whose subset-row cut ``sum floor(|r & T| / 2) x_r <= 1``
    the LP point violates, most violated first.

    Every triple is scanned: for elementary routes, ``[|r & T| >= 2] =
    [ij] + [ik] + [jk] - 2 [ijk]``, so the left-hand sides come from the
    pair and triple co-occurrence of the fractional routes.

    Parameters
    ----------
    tasks : ndarray of intp, shape (n_routes, L)
        The columns' routes, padded with -1.
    values : ndarray
        Their LP values.
    n_tasks : int
        Tasks in the problem.
    tol : float
        Least violation reported.
    max_cuts : int
        At most this many triples.
    known : set of tuple, optional
        Triples already in the model (skipped).

    Returns
    -------
    list of tuple of int
    """
    use = (values > 1e-9) & (values < 1.0 - 1e-9)
    if use.sum() < 2 or n_tasks < 3:
        return []
    T, w = tasks[use], values[use]
    M = np.zeros((T.shape[0], n_tasks + 1))
    np.add.at(
        M, (np.repeat(np.arange(T.shape[0]), T.shape[1]), np.where(T >= 0, T, n_tasks).ravel()), 1.0
    )
    M = np.minimum(M[:, :n_tasks], 1.0)
    active = np.flatnonzero(M.sum(axis=0) > 0)
    if active.size < 3:
        return []
    M = M[:, active]
    pair = (M.T * w) @ M
    found: list[tuple[float, tuple[int, ...]]] = []
    known = known or set()
    n = active.size
    for a in range(n - 2):
        triple = (M[:, a + 1 :].T * (w * M[:, a])) @ M[:, a + 1 :]  # [ijk] for i = a
        lhs = pair[a, a + 1 :, None] + pair[a, None, a + 1 :] + pair[a + 1 :, a + 1 :] - 2 * triple
        jj, kk = np.nonzero(np.triu(lhs, 1) > 1.0 + tol)
        for j, k in zip(jj, kk):
            key = (int(active[a]), int(active[a + 1 + j]), int(active[a + 1 + k]))
            if key not in known:
                found.append((float(lhs[j, k]) - 1.0, key))
    found.sort(key=lambda f: -f[0])
    out: list[tuple[int, ...]] = []
    used = np.zeros(n_tasks, dtype=np.int64)
    for _, key in found:
        if len(out) >= max_cuts:
            break
        if used[list(key)].max() >= 2:
            continue  # spread the cuts over the tasks
        used[list(key)] += 1
        out.append(key)
    return out


def arc_flows(
    tasks: NDArray[np.intp], values: NDArray[np.float64], n_tasks: int
) -> NDArray[np.float64]:
    """``Y[i, j]``: the LP flow on arc ``i -> j`` of the columns' routes."""
    Y = np.zeros((n_tasks, n_tasks))
    use = values > 1e-12
    T, v = tasks[use], values[use]
    if T.shape[1] < 2 or not T.size:
        return Y
    src, dst = T[:, :-1], T[:, 1:]
    ok = dst >= 0
    np.add.at(Y, (src[ok], dst[ok]), np.broadcast_to(v[:, None], src.shape)[ok])
    return Y


#: the support graph is cut at these arc flows; each level's components are candidates
_SUPPORT_LEVELS = (1e-9, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)


def _need(size: int, length: int) -> int:
    return math.ceil(size / length)


def _violation(Y: NDArray[np.float64], S: NDArray[np.intp], length: int) -> float:
    inside = float(Y[np.ix_(S, S)].sum())
    return inside - (S.size - _need(S.size, length))


def _grown_sets(
    W: NDArray[np.float64], length: int, max_size: int, tol: float
) -> tuple[list[NDArray[np.intp]], list[float]]:
    """From every seed at once, add the task most linked to the set; the most
    violated prefix of each, with its violation."""
    n_t = W.shape[0]
    seeds = np.arange(n_t)
    in_set = np.zeros((n_t, n_t), dtype=bool)
    in_set[seeds, seeds] = True
    gain = W.copy()
    gain[in_set] = -np.inf
    inside = np.zeros(n_t)
    order = [seeds.copy()]
    best = np.full(n_t, tol)
    best_size = np.zeros(n_t, dtype=np.intp)
    for size in range(2, max_size + 1):
        j = gain.argmax(axis=1)
        g = gain[seeds, j]
        alive = g > 0
        if not alive.any():
            break
        inside = inside + np.where(alive, g, 0.0)
        in_set[seeds[alive], j[alive]] = True
        order.append(np.where(alive, j, -1))
        gain = gain + W[j]
        gain[in_set] = -np.inf
        gain[~alive] = -np.inf
        viol = np.where(alive, inside - (size - _need(size, length)), -np.inf)
        better = viol > best
        best[better] = viol[better]
        best_size[better] = size
    picks = np.stack(order, axis=1)
    keep = np.flatnonzero(best_size)
    return [np.sort(picks[s, : best_size[s]]) for s in keep], [float(best[s]) for s in keep]


def separate_capacity_cuts(
    Y: NDArray[np.float64],
    length: int,
    *,
    tol: float = 1e-6,
    max_cuts: int = 100,
    known: set[tuple[int, ...]] | None = None,
) -> list[tuple[int, ...]]:
    """Sets whose rounded capacity cut the flow ``Y`` violates, most violated first.

    Parameters
    ----------
    Y : ndarray, shape (n_tasks, n_tasks)
        Flow on the task-to-task arcs (:func:`arc_flows`).
    length : int
        ``L_t``.
    tol : float
        Least violation reported.
    max_cuts : int
        At most this many sets.
    known : set of tuple, optional
        Sets already in the model (skipped).

    Returns
    -------
    list of tuple of int
    """
    n_t = Y.shape[0]
    if length >= n_t or n_t < 2:
        return []  # one route may hold every task: k(S) = 1 always holds
    W = Y + Y.T
    candidates: list[NDArray[np.intp]] = []
    for level in _SUPPORT_LEVELS:
        n_comp, labels = connected_components(sp.csr_matrix(W > level), directed=False)
        for c in range(n_comp):
            S = np.flatnonzero(labels == c)
            if S.size > length:
                candidates.append(S)
    scored: dict[tuple[int, ...], float] = {}
    known = known or set()
    for S in candidates:
        key = tuple(int(v) for v in S)
        if key in scored or key in known:
            continue
        v = _violation(Y, np.asarray(key, dtype=np.intp), length)
        if v > tol:
            scored[key] = v
    for S, v in zip(*_grown_sets(W, length, min(n_t, 6 * length + 1), tol)):
        key = tuple(int(t) for t in S)
        if len(key) > length and key not in known:
            scored[key] = v
    ranked = sorted(scored, key=lambda k: -scored[k])
    return ranked[:max_cuts]
