"""``method="pyvrp"``: best-known solutions at scale with PyVRP's iterated local search.

The open multi-depot problem maps onto PyVRP with one vehicle type per agent
(start depot at the agent), a shared dummy end depot reached at zero cost
(open routes), unit demand with capacity ``L_t`` and integer-scaled distances.
The cost is recomputed in floats from the returned routes; with
``certify=True`` the gap is certified against ``lower_bound(p, "lp+cuts")``.
"""

from __future__ import annotations

import numpy as np

from mrta_opt.backends.base import require
from mrta_opt.errors import InvalidOptionError, MrtaError
from mrta_opt.problem import Problem
from mrta_opt.registry import MethodResult, register_method
from mrta_opt.solution import Status

__all__ = ["solve_pyvrp"]

_DEMAND = 10_000  # unit demand, scaled so PyVRP's load penalty stays meaningful
_NO_ARC = 10**12


@register_method("pyvrp")
def solve_pyvrp(
    problem: Problem,
    *,
    time_limit: float = 10.0,
    seed: int = 0,
    certify: bool = False,
    scale: float = 1e4,
) -> MethodResult:
    """PyVRP (hybrid genetic / iterated local search) on the open multi-depot mapping.

    Parameters
    ----------
    problem : Problem
        The instance.
    time_limit : float
        Seconds of search.
    seed : int
        PyVRP's seed.
    certify : bool
        Also compute ``lower_bound(problem, "lp+cuts")`` for a certified gap
        (expensive on hundreds of tasks); status ``optimal`` if it closes.
    scale : float
        Distances are ``round(d * scale)`` integers inside PyVRP.
    """
    if not time_limit or time_limit <= 0:
        raise InvalidOptionError(f"time_limit must be a positive number, got {time_limit!r}")
    n_a, n_t, L = problem.n_agents, problem.n_tasks, problem.max_route_length
    if n_t == 0:
        return MethodResult(routes=[()] * n_a, status=Status.OPTIMAL, bound=0.0)
    pyvrp = require("pyvrp", "pyvrp", "method 'pyvrp'")
    from pyvrp.stop import MaxRuntime

    m = pyvrp.Model()
    starts = [m.add_depot(m.add_location(float(x), float(y))) for x, y in problem.agents]
    end = m.add_depot(m.add_location(0.0, 0.0))
    for a in range(n_a):
        m.add_vehicle_type(1, capacity=[L * _DEMAND], start_depot=starts[a], end_depot=end)
    for x, y in problem.tasks:
        m.add_client(m.add_location(float(x), float(y)), delivery=[_DEMAND])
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

        bound = lower_bound(problem, "lp+cuts")
        cost = problem.total_cost(routes)
        if cost - bound <= 1e-6 * max(1.0, cost):
            status = Status.OPTIMAL
    return MethodResult(routes=routes, status=status, bound=bound, info=info)
