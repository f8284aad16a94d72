"""``method="pyvrp"``: best-known solutions at scale with PyVRP's iterated local search.

The open multi-depot problem maps onto PyVRP with one vehicle type per agent
(start depot at the agent), a shared dummy end depot reached at zero cost
(open routes), unit demand with capacity ``L_t`` and integer-scaled distances.
The scale is chosen from the longest distance so that the longest leg is
``TARGET_UNITS`` integers (a rounding error of at most 5e-8 of it) and a
whole solution stays far below PyVRP's integer limit
(``pyvrp.constants.MAX_VALUE``, 2**44, also used for the forbidden arcs).
The cost is recomputed in floats from the returned routes; with
``certify=True`` the gap is certified against ``lower_bound(p, "lp+cuts")``.
"""

from __future__ import annotations

import numpy as np

from mrta_opt.backends.base import require
from mrta_opt.cut_loop import OPTIMALITY_TOL, relative_gap
from mrta_opt.errors import InvalidOptionError, InvalidProblemError, MrtaError
from mrta_opt.problem import Problem
from mrta_opt.registry import (
    MethodResult,
    check_bool,
    check_int,
    check_number,
    register_method,
)
from mrta_opt.solution import Status

__all__ = ["solve_pyvrp"]

_DEMAND = 10_000  # unit demand, scaled so PyVRP's load penalty stays meaningful
_MAX_VALUE = 1 << 44  # pyvrp.constants.MAX_VALUE: the largest matrix entry PyVRP accepts
_NO_ARC = _MAX_VALUE  # forbidden arcs
TARGET_UNITS = 10**7  # integer length of the longest leg under the automatic scale
MIN_UNITS = 1_000  # a given scale must keep at least this resolution on the longest leg


def _integer_scale(problem: Problem, scale: float | None) -> float:
    """Distances become ``rint(d * scale)``: automatic, or a checked given scale.

    The longest leg maps to at most ``cap`` units, where ``cap`` keeps every
    solution (at most ``n_tasks + n_agents`` legs) 16 times below the
    forbidden-arc value, so no sum can reach PyVRP's limit.
    """
    longest = max(float(problem.agent_task_dist.max(initial=0.0)),
                  float(problem.task_task_dist.max(initial=0.0)))  # fmt: skip
    legs = problem.n_tasks + problem.n_agents + 1
    cap = _NO_ARC // (16 * legs)
    if longest == 0.0:
        return 1.0 if scale is None else scale
    if scale is None:
        return min(TARGET_UNITS, cap) / longest
    units = longest * scale
    if units > cap:
        raise InvalidOptionError(
            f"pyvrp: option scale={scale!r} is invalid: the longest distance ({longest:g}) "
            f"becomes {units:.3g} integer units, above {cap} (PyVRP's limit 2**44 over "
            f"{16 * legs} legs); accepted: None (automatic) or at most {cap / longest:.6g}"
        )
    if units < MIN_UNITS:
        raise InvalidOptionError(
            f"pyvrp: option scale={scale!r} is invalid: the longest distance ({longest:g}) "
            f"becomes {units:.3g} integer units, too coarse to rank routes; accepted: None "
            f"(automatic) or at least {MIN_UNITS / longest:.6g}"
        )
    return scale


def _xy(point: np.ndarray, origin: np.ndarray, scale: float) -> tuple[float, float]:
    x, y = np.rint((point - origin) * scale)
    return float(x), float(y)


