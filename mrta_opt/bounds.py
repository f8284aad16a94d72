"""``mrta_opt.lower_bound``: assignment, LP and LP-after-cuts bounds.

The solver layer loads on the first call, so importing this module stays light.
"""

from __future__ import annotations

import math

import numpy as np

from mrta_opt.errors import InvalidOptionError, MrtaError
from mrta_opt.problem import Problem, require_problem

__all__ = ["RELAXATIONS", "assignment_bound", "lower_bound"]

RELAXATIONS: tuple[str, ...] = ("assignment", "lp", "lp+cuts", "sp")


def lower_bound(
    problem: Problem,
    relaxation: str = "lp+cuts",
    *,
    formulation: str = "auto",
    backend: str = "highs",
    solver: str | None = None,
    time_limit: float | None = None,
) -> float:
    """A valid lower bound on the optimal cost of ``problem``.

    Parameters
    ----------
    problem : Problem
        The instance.
    relaxation : {'assignment', 'lp', 'lp+cuts', 'sp'}
        ``"assignment"``: every task gets a distinct cheapest predecessor
        (degree rows only, a linear assignment); ``"lp"``: the LP relaxation
        of ``formulation``; ``"lp+cuts"``: the root of ``solve(p, "milp")``
        with that formulation, the strongest: the LP after the cut loop
        (subtour and rounded-capacity cuts); for ``"load"``, the DFJ root
        loop, then the load model on the arcs reduced-cost fixing keeps, cut
        again; ``"sp"``: ``"lp+cuts"`` of ``formulation="sp"``.
    formulation : {'auto', 'dfj', 'load', 'flow', 'mtz', 'sp'}
        Model whose LP is used; ``"auto"`` (default) as for
        ``solve(p, "milp")`` (:func:`mrta_opt.cut_loop.resolve_formulation`).
        ``"sp"``: the route LP by column generation over ng-routes (a
        Lagrangian bound if stopped early), with rounded capacity cuts for
        ``"lp+cuts"``.
    backend, solver : str
        As for ``solve(p, "milp", ...)``.
    time_limit : float, optional
        Stop the cut loop early; the bound stays valid.

    Returns
    -------
    float
        Never above the optimum (up to the LP solver's tolerance, ~1e-9).

    Raises
    ------
    InvalidOptionError
        For an unknown relaxation, formulation or backend, a solver that is
        not a name, or a time limit that is not a finite number > 0; or, with
        ``"assignment"``, any of ``formulation``, ``backend``, ``solver`` and
        ``time_limit`` given (it solves no LP, so it reads none of them).

    Examples
    --------
    >>> from mrta_opt import worlds
    >>> p = worlds.random_problem(3, 9, seed=0)
    >>> lower_bound(p, "assignment") <= lower_bound(p, "lp+cuts")
    True
    """
    from mrta_opt import cut_loop
    from mrta_opt.milp_options import SP_FORMULATION, check_milp_options

    require_problem("lower_bound", problem)
    if not isinstance(relaxation, str) or relaxation not in RELAXATIONS:
        raise InvalidOptionError(
            f"unknown relaxation {relaxation!r}; available relaxations: {', '.join(RELAXATIONS)}"
        )
    check_milp_options(
        formulation=formulation, backend=backend, solver=solver, time_limit=time_limit
    )
    if relaxation == "assignment":
        unread = {"formulation": (formulation, "auto"), "backend": (backend, "highs"),
                  "solver": (solver, None), "time_limit": (time_limit, None)}  # fmt: skip
        given = [f"{k}={v!r}" for k, (v, default) in unread.items() if v != default]
        if given:
            raise InvalidOptionError(
                f"relaxation 'assignment' is a linear assignment that solves no LP, so it does "
                f"not read {', '.join(given)}; leave {'them' if len(given) > 1 else 'it'} out, "
                "or ask for relaxation 'lp' or 'lp+cuts'"
            )
    if relaxation == "sp":
        if formulation not in ("auto", SP_FORMULATION):
            raise InvalidOptionError(
                "relaxation 'sp' is the root of formulation 'sp'; got "
                f"formulation={formulation!r} (leave it at 'auto', or ask for 'lp+cuts')"
            )
        relaxation, formulation = "lp+cuts", SP_FORMULATION
        check_milp_options(formulation=formulation, backend=backend, solver=solver)
    formulation = cut_loop.resolve_formulation(problem, formulation, backend)
    if problem.n_tasks == 0:
        return 0.0
    # in mission units (as solve(p, "milp") does), so the bound is unit-free
    unit, scale = cut_loop.normalise(problem)
    if relaxation == "assignment":
        return assignment_bound(unit) * scale
    if formulation == SP_FORMULATION:
        from mrta_opt.sp import sp_root_bound

        bound, inc_cost = sp_root_bound(unit, time_limit=time_limit, cuts=relaxation == "lp+cuts")
        if bound == -math.inf:
            raise MrtaError("HiGHS did not solve the route LP relaxation")
        return float(min(bound, inc_cost)) * scale
    setup = cut_loop.SolverSetup(backend, solver)
    if relaxation == "lp":
        loop = cut_loop.start_loop(unit, formulation, setup, time_limit)
        res = loop.session.solve(relax=True, time_limit=loop.left())
        if res.status != "optimal" or res.objective is None:
            raise MrtaError(
                f"{loop.session.version} did not solve the LP relaxation ({res.status})"
            )
        return float(min(res.objective, loop.inc_cost)) * scale
    loop = cut_loop.root_stage(unit, formulation, setup, time_limit, root_cuts=True)
    if loop.bound == -math.inf:
        within = "" if time_limit is None else f" within time_limit={time_limit:g} s"
        raise MrtaError(f"{loop.session.version} did not solve the LP relaxation{within}")
    # with pruned arcs the bound holds for allocations cheaper than the incumbent
    return float(min(loop.bound, loop.inc_cost)) * scale


def assignment_bound(problem: Problem) -> float:
    """Each task takes its cheapest distinct predecessor (agent or other task)."""
    from scipy.optimize import linear_sum_assignment

    n_t = problem.n_tasks
    if n_t == 0:
        return 0.0
    # a task is not its own predecessor: a cost above any allocation's (unit-free)
    big = 2.0 * (problem.agent_task_dist.sum() + problem.task_task_dist.sum()) + 1.0
    pred = np.hstack([problem.agent_task_dist.T, problem.task_task_dist + big * np.eye(n_t)])
    r, c = linear_sum_assignment(pred)
    return float(pred[r, c].sum())
