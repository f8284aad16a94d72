"""Exact solution of tiny instances by exhaustive dynamic programming.

Two exhaustive stages, both over every subset of tasks:

1. ``path[S, f]``: the shortest open path that starts at task ``f`` and
   visits exactly the tasks of ``S`` (Held-Karp, agent independent); an
   agent's best route over ``S`` adds its leg to the best first task.
2. ``best[a, S]``: the cheapest way for agents ``0..a`` to cover ``S`` with
   at most ``L_t`` tasks each, enumerating every sub-subset for agent ``a``.

This is the independent oracle every exact method is tested against.
"""

from __future__ import annotations

import numpy as np

from mrta_opt.errors import InvalidProblemError, ProblemTooLargeError
from mrta_opt.problem import Problem
from mrta_opt.registry import MethodResult, register_method
from mrta_opt.solution import Status

__all__ = ["MAX_BRUTEFORCE_STEPS", "MAX_BRUTEFORCE_TASKS", "solve_bruteforce"]

#: the most tasks: the dynamic program enumerates every subset of them, and every
#: subset of each (3 ** tasks pairs per agent)
MAX_BRUTEFORCE_TASKS = 11

#: the most (agent, subset, sub-subset) steps of the program, ``agents * 3 ** tasks``:
#: 64 agents at 11 tasks, about 4 s of Python loops and 12 MB of route costs; more
#: agents would take minutes (about 0.065 s an agent at 11 tasks) and gigabytes
MAX_BRUTEFORCE_STEPS = 64 * 3**MAX_BRUTEFORCE_TASKS


def _shortest_paths(dtt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Held-Karp over start tasks: cost and successor of the best path."""
    n = dtt.shape[0]
    size = 1 << n
    cost = np.full((size, n), np.inf)
    succ = np.full((size, n), -1, dtype=np.intp)
    for f in range(n):
        cost[1 << f, f] = 0.0
    for mask in range(1, size):
        bits = [b for b in range(n) if mask >> b & 1]
        if len(bits) < 2:
            continue
        for f in bits:
            rest = mask ^ (1 << f)
            cand = dtt[f] + cost[rest]
            g = int(np.argmin(cand))
            cost[mask, f] = cand[g]
            succ[mask, f] = g
    return cost, succ


def _route(mask: int, first: int, succ: np.ndarray) -> tuple[int, ...]:
    route = []
    node = first
    while node >= 0:
        route.append(node)
        nxt = succ[mask, node]
        mask ^= 1 << node
        node = int(nxt)
    return tuple(route)


@register_method("bruteforce")
def solve_bruteforce(problem: Problem) -> MethodResult:
    """Exact exhaustive dynamic program for tiny instances (at most 11 tasks).

    Raises
    ------
    ProblemTooLargeError
        Above :data:`MAX_BRUTEFORCE_TASKS` tasks or :data:`MAX_BRUTEFORCE_STEPS`
        steps (agents x 3^tasks), before any work.
    InvalidProblemError
        For per-agent capacities.
    """
    n_t, n_a, cap = problem.n_tasks, problem.n_agents, problem.max_route_length
    if not problem.uniform_capacity:
        raise InvalidProblemError(
            "bruteforce knows one capacity for all agents; this problem has per-agent "
            "capacities (use method='milp')"
        )
    if n_t > MAX_BRUTEFORCE_TASKS:
        raise ProblemTooLargeError(
            f"bruteforce enumerates every subset of tasks and handles at most "
            f"{MAX_BRUTEFORCE_TASKS} tasks; this problem has {n_t} (use method='milp')"
        )
    if n_t == 0:
        return MethodResult(routes=[()] * n_a, status=Status.OPTIMAL, bound=0.0)
    if n_a * 3**n_t > MAX_BRUTEFORCE_STEPS:
        raise ProblemTooLargeError(
            f"bruteforce takes agents x 3^tasks steps, at most {MAX_BRUTEFORCE_STEPS}; this "
            f"problem has {n_a} agents and {n_t} tasks, {n_a * 3**n_t} steps "
            "(use method='milp', or fewer agents)"
        )
    size = 1 << n_t
    path_cost, succ = _shortest_paths(problem.task_task_dist)
    # agent_cost[a, S]: best route of agent a over exactly S; its first task.
    legs = problem.agent_task_dist[:, None, :] + path_cost[None, :, :]
    first = np.argmin(legs, axis=2)
    agent_cost = np.take_along_axis(legs, first[:, :, None], axis=2)[:, :, 0]
    agent_cost[:, 0] = 0.0
    popcount = np.array([bin(m).count("1") for m in range(size)])
    agent_cost[:, popcount > cap] = np.inf

    best = agent_cost[0].copy()
    choice = np.zeros((n_a, size), dtype=np.intp)
    choice[0] = np.arange(size)
    for a in range(1, n_a):
        new = np.full(size, np.inf)
        for mask in range(size):
            sub = mask
            while True:  # every subset `sub` of `mask` goes to agent a
                c = agent_cost[a, sub] + best[mask ^ sub]
                if c < new[mask]:
                    new[mask], choice[a, mask] = c, sub
                if sub == 0:
                    break
                sub = (sub - 1) & mask
        best = new
    routes: list[tuple[int, ...]] = [()] * n_a
    mask = size - 1
    for a in range(n_a - 1, -1, -1):
        sub = int(choice[a, mask])
        if sub:
            routes[a] = _route(sub, int(first[a, sub]), succ)
        mask ^= sub
    return MethodResult(routes=routes, status=Status.OPTIMAL, bound=float(best[size - 1]))
