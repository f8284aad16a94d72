"""Every elementary route whose reduced cost lies within a gap.

With duals whose pricing found no negative route, every allocation ``x``
costs at least ``LB + rc(r)`` for each of its routes ``r`` (``LB`` the
Lagrangian bound of those duals). So a route of reduced cost above
``UB - LB`` is in no allocation cheaper than ``UB``, and the binary master
over the routes within the gap has the true optimum.

Only the cheapest order of each (agent, task set) can be in an optimum, and
the agent enters only at the first task, so partial paths with the same
first task and the same task set are merged to the shortest (by distance,
not reduced cost). The enumeration is backward, like the pricing DP, with
the same completion bounds and subset-row penalties (which depend only on
the task set); it lowers the gap itself when the labels or the
routes would pass their budgets, and says so (:attr:`Enumeration.gap`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mrta_opt.sp.arcs import ArcCosts
from mrta_opt.sp.pricing import completion_bounds

__all__ = ["Enumeration", "enumerate_routes"]

_BLOCK = 2_000_000


@dataclass(frozen=True)
class Enumeration:
    """Routes within a reduced-cost gap, least reduced cost first.

    Attributes
    ----------
    agent : ndarray of intp, shape (n,)
    tasks : ndarray of intp, shape (n, L)
        Routes padded with -1.
    reduced_cost, cost : ndarray, shape (n,)
        Reduced cost and distance of each route.
    gap : float
        Every elementary route of reduced cost ``<= gap`` whose order is the
        cheapest for its agent and task set is here.
    complete : bool
        False when a budget lowered ``gap`` below the one asked for.
    labels : int
        Partial paths generated (work done).
    """

    agent: NDArray[np.intp]
    tasks: NDArray[np.intp]
    reduced_cost: NDArray[np.float64]
    cost: NDArray[np.float64]
    gap: float
    complete: bool
    labels: int

    def __len__(self) -> int:
        return int(self.agent.size)


def _merge(
    paths: NDArray[np.intp], value: NDArray[np.float64], cost: NDArray[np.float64]
) -> NDArray[np.intp]:
    """Indices of the shortest path of each (first task, task set)."""
    key = np.sort(paths[:, 1:], axis=1)
    order = np.lexsort((cost, *[key[:, c] for c in range(key.shape[1] - 1, -1, -1)], paths[:, 0]))
    ks = np.column_stack([paths[order, 0], key[order]])
    first = np.ones(order.size, dtype=bool)
    first[1:] = (ks[1:] != ks[:-1]).any(axis=1)
    return order[first]


def _cap(bound: NDArray[np.float64], gap: float, budget: int) -> float:
    """The largest gap ``<= gap`` that keeps at most ``budget`` of ``bound`` (``<=`` it)."""
    if bound.size <= budget:
        return gap
    kth = np.partition(bound, budget)[budget]
    return min(gap, float(np.nextafter(kth, -np.inf)))


def enumerate_routes(
    arcs: ArcCosts,
    start_dist: NDArray[np.float64],
    task_dist: NDArray[np.float64],
    length: int,
    gap: float,
    *,
    max_routes: int,
    max_labels: int | None = None,
    deadline: float | None = None,
) -> Enumeration:
    """Enumerate the elementary routes of reduced cost at most ``gap``.

    Parameters
    ----------
    arcs : ArcCosts
        Reduced arc costs of converged duals.
    start_dist, task_dist : ndarray
        Distances (the routes' true costs).
    length : int
        ``L_t``.
    gap : float
        Reduced-cost threshold (``UB - LB`` plus a tolerance).
    max_routes : int
        Most routes returned; above it the gap is lowered.
    max_labels : int, optional
        Most partial paths of one length (default ``4 * max_routes``).
    deadline : float, optional
        A ``time.perf_counter()`` value: once it passes, the enumeration stops
        with ``gap = -inf`` (its routes then prove nothing).

    Returns
    -------
    Enumeration
    """
    n_a, n_t = start_dist.shape
    max_labels = 4 * max_routes if max_labels is None else max_labels
    H = completion_bounds(arcs, length)
    asked = gap
    paths = np.arange(n_t, dtype=np.intp)[:, None]
    value = np.zeros(n_t)
    cost = np.zeros(n_t)
    no_sr = np.zeros(n_t, dtype=np.uint64)
    sr_bits = arcs.sr_bits if arcs.sr_bits is not None else no_sr
    keep = H[:, length - 1] <= gap
    levels = [(paths[keep], value[keep], cost[keep], sr_bits[keep])]
    n_labels = int(keep.sum())
    for k in range(2, length + 1):
        P, v, c, sr = levels[-1]
        if not P.shape[0]:
            break
        room = H[:, length - k]
        step = max(1, _BLOCK // n_t)
        parts_l, parts_j, parts_v, parts_b = [], [], [], []
        for lo in range(0, P.shape[0], step):
            if deadline is not None and time.perf_counter() > deadline:
                gap = -np.inf
                break
            val = arcs.task[:, P[lo : lo + step, 0]].T + v[lo : lo + step, None]
            bound = val + room[None, :]
            li, j = np.nonzero(bound <= gap)
            fresh = ~(P[li + lo] == j[:, None]).any(axis=1)
            li, j = li[fresh], j[fresh]
            parts_l.append(li + lo)
            parts_j.append(j)
            parts_v.append(val[li, j])
            parts_b.append(bound[li, j])
        if gap == -np.inf or not parts_l:
            break
        li, j = np.concatenate(parts_l), np.concatenate(parts_j)
        nv, nb = np.concatenate(parts_v), np.concatenate(parts_b)
        if not li.size:
            break
        if arcs.sr_bits is not None:
            pen = arcs.penalty(sr[li] & sr_bits[j])
            nv, nb = nv + pen, nb + pen
            ok = nb <= gap
            li, j, nv, nb = li[ok], j[ok], nv[ok], nb[ok]
        NP = np.column_stack([j, P[li]])
        nc = task_dist[j, P[li, 0]] + c[li]
        nsr = sr[li] ^ sr_bits[j]
        idx = _merge(NP, nv, nc)
        gap = _cap(nb[idx], gap, max_labels)
        idx = idx[nb[idx] <= gap]
        n_labels += int(idx.size)
        levels.append((NP[idx], nv[idx], nc[idx], nsr[idx]))
    agents, tasks, rcs, costs = [], [], [], []
    for P, v, c, _ in levels:
        if not P.shape[0]:
            continue
        step = max(1, _BLOCK // n_a)
        for lo in range(0, P.shape[0], step):
            rc = arcs.start[:, P[lo : lo + step, 0]] + v[None, lo : lo + step]
            a, li = np.nonzero(rc <= gap)
            li_all = li + lo
            row = np.full((a.size, length), -1, dtype=np.intp)
            row[:, : P.shape[1]] = P[li_all]
            agents.append(a.astype(np.intp))
            tasks.append(row)
            rcs.append(rc[a, li])
            costs.append(start_dist[a, P[li_all, 0]] + c[li_all])
    if not agents:
        empty = np.zeros(0)
        return Enumeration(
            np.zeros(0, np.intp), np.zeros((0, length), np.intp), empty, empty.copy(),
            gap, gap >= asked, n_labels,
        )  # fmt: skip
    agent = np.concatenate(agents)
    T = np.vstack(tasks)
    rc = np.concatenate(rcs)
    cost = np.concatenate(costs)
    # one route per (agent, task set): the shortest order
    key = np.sort(np.where(T >= 0, T, np.iinfo(np.intp).max), axis=1)
    order = np.lexsort((cost, *[key[:, c] for c in range(length - 1, -1, -1)], agent))
    ks = np.column_stack([agent[order], key[order]])
    first = np.ones(order.size, dtype=bool)
    first[1:] = (ks[1:] != ks[:-1]).any(axis=1)
    sel = order[first]
    gap = _cap(rc[sel], gap, max_routes)
    sel = sel[rc[sel] <= gap]
    sel = sel[np.argsort(rc[sel], kind="stable")]
    return Enumeration(agent[sel], T[sel], rc[sel], cost[sel], gap, gap >= asked, n_labels)
