"""Route re-ordering, local to one agent and without messages (``improve="route"``).

Exact by a Held-Karp dynamic program up to :data:`HELD_KARP_MAX` tasks (every
order at once up to 6), by 2-opt and or-opt moves (segments of 1-3 tasks,
either way round) to a local optimum on longer routes. The input order is
kept unless the new one is shorter, so re-ordering never lengthens a route.
"""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
from numpy.typing import NDArray

from mrta_opt.problem import Problem

__all__ = ["HELD_KARP_MAX", "HeldKarpMemo", "Route", "held_karp", "reorder_route", "route_cost"]

HELD_KARP_MAX = 10
_ENUMERATE_MAX = 6  # up to this many tasks every order at once is cheaper than the DP

Route = list[int]
HeldKarpMemo = dict[tuple[int, frozenset[int]], tuple[int, ...]]
"""Held-Karp orders by ``(agent, set of tasks)`` (see :func:`reorder_route`)."""


@cache
def _masks_by_size(n: int) -> tuple[NDArray[np.int64], ...]:
    masks = np.arange(1 << n, dtype=np.int64)
    pop = np.array([bin(m).count("1") for m in range(1 << n)])
    return tuple(masks[pop == s] for s in range(n + 1))


@cache
def _permutations(n: int) -> NDArray[np.intp]:
    return np.array(list(itertools.permutations(range(n))), dtype=np.intp)


def held_karp(d0: NDArray[np.float64], d: NDArray[np.float64]) -> tuple[float, list[int]]:
    """Shortest open path from a start through every task, exactly.

    Up to 6 tasks every order is tried at once (cheaper), beyond by a
    dynamic program over subsets (Held-Karp).

    Parameters
    ----------
    d0 : ndarray, shape (n,)
        Distance from the start to each task.
    d : ndarray, shape (n, n)
        Task-to-task distances.

    Returns
    -------
    (cost, order)
        The length and the visiting order (indices into ``d0``).
    """
    n = len(d0)
    if n == 0:
        return 0.0, []
    if n == 1:
        return float(d0[0]), [0]
    if n <= _ENUMERATE_MAX:
        perms = _permutations(n)
        cost = d0[perms[:, 0]]
        for j in range(1, n):
            cost = cost + d[perms[:, j - 1], perms[:, j]]
        best = int(np.argmin(cost))
        return float(cost[best]), [int(t) for t in perms[best]]
    idx = np.arange(n)
    bit = (1 << idx).astype(np.int64)
    dp = np.full((1 << n, n), np.inf)
    par = np.full((1 << n, n), -1, dtype=np.intp)
    dp[bit, idx] = d0
    layers = _masks_by_size(n)
    for s in range(2, n + 1):
        masks = layers[s]
        has = (masks[:, None] & bit) != 0  # (c, n): j in mask
        prev = masks[:, None] ^ bit  # mask without j (for j in mask)
        cand = dp[prev] + d.T[None]  # cand[c, j, k] = dp[mask - j, k] + d[k, j]
        k = cand.argmin(axis=2)
        val = cand.min(axis=2)  # the value at k (cheaper than gathering it)
        dp[masks] = np.where(has, val, np.inf)
        par[masks] = k
    full = (1 << n) - 1
    last = int(np.argmin(dp[full]))
    cost = float(dp[full, last])
    order, mask = [], full
    while last >= 0:
        order.append(last)
        nxt = int(par[mask, last]) if mask != int(bit[last]) else -1
        mask ^= int(bit[last])
        last = nxt
    return cost, order[::-1]


def route_cost(problem: Problem, agent: int, route: Route | tuple[int, ...]) -> float:
    """Distance of ``agent``'s open route (0 for an empty one)."""
    return problem.route_cost(agent, route) if route else 0.0


