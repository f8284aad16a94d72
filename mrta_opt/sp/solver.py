"""The set-partitioning solve: column generation, capacity cuts, enumeration, MIP.

Stages, on a problem in mission units (:func:`mrta_opt.cut_loop.normalise`):

1. **Root.** The LP master (:mod:`mrta_opt.sp.master`) starts from the greedy
   + local-search routes and a few singletons. Pricing
   (:mod:`mrta_opt.sp.pricing`) adds negative reduced-cost ng-routes, first
   with a capped (heuristic) DP, then exactly, until none is left; then the
   rounded capacity cuts violated by the LP point (:mod:`mrta_opt.sp.cuts`)
   are added, or when there are none, subset-row cuts on task triples (at
   most :data:`MAX_SUBSET_ROWS`), and pricing starts again, until no cut is
   found or the bound stalls. The root bound is the Lagrangian bound of the
   last exact pricing.
2. **Proof.** Every elementary route of reduced cost within a gap ``g``
   (:mod:`mrta_opt.sp.enumerate`), solved as a binary master with HiGHS
   (warm started from the incumbent, which it may improve). Its optimum is
   proven once it is at most ``root + g``; else ``g`` doubles, from
   :data:`FIRST_GAP` of the root bound up to ``UB - root``, where the routes
   hold the optimum. The first stage is also the upper-bound heuristic: a
   price-and-branch over the generated columns was slower on every measured
   world (its MIP holds 2-5 times the columns) and the greedy + local-search
   start is 3-16 % above the root, too far to enumerate against.
3. **Fallback.** When the routes within the gap pass ``max_columns`` and the
   MIP over those kept proves nothing, the capacity-indexed cut loop
   (``load``, or ``dfj`` on loose capacities) takes over with the incumbent
   and the bound so far; ``info["sp"]["fallback"]`` names it.

Bounds: every bound reported is valid at any time. Before the first LP it
is the sum over tasks of the shortest arc into each; then the Lagrangian
bound ``sum(duals * rhs) + sum over agents of min(0, least route reduced
cost)``, the least reduced cost bounded below by walks
(:func:`~mrta_opt.sp.pricing.route_lower_bounds`); after an exact pricing it
uses the DP's own minimum. In stage 2, the bound is
``min(MIP bound over the routes, root + g)``.
"""

from __future__ import annotations

import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mrta_opt.cut_loop import (
    OPTIMALITY_TOL,
    SolverSetup,
    capacity_tight,
    mip_loop,
    root_stage,
)
from mrta_opt.heuristics.insertion import sequential_greedy
from mrta_opt.problem import Problem
from mrta_opt.sp.cuts import arc_flows, separate_capacity_cuts, separate_subset_rows
from mrta_opt.sp.enumerate import Enumeration, enumerate_routes
from mrta_opt.sp.master import Columns, RouteMaster, solve_route_mip
from mrta_opt.sp.pricing import (
    ArcCosts,
    NgMemory,
    arc_costs,
    best_routes,
    min_reduced_costs,
    ng_levels,
    route_lower_bounds,
)

__all__ = ["MAX_COLUMNS", "SpResult", "solve_sp", "sp_root_bound"]

Routes = tuple[tuple[int, ...], ...]

#: default most routes of the final MIP (``max_columns``)
MAX_COLUMNS = 20_000

#: first reduced-cost gap enumerated, relative to the root bound; it doubles until proof
FIRST_GAP = 0.0025

#: reduced costs below ``-_RC_TOL * UB`` count as negative
_RC_TOL = 1e-9

#: most subset-row cuts at the root (their parities are one 64-bit word per label)
MAX_SUBSET_ROWS = 64

#: cut rounds at the root, and the stall rule (relative gain over 3 rounds)
_MAX_CUT_ROUNDS = 50
_STALL_TOL = 1e-4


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


def _predecessor_bound(problem: Problem) -> float:
    """Every task is entered once, by an arc no shorter than its shortest way in."""
    if problem.n_tasks == 0:
        return 0.0
    d = np.array(problem.task_task_dist)
    np.fill_diagonal(d, np.inf)
    way_in = np.minimum(problem.agent_task_dist.min(axis=0), d.min(axis=0))
    return float(way_in.sum())


