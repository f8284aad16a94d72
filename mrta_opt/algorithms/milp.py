"""``solve(problem, "milp", ...)``: the exact MILP on any backend (see :mod:`mrta_opt.cut_loop`)."""

from __future__ import annotations

import math
import time

from mrta_opt.backends.capabilities import solver_options
from mrta_opt.cut_loop import (
    OPTIMALITY_TOL,
    SolverSetup,
    mip_loop,
    normalise,
    proves,
    relative_gap,
    resolve_formulation,
    root_stage,
)
from mrta_opt.cut_loop import info as loop_info
from mrta_opt.milp_options import (
    SP_FORMULATION,
    WARM_START_AUTO,
    check_milp_options,
    check_sp_warm_start,
)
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
    warm_start: bool | str = WARM_START_AUTO,
    presolve: bool | None = None,
    max_columns: int | None = None,
) -> MethodResult:
    """Exact MILP (a cut loop around the solver) on HiGHS, Pyomo, cvxpy or PuLP/CBC.

    Parameters
    ----------
    problem : Problem
        The instance.
    formulation : {'auto', 'dfj', 'load', 'flow', 'mtz', 'sp'}
        Model variant (see :mod:`mrta_opt.formulation.build`), or ``"sp"``:
        set partitioning over routes, by column generation, rounded
        capacity cuts and reduced-cost route enumeration
        (:mod:`mrta_opt.sp`; HiGHS only), the fastest on tight capacities
        and slow on loose ones. ``"auto"`` (default): see
        :func:`~mrta_opt.cut_loop.resolve_formulation`; ``info["formulation"]``
        records the one used.
    backend : {'highs', 'pyomo', 'cvxpy', 'pulp', 'scip'}
        Modelling layer / solver interface.
    solver : str, optional
        Solver within the backend (pyomo: ``appsi_highs``, ``highs``, ``cbc``,
        ``glpk``; cvxpy: ``HIGHS``, ``SCIP``, ``GLPK_MI``, ``CBC``; pulp:
        ``CBC``, ``HiGHS``).
    time_limit : float, optional
        Seconds (finite, > 0) for the whole solve; the best incumbent is
        returned with status ``time_limit``, a bound and a gap.
    mip_gap : float
        Relative gap in ``[0, 1)`` at which the solver may stop (0: prove
        optimality). The status is ``optimal`` only when the proven relative
        gap ``(cost - bound) / cost`` is at most
        :data:`~mrta_opt.cut_loop.OPTIMALITY_TOL` (1e-6), at any scale of
        the coordinates (the model is solved in mission units, see
        :func:`~mrta_opt.cut_loop.normalise`); a run that stopped at
        ``mip_gap`` without closing the gap is ``feasible``.
    threads : int, optional
        Solver threads, an integer >= 1 (default: the solver's). A solver
        that runs one thread (``scip``; ``glpk`` and ``scip`` under Pyomo;
        ``SCIP``, ``GLPK_MI`` and ``CBC`` under cvxpy) takes only
        ``threads=1``; a larger count is refused.
    root_cuts : bool, optional
        Run the LP cut loop at the root (default: for ``dfj``, ``load`` and
        ``sp``, whose cuts are the rounded capacity cuts on the route LP).
    warm_start : {'auto', True, False}
        Give the MIP solves the best known routes (greedy at first).
        ``"auto"`` (default): where the backend and solver take a start
        (not ``pulp`` with ``HiGHS``, not ``cvxpy``, not Pyomo's ``glpk``
        and ``scip``); ``True``: always, refused where they take none;
        ``False``: never. ``info["warm_start_applied"]`` says whether the
        MIP solves (where any ran) were given the start. With ``formulation="sp"`` the route MIPs
        take a start only with presolve off: ``"auto"`` starts them only
        with ``presolve=False``, ``True`` turns presolve off when it is
        ``None`` and is refused with ``presolve=True``.
    presolve : bool, optional
        Presolve on (``True``) or off (``False``), refused by a backend and
        solver that cannot switch it (Pyomo's ``glpk``; cvxpy's ``GLPK_MI``
        and ``CBC``). ``None`` (default): off on backend ``highs`` for
        ``dfj``/``load`` (faster on these models, measured), the solver's
        default otherwise (for ``sp``, in its MIPs). ``info["presolve"]``
        records the setting: ``"on"``, ``"off"`` or ``"default"``.
    max_columns : int, optional
        ``formulation="sp"`` only (ignored otherwise): the most enumerated
        routes its final MIP may hold (default
        :data:`mrta_opt.sp.MAX_COLUMNS`, 20000). When more routes lie within
        the gap and the routes kept prove nothing, the ``load`` cut loop
        (``dfj`` on loose capacities) finishes the solve from the SP
        incumbent and bound; ``info["sp"]["fallback"]`` says so.

    What each backend and solver does with ``threads``, ``presolve``,
    ``warm_start``, ``mip_gap`` and ``time_limit`` is the table of
    :mod:`mrta_opt.backends.capabilities`;
    nothing asked for is dropped: a value is passed to the solver or
    refused before anything is built.

    Raises
    ------
    InvalidOptionError
        For any option of the wrong type or out of range, naming the option
        and the values it accepts (:func:`~mrta_opt.milp_options.check_milp_options`);
        for an explicit ``threads``, ``presolve`` or ``warm_start=True`` the
        backend and solver cannot honour, naming them and the option.
    """
    check_milp_options(
        formulation=formulation,
        backend=backend,
        solver=solver,
        time_limit=time_limit,
        mip_gap=mip_gap,
        threads=threads,
        root_cuts=root_cuts,
        warm_start=warm_start,
        presolve=presolve,
        max_columns=max_columns,
    )
    presolve = None if presolve is None else bool(presolve)
    if not isinstance(warm_start, str):
        warm_start = bool(warm_start)
    formulation = resolve_formulation(problem, formulation, backend)
    if formulation == SP_FORMULATION:  # also when "auto" picked it
        check_sp_warm_start(warm_start, presolve)
    if problem.n_tasks == 0:
        info = {"formulation": formulation, "backend": backend, "rows": 0, "columns": 0}
        info.update(_applied(False, presolve))
        return MethodResult(
            routes=[()] * problem.n_agents, status=Status.OPTIMAL, bound=0.0, info=info
        )
    if formulation == SP_FORMULATION:
        if warm_start is True and presolve is None:
            presolve = False  # its route MIPs take a start only with presolve off
        return _solve_sp(problem, time_limit, float(mip_gap), threads, root_cuts,
                         warm_start is not False, presolve, max_columns)  # fmt: skip
    if presolve is None and formulation in ("dfj", "load") and backend == "highs":
        presolve = False
    if warm_start == WARM_START_AUTO:
        warm_start = solver_options(backend, solver).warm_start
    t0 = time.perf_counter()
    # solve in units of the mission (see cut_loop.normalise): the same world
    # at any scale gives the same model, so the same routes and status
    unit, scale = normalise(problem)
    setup = SolverSetup(backend, solver, threads, presolve)
    loop = root_stage(unit, formulation, setup, time_limit, root_cuts)
    t1 = time.perf_counter()
    loop.timings["root_lp"] = None if loop.bound == -math.inf else loop.bound * scale
    if proves(loop):
        proven = True  # the root bound meets the incumbent
    else:
        proven, _timed_out = mip_loop(loop, float(mip_gap), warm_start)
    loop.timings["root_s"] = t1 - t0
    loop.timings["mip_s"] = time.perf_counter() - t1
    cost = problem.total_cost(loop.incumbent)
    bound = None if loop.bound == -math.inf else min(loop.bound * scale, cost)
    gap = relative_gap(cost, bound)
    if gap is not None and gap <= OPTIMALITY_TOL:
        status = Status.OPTIMAL  # a proven relative gap, whatever the solver said
    elif proven:
        status = Status.FEASIBLE  # stopped at mip_gap (or a solver claim the bound does not prove)
    else:
        status = Status.TIME_LIMIT
    info = loop_info(loop, formulation, backend)
    info["scale"] = scale
    info.update(_applied(warm_start, presolve))
    for key in ("lp_bound", "root_bound"):
        if info.get(key) is not None:
            info[key] = info[key] * scale
    return MethodResult(routes=loop.incumbent, status=status, bound=bound, info=info)


