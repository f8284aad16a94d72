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

``formulation="auto"`` (the default) is ``"load"`` when the capacity is
tight -- at most ``ceil(N_t / N_a) + 2`` (:data:`LOAD_SLACK`): the DFJ root
first, then the capacity-indexed model on the arcs reduced-cost fixing
keeps -- and ``"dfj"`` otherwise, including capacities that bind only
loosely (:func:`resolve_formulation`, :func:`root_stage`). The registered
method is :mod:`mrta_opt.algorithms.milp`; :func:`mrta_opt.lower_bound`
(:mod:`mrta_opt.bounds`) uses the same root.
"""

from __future__ import annotations

import math
import numbers
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mrta_opt.backends.base import BACKENDS, Session, open_session, remaining
from mrta_opt.errors import InvalidOptionError, MrtaError
from mrta_opt.formulation import (
    FORMULATIONS,
    build_model,
    cut_rows,
    decode,
    integer_cut_sets,
    separate_fractional,
)
from mrta_opt.formulation.decode import Decoded
from mrta_opt.formulation.model import MilpModel
from mrta_opt.heuristics.insertion import sequential_greedy
from mrta_opt.heuristics.local_search import improve_routes
from mrta_opt.problem import Problem
from mrta_opt.routing import insertion_costs

__all__ = [
    "FORMULATION_CHOICES",
    "LOAD_SLACK",
    "MODEL_SCALE",
    "OPTIMALITY_TOL",
    "SolverSetup",
    "capacity_tight",
    "check_milp_options",
    "check_options",
    "info",
    "mip_loop",
    "mission_scale",
    "normalise",
    "proves",
    "relative_gap",
    "repair",
    "resolve_formulation",
    "root_cut_loop",
    "root_stage",
    "start_loop",
]

#: what ``formulation=`` accepts: ``"auto"`` and the model variants
FORMULATION_CHOICES: tuple[str, ...] = ("auto", *FORMULATIONS)
Routes = tuple[tuple[int, ...], ...]


#: ``"auto"`` uses ``"load"`` only while the capacity is at most this many
#: tasks above ``ceil(N_t / N_a)``, the fewest per agent any allocation needs
#: (see :func:`resolve_formulation` for the measurement behind it)
LOAD_SLACK = 2

#: relative gap at or below which an incumbent counts as proven optimal; every
#: tolerance of the loop is relative to the incumbent's cost, never absolute
OPTIMALITY_TOL = 1e-6

#: the model is solved in units where the greedy start costs this much (see
#: :func:`normalise`), so the solvers' absolute tolerances (HiGHS
#: ``mip_abs_gap`` 1e-6, feasibility 1e-7) stay ~1e-9 of the objective at any
#: coordinate scale
MODEL_SCALE = 1000.0

#: an offered allocation replaces the incumbent only when cheaper by this fraction
_IMPROVE_TOL = 1e-12


def resolve_formulation(problem: Problem, formulation: str, backend: str = "highs") -> str:
    """The formulation ``formulation="auto"`` stands for on ``problem``, else ``formulation``.

    ``"auto"`` is ``"load"`` (the capacity-indexed model, built on the arcs
    the DFJ root leaves) when the capacity is tight::

        N_t > L  and  L <= ceil(N_t / N_a) + LOAD_SLACK      (LOAD_SLACK = 2)

    and ``"dfj"`` otherwise: when the capacity does not bind
    (:attr:`Problem.capacity_binding` is false) and also when it binds only
    loosely, where few capacity cuts are needed, the 2-index model is
    small and the load model (one copy of every arc per load level, up to
    L) only costs time. With ``backend="scip"`` it is always ``"dfj"``:
    SCIP's branch-and-cut separates the capacity cuts inside its search
    (:mod:`mrta_opt.backends.scip`). The rule reads only ``N_t``, ``N_a``
    and ``L``: cheap and deterministic.

    Measured (``c = ceil(N_t / N_a)``; HiGHS, ``threads=1``, 60 s cap, one
    solve at a time on a shared 2-core machine; the 8 worlds of
    ``validation_set(n, 8)``, N_t in [2n, 4n]; median / max s, timeouts)::

        python benchmarks/bench_auto_formulation.py --sizes 10,20 --worlds 8

        agents  L       dfj                  load
        10      c+1     3.88 / 28.1   0      0.79 / 2.08   0
        10      c+2     0.27 / 22.3   0      0.18 / 6.74   0
        10      2c      0.06 / 0.18   0      0.12 / 0.37   0
        10      3c      0.05 / 0.07   0      0.13 / 0.27   0
        10      N_t-1   0.06 / 0.07   0      0.42 / 2.12   0
        20      c+1     60.0 / 60.3   5      7.32 / 35.7   0
        20      c+2     3.32 / 60.1   2      1.91 / 16.9   0
        20      2c      0.29 / 6.44   0      2.18 / 4.09   0
        20      3c      0.21 / 1.82   0      0.82 / 3.41   0
        20      N_t-1   0.17 / 0.26   0      5.30 / 60.1   1

    ``load`` wins at ``L <= c + 2``, by far on the hard worlds (the dfj
    timeouts); from ``2c`` on (``c + 3`` or more when ``c >= 3``) dfj is
    faster on most worlds and never times out. At ``c = 2``, ``2c = c + 2``
    and load was faster there too (20x40, L = 4: 2.8 s against 6.4 s).

    Raises
    ------
    InvalidOptionError
        For an unknown formulation, naming the available ones.
    """
    if not problem.uniform_capacity:
        # per-agent route limits: only the flow and load models bound each agent's route
        if formulation == "auto":
            return "load" if capacity_tight(problem) else "flow"
        if formulation in ("dfj", "mtz"):
            raise InvalidOptionError(
                f"formulation {formulation!r} knows one capacity for all agents; this "
                "problem has per-agent capacities: use 'load', 'flow' or 'auto'"
            )
    if formulation == "auto":
        return "load" if capacity_tight(problem) and backend != "scip" else "dfj"
    if formulation not in FORMULATIONS:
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


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_))


def check_options(time_limit: float | None, mip_gap: float) -> None:
    """Raise :class:`InvalidOptionError` for a bad ``time_limit`` or ``mip_gap``.

    ``time_limit`` must be ``None`` or a finite number of seconds above 0
    (not a bool); ``mip_gap`` a number in ``[0, 1)`` (not a bool).
    """
    if time_limit is not None and not (
        _is_real(time_limit) and math.isfinite(time_limit) and time_limit > 0
    ):
        raise InvalidOptionError(
            "time_limit must be None (no limit) or a finite number of seconds > 0, "
            f"got {time_limit!r}"
        )
    if not (_is_real(mip_gap) and math.isfinite(mip_gap) and 0 <= mip_gap < 1):
        raise InvalidOptionError(f"mip_gap must be a number in [0, 1), got {mip_gap!r}")


def check_milp_options(
    *,
    formulation: Any = "auto",
    backend: Any = "highs",
    solver: Any = None,
    time_limit: Any = None,
    mip_gap: Any = 0.0,
    threads: Any = None,
    root_cuts: Any = None,
    warm_start: Any = True,
    presolve: Any = None,
) -> None:
    """Check every option of ``solve(p, "milp", ...)`` before anything is built.

    Parameters
    ----------
    formulation, backend, solver, time_limit, mip_gap, threads, root_cuts, warm_start, presolve
        As for :func:`mrta_opt.algorithms.milp.solve_milp`.

    Raises
    ------
    InvalidOptionError
        Naming the option and the values it accepts.
    """
    if not isinstance(formulation, str) or formulation not in FORMULATION_CHOICES:
        raise InvalidOptionError(
            f"unknown formulation {formulation!r}; "
            f"available formulations: {', '.join(FORMULATION_CHOICES)}"
        )
    if not isinstance(backend, str) or backend not in BACKENDS:
        raise InvalidOptionError(
            f"unknown backend {backend!r}; available backends: {', '.join(BACKENDS)}"
        )
    if solver is not None and not isinstance(solver, str):
        raise InvalidOptionError(f"solver must be None or a solver name (str), got {solver!r}")
    check_options(time_limit, mip_gap)
    if threads is not None and not (
        isinstance(threads, numbers.Integral)
        and not isinstance(threads, (bool, np.bool_))
        and threads >= 1
    ):
        raise InvalidOptionError(
            f"threads must be None (the solver's default) or an integer >= 1, got {threads!r}"
        )
    for name, value, optional in (
        ("root_cuts", root_cuts, True),
        ("warm_start", warm_start, False),
        ("presolve", presolve, True),
    ):
        if not (isinstance(value, bool) or (optional and value is None)):
            accepted = "True, False or None" if optional else "True or False"
            raise InvalidOptionError(f"{name} must be {accepted}, got {value!r}")


def mission_scale(problem: Problem) -> float:
    """The length unit the MILP is solved in: the greedy start costs :data:`MODEL_SCALE` in it.

    Unit-free: scaling every coordinate by ``f`` scales the result by ``f``
    (up to rounding), because the greedy start is computed on the problem
    divided by its bounding-box diagonal. Falls back to the diagonal when
    the greedy start costs nothing, and to 1 for a world that is one point.
    """
    points = np.vstack([problem.agents, problem.tasks])
    diag = float(np.hypot(*(points.max(axis=0) - points.min(axis=0))))
    if not (math.isfinite(diag) and diag > 0):
        return 1.0
    unit = problem.scaled(diag)
    start = unit.total_cost(sequential_greedy(unit))
    if not (math.isfinite(start) and start > 0):
        return diag
    return diag * start / MODEL_SCALE


def normalise(problem: Problem) -> tuple[Problem, float]:
    """``(problem / scale, scale)`` with ``scale = mission_scale(problem)``.

    The routes of the normalised problem are routes of ``problem``; its
    costs and bounds times ``scale`` are those of ``problem``.
    """
    scale = mission_scale(problem)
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
        HiGHS presolve on/off (``None``: the solver's default).
    """

    backend: str = "highs"
    solver: str | None = None
    threads: int | None = None
    presolve: bool | None = None

    def open(self, model: MilpModel) -> Session:
        """Load ``model`` into a new session of this backend."""
        session = open_session(model, self.backend, solver=self.solver, threads=self.threads)
        if self.backend == "highs" and self.presolve is not None:
            session.options["presolve"] = "on" if self.presolve else "off"
        return session


