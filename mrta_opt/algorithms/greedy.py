"""``solve(problem, "greedy")``: centralised sequential greedy insertion."""

from __future__ import annotations

from mrta_opt.heuristics.insertion import sequential_greedy
from mrta_opt.problem import Problem
from mrta_opt.registry import MethodResult, register_method

__all__ = ["solve_greedy"]


@register_method("greedy")
def solve_greedy(problem: Problem) -> MethodResult:
    """Centralised sequential greedy insertion (cheapest insertion first)."""
    return MethodResult(routes=sequential_greedy(problem))