def _solve_sp(
    problem: Problem,
    time_limit: float | None,
    mip_gap: float,
    threads: int | None,
    root_cuts: bool | None,
    warm_start: bool,
    presolve: bool | None,
    max_columns: int | None,
) -> MethodResult:
    """``formulation="sp"``: the route formulation in mission units (:mod:`mrta_opt.sp`)."""
    from mrta_opt.sp import MAX_COLUMNS, solve_sp

    t0 = time.perf_counter()
    unit, scale = normalise(problem)
    res = solve_sp(
        unit,
        time_limit=time_limit,
        mip_gap=mip_gap,
        threads=threads,
        max_columns=MAX_COLUMNS if max_columns is None else int(max_columns),
        cuts=root_cuts is not False,
        warm_start=warm_start and presolve is False,  # the route MIPs: see solve_sp
        presolve=presolve,
        fallback_warm_start=warm_start,
    )
    cost = problem.total_cost(res.routes)
    bound = None if res.bound == -math.inf else min(res.bound * scale, cost)
    gap = relative_gap(cost, bound)
    if gap is not None and gap <= OPTIMALITY_TOL:
        status = Status.OPTIMAL
    elif res.stopped:
        status = Status.FEASIBLE  # stopped at mip_gap
    else:
        status = Status.TIME_LIMIT
    sp_info = dict(res.info)
    for key in ("lp_bound", "root_bound", "enumeration_gap"):
        if sp_info.get(key) is not None:
            sp_info[key] = sp_info[key] * scale
    info = {
        "solver": _highs_version(),
        "backend": "highs",
        "formulation": SP_FORMULATION,
        "columns": sp_info["columns"],
        "cuts": sp_info["cuts"] + sp_info.get("subset_rows", 0),
        "lp_bound": sp_info["lp_bound"],
        "root_bound": sp_info["root_bound"],
        "scale": scale,
        "total_s": time.perf_counter() - t0,
        # started: the route MIPs (presolve off only), or the fallback's, if it ran
        **_applied(warm_start and (presolve is False or sp_info["fallback"] is not None),
                   presolve),
        "sp": sp_info,
    }
    return MethodResult(routes=res.routes, status=status, bound=bound, info=info)


def _applied(warm_start: bool, presolve: bool | None) -> dict[str, object]:
    """The ``info`` entries saying what reached the solver: the warm start and presolve."""
    return {
        "warm_start_applied": bool(warm_start),
        "presolve": "default" if presolve is None else ("on" if presolve else "off"),
    }


def _highs_version() -> str:
    from mrta_opt.backends.highs import new_highs

    return f"HiGHS {new_highs().version()}"