class _Run:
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
        self.tol = _RC_TOL * max(self.ub, 1e-300)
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
        self.raise_bound(_predecessor_bound(problem), "predecessor")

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


@dataclass
class _Root:
    """The converged root: master, the duals' arc costs and the bound they prove."""

    master: RouteMaster
    arcs: ArcCosts | None
    bound: float


def _initial_columns(run: _Run) -> list[tuple[int, tuple[int, ...], float]]:
    """The incumbent's routes and, for every task, singletons from its nearest agents."""
    p = run.p
    cols = [(a, r, p.route_cost(a, r)) for a, r in enumerate(run.routes) if r]
    near = np.argsort(run.D0, axis=0, kind="stable")[: min(p.n_agents, 3)]
    for j in range(p.n_tasks):
        for a in near[:, j]:
            cols.append((int(a), (j,), float(run.D0[a, j])))
    return cols


def _price(
    run: _Run, master: RouteMaster, lp: Any, ng: NgMemory
) -> tuple[list[tuple[int, tuple[int, ...], float]], ArcCosts, float]:
    """Negative routes for the duals of ``lp`` and the Lagrangian bound of those duals.

    The capped DP runs first; the exact one only when the capped one finds
    nothing. The bound uses the DP's least reduced cost per agent when the
    DP was exact, else the walk bound.
    """
    c = master.cuts
    arcs = arc_costs(
        run.D0, run.D, lp.task_duals, lp.agent_duals, c.cap_sets, lp.cut_duals,
        c.sr_sets, lp.sr_duals,
    )  # fmt: skip
    n_t, L = run.p.n_tasks, run.L
    max_routes = max(n_t, 20)
    levels, capped = ng_levels(
        arcs, ng, L, threshold=0.0, max_labels=max(200, 4 * n_t), deadline=run.deadline
    )
    found = best_routes(levels, arcs, tol=run.tol, max_routes=max_routes)
    if not found and capped and not run.out_of_time():
        levels, capped = ng_levels(arcs, ng, L, threshold=0.0, deadline=run.deadline)
        found = best_routes(levels, arcs, tol=run.tol, max_routes=max_routes)
    if capped:
        least = route_lower_bounds(arcs, L)
    else:
        run.info["exact_pricings"] += 1
        least = min_reduced_costs(levels, arcs)
    return found, arcs, lp.dual_objective + float(np.minimum(least, 0.0).sum())


def _root(run: _Run, cuts: bool) -> _Root:
    """Column generation with capacity cuts; raises ``run.bound`` as it goes."""
    p = run.p
    ng = NgMemory.build(run.D)
    master = RouteMaster(p.n_agents, p.n_tasks, run.L, run.threads)
    master.add_columns(_initial_columns(run))
    root = _Root(master, None, -math.inf)
    history: list[float] = []
    known: set[tuple[int, ...]] = set()
    known_sr: set[tuple[int, ...]] = set()
    while not run.out_of_time():
        t = time.perf_counter()
        lp = master.solve(run.left())
        run.clock("lp_s", t)
        if lp.status != "optimal":
            break
        run.info["pricing_rounds"] += 1
        t = time.perf_counter()
        found, arcs, lag = _price(run, master, lp, ng)
        run.clock("pricing_s", t)
        run.raise_bound(lag, "lagrangian")
        if found:
            if master.add_columns([(a, r, run.cost(a, r)) for a, r, _ in found]) == 0:
                found = []  # every route is in already: the LP's tolerance, converged
            else:
                continue
        # converged under the current cuts: the bound of these duals is exact
        root.arcs, root.bound = arcs, lag
        if run.info["lp_bound"] is None:
            run.info["lp_bound"] = lag
        run.info["root_bound"] = lag
        _offer_integral(run, master, lp.values)
        history.append(lag)
        if run.gap_closed() or not cuts or run.info["cut_rounds"] >= _MAX_CUT_ROUNDS:
            break
        if len(history) > 3 and history[-1] - history[-4] <= _STALL_TOL * abs(history[-1]):
            break
        _, tasks, _ = master.columns.arrays()
        Y = arc_flows(tasks, lp.values, p.n_tasks)
        t = time.perf_counter()
        sets = separate_capacity_cuts(Y, run.L, tol=1e-6, known=known)
        triples: list[tuple[int, ...]] = []
        if not sets and master.n_sr < MAX_SUBSET_ROWS:
            triples = separate_subset_rows(
                tasks, lp.values, p.n_tasks, known=known_sr,
                max_cuts=min(16, MAX_SUBSET_ROWS - master.n_sr),
            )  # fmt: skip
        run.clock("separation_s", t)
        if not sets and not triples:
            break
        known.update(sets)
        known_sr.update(triples)
        master.add_cuts(sets)
        master.add_subset_rows(triples)
        run.info["cut_rounds"] += 1
    run.info["columns"] = len(master.columns)
    run.info["cuts"] = master.n_cuts
    run.info["subset_rows"] = master.n_sr
    return root


