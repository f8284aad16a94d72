"""Escaping local optima: ruin-and-recreate on a coordinator's neighbourhood (``improve="search"``).

Once an agent has no improving pair move, cycle or chain, it may look for a
better allocation of the tasks of a *neighbourhood*: its own route and the
routes of :data:`SEARCH_GROUP` neighbours, drawn among the :data:`SEARCH_NEAR`
neighbours nearest to it (the smallest distance between a task or start of
its route and one of theirs). It knows those routes from its neighbours'
updates, so the search needs no message; only a better neighbourhood
allocation is proposed, as a group move that the members confirm
(:mod:`~mrta_opt.consensus.trading.group`).

One search is :data:`SEARCH_ATTEMPTS` ruin-and-recreate steps on a copy:

1. **ruin**: a task of the neighbourhood drawn at random, and the ``k - 1``
   tasks of the neighbourhood nearest to it (``k`` drawn in
   ``2 .. SEARCH_RUIN``), leave their routes;
2. **recreate**: they are put back one at a time, in random order, each where
   it adds least over the neighbourhood's routes with room, the insertion
   costs into each route scaled by a random factor in ``[1, 1 + SEARCH_NOISE)``;
   the routes that changed, of at most :data:`SEARCH_REORDER_MAX` tasks, are
   then re-ordered exactly;
3. **accept** (a local rule, on the neighbourhood's distance only): the
   result replaces the copy when it is shorter than the copy plus a threshold
   that falls linearly from ``SEARCH_THRESHOLD`` times the neighbourhood's
   distance to zero over the attempts (threshold accepting). The shortest
   neighbourhood allocation seen is kept.

The search returns the best allocation found when it is shorter than the
neighbourhood's current one by more than the tolerance: the team's cost
therefore never rises, and what is committed is always the best found. The
draws come from a generator seeded by ``(seed, round, agent)``, so a run is
reproducible for a given seed.
"""

from __future__ import annotations

import numpy as np

from mrta_opt.consensus.trading.chains import GroupMove
from mrta_opt.consensus.trading.reorder import HeldKarpMemo, reorder_route, route_cost
from mrta_opt.problem import Problem

__all__ = [
    "SEARCH_ATTEMPTS",
    "SEARCH_GROUP",
    "SEARCH_NEAR",
    "SEARCH_NOISE",
    "SEARCH_REORDER_MAX",
    "SEARCH_RUIN",
    "SEARCH_THRESHOLD",
    "nearest_neighbours",
    "neighbourhood_search",
]

SEARCH_ATTEMPTS = 60  # ruin-and-recreate steps per search
SEARCH_NEAR = 6  # neighbours considered for a neighbourhood
SEARCH_GROUP = 3  # ... of which this many join the coordinator in one search
SEARCH_RUIN = 12  # at most this many tasks removed
SEARCH_NOISE = 0.3  # insertion costs scaled by a factor in [1, 1 + noise)
SEARCH_THRESHOLD = 0.01  # threshold accepting: start, relative to the neighbourhood's distance
SEARCH_REORDER_MAX = 8  # routes up to this many tasks are re-ordered exactly


def nearest_neighbours(
    problem: Problem, agent: int, view: dict[int, tuple[int, ...]], near: int
) -> list[int]:
    """The ``near`` agents of ``view`` (other than ``agent``) nearest to ``agent``'s route.

    Nearness: the smallest distance between a node (start or task) of
    ``agent``'s route and a node of the other's; ties by index.
    """
    pts_a = np.vstack([problem.agents[agent], problem.tasks[list(view[agent])]])
    dist = []
    for k in sorted(view):
        if k == agent:
            continue
        pts_k = np.vstack([problem.agents[k], problem.tasks[list(view[k])]])
        gap = np.sqrt(((pts_a[:, None, :] - pts_k[None, :, :]) ** 2).sum(-1)).min()
        dist.append((float(gap), k))
    dist.sort()
    return [k for _, k in dist[:near]]


