"""Set partitioning for tight capacities: ``solve(p, "milp", formulation="sp")``.

One column per (agent, route of at most ``L_t`` tasks), every task covered
once, every agent at most one route. Modules, one job each:

* :mod:`~mrta_opt.sp.arcs`: reduced arc costs under the duals, ng-memory;
* :mod:`~mrta_opt.sp.pricing`: the ng-route label DP;
* :mod:`~mrta_opt.sp.cuts`: rounded capacity and subset-row cuts
  (separation, coefficients);
* :mod:`~mrta_opt.sp.columns`: the column store and its row coefficients;
* :mod:`~mrta_opt.sp.master`: the LP master on HiGHS (warm re-solves) and
  the binary master over chosen columns;
* :mod:`~mrta_opt.sp.enumerate`: the elementary routes within a reduced-cost gap;
* :mod:`~mrta_opt.sp.run`: the state of one solve (deadline, incumbent, bound);
* :mod:`~mrta_opt.sp.root`: column generation with cuts;
* :mod:`~mrta_opt.sp.solver`: the driver (root, doubling-gap proof, fallback).
"""

from mrta_opt.sp.solver import MAX_COLUMNS, SpResult, solve_sp, sp_root_bound

__all__ = ["MAX_COLUMNS", "SpResult", "solve_sp", "sp_root_bound"]
