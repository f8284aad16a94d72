"""``solve(problem, "milp", ...)``: the exact MILP on any backend (see :mod:`mrta_opt.cut_loop`)."""

from __future__ import annotations

import math
import time

from mrta_opt.cut_loop import (
    SolverSetup,
    check_options,
    mip_loop,
    proves,
    resolve_formulation,
    root_stage,
)
from mrta_opt.cut_loop import info as loop_info
from mrta_opt.problem import Problem
from mrta_opt.registry import MethodResult, register_method
from mrta_opt.solution import Status

__all__ = ["solve_milp"]


@register_method("milp")
def solve_milp(
    problem: Problem,
    *,
    formulation: str = "auto",
    backend: str = "highs",
    solver: str | None = None,
    time_limit: float | None = None,
    mip_gap: float = 0.0,
    threads: int | None = None,
    root_cuts: bool | None = None,
    warm_start: bool = True,
    presolve: bool | None = None,
) -> MethodResult:
    """Exact MILP (a cut loop around the solver) on HiGHS, Pyomo, cvxpy or PuLP/CBC.

    Parameters
    ----------
    problem : Problem
        The instance.
    formulation : {'auto', 'dfj', 'load', 'flow', 'mtz'}
        Model variant (see :mod:`mrta_opt.formulation.build`). ``"auto"``
        (default): ``"load"`` when the capacity is tight (at most
        ``ceil(N_t / N_a) + 2``), else ``"dfj"`` (see
        :func:`resolve_formulation`); ``info["formulation"]``
        records the one used.
    backend : {'highs', 'pyomo', 'cvxpy', 'pulp', 'scip'}
        Modelling layer / solver interface.
    solver : str, optional
        Solver within the backend (pyomo: ``appsi_highs``, ``highs``, ``cbc``,
        ``glpk``; cvxpy: ``HIGHS``, ``SCIP``, ``GLPK_MI``, ``CBC``; pulp:
        ``CBC``, ``HiGHS``).
    time_limit : float, optional
        Seconds for the whole solve; the best incumbent is returned with
        status ``time_limit``, a bound and a gap.
    mip_gap : float
        Relative gap at which the solver may stop (0: prove optimality).
        With ``mip_gap > 0`` the status is ``feasible`` unless the gap closed.
    threads : int, optional
        Solver threads.
    root_cuts : bool, optional
        Run the LP cut loop at the root (default: for ``dfj`` and ``load``).
    warm_start : bool
        Give the solver the best known routes (greedy at first).
    presolve : bool, optional
        HiGHS presolve; default off for ``dfj``/``load`` (faster on these
        models, measured), the solver's default otherwise.
    """
    formulation = resolve_formulation(problem, formulation, backend)
    check_options(time_limit, mip_gap)
    if problem.n_tasks == 0:
        return MethodResult(
            routes=[()] * problem.n_agents,
            status=Status.OPTIMAL,
            bound=0.0,
            info={"formulation": formulation, "backend": backend, "rows": 0, "columns": 0},
        )
    if presolve is None and formulation in ("dfj", "load"):
        presolve = False
    t0 = time.perf_counter()
    setup = SolverSetup(backend, solver, threads, presolve)
    loop = root_stage(problem, formulation, setup, time_limit, root_cuts)
    t1 = time.perf_counter()
    loop.timings["root_lp"] = None if loop.bound == -math.inf else loop.bound
    if proves(loop):
        proven = True  # the root bound meets the incumbent
    else:
        proven, _timed_out = mip_loop(loop, float(mip_gap), warm_start)
    loop.timings["root_s"] = t1 - t0
    loop.timings["mip_s"] = time.perf_counter() - t1
    cost = loop.inc_cost
    bound = None if loop.bound == -math.inf else min(loop.bound, cost)
    closed = bound is not None and cost - bound <= 1e-6 * max(1.0, abs(cost))
    if (proven and mip_gap == 0) or closed:
        status = Status.OPTIMAL
        bound = cost if proven and mip_gap == 0 and bound is None else bound
    elif proven:
        status = Status.FEASIBLE
    else:
        status = Status.TIME_LIMIT
    info = loop_info(loop, formulation, backend)
    return MethodResult(routes=loop.incumbent, status=status, bound=bound, info=info)
