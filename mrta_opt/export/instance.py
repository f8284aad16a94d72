"""What an export writes: a problem and, where there is one, its solution."""

from __future__ import annotations

from typing import Any

from mrta_opt.errors import InvalidOptionError, InvalidSolutionError
from mrta_opt.io import SolvedInstance
from mrta_opt.problem import Problem, require_problem
from mrta_opt.solution import Solution

__all__ = ["split_instance"]


def split_instance(obj: Any, problem: Problem | None = None) -> tuple[Problem, Solution | None]:
    """``(problem, solution or None)`` from a Problem, a SolvedInstance or a Solution + problem.

    Raises
    ------
    InvalidSolutionError
        For a Solution without ``problem`` or one that does not fit it.
    InvalidOptionError
        For anything else (a ``TypeError``).
    """
    if isinstance(obj, SolvedInstance):
        return obj.problem, obj.solution
    if isinstance(obj, Problem):
        return obj, None
    if isinstance(obj, Solution):
        if problem is None:
            raise InvalidSolutionError(
                "a Solution needs its problem: pass problem=, or a SolvedInstance"
            )
        obj.verify(require_problem("export (problem=...)", problem))
        return problem, obj
    raise InvalidOptionError(
        f"expected a Problem, Solution or SolvedInstance, got {type(obj).__name__}"
    )
