"""The state of one set-partitioning solve: deadline, incumbent, bound, counters."""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mrta_opt.cut_loop import OPTIMALITY_TOL
from mrta_opt.heuristics.insertion import sequential_greedy
from mrta_opt.problem import Problem
from mrta_opt.sp.columns import Columns

__all__ = ["SpResult", "SpRun", "predecessor_bound"]

Routes = tuple[tuple[int, ...], ...]

#: reduced costs below ``-RC_TOL * UB`` count as negative
RC_TOL = 1e-9


@dataclass
class SpResult:
    """What :func:`solve_sp` hands back (costs and bounds in the problem's units).

    Attributes
    ----------
    routes : tuple of tuple of int
        The best verified allocation.
    cost : float
    bound : float
        A valid lower bound (``-inf`` if none).
    stopped : bool
        True when the run ended by proof or at ``mip_gap``, False at the time limit.
    info : dict
        Counters for ``Solution.info["sp"]``.
    """

    routes: Routes
    cost: float
    bound: float
    stopped: bool
    info: dict[str, Any] = field(default_factory=dict)


def predecessor_bound(problem: Problem) -> float:
    """Every task is entered once, by an arc no shorter than its shortest way in."""
    if problem.n_tasks == 0:
        return 0.0
    d = np.array(problem.task_task_dist)
    np.fill_diagonal(d, np.inf)
    way_in = np.minimum(problem.agent_task_dist.min(axis=0), d.min(axis=0))
    return float(way_in.sum())


class SpRun:
    """State of one solve: problem, deadline, incumbent, bound, counters."""

    def __init__(
        self, problem: Problem, time_limit: float | None, threads: int | None, mip_gap: float
    ) -> None:
        self.t0 = time.perf_counter()
        self.deadline = None if time_limit is None else self.t0 + float(time_limit)
        self.p = problem
        self.threads = threads
        self.mip_gap = mip_gap
        self.D0 = problem.agent_task_dist
        self.D = problem.task_task_dist
        self.L = problem.max_route_length
        self.d0_list: list[list[float]] = self.D0.tolist()
        self.d_list: list[list[float]] = self.D.tolist()
        # greedy alone: the MIP stages find better allocations than local search
        # would (which cost 0.1-0.2 s a world of 20 agents), and the columns of
        # the LP's first basis only need some feasible allocation
        start = sequential_greedy(problem)
        self.routes: Routes = start
        self.ub = problem.total_cost(start)
        self.bound = -math.inf
        self.tol = RC_TOL * max(self.ub, 1e-300)
        self.info: dict[str, Any] = {
            "columns": 0,
            "cuts": 0,
            "cut_rounds": 0,
            "pricing_rounds": 0,
            "exact_pricings": 0,
            "lp_bound": None,
            "root_bound": None,
            "enumerated": None,
            "enumeration_gap": None,
            "enumeration_complete": None,
            "mip_columns": [],
            "fallback": None,
            "bound_from": None,
        }
        self.timings: dict[str, float] = {}
        self.raise_bound(predecessor_bound(problem), "predecessor")

    def cost(self, agent: int, route: tuple[int, ...]) -> float:
        """Length of ``route`` for ``agent`` (plain floats: routes are short)."""
        d0, d = self.d0_list, self.d_list
        c = d0[agent][route[0]]
        for i, j in itertools.pairwise(route):
            c += d[i][j]
        return c

    def clock(self, key: str, since: float) -> None:
        self.timings[key] = self.timings.get(key, 0.0) + time.perf_counter() - since

    def left(self) -> float | None:
        if self.deadline is None:
            return None
        return max(0.01, self.deadline - time.perf_counter())

    def out_of_time(self) -> bool:
        return self.deadline is not None and time.perf_counter() >= self.deadline

    def offer(self, routes: Routes) -> None:
        cost = self.p.total_cost(routes)
        if cost < self.ub - 1e-12 * abs(self.ub):
            self.routes, self.ub = routes, cost

    def raise_bound(self, value: float, source: str) -> None:
        if value > self.bound:
            self.bound, self.info["bound_from"] = value, source

    def gap_closed(self, tol: float = OPTIMALITY_TOL) -> bool:
        return self.bound >= self.ub - tol * abs(self.ub)

    def done(self) -> bool:
        return self.gap_closed(max(OPTIMALITY_TOL, self.mip_gap))

    def allocation(self, columns: Columns, chosen: list[int]) -> Routes:
        paths: list[tuple[int, ...]] = [() for _ in range(self.p.n_agents)]
        for k in chosen:
            a, r = columns.route(k)
            paths[a] = r
        return tuple(paths)