def _local_search_order(problem: Problem, agent: int, route: Route, tol: float) -> Route:
    """2-opt and or-opt (segments of 1-3, either direction) to a local optimum."""
    dat, dtt = problem.agent_task_dist[agent], problem.task_task_dist
    p = list(route)
    n = len(p)

    def prev_d(i: int, t: int) -> float:  # distance from the node before position i to t
        return float(dat[t] if i == 0 else dtt[p[i - 1], t])

    improved = True
    while improved:
        improved = False
        for i in range(n - 1):  # 2-opt: reverse p[i..k]
            for k in range(i + 1, n):
                nxt = 0.0 if k + 1 == n else float(dtt[p[k], p[k + 1]])
                new_nxt = 0.0 if k + 1 == n else float(dtt[p[i], p[k + 1]])
                delta = prev_d(i, p[k]) + new_nxt - prev_d(i, p[i]) - nxt
                if delta < -tol:
                    p[i : k + 1] = p[i : k + 1][::-1]
                    improved = True
        for seg in (1, 2, 3):  # or-opt: move p[i:i+seg] elsewhere, either way round
            i = 0
            while i + seg <= n:
                f, last = p[i], p[i + seg - 1]
                before = dat[f] if i == 0 else dtt[p[i - 1], f]
                if i + seg < n:
                    after = p[i + seg]
                    bridge = dat[after] if i == 0 else dtt[p[i - 1], after]
                    save = before + dtt[last, after] - bridge
                else:
                    save = before
                rest = np.array(p[:i] + p[i + seg :], dtype=np.intp)
                old = np.zeros(rest.size + 1)
                if rest.size:
                    old[0] = dat[rest[0]]
                    old[1:-1] = dtt[rest[:-1], rest[1:]]
                best, move = save - tol, None
                for a, b in ((f, last), (last, f)):
                    into = np.empty(rest.size + 1)
                    into[0] = dat[a]
                    into[1:] = dtt[rest, a]
                    out = np.zeros(rest.size + 1)
                    out[:-1] = dtt[b, rest]
                    ins = into + out - old
                    if a == f:
                        ins[i] = np.inf  # the segment's own place
                    q = int(np.argmin(ins))
                    if ins[q] < best:
                        best, move = float(ins[q]), (q, a == f)
                if move is not None:
                    q, forward = move
                    piece = p[i : i + seg] if forward else p[i : i + seg][::-1]
                    rest_l = p[:i] + p[i + seg :]
                    p = rest_l[:q] + piece + rest_l[q:]
                    improved = True
                i += 1
    return p


def reorder_route(
    problem: Problem,
    agent: int,
    route: Route,
    tol: float = 0.0,
    memo: HeldKarpMemo | None = None,
) -> Route:
    """``route`` re-ordered: exact up to :data:`HELD_KARP_MAX` tasks, 2-opt/or-opt beyond.

    The new order is taken only when it is shorter by more than ``tol``, so
    re-ordering never lengthens a route.

    Parameters
    ----------
    problem : Problem
        The world.
    agent : int
        Whose route it is (its start is the path's origin).
    route : list of int
        The tasks, in their current order.
    tol : float
        How much shorter the new order must be.
    memo : dict, optional
        Keeps the Held-Karp orders by ``(agent, set of tasks)``; it changes
        no result.

    Returns
    -------
    list of int
        The same tasks, re-ordered (or in the input order).
    """
    n = len(route)
    if n <= 1:
        return list(route)
    old = route_cost(problem, agent, route)
    if n <= HELD_KARP_MAX:
        key = (agent, frozenset(route))
        new_t = memo.get(key) if memo is not None else None
        if new_t is None:
            srt = sorted(route)  # the order found does not depend on the input order
            idx = np.asarray(srt, dtype=np.intp)
            d0 = problem.agent_task_dist[agent, idx]
            d = problem.task_task_dist[np.ix_(idx, idx)]
            _, order = held_karp(d0, d)
            new_t = tuple(int(srt[j]) for j in order)
            if memo is not None:
                memo[key] = new_t
        new = list(new_t)
    else:
        new = _local_search_order(problem, agent, route, tol)
    return new if route_cost(problem, agent, new) < old - tol else list(route)