def _offer_integral(run: _Run, master: RouteMaster, values: np.ndarray) -> None:
    """An integral LP point is an allocation: offer it."""
    if values.size and np.all(np.minimum(values, np.abs(1.0 - values)) < 1e-9):
        chosen = [int(k) for k in np.flatnonzero(values > 0.5)]
        routes = run.allocation(master.columns, chosen)
        if sorted(t for r in routes for t in r) == list(range(run.p.n_tasks)):
            if all(len(r) <= run.L for r in routes):
                run.offer(routes)


def _mip(
    run: _Run,
    columns: Columns,
    sel: np.ndarray,
    master: RouteMaster,
    time_limit: float | None,
    warm_start: bool,
    presolve: bool | None,
) -> Any:
    """Binary master over ``sel`` (the incumbent's routes added), offering its solution."""
    warm_idx = [columns.add(a, r, run.cost(a, r)) for a, r in enumerate(run.routes) if r]
    sel = np.unique(np.concatenate([sel, np.asarray(warm_idx, dtype=np.intp)]))
    # a MIP start only without presolve: HiGHS 1.16 with presolve and a start
    # returned the start as optimal on a 50 x 120 world (0.25 % above a
    # proven optimum in its columns); its own heuristics find the start anyway
    warm = np.searchsorted(sel, warm_idx) if warm_start and presolve is False else None
    res = solve_route_mip(
        columns, sel, run.p.n_agents, run.p.n_tasks, master.cuts,
        time_limit=time_limit, mip_gap=run.mip_gap, threads=run.threads, warm=warm,
        presolve=presolve,
    )  # fmt: skip
    if res.chosen:
        run.offer(run.allocation(columns, [int(sel[k]) for k in res.chosen]))
    run.info["mip_columns"].append(int(sel.size))
    return res


def _prove(
    run: _Run,
    root: _Root,
    max_columns: int,
    warm_start: bool,
    presolve: bool | None,
    first_gap: float,
) -> Enumeration | None:
    """Stage 2: the routes within a reduced-cost gap, solved as a MIP; the gap doubles.

    The MIP over the routes of reduced cost ``<= g`` (and the incumbent's)
    proves its optimum once that is at most ``root + g``; else it may give
    a better incumbent, and ``g`` doubles, up to ``UB - root``, where the
    route set holds the optimum.
    """
    if root.arcs is None or run.done() or run.out_of_time():
        return None
    slack = 1e-9 * abs(run.ub)
    gap = first_gap
    enum = None
    last: Any = None
    while not run.out_of_time():
        full = run.ub - root.bound + slack
        gap = min(gap, full)
        t = time.perf_counter()
        enum = enumerate_routes(
            root.arcs, run.D0, run.D, run.L, gap, max_routes=max_columns, deadline=run.deadline
        )
        run.clock("enumerate_s", t)
        run.info["enumerated"] = len(enum)
        run.info["enumeration_gap"] = enum.gap
        run.info["enumeration_complete"] = enum.complete
        if enum.gap == -math.inf:
            break  # the deadline stopped the enumeration
        if last is not None and len(enum) == last[0]:
            res = last[1]  # the same routes (the sets are nested): the same MIP
        else:
            columns = Columns(run.L)
            for a, T, c in zip(enum.agent, enum.tasks, enum.cost):
                columns.add(int(a), tuple(int(v) for v in T[T >= 0]), float(c))
            t = time.perf_counter()
            res = _mip(
                run, columns, np.arange(len(enum), dtype=np.intp), root.master, run.left(),
                warm_start, presolve,
            )  # fmt: skip
            run.clock("mip_s", t)
            last = (len(enum), res)
        run.raise_bound(min(res.bound, root.bound + enum.gap), "enumeration")
        if run.done() or res.status != "optimal" or not enum.complete or gap >= full:
            break
        gap *= 2.0
    return enum


