"""Local search on routes: the incumbent heuristic of the exact layer.

Four move types until none improves: relocate (remove a task, reinsert it
where it adds least, in any route with room), swap (two tasks of different
routes exchange places), 2-opt* (two routes exchange tails) and 2-opt
(reverse a segment of one open route).
The MILP cut loop uses it to turn the greedy start and every repaired
integer point into a strong incumbent, which prunes the solver's search.
"""

from __future__ import annotations

import time

import numpy as np

from mrta_opt.problem import Problem, require_problem
from mrta_opt.registry import check_int
from mrta_opt.routing import unchecked_insertion_costs
from mrta_opt.solution import check_routes, normalize_routes

__all__ = ["MAX_PASSES", "improve_routes", "improve_until"]

#: the improvement passes :func:`improve_routes` makes at most by default
MAX_PASSES = 50

#: a local-search pass costs about this many insertion-cost evaluations per task:
#: its relocate step makes one per task, swap, 2-opt* and 2-opt about half as many
#: again (measured on 5 x 50 to 5 x 400 worlds); the first pass is predicted so
_PASS_EVALUATIONS_PER_TASK = 1.5

Routes = tuple[tuple[int, ...], ...]
_EPS = 1e-9


def _relocate(problem: Problem, paths: list[list[int]]) -> bool:
    improved = False
    lim = problem.route_limits
    owner = {t: a for a, p in enumerate(paths) for t in p}
    for t in range(problem.n_tasks):
        a = owner[t]
        path = paths[a]
        q = path.index(t)
        before = problem.route_cost(a, path)
        without = path[:q] + path[q + 1 :]
        gain = before - problem.route_cost(a, without)
        trial = [p if b != a else without for b, p in enumerate(paths)]
        delta, pos = unchecked_insertion_costs(problem, trial)
        full = np.array([len(p) >= lim[b] for b, p in enumerate(trial)])
        delta[full, t] = np.inf
        b = int(np.argmin(delta[:, t]))
        if delta[b, t] < gain - _EPS:
            trial[b] = [*trial[b][: pos[b, t]], t, *trial[b][pos[b, t] :]]
            paths[:] = trial
            owner[t] = b
            improved = True
    return improved


def _swap(problem: Problem, paths: list[list[int]]) -> bool:
    n_t = problem.n_tasks
    if n_t < 2:
        return False
    dat, dtt = problem.agent_task_dist, problem.task_task_dist
    # prev/next of every task: prev is an agent (code -1 - a) or a task; next may be none
    prev_d = np.zeros((n_t, n_t))  # prev_d[t, s]: distance from prev(t) to s
    next_d = np.zeros((n_t, n_t))  # next_d[t, s]: distance from s to next(t), 0 at the end
    route_of = np.zeros(n_t, dtype=np.intp)
    for a, p in enumerate(paths):
        for q, t in enumerate(p):
            route_of[t] = a
            prev_d[t] = dat[a] if q == 0 else dtt[p[q - 1]]
            next_d[t] = dtt[p[q + 1]] if q + 1 < len(p) else 0.0
    own = np.diag(prev_d) + np.diag(next_d)
    repl = prev_d + next_d - own[:, None]  # repl[t, s]: put s where t is
    gain = repl + repl.T
    gain[route_of[:, None] == route_of[None, :]] = np.inf
    t1, t2 = np.unravel_index(int(np.argmin(gain)), gain.shape)
    if gain[t1, t2] >= -_EPS:
        return False
    a1, a2 = route_of[t1], route_of[t2]
    q1, q2 = paths[a1].index(t1), paths[a2].index(t2)
    paths[a1][q1], paths[a2][q2] = int(t2), int(t1)
    return True


def _two_opt(problem: Problem, paths: list[list[int]]) -> bool:
    improved = False
    for a, p in enumerate(paths):
        n = len(p)
        if n < 2:
            continue
        best = problem.route_cost(a, p)
        again = True
        while again:
            again = False
            for i in range(n - 1):
                for k in range(i + 1, n):
                    cand = p[:i] + p[i : k + 1][::-1] + p[k + 1 :]
                    c = problem.route_cost(a, cand)
                    if c < best - _EPS:
                        p[:], best, again, improved = cand, c, True, True
    return improved