def _insert_all(
    problem: Problem,
    routes: dict[int, list[int]],
    removed: list[int],
    rng: np.random.Generator,
    noise: float,
) -> bool:
    """Put ``removed`` back (in place) where each adds least, noisily; False if no room."""
    dat, dtt, limits = problem.agent_task_dist, problem.task_task_dist, problem.route_limits
    for t in removed:
        best, where = np.inf, None
        for m, r in routes.items():
            if len(r) >= limits[m]:
                continue
            scale = 1.0 + noise * rng.random()
            for pos in range(len(r) + 1):
                before = dat[m, t] if pos == 0 else dtt[r[pos - 1], t]
                if pos < len(r):
                    old = dat[m, r[pos]] if pos == 0 else dtt[r[pos - 1], r[pos]]
                    add = before + dtt[t, r[pos]] - old
                else:
                    add = before
                add *= scale
                if add < best:
                    best, where = add, (m, pos)
        if where is None:
            return False
        routes[where[0]].insert(where[1], t)
    return True


def neighbourhood_search(
    problem: Problem,
    coordinator: int,
    view: dict[int, tuple[int, ...]],
    rng: np.random.Generator,
    tol: float,
    memo: HeldKarpMemo,
    attempts: int = SEARCH_ATTEMPTS,
    near: list[int] | None = None,
) -> GroupMove | None:
    """A better allocation of a neighbourhood of ``coordinator``, by ruin-and-recreate.

    Parameters
    ----------
    problem : Problem
        The world.
    coordinator : int
        The agent searching (its route is in every neighbourhood).
    view : dict
        The routes it knows: its own and its neighbours', by agent.
    rng : numpy.random.Generator
        The search's draws.
    tol : float
        How much shorter the result must be.
    memo : dict
        Held-Karp orders.
    attempts : int
        Ruin-and-recreate steps.
    near : list of int, optional
        The neighbours a neighbourhood is drawn from (default
        :func:`nearest_neighbours`).

    Returns
    -------
    GroupMove or None
        Kind ``"search"``: the routes that changed (and the coordinator's),
        with the decrease of their total distance; ``None`` when nothing
        shorter was found.
    """
    if near is None:
        near = nearest_neighbours(problem, coordinator, view, SEARCH_NEAR)
    if not near:
        return None
    dtt = problem.task_task_dist
    n_pick = min(SEARCH_GROUP, len(near))
    group = [coordinator, *(near[k] for k in sorted(rng.choice(len(near), n_pick, replace=False)))]
    group.sort()
    start = {m: list(view[m]) for m in group}
    base = sum(route_cost(problem, m, r) for m, r in start.items())
    cur, cur_cost = start, base
    best, best_cost = start, base
    tasks = [t for m in group for t in view[m]]
    if len(tasks) < 2:
        return None
    costs: dict[tuple[int, tuple[int, ...]], float] = {}

    def cost_of(m: int, r: list[int]) -> float:
        key = (m, tuple(r))
        c = costs.get(key)
        if c is None:
            c = costs[key] = route_cost(problem, m, r)
        return c

    for a in range(attempts):
        k = int(rng.integers(2, min(SEARCH_RUIN, len(tasks)) + 1))
        seed_task = tasks[int(rng.integers(len(tasks)))]
        order = np.argsort(dtt[seed_task, tasks], kind="stable")
        removed = [tasks[j] for j in order[:k]]
        gone = set(removed)
        trial = {m: [t for t in r if t not in gone] for m, r in cur.items()}
        rng.shuffle(removed)
        if not _insert_all(problem, trial, removed, rng, SEARCH_NOISE):
            continue
        for m, r in trial.items():
            if len(r) <= SEARCH_REORDER_MAX and r != cur[m]:
                trial[m] = reorder_route(problem, m, r, tol, memo)
        cost = sum(cost_of(m, r) for m, r in trial.items())
        threshold = SEARCH_THRESHOLD * base * (1.0 - a / attempts)
        if cost < cur_cost + threshold:
            cur, cur_cost = trial, cost
            if cost < best_cost - tol:
                best, best_cost = trial, cost
    if best_cost >= base - tol:
        return None
    members = tuple(m for m in group if best[m] != start[m] or m == coordinator)
    return GroupMove(
        base - best_cost,
        "search",
        coordinator,
        members,
        tuple(tuple(start[m]) for m in members),
        tuple(tuple(best[m]) for m in members),
    )
