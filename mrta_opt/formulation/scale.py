"""The MILP's unit of length: the one every model is solved and exported in.

A model whose costs are distances is ill-conditioned when the coordinates
are tiny or huge: at 1e-9 every cost is below the solvers' absolute
tolerances (HiGHS ``mip_abs_gap`` 1e-6, ``small_matrix_value`` 1e-9) and a
file read by a plain solver returns a route 30-80 % above the optimum. The
model is therefore built in *mission units*, where the greedy start costs
:data:`MODEL_SCALE`; the objective times :func:`milp_unit` is the total
distance. ``solve(p, "milp")`` solves in this unit
(:func:`mrta_opt.cut_loop.normalise`), so the solvers' tolerances stay
about 1e-9 of the objective at any coordinate scale, and an exported model
is the model the toolkit solves.
"""

from __future__ import annotations

import math

import numpy as np

from mrta_opt.heuristics.insertion import sequential_greedy
from mrta_opt.problem import Problem

__all__ = ["MODEL_SCALE", "milp_unit"]

#: the greedy start costs this much in mission units
MODEL_SCALE = 1000.0


def milp_unit(problem: Problem) -> float:
    """The length of one mission unit: the greedy start costs :data:`MODEL_SCALE` units.

    Unit-free: scaling every coordinate by ``f`` scales the result by ``f``
    (up to rounding), because the greedy start is computed on the problem
    divided by its bounding-box diagonal. Falls back to the diagonal when
    the greedy start costs nothing, and to 1 for a world that is one point.

    Parameters
    ----------
    problem : Problem
        The instance.

    Returns
    -------
    float
        A positive, finite length: a distance ``d`` is ``d / milp_unit``
        mission units.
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