@register_method("pyvrp")
def solve_pyvrp(
    problem: Problem,
    *,
    time_limit: float = 10.0,
    seed: int = 0,
    certify: bool = False,
    scale: float | None = None,
) -> MethodResult:
    """PyVRP (hybrid genetic / iterated local search) on the open multi-depot mapping.

    Parameters
    ----------
    problem : Problem
        The instance.
    time_limit : float
        Seconds of search, a finite number > 0.
    seed : int
        PyVRP's seed, in ``[0, 2**32)``.
    certify : bool
        Also compute ``lower_bound(problem, "lp+cuts")`` for a certified gap
        (expensive on hundreds of tasks); status ``optimal`` if it closes.
        The bound's time is not part of ``time_limit``.
    scale : float, optional
        Distances are ``round(d * scale)`` integers inside PyVRP. Default:
        chosen from the longest distance (it becomes ``TARGET_UNITS``), so
        the search does not depend on the units and cannot overflow. A given
        scale must keep the longest distance between ``MIN_UNITS`` and
        PyVRP's limit.

    Raises
    ------
    InvalidOptionError
        For an option of the wrong type or out of range, naming it.
    """
    w = "pyvrp"
    time_limit = check_number(w, "time_limit", time_limit, low=0.0, low_open=True)
    seed = check_int(w, "seed", seed, minimum=0)
    if seed >= 2**32:
        raise InvalidOptionError(f"pyvrp: option seed={seed!r} is invalid; accepted: [0, 2**32)")
    certify = check_bool(w, "certify", certify)
    if scale is not None:
        scale = check_number(w, "scale", scale, low=0.0, low_open=True)
    n_a, n_t, L = problem.n_agents, problem.n_tasks, problem.max_route_length
    if not problem.uniform_capacity:
        raise InvalidProblemError(
            "pyvrp: this adapter gives every vehicle one capacity; this problem has "
            "per-agent capacities (use method='milp')"
        )
    if n_t == 0:
        return MethodResult(routes=[()] * n_a, status=Status.OPTIMAL, bound=0.0)
    pyvrp = require("pyvrp", "pyvrp", "method 'pyvrp'")
    from pyvrp.stop import MaxRuntime

    scale = _integer_scale(problem, scale)
    # Locations only label the nodes (the matrices below are what PyVRP uses);
    # shifted and scaled like the distances so their size is bounded too.
    origin = np.vstack([problem.agents, problem.tasks]).min(axis=0)
    m = pyvrp.Model()
    starts = [m.add_depot(m.add_location(*_xy(pt, origin, scale))) for pt in problem.agents]
    end = m.add_depot(m.add_location(0.0, 0.0))
    for a in range(n_a):
        m.add_vehicle_type(1, capacity=[L * _DEMAND], start_depot=starts[a], end_depot=end)
    for pt in problem.tasks:
        m.add_client(m.add_location(*_xy(pt, origin, scale)), delivery=[_DEMAND])
    # locations: agents 0..n_a-1, end depot n_a, tasks n_a+1..
    n = n_a + 1 + n_t
    D = np.full((n, n), _NO_ARC, dtype=np.int64)
    c0 = n_a + 1
    D[:n_a, c0:] = np.rint(problem.agent_task_dist * scale)
    D[c0:, c0:] = np.rint(problem.task_task_dist * scale)
    D[:, n_a] = 0  # into the dummy end depot for free: open routes
    np.fill_diagonal(D, 0)
    data = m.data().replace(distance_matrices=[D], duration_matrices=[np.zeros_like(D)])
    result = pyvrp.solve(data, MaxRuntime(float(time_limit)), seed=int(seed), display=False)
    best = result.best
    if not best.is_feasible():
        raise MrtaError("PyVRP found no feasible solution within the time limit")
    routes: list[tuple[int, ...]] = [()] * n_a
    for route in best.routes():
        visits = tuple(int(v.idx) for v in route.schedule() if v.is_client())
        routes[int(route.vehicle_type())] = visits
    info = {"solver": "PyVRP", "scale": scale, "iterations": result.num_iterations}
    bound = None
    status = Status.FEASIBLE
    if certify:
        from mrta_opt.bounds import lower_bound

        # a bound above the cost is solver noise: the cost is the tightest bound then
        bound = min(lower_bound(problem, "lp+cuts"), problem.total_cost(routes))
        cost = problem.total_cost(routes)
        if relative_gap(cost, bound) <= OPTIMALITY_TOL:
            status = Status.OPTIMAL
    return MethodResult(routes=routes, status=status, bound=bound, info=info)
