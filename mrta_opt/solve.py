"""``solve``: one call for every method, always returning a verified Solution."""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

from mrta_opt.algorithms import get_method
from mrta_opt.errors import InvalidSolutionError
from mrta_opt.problem import Problem, require_problem
from mrta_opt.registry import MethodResult
from mrta_opt.solution import Solution

__all__ = ["solve"]


def solve(problem: Problem, method: str, **options: Any) -> Solution:
    """Solve ``problem`` with a registered method.

    Parameters
    ----------
    problem : Problem
        The instance.
    method : str
        A name from :func:`mrta_opt.methods`, e.g. ``"greedy"``.
    **options
        The method's options (see ``mrta-opt methods``); unknown ones are rejected.

    Returns
    -------
    Solution
        Verified against ``problem``; ``cost`` recomputed from the routes and
        ``runtime_s`` the wall time including model building.

    Raises
    ------
    UnknownMethodError
        If ``method`` is not registered.
    InvalidOptionError
        If an option is not one the method takes.

    Notes
    -----
    Safe to call from several threads. Solves of a method registered as not
    thread-safe (``milp`` with ``backend="pyomo"``) run one at a time; the
    time spent waiting for another such solve is not part of ``runtime_s``.
    """
    require_problem("solve", problem)
    spec = get_method(method)
    spec.check_option_names(options)
    with spec.lock_for(options):  # methods that are not thread-safe run one at a time
        start = time.perf_counter()
        result = spec.func(problem, **options)
        runtime = time.perf_counter() - start
    if not isinstance(result, MethodResult):
        raise TypeError(f"method {method!r} returned {type(result).__name__}, not MethodResult")
    if not isinstance(result.info, Mapping):
        raise InvalidSolutionError(
            f"method {method!r} returned info of type {type(result.info).__name__}, not a mapping"
        )
    solution = Solution.from_routes(
        problem,
        result.routes,
        result.status,
        bound=result.bound,
        method=method,
        iterations=result.iterations,
        messages=result.messages,
        runtime_s=runtime,
        info=dict(result.info),
    )
    solution.verify(problem)
    return solution
