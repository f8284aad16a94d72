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
   hold the optimum. The first stage is also the upper-bound heuristic
   (see ``docs/design.md``, "Set partitioning"): a price-and-branch MIP over
   the generated columns first made the solve slower overall, and the
   greedy + local-search start is 3-16 % above the root, too far to
   enumerate against.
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

import math
import time
from typing import Any

import numpy as np

from mrta_opt.cut_loop import OPTIMALITY_TOL, SolverSetup, capacity_tight, mip_loop, root_stage
from mrta_opt.problem import Problem
from mrta_opt.sp.columns import Columns
from mrta_opt.sp.enumerate import Enumeration, enumerate_routes
from mrta_opt.sp.master import RouteMaster, solve_route_mip
from mrta_opt.sp.root import Root
from mrta_opt.sp.root import root as run_root
from mrta_opt.sp.run import SpResult, SpRun

__all__ = ["MAX_COLUMNS", "SpResult", "solve_sp", "sp_root_bound"]

#: default most routes of the final MIP (``max_columns``)
MAX_COLUMNS = 20_000

#: first reduced-cost gap enumerated, relative to the root bound; it doubles until proof
FIRST_GAP = 0.0025


def _mip(
    run: SpRun,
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
    run: SpRun,
    root: Root,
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


def _fallback(run: SpRun, formulation: str, warm_start: bool, presolve: bool | None) -> None:
    """Hand the problem, the incumbent and the bound to the cut loop (presolve off
    unless asked for, as ``solve(p, "milp")`` runs ``formulation``)."""
    setup = SolverSetup("highs", None, run.threads, False if presolve is None else presolve)
    loop = root_stage(run.p, formulation, setup, run.left(), None)
    loop.offer(run.routes)
    loop.bound = max(loop.bound, run.bound)
    if not (loop.bound >= loop.inc_cost - OPTIMALITY_TOL * abs(loop.inc_cost)):
        mip_loop(loop, run.mip_gap, warm_start)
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
    fallback_warm_start: bool = True,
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
        HiGHS presolve in the MIPs (``None``: its default; off in the fallback).
    fallback_warm_start : bool
        Start the fallback's MIPs (the cut loop of ``dfj`` or ``load``, when
        the routes within the gap pass ``max_columns``) from the incumbent.

    Returns
    -------
    SpResult
    """
    run = SpRun(problem, time_limit, threads, mip_gap)
    if run.ub <= 0.0:  # every route has length 0: nothing can be cheaper
        run.raise_bound(0.0, "zero")
        return SpResult(run.routes, run.ub, 0.0, True, run.info)
    t = time.perf_counter()
    root = run_root(run, cuts)
    run.timings["root_s"] = time.perf_counter() - t
    t = time.perf_counter()
    enum = _prove(run, root, max_columns, warm_start, presolve, FIRST_GAP * abs(root.bound))
    run.timings["enumeration_s"] = time.perf_counter() - t
    if not run.done() and not run.out_of_time() and enum is not None:
        # the routes within the gap passed max_columns, or HiGHS failed on their MIP
        formulation = "load" if capacity_tight(problem) else "dfj"
        run.info["fallback"] = formulation
        t = time.perf_counter()
        _fallback(run, formulation, fallback_warm_start, presolve)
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
    run = SpRun(problem, time_limit, threads, 0.0)
    if run.ub <= 0.0:
        return 0.0, run.ub
    run_root(run, cuts)
    return run.bound, run.ub
