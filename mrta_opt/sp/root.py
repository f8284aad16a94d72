"""The root of the set-partitioning solve: column generation with cuts.

The LP master starts from the incumbent's routes and, per task, singletons
from its nearest agents. Each round solves the LP, prices (capped DP first,
exact when that finds nothing) and adds the negative routes; once none is
left, violated rounded capacity cuts are added, or when there are none
subset-row cuts, and pricing resumes, until no cut is found or the bound
stalls. Every Lagrangian bound on the way is offered to the run.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from mrta_opt.sp.arcs import ArcCosts, NgMemory, arc_costs
from mrta_opt.sp.cuts import arc_flows, separate_capacity_cuts, separate_subset_rows
from mrta_opt.sp.master import RouteMaster
from mrta_opt.sp.pricing import best_routes, min_reduced_costs, ng_levels, route_lower_bounds
from mrta_opt.sp.run import SpRun

__all__ = ["MAX_SUBSET_ROWS", "Root", "root"]

#: most subset-row cuts at the root (their parities are one 64-bit word per label)
MAX_SUBSET_ROWS = 64

#: cut rounds at the root, and the stall rule (relative gain over 3 rounds)
_MAX_CUT_ROUNDS = 50
_STALL_TOL = 1e-4


@dataclass
class Root:
    """The converged root: master, the duals' arc costs and the bound they prove."""

    master: RouteMaster
    arcs: ArcCosts | None
    bound: float


def _initial_columns(run: SpRun) -> list[tuple[int, tuple[int, ...], float]]:
    """The incumbent's routes and, for every task, singletons from its nearest agents."""
    p = run.p
    cols = [(a, r, p.route_cost(a, r)) for a, r in enumerate(run.routes) if r]
    near = np.argsort(run.D0, axis=0, kind="stable")[: min(p.n_agents, 3)]
    for j in range(p.n_tasks):
        for a in near[:, j]:
            cols.append((int(a), (j,), float(run.D0[a, j])))
    return cols


def _price(
    run: SpRun, master: RouteMaster, lp: Any, ng: NgMemory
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


def root(run: SpRun, cuts: bool) -> Root:
    """Column generation with capacity cuts; raises ``run.bound`` as it goes."""
    p = run.p
    ng = NgMemory.build(run.D)
    master = RouteMaster(p.n_agents, p.n_tasks, run.L, run.threads)
    master.add_columns(_initial_columns(run))
    root = Root(master, None, -math.inf)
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


def _offer_integral(run: SpRun, master: RouteMaster, values: np.ndarray) -> None:
    """An integral LP point is an allocation: offer it."""
    if values.size and np.all(np.minimum(values, np.abs(1.0 - values)) < 1e-9):
        chosen = [int(k) for k in np.flatnonzero(values > 0.5)]
        routes = run.allocation(master.columns, chosen)
        if sorted(t for r in routes for t in r) == list(range(run.p.n_tasks)):
            if all(len(r) <= run.L for r in routes):
                run.offer(routes)
