"""Pricing for the route master: the routes of least reduced cost under the duals.

A route's reduced cost is the sum of its arcs' (:mod:`mrta_opt.sp.arcs`),
and only the first arc depends on the agent, so one backward label DP over
``(first task, length, ng-memory)`` serves every agent: a label is a path
*from* its first task on, and prepending a start closes it into a route for
any agent.

ng-routes (Baldacci, Mingozzi, Roberti 2011): each task remembers its
nearest tasks (:class:`~mrta_opt.sp.arcs.NgMemory`); a path may not revisit
a task while it stays in the memory, so short cycles among near tasks are
excluded and far ones (never cheap) are allowed. The ng-routes are a
superset of the elementary routes, so the least reduced cost over them is a
valid lower bound for the elementary pricing problem.

Subset-row cuts (Jepsen, Petersen, Spoorendonk, Pisinger 2008) on task
triples make a route pay minus the cut's dual when it reaches the second
task of the triple; each label carries one parity bit per cut. Labels with
the same first task, length, memory and parities are merged (the cheaper one
dominates), and a label is dropped when even the cheapest way to put tasks
and a start in front of it (:func:`completion_bounds`, a walk relaxation)
cannot bring it below the threshold.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mrta_opt.sp.arcs import ArcCosts, NgMemory

__all__ = [
    "Level",
    "best_routes",
    "completion_bounds",
    "min_reduced_costs",
    "ng_levels",
    "route_lower_bounds",
    "trace_routes",
]

#: candidate pairs handled per block of the vectorised extension
_BLOCK = 2_000_000


@dataclass(frozen=True)
class Level:
    """Labels of one path length: each is a path from ``task`` on.

    Attributes
    ----------
    task : ndarray of intp
        First task of the path.
    value : ndarray of float
        Reduced cost of the path's arcs (the start arc excluded).
    parent : ndarray of intp
        Index of the rest of the path in the previous level (-1 at length 1).
    mask : ndarray of uint8
        ng-memory over ``neighbours[task]``.
    sr : ndarray of uint64
        Parity, per subset-row cut, of the path's tasks in its triple.
    """

    task: NDArray[np.intp]
    value: NDArray[np.float64]
    parent: NDArray[np.intp]
    mask: NDArray[np.uint8]
    sr: NDArray[np.uint64]

    def __len__(self) -> int:
        return int(self.task.size)


def completion_bounds(arcs: ArcCosts, length: int) -> NDArray[np.float64]:
    """``H[j, r]``: least reduced cost of a walk from some start to ``j`` with at most
    ``r`` tasks before ``j`` (``j``'s own arc in), for ``r = 0 .. length - 1``.

    A walk relaxation: it may repeat tasks, so it bounds every route's
    prefix (subset-row penalties, never negative, are left out).
    """
    h = arcs.start.min(axis=0)
    out = np.empty((h.size, max(length, 1)))
    out[:, 0] = h
    for r in range(1, length):
        h = np.minimum(h, (h[:, None] + arcs.task).min(axis=0))
        out[:, r] = h
    return out


def route_lower_bounds(arcs: ArcCosts, length: int) -> NDArray[np.float64]:
    """A lower bound on each agent's least route reduced cost, by walks (cheap, valid).

    Walks may repeat tasks, so the bound holds for elementary routes and
    ng-routes alike; it serves the Lagrangian bound while pricing is heuristic.
    """
    g = np.zeros(arcs.task.shape[0])
    best = g.copy()
    for _ in range(1, length):
        g = (arcs.task + g[None, :]).min(axis=1)
        best = np.minimum(best, g)
    return (arcs.start + best[None, :]).min(axis=1)


def _extend(
    prev: Level,
    arcs: ArcCosts,
    ng: NgMemory,
    room: NDArray[np.float64],
    threshold: float,
    deadline: float | None = None,
) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float64], NDArray[np.float64], bool]:
    """Every allowed ``(label, j)`` whose completion bound stays below ``threshold``.

    Returns ``(label index, j, value, bound, cut short)``; cut short when
    ``deadline`` (a ``time.perf_counter()`` value) passed first.
    """
    n_t = arcs.task.shape[0]
    out_l, out_j, out_v, out_b = [], [], [], []
    step = max(1, _BLOCK // max(n_t, 1))
    short = False
    for lo in range(0, len(prev), step):
        if deadline is not None and time.perf_counter() > deadline:
            short = True
            break
        sl = slice(lo, lo + step)
        val = arcs.task[:, prev.task[sl]].T + prev.value[sl, None]  # (block, n_t)
        bound = val + room[None, :]
        li, j = np.nonzero(bound < threshold)
        if li.size == 0:
            continue
        li_all = li + lo
        pos = ng.position[prev.task[li_all], j]
        seen = (pos >= 0) & ((prev.mask[li_all] >> np.maximum(pos, 0)) & 1).astype(bool)
        keep = ~seen
        li_k, j_k = li[keep], j[keep]
        v, b = val[li_k, j_k], bound[li_k, j_k]
        if arcs.sr_bits is not None:
            pen = arcs.penalty(prev.sr[li_all[keep]] & arcs.sr_bits[j_k])
            v, b = v + pen, b + pen
            ok = b < threshold
            keep_idx = np.flatnonzero(keep)[ok]
            li_k, j_k, v, b = li[keep_idx], j_k[ok], v[ok], b[ok]
            out_l.append(li_k + lo)
        else:
            out_l.append(li_all[keep])
        out_j.append(j_k)
        out_v.append(v)
        out_b.append(b)
    if not out_l:
        empty_i, empty_f = np.zeros(0, np.intp), np.zeros(0)
        return empty_i, empty_i.copy(), empty_f, empty_f.copy(), short
    return (
        np.concatenate(out_l),
        np.concatenate(out_j),
        np.concatenate(out_v),
        np.concatenate(out_b),
        short,
    )


def ng_levels(
    arcs: ArcCosts,
    ng: NgMemory,
    length: int,
    threshold: float = 0.0,
    max_labels: int | None = None,
    deadline: float | None = None,
) -> tuple[list[Level], bool]:
    """Backward label-setting DP over ng-paths of 1 .. ``length`` tasks.

    Parameters
    ----------
    arcs : ArcCosts
        Reduced arc costs.
    ng : NgMemory
        Neighbourhoods and memory transitions.
    length : int
        ``L_t``, the most tasks on a route.
    threshold : float
        Keep only labels that may still close into a route of reduced cost
        below it (0: the negative ones).
    max_labels : int, optional
        Keep at most this many labels per length (those with the lowest
        completion bound): a heuristic, fast pricing. ``None``: exact.
    deadline : float, optional
        A ``time.perf_counter()`` value: stop extending once it passes.

    Returns
    -------
    levels : list of Level
        ``levels[k]`` holds the paths of ``k + 1`` tasks.
    capped : bool
        True when ``max_labels`` dropped a label or the deadline stopped the
        DP (the result is not exact).
    """
    n_t = arcs.task.shape[0]
    H = completion_bounds(arcs, length)
    tasks = np.arange(n_t, dtype=np.intp)
    keep = H[:, length - 1] < threshold
    levels = [
        Level(
            task=tasks[keep],
            value=np.zeros(int(keep.sum())),
            parent=np.full(int(keep.sum()), -1, dtype=np.intp),
            mask=np.zeros(int(keep.sum()), dtype=np.uint8),
            sr=(
                arcs.sr_bits[keep]
                if arcs.sr_bits is not None
                else np.zeros(int(keep.sum()), dtype=np.uint64)
            ),
        )
    ]
    capped = False
    for k in range(2, length + 1):
        prev = levels[-1]
        if len(prev) == 0:
            break
        li, j, val, bound, short = _extend(prev, arcs, ng, H[:, length - k], threshold, deadline)
        capped = capped or short
        if li.size == 0:
            break
        mask = ng.successor[prev.task[li], j, prev.mask[li]]
        key = j.astype(np.int64) * 256 + mask
        if arcs.sr_bits is not None:
            sr = prev.sr[li] ^ arcs.sr_bits[j]
            order = np.lexsort((val, sr, key))
            first = np.ones(order.size, dtype=bool)
            first[1:] = (key[order][1:] != key[order][:-1]) | (sr[order][1:] != sr[order][:-1])
        else:
            sr = np.zeros(li.size, dtype=np.uint64)
            order = np.lexsort((val, key))
            ks = key[order]
            first = np.ones(order.size, dtype=bool)
            first[1:] = ks[1:] != ks[:-1]
        order = order[first]
        if max_labels is not None and order.size > max_labels:
            part = np.argpartition(bound[order], max_labels - 1)[:max_labels]
            order = order[np.sort(part)]
            capped = True
        levels.append(
            Level(task=j[order], value=val[order], parent=li[order], mask=mask[order], sr=sr[order])
        )
    return levels, capped


def trace_routes(levels: list[Level], k: int, idx: NDArray[np.intp]) -> NDArray[np.intp]:
    """The task sequences of labels ``idx`` of ``levels[k]``, shape ``(len(idx), k + 1)``."""
    out = np.empty((idx.size, k + 1), dtype=np.intp)
    cur = np.asarray(idx, dtype=np.intp)
    for depth in range(k + 1):
        level = levels[k - depth]
        out[:, depth] = level.task[cur]
        cur = level.parent[cur]
    return out


def min_reduced_costs(levels: list[Level], arcs: ArcCosts) -> NDArray[np.float64]:
    """Least reduced cost of a route per agent over the labels kept (``inf`` if none)."""
    best = np.full(arcs.start.shape[0], np.inf)
    for level in levels:
        if len(level):
            best = np.minimum(best, (arcs.start[:, level.task] + level.value[None, :]).min(axis=1))
    return best


def best_routes(
    levels: list[Level],
    arcs: ArcCosts,
    *,
    tol: float,
    max_routes: int,
    per_agent: int = 3,
) -> list[tuple[int, tuple[int, ...], float]]:
    """Routes of reduced cost below ``-tol``: the ``max_routes`` most negative
    (each label for its best agent) and each agent's ``per_agent`` best.

    Returns
    -------
    list of (agent, route, reduced cost)
        Distinct, most negative first.
    """
    n_a = arcs.start.shape[0]
    cand: list[tuple[float, int, int, int]] = []  # (rc, agent, level, label)
    for k, level in enumerate(levels):
        if not len(level):
            continue
        rc = arcs.start[:, level.task] + level.value[None, :]  # (n_a, n)
        best_agent = rc.argmin(axis=0)
        best_rc = rc[best_agent, np.arange(len(level))]
        neg = np.flatnonzero(best_rc < -tol)
        if neg.size > max_routes:
            neg = neg[np.argpartition(best_rc[neg], max_routes - 1)[:max_routes]]
        cand.extend((float(best_rc[i]), int(best_agent[i]), k, int(i)) for i in neg)
        take = min(per_agent, len(level))
        part = np.argpartition(rc, take - 1, axis=1)[:, :take]
        for a in range(n_a):
            for i in part[a]:
                if rc[a, i] < -tol:
                    cand.append((float(rc[a, i]), a, k, int(i)))
    cand.sort()
    chosen: dict[tuple[int, int, int], float] = {}
    agents_seen: dict[int, int] = {}
    for rc_v, a, k, i in cand:
        key = (a, k, i)
        if key in chosen:
            continue
        if len(chosen) >= max_routes and agents_seen.get(a, 0) >= 1:
            continue
        chosen[key] = rc_v
        agents_seen[a] = agents_seen.get(a, 0) + 1
    out = []
    for (a, k, i), rc_v in chosen.items():
        route = trace_routes(levels, k, np.array([i], dtype=np.intp))[0]
        out.append((a, tuple(int(t) for t in route), rc_v))
    out.sort(key=lambda r: r[2])
    return out