def _tails(problem: Problem, paths: list[list[int]]) -> bool:
    """2-opt*: two routes exchange their tails (best exchange applied)."""
    lim = problem.route_limits
    dat, dtt = problem.agent_task_dist, problem.task_task_dist

    def link(a: int, p: list[int], i: int, tail_head: int | None) -> float:
        # distance from the node before position i of route (a, p) to tail_head
        if tail_head is None:
            return 0.0
        return float(dat[a, tail_head] if i == 0 else dtt[p[i - 1], tail_head])

    best, move = -_EPS, None
    for a in range(len(paths)):
        pa = paths[a]
        for b in range(a + 1, len(paths)):
            pb = paths[b]
            if not pa and not pb:
                continue
            for i in range(len(pa) + 1):
                ha = pa[i] if i < len(pa) else None
                old_a = link(a, pa, i, ha)
                for k in range(len(pb) + 1):
                    if i + len(pb) - k > lim[a] or k + len(pa) - i > lim[b]:
                        continue
                    hb = pb[k] if k < len(pb) else None
                    if ha is None and hb is None:
                        continue
                    old = old_a + link(b, pb, k, hb)
                    new = link(a, pa, i, hb) + link(b, pb, k, ha)
                    if new - old < best:
                        best, move = new - old, (a, b, i, k)
    if move is None:
        return False
    a, b, i, k = move
    pa, pb = paths[a], paths[b]
    paths[a], paths[b] = pa[:i] + pb[k:], pb[:k] + pa[i:]
    return True


def improve_routes(problem: Problem, routes: Routes, max_passes: int = MAX_PASSES) -> Routes:
    """Improve a feasible allocation by relocate, swap and 2-opt moves.

    Parameters
    ----------
    problem : Problem
        The instance.
    routes : tuple of tuple of int
        A feasible allocation: one route per agent, every task once, capacity respected.
    max_passes : int
        Upper limit on improvement passes (at least 1).

    Returns
    -------
    tuple of tuple of int
        A feasible allocation no longer than ``routes``.

    Raises
    ------
    InvalidSolutionError
        For ``routes`` that are not a feasible allocation of ``problem``
        (a route count other than the agents', a task index that is not an
        integer or out of range, a task missing or visited twice, a route
        above its agent's capacity).
    InvalidOptionError
        For ``max_passes`` that is not an int >= 1.
    """
    require_problem("improve_routes", problem)
    max_passes = check_int("improve_routes", "max_passes", max_passes, minimum=1)
    checked = normalize_routes(routes)
    check_routes(problem, checked)
    paths = [list(r) for r in checked]
    if problem.n_tasks == 0:
        return tuple(tuple(p) for p in paths)
    for _ in range(max_passes):
        moved = _relocate(problem, paths)
        while _swap(problem, paths):
            moved = True
        while _tails(problem, paths):
            moved = True
        moved = _two_opt(problem, paths) or moved
        if not moved:
            break
    return tuple(tuple(p) for p in paths)


def improve_until(problem: Problem, routes: Routes, stop: float | None) -> Routes:
    """``improve_routes(problem, routes)``, with no pass started that would end past ``stop``.

    Without ``stop`` (a ``time.perf_counter()`` value) this is exactly
    ``improve_routes``. With it, the passes run one at a time, each only when
    the time it is expected to take (the last pass's, or for the first one
    :data:`_PASS_EVALUATIONS_PER_TASK` insertion-cost evaluations per task)
    still fits before ``stop``; as long as every pass fits, the result is the
    same as ``improve_routes``'s.
    """
    if stop is None:
        return improve_routes(problem, routes)
    t0 = time.perf_counter()
    unchecked_insertion_costs(problem, [list(r) for r in routes])
    expected = (time.perf_counter() - t0) * _PASS_EVALUATIONS_PER_TASK * problem.n_tasks
    for _ in range(MAX_PASSES):  # improve_routes's own pass limit, kept pass by pass
        start = time.perf_counter()
        if start + expected > stop:
            break
        better = improve_routes(problem, routes, max_passes=1)
        expected = time.perf_counter() - start
        if better == routes:  # a pass that moves nothing ends improve_routes too
            break
        routes = better
    return routes