@dataclass
class _Loop:
    """State of a cut loop: incumbent, bound, counters."""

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
        return remaining(self.deadline, time.perf_counter())

    def out_of_time(self) -> bool:
        return self.deadline is not None and time.perf_counter() >= self.deadline

    def offer(self, routes: Routes) -> None:
        cost = self.problem.total_cost(routes)
        if cost < self.inc_cost - _IMPROVE_TOL * abs(self.inc_cost):
            self.incumbent, self.inc_cost = routes, cost


def root_cut_loop(
    loop: _Loop, max_rounds: int = 100, stall_rounds: int = 5, stall_tol: float = 1e-5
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


def mip_loop(loop: _Loop, mip_gap: float, warm_start: bool) -> tuple[bool, bool]:
    """Solve, cut, repeat. Returns ``(proven, timed_out)``."""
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
        loop.offer(improve_routes(problem, repair(problem, dec)))
        sets = integer_cut_sets(dec, L)
        loop.session.add_rows(*cut_rows(model, sets))
        loop.mip_cuts += len(sets)
        if res.status != "optimal":
            return False, True


def prune_masks(loop: _Loop) -> tuple[np.ndarray, np.ndarray] | None:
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


def _restage(loop: _Loop, formulation: str, setup: SolverSetup) -> _Loop:
    """Rebuild ``formulation`` on the arcs left by reduced-cost fixing, with the cuts so far."""
    masks = prune_masks(loop)
    starts, arcs = masks if masks is not None else (None, None)
    model = build_model(loop.problem, formulation, starts=starts, arcs=arcs)
    session = setup.open(model)
    new = _Loop(loop.problem, model, session, loop.deadline, loop.incumbent, loop.inc_cost)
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
) -> _Loop:
    """Build and load the model, with a greedy + local-search incumbent."""
    t0 = time.perf_counter()
    deadline = None if time_limit is None else t0 + float(time_limit)
    model = build_model(problem, formulation)
    t1 = time.perf_counter()
    session = setup.open(model)
    start = improve_routes(problem, sequential_greedy(problem))
    loop = _Loop(problem, model, session, deadline, start, problem.total_cost(start))
    loop.timings["build_s"] = t1 - t0
    return loop


def info(loop: _Loop, formulation: str, backend: str) -> dict[str, Any]:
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
) -> _Loop:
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
    _Loop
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


def proves(loop: _Loop) -> bool:
    """The bound meets the incumbent (relative tolerance :data:`OPTIMALITY_TOL`)."""
    return loop.bound >= loop.inc_cost - OPTIMALITY_TOL * abs(loop.inc_cost)
