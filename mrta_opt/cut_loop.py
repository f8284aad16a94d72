"""The exact engine behind ``solve(p, "milp")`` and :func:`mrta_opt.lower_bound`.

The cut loop (formulation ``"dfj"``):

1. root: solve the LP relaxation, separate violated subtour / rounded
   capacity sets (:func:`mrta_opt.formulation.separate_fractional`), add
   them as rows, re-solve warm, until none is found or the bound stalls;
2. solve the MIP (warm started from the best known routes), decode it,
   cut every subtour and over-long route it contains, repair it into a
   feasible incumbent, re-solve, until the MIP point is a valid allocation.

Every MIP of step 2 is a relaxation of the true problem, so its dual bound
is a valid lower bound at any time; an incumbent (greedy at first) always
exists, so a time limit returns a verified allocation with a bound and gap.

``formulation="auto"`` (the default) is ``"sp"`` on HiGHS when the capacity
binds and is tight -- at most ``ceil(N_t / N_a) + 2`` (:data:`LOAD_SLACK`) --
or at most :data:`SP_MAX_ROUTE` tasks: the route formulation of
:mod:`mrta_opt.sp`. On other backends a tight capacity gets ``"load"``: the
DFJ root first, then the capacity-indexed model on the arcs reduced-cost
fixing keeps. Everything else gets ``"dfj"``, including capacities that bind
only loosely (:func:`resolve_formulation`, :func:`root_stage`). The
registered method is :mod:`mrta_opt.algorithms.milp`;
:func:`mrta_opt.lower_bound` (:mod:`mrta_opt.bounds`) uses the same root.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mrta_opt.backends.base import Session, open_session, remaining
from mrta_opt.errors import InvalidOptionError, MrtaError
from mrta_opt.formulation import (
    build_model,
    cut_rows,
    decode,
    integer_cut_sets,
    separate_fractional,
)
from mrta_opt.formulation.decode import Decoded
from mrta_opt.formulation.model import MilpModel
from mrta_opt.formulation.scale import milp_unit
from mrta_opt.heuristics.insertion import sequential_greedy
from mrta_opt.heuristics.local_search import improve_until
from mrta_opt.milp_options import FORMULATION_CHOICES, SP_FORMULATION
from mrta_opt.problem import Problem
from mrta_opt.routing import insertion_costs
from mrta_opt.solution import OPTIMALITY_TOL

__all__ = [
    "LOAD_SLACK",
    "OPTIMALITY_TOL",
    "SP_MAX_ROUTE",
    "START_SHARE",
    "CutLoop",
    "SolverSetup",
    "capacity_tight",
    "info",
    "mip_loop",
    "normalise",
    "proves",
    "prune_masks",
    "relative_gap",
    "repair",
    "resolve_formulation",
    "root_cut_loop",
    "root_stage",
    "sp_suits",
    "start_loop",
]

Routes = tuple[tuple[int, ...], ...]


#: ``"auto"`` uses ``"load"`` only while the capacity is at most this many
#: tasks above ``ceil(N_t / N_a)``, the fewest per agent any allocation needs
#: (see :func:`resolve_formulation` for the measurement behind it)
LOAD_SLACK = 2

#: ``"auto"`` also uses ``"sp"`` (on HiGHS) when a binding capacity is at most
#: this many tasks, however many tasks there are per agent (see
#: :func:`resolve_formulation`)
SP_MAX_ROUTE = 8

#: the start heuristic (greedy, then local-search passes) of a solve with a
#: ``time_limit`` may use this share of it; the solver keeps the rest. A pass that
#: would end past that share is not started
#: (:func:`~mrta_opt.heuristics.local_search.improve_until`)
START_SHARE = 0.25



#: an offered allocation replaces the incumbent only when cheaper by this fraction
_IMPROVE_TOL = 1e-12


def resolve_formulation(problem: Problem, formulation: str, backend: str = "highs") -> str:
    """The formulation ``formulation="auto"`` stands for on ``problem``, else ``formulation``.

    With ``c = ceil(N_t / N_a)`` and ``L`` the capacity, ``"auto"`` is::

        "sp"    backend "highs", the capacity binds, and
                L <= c + LOAD_SLACK  or  L <= SP_MAX_ROUTE     (2 and 8)
        "load"  another backend (not scip), the capacity binds, L <= c + LOAD_SLACK
        "dfj"   otherwise (a capacity that does not bind or binds loosely; scip)

    The rule reads only ``N_t``, ``N_a`` and ``L``: cheap and
    deterministic. The measurements behind it are in ``docs/design.md``,
    section "formulation='auto'" (`docs/design.md#formulationauto-the-default`):
    set partitioning is fastest on every measured world with ``L <= c + 2``
    and on most with ``L <= 8``; its routes and labels grow with ``L``, so
    ``dfj`` wins from ``L = 12`` on and on loose capacities by 10-100x.
    With ``backend="scip"`` it is always ``"dfj"``: SCIP's branch-and-cut
    separates the capacity cuts inside its search (:mod:`mrta_opt.backends.scip`).

    Raises
    ------
    InvalidOptionError
        For an unknown formulation, naming the available ones.
    """
    if not problem.uniform_capacity:
        # per-agent route limits: only the flow and load models bound each agent's route
        if formulation == "auto":
            return "load" if capacity_tight(problem) else "flow"
        if formulation in ("dfj", "mtz", SP_FORMULATION):
            raise InvalidOptionError(
                f"formulation {formulation!r} knows one capacity for all agents; this "
                "problem has per-agent capacities: use 'load', 'flow' or 'auto'"
            )
    if formulation == "auto":
        if backend == "highs" and sp_suits(problem):
            return SP_FORMULATION
        return "load" if capacity_tight(problem) and backend != "scip" else "dfj"
    if formulation not in FORMULATION_CHOICES:
        raise InvalidOptionError(
            f"unknown formulation {formulation!r}; "
            f"available formulations: {', '.join(FORMULATION_CHOICES)}"
        )
    return formulation


def capacity_tight(problem: Problem) -> bool:
    """True when the capacity binds and is at most ``ceil(N_t / N_a) + LOAD_SLACK``."""
    if not problem.capacity_binding:
        return False
    return problem.max_route_length <= -(-problem.n_tasks // problem.n_agents) + LOAD_SLACK


def sp_suits(problem: Problem) -> bool:
    """True when the capacity binds and is tight (:func:`capacity_tight`) or at most
    :data:`SP_MAX_ROUTE` tasks: where ``"auto"`` picks ``"sp"`` on HiGHS."""
    if not problem.capacity_binding:
        return False
    return capacity_tight(problem) or problem.capacity <= SP_MAX_ROUTE


def normalise(problem: Problem) -> tuple[Problem, float]:
    """``(problem / scale, scale)`` with ``scale = milp_unit(problem)``.

    The routes of the normalised problem are routes of ``problem``; its
    costs and bounds times ``scale`` are those of ``problem``.
    """
    scale = milp_unit(problem)
    if scale == 1.0:
        return problem, 1.0
    return problem.scaled(scale), scale


def relative_gap(cost: float, bound: float | None) -> float | None:
    """``(cost - bound) / cost`` (0 when ``cost`` is 0), ``None`` without a bound."""
    if bound is None or not math.isfinite(bound):
        return None
    if cost <= 0:
        return 0.0 if bound >= cost else math.inf
    return max(0.0, (cost - bound) / cost)


def repair(problem: Problem, decoded: Decoded) -> Routes:
    """A feasible allocation from an integer point with subtours or long routes.

    Routes are cut to ``L_t`` tasks; the cut-off tasks and the subtours' tasks
    are inserted one at a time where they add least (cheapest insertion).
    """
    lim = problem.route_limits
    paths = [list(r[: lim[a]]) for a, r in enumerate(decoded.routes)]
    loose = [t for a, r in enumerate(decoded.routes) for t in r[lim[a] :]]
    loose += [t for c in decoded.cycles for t in c]
    pending = set(loose)
    while pending:
        delta, pos = insertion_costs(problem, paths)
        full = np.array([len(p) >= lim[a] for a, p in enumerate(paths)])
        delta[full] = np.inf
        cols = np.array(sorted(pending))
        sub = delta[:, cols]
        a, k = np.unravel_index(int(np.argmin(sub)), sub.shape)
        t = int(cols[k])
        paths[a].insert(int(pos[a, t]), t)
        pending.discard(t)
    return tuple(tuple(p) for p in paths)


@dataclass(frozen=True)
class SolverSetup:
    """Which backend and solver options every session of one solve gets.

    Attributes
    ----------
    backend : str
        Backend name (see :data:`mrta_opt.backends.BACKENDS`).
    solver : str or None
        Solver within the backend.
    threads : int or None
        Solver threads.
    presolve : bool or None
        Presolve on/off (``None``: the solver's default); a backend and
        solver that cannot switch it refuse a value
        (:mod:`mrta_opt.backends.capabilities`).
    """

    backend: str = "highs"
    solver: str | None = None
    threads: int | None = None
    presolve: bool | None = None

    def open(self, model: MilpModel) -> Session:
        """Load ``model`` into a new session of this backend, with these options.

        Raises
        ------
        InvalidOptionError
            For ``threads`` or ``presolve`` the backend and solver cannot honour.
        """
        return open_session(
            model, self.backend, solver=self.solver, threads=self.threads, presolve=self.presolve
        )


@dataclass
class CutLoop:
    """One exact solve in progress: the model in its solver session, and what is known.

    :func:`start_loop` (or :func:`root_stage`) makes one; :func:`root_cut_loop`,
    :func:`mip_loop` and :func:`prune_masks` advance it; :func:`proves` and
    :func:`info` read it.

    Attributes
    ----------
    problem : Problem
        The world, in mission units (:func:`normalise`).
    model, session
        The model and the solver session holding it (rows are added as cuts).
    deadline : float or None
        ``time.perf_counter()`` value at which the solve stops.
    incumbent, inc_cost
        The best verified routes and their cost.
    bound, lp_bound
        The best proven lower bound, and the root LP's.
    root_rounds, root_cuts, mip_rounds, mip_cuts, nodes
        Counters of the cut rounds, cuts and branch-and-bound nodes.
    pruned : bool
        Arcs were fixed by reduced costs.
    cut_sets : list of tuple of int
        Task sets of the capacity and subtour cuts added so far.
    last_lp, timings
        The last LP solution, and seconds per stage.
    """

    problem: Problem
    model: MilpModel
    session: Session
    deadline: float | None
    incumbent: Routes
    inc_cost: float
    bound: float = -math.inf
    lp_bound: float | None = None
    root_rounds: int = 0
    root_cuts: int = 0
    mip_rounds: int = 0
    mip_cuts: int = 0
    nodes: int = 0
    pruned: bool = False
    cut_sets: list[tuple[int, ...]] = field(default_factory=list)
    last_lp: Any = None
    timings: dict[str, Any] = field(default_factory=dict)

    def left(self) -> float | None:
        """Seconds left before the deadline (``None``: no deadline)."""
        return remaining(self.deadline, time.perf_counter())

    def out_of_time(self) -> bool:
        """Whether the deadline has passed."""
        return self.deadline is not None and time.perf_counter() >= self.deadline

    def offer(self, routes: Routes) -> None:
        """Keep ``routes`` as the incumbent if they are cheaper."""
        cost = self.problem.total_cost(routes)
        if cost < self.inc_cost - _IMPROVE_TOL * abs(self.inc_cost):
            self.incumbent, self.inc_cost = routes, cost


def root_cut_loop(
    loop: CutLoop, max_rounds: int = 100, stall_rounds: int = 5, stall_tol: float = 1e-5
) -> None:
    """Tighten the LP relaxation with separated cuts (updates ``loop.bound``)."""
    history: list[float] = []
    for _ in range(max_rounds):
        if loop.out_of_time():
            return
        res = loop.session.solve(relax=True, time_limit=loop.left())
        if res.status == "infeasible" and loop.pruned:
            loop.bound = loop.inc_cost  # nothing better than the incumbent is left
            return
        if res.status != "optimal" or res.values is None:
            return
        loop.last_lp = res
        obj = float(res.objective)
        loop.bound = max(loop.bound, obj)
        if loop.lp_bound is None:
            loop.lp_bound = obj
        history.append(obj)
        if len(history) > stall_rounds:
            gain = history[-1] - history[-1 - stall_rounds]
            if gain <= stall_tol * abs(obj):
                return
        sets = separate_fractional(loop.model, res.values)
        if not sets:
            return
        loop.session.add_rows(*cut_rows(loop.model, sets))
        loop.cut_sets.extend(sets)
        loop.root_rounds += 1
        loop.root_cuts += len(sets)


def mip_loop(loop: CutLoop, mip_gap: float, warm_start: bool) -> tuple[bool, bool]:
    """Solve, cut, repeat. Returns ``(proven, timed_out)``.

    ``warm_start``: start every MIP from the incumbent; only for a session
    that takes a start (``loop.session.takes_warm_start``), others refuse it.
    """
    problem, model = loop.problem, loop.model
    L = problem.max_route_length
    while True:
        if loop.out_of_time():
            return False, True
        ws = None
        if warm_start:
            try:
                ws = model.values_from_routes(loop.incumbent)
            except ValueError:  # the incumbent uses a pruned arc
                ws = None
        res = loop.session.solve(
            relax=False, time_limit=loop.left(), mip_gap=mip_gap, warm_start=ws
        )
        loop.mip_rounds += 1
        loop.nodes += res.nodes or 0
        if res.status == "infeasible" and loop.pruned:
            loop.bound = max(loop.bound, loop.inc_cost)  # pruning kept only better points
            return True, False
        if res.status == "infeasible":
            raise MrtaError(
                f"{loop.session.version} reports the model infeasible, but a feasible "
                "allocation is known: solver failure"
            )
        if res.status == "error" and res.values is None:
            raise MrtaError(f"{loop.session.version} failed on the MILP (status error)")
        if res.bound is not None:
            loop.bound = max(loop.bound, res.bound)
        if res.values is None:
            return False, True
        dec = decode(model, res.values)
        if dec.feasible:
            loop.offer(dec.routes)
            if res.status == "optimal":
                # the bound is the solver's proven one (``res.bound``), never
                # its objective: "optimal" under an absolute tolerance proves
                # nothing relative (the caller checks the relative gap)
                return True, False
            return False, True
        loop.offer(improve_until(problem, repair(problem, dec), loop.deadline))
        sets = integer_cut_sets(dec, L)
        loop.session.add_rows(*cut_rows(model, sets))
        loop.mip_cuts += len(sets)
        if res.status != "optimal":
            return False, True


def prune_masks(loop: CutLoop) -> tuple[np.ndarray, np.ndarray] | None:
    """Reduced-cost fixing: the ``x``/``y`` columns a solution cheaper than the
    incumbent may still use, from the last root LP (``None`` if unavailable)."""
    res = loop.last_lp
    if res is None or res.reduced_costs is None or res.objective is None:
        return None
    model, rc = loop.model, res.reduced_costs
    slack = loop.inc_cost - float(res.objective) + OPTIMALITY_TOL * abs(loop.inc_cost)
    starts = np.zeros(model.x_col.shape, dtype=bool)
    arcs = np.zeros(model.y_col.shape, dtype=bool)
    has_x, has_y = model.x_col >= 0, model.y_col >= 0
    starts[has_x] = rc[model.x_col[has_x]] <= slack
    arcs[has_y] = rc[model.y_col[has_y]] <= slack
    return starts, arcs


def _restage(loop: CutLoop, formulation: str, setup: SolverSetup) -> CutLoop:
    """Rebuild ``formulation`` on the arcs left by reduced-cost fixing, with the cuts so far."""
    masks = prune_masks(loop)
    starts, arcs = masks if masks is not None else (None, None)
    model = build_model(loop.problem, formulation, starts=starts, arcs=arcs)
    session = setup.open(model)
    new = CutLoop(loop.problem, model, session, loop.deadline, loop.incumbent, loop.inc_cost)
    new.bound, new.lp_bound, new.pruned = loop.bound, loop.lp_bound, masks is not None
    new.root_rounds, new.root_cuts = loop.root_rounds, loop.root_cuts
    new.timings = dict(loop.timings)
    new.timings["kept_arcs"] = None if arcs is None else int(arcs.sum())
    new.timings["kept_starts"] = None if starts is None else int(starts.sum())
    if loop.cut_sets:
        session.add_rows(*cut_rows(model, loop.cut_sets))
        new.cut_sets = list(loop.cut_sets)
    return new


def start_loop(
    problem: Problem, formulation: str, setup: SolverSetup, time_limit: float | None
) -> CutLoop:
    """Build and load the model, with a greedy + local-search incumbent.

    With a ``time_limit`` the local search stops before a pass that would
    end past :data:`START_SHARE` of it
    (:func:`~mrta_opt.heuristics.local_search.improve_until`).
    """
    t0 = time.perf_counter()
    deadline = None if time_limit is None else t0 + float(time_limit)
    model = build_model(problem, formulation)
    t1 = time.perf_counter()
    session = setup.open(model)
    stop = None if time_limit is None else t0 + START_SHARE * float(time_limit)
    start = improve_until(problem, sequential_greedy(problem), stop)
    loop = CutLoop(problem, model, session, deadline, start, problem.total_cost(start))
    loop.timings["build_s"] = t1 - t0
    return loop


def info(loop: CutLoop, formulation: str, backend: str) -> dict[str, Any]:
    m = loop.model
    return {
        "solver": loop.session.version,
        "backend": backend,
        "formulation": formulation,
        "rows": m.n_rows,
        "columns": m.n_cols,
        "base_rows": m.n_base_rows,
        "nonzeros": m.nnz,
        "cuts": m.n_cuts,
        "root_rounds": loop.root_rounds,
        "root_cuts": loop.root_cuts,
        "mip_rounds": loop.mip_rounds,
        "mip_cuts": loop.mip_cuts,
        "nodes": loop.nodes,
        "lp_bound": loop.lp_bound,
        "root_bound": None if loop.bound == -math.inf else loop.bound,
        # cuts a branch-and-cut backend (scip) added inside its search
        **{f"{k}_cuts": v for k, v in getattr(loop.session, "last_cuts", {}).items()},
        **loop.timings,
    }


def root_stage(
    problem: Problem,
    formulation: str,
    setup: SolverSetup,
    time_limit: float | None,
    root_cuts: bool | None = None,
) -> CutLoop:
    """Load the model of ``formulation`` and run its root, as ``solve`` does.

    ``"load"``: the cheap DFJ root cut loop first, then, unless it already
    proves the incumbent, the load model on the arcs reduced-cost fixing
    keeps, with the cuts so far, and its own root cut loop. Other
    formulations: the model itself, with the root cut loop when
    ``root_cuts`` (default: only for ``"dfj"``). With the ``scip`` backend
    (and ``root_cuts`` left at ``None``) the DFJ root loop runs on HiGHS,
    whose LP re-solves are warm, and SCIP gets ``formulation`` on the arcs
    reduced-cost fixing keeps, with those cuts; it separates further cuts in
    its own search.

    Returns
    -------
    CutLoop
        Session, incumbent and root bound (``-inf`` if no LP was solved).
    """
    if setup.backend == "scip" and root_cuts is None:
        # root LP cut loop and reduced-cost fixing on HiGHS (warm LP re-solves),
        # then SCIP's branch-and-cut on the arcs left, with the cuts so far
        lp_setup = SolverSetup("highs", None, setup.threads, False)
        first = start_loop(problem, "dfj", lp_setup, time_limit)
        root_cut_loop(first)
        if proves(first):
            return first
        return _restage(first, formulation, setup)
    if formulation == "load":
        first = start_loop(problem, "dfj", setup, time_limit)
        root_cut_loop(first)
        if proves(first):
            return first  # the incumbent is already proven optimal
        loop = _restage(first, "load", setup)
        if root_cuts is not False:
            root_cut_loop(loop)
        return loop
    loop = start_loop(problem, formulation, setup, time_limit)
    if formulation == "dfj" if root_cuts is None else root_cuts:
        root_cut_loop(loop)
    return loop


def proves(loop: CutLoop) -> bool:
    """The bound meets the incumbent (relative tolerance :data:`OPTIMALITY_TOL`)."""
    return loop.bound >= loop.inc_cost - OPTIMALITY_TOL * abs(loop.inc_cost)