def _fallback(run: _Run, formulation: str) -> None:
    """Hand the problem, the incumbent and the bound to the cut loop."""
    setup = SolverSetup("highs", None, run.threads, False)
    loop = root_stage(run.p, formulation, setup, run.left(), None)
    loop.offer(run.routes)
    loop.bound = max(loop.bound, run.bound)
    if not (loop.bound >= loop.inc_cost - OPTIMALITY_TOL * abs(loop.inc_cost)):
        mip_loop(loop, run.mip_gap, True)
    run.offer(loop.incumbent)
    run.raise_bound(min(loop.bound, run.ub), f"fallback:{formulation}")


def solve_sp(
    problem: Problem,
    *,
    time_limit: float | None = None,
    mip_gap: float = 0.0,
    threads: int | None = None,
    max_columns: int = MAX_COLUMNS,
    cuts: bool = True,
    warm_start: bool = True,
    presolve: bool | None = None,
) -> SpResult:
    """Solve ``problem`` (in mission units) by set partitioning.

    Parameters
    ----------
    problem : Problem
        The instance, already normalised (see :func:`mrta_opt.cut_loop.normalise`).
    time_limit : float, optional
        Seconds for the whole solve.
    mip_gap : float
        Stop once the relative gap is at most this.
    threads : int, optional
        HiGHS threads.
    max_columns : int
        Most enumerated routes in the final MIP; beyond them the cut loop takes over.
    cuts : bool
        Separate rounded capacity and subset-row cuts at the root.
    warm_start : bool
        Start the MIPs from the incumbent (only with ``presolve=False``, see
        :func:`~mrta_opt.sp.master.solve_route_mip`).
    presolve : bool, optional
        HiGHS presolve in the MIPs (``None``: its default).

    Returns
    -------
    SpResult
    """
    run = _Run(problem, time_limit, threads, mip_gap)
    if run.ub <= 0.0:  # every route has length 0: nothing can be cheaper
        run.raise_bound(0.0, "zero")
        return SpResult(run.routes, run.ub, 0.0, True, run.info)
    t = time.perf_counter()
    root = _root(run, cuts)
    run.timings["root_s"] = time.perf_counter() - t
    t = time.perf_counter()
    enum = _prove(run, root, max_columns, warm_start, presolve, FIRST_GAP * abs(root.bound))
    run.timings["enumeration_s"] = time.perf_counter() - t
    if not run.done() and not run.out_of_time() and enum is not None:
        # the routes within the gap passed max_columns, or HiGHS failed on their MIP
        formulation = "load" if capacity_tight(problem) else "dfj"
        run.info["fallback"] = formulation
        t = time.perf_counter()
        _fallback(run, formulation)
        run.timings["fallback_s"] = time.perf_counter() - t
    run.info.update(run.timings)
    stopped = run.done()
    return SpResult(run.routes, run.ub, run.bound, stopped, run.info)


def sp_root_bound(
    problem: Problem,
    *,
    time_limit: float | None = None,
    threads: int | None = None,
    cuts: bool = True,
) -> tuple[float, float]:
    """The root bound of :func:`solve_sp`: the route LP, with its cuts if ``cuts``.

    Returns
    -------
    bound, incumbent cost : float
        Valid at any stop (the Lagrangian bound when stopped early).
    """
    run = _Run(problem, time_limit, threads, 0.0)
    if run.ub <= 0.0:
        return 0.0, run.ub
    _root(run, cuts)
    return run.bound, run.ub
