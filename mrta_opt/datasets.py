"""The Dataset container: many problems, each method's solutions, and optimal costs.

Building one (solving every world, resumably) is :mod:`mrta_opt.dataset_builder`.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from mrta_opt.errors import DataFormatError, InvalidOptionError
from mrta_opt.problem import Problem
from mrta_opt.solution import Solution, Status

__all__ = ["COST_RTOL", "Dataset", "check_optimal_cost", "reference_cost"]

#: relative tolerance between costs that should agree (a proven optimum has a
#: relative gap of at most 1e-6, so two exact methods may differ by that much)
COST_RTOL = 2e-6


def _known(solutions: Iterable[Solution | None]) -> list[Solution]:
    return [s for s in solutions if s is not None]


def check_optimal_cost(
    problem: Problem, optimal_cost: Any, solutions: Iterable[Solution | None] = ()
) -> None:
    """Check a stored optimal cost of ``problem`` against what else is known.

    Parameters
    ----------
    problem : Problem
        The world.
    optimal_cost : float or None
        The stored optimum (``None``: unknown).
    solutions : iterable of Solution or None
        Stored solutions of ``problem`` (any method).

    Raises
    ------
    DataFormatError
        If ``optimal_cost`` is not ``None`` or a finite number ``>= 0``; is
        more than :data:`COST_RTOL` (relative) above a stored solution's cost
        (a feasible allocation cheaper than the optimum), below a stored
        solution's lower bound or below the assignment lower bound of the
        problem; or differs from the cost of a stored solution with status
        ``optimal``. Without ``optimal_cost``, stored ``optimal`` solutions
        must agree with each other and with the other solutions and bounds
        the same way.
    """
    sols = _known(solutions)
    if optimal_cost is not None:
        if (
            isinstance(optimal_cost, bool)
            or not isinstance(optimal_cost, numbers.Real)
            or not math.isfinite(optimal_cost)
            or optimal_cost < 0
        ):
            raise DataFormatError(
                f"optimal cost must be a finite number >= 0 or None, got {optimal_cost!r}"
            )
        claims = [(float(optimal_cost), "the stored optimal cost")]
    else:
        claims = []
    claims += [
        (s.cost, f"the cost of a proven optimum ({s.method or 'unnamed method'})")
        for s in sols
        if s.status == Status.OPTIMAL
    ]
    if not claims:
        return
    lowest = min((s.cost, s.method or "unnamed method") for s in sols) if sols else None
    bounds = [(s.bound, s.method or "unnamed method") for s in sols if s.bound is not None]
    highest_bound = max(bounds) if bounds else None
    from mrta_opt.bounds import assignment_bound

    floor = assignment_bound(problem)
    first, first_what = claims[0]
    for value, what in claims:
        if lowest is not None and value > lowest[0] * (1 + COST_RTOL):
            raise DataFormatError(
                f"{what} {value!r} is above the cost {lowest[0]!r} of a stored "
                f"{lowest[1]} solution: it is not optimal"
            )
        if highest_bound is not None and value < highest_bound[0] * (1 - COST_RTOL):
            raise DataFormatError(
                f"{what} {value!r} is below the lower bound {highest_bound[0]!r} "
                f"proven by a stored {highest_bound[1]} solution"
            )
        if value < floor * (1 - COST_RTOL):
            raise DataFormatError(
                f"{what} {value!r} is below the assignment lower bound {floor!r} of its "
                "problem: no allocation costs that little"
            )
        if not math.isclose(value, first, rel_tol=COST_RTOL, abs_tol=0.0):
            raise DataFormatError(f"{what} {value!r} differs from {first_what} {first!r}")


def reference_cost(
    optimal_cost: float | None, solutions: Iterable[Solution | None] = ()
) -> tuple[float | None, str]:
    """The cost to measure solutions of one world against, and what it is.

    The lowest of: the stored optimum, the cost of every given solution.
    It is ``"optimal"`` when a proven optimum (the stored one, or a solution
    with status ``optimal``) attains it (within :data:`COST_RTOL`),
    ``"best"`` when only unproven solutions do (a stored optimum that a
    fresh solution beats is not an optimum), ``"none"`` when nothing is
    known. So ``percent_optimality`` against it never exceeds 100 and a
    fresh proven optimum is never ranked below a stored one.

    Parameters
    ----------
    optimal_cost : float or None
        The dataset's stored optimal cost for the world.
    solutions : iterable of Solution or None
        Solutions of that world found now (any methods).

    Returns
    -------
    cost : float or None
    kind : {'optimal', 'best', 'none'}
    """
    sols = _known(solutions)
    proven = [s.cost for s in sols if s.status == Status.OPTIMAL]
    if optimal_cost is not None:
        proven.append(float(optimal_cost))
    costs = proven + [s.cost for s in sols]
    if not costs:
        return None, "none"
    ref = min(costs)
    if proven and min(proven) <= ref * (1 + COST_RTOL):
        return ref, "optimal"
    return ref, "best"


@dataclass
class Dataset:
    """A named collection of problems with solutions and optimal costs.

    Attributes
    ----------
    name : str
        What the set is (e.g. ``"paper-validation-20"``).
    problems : list of Problem
        The worlds.
    optimal_costs : list of float or None
        Proven optimal (or best known) cost per problem, ``None`` if unknown.
    solutions : dict of str to list of (Solution or None)
        Per method name, one entry per problem.
    metadata : dict
        How the set was made (generator, seed, capacity policy, ...).
    """

    name: str
    problems: list[Problem]
    optimal_costs: list[float | None] = field(default_factory=list)
    solutions: dict[str, list[Solution | None]] = field(default_factory=dict)
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.problems = list(self.problems)
        if not self.optimal_costs:
            self.optimal_costs = [None] * len(self.problems)
        self.validate()

    def __repr__(self) -> str:
        methods = ", ".join(self.solutions) or "none"
        known = sum(c is not None for c in self.optimal_costs)
        return (
            f"Dataset(name={self.name!r}, problems={len(self.problems)}, "
            f"optimal_costs_known={known}, methods=[{methods}])"
        )

    def __len__(self) -> int:
        return len(self.problems)

    def __iter__(self) -> Iterator[Problem]:
        return iter(self.problems)

    def validate(self) -> None:
        """Check lengths, that every stored solution fits its problem, and the optimal costs.

        Every optimal cost must pass :func:`check_optimal_cost` against the
        solutions stored for its problem.

        Raises
        ------
        DataFormatError
            Naming the method and problem index that do not fit.
        """
        n = len(self.problems)
        if len(self.optimal_costs) != n:
            raise DataFormatError(
                f"dataset {self.name!r}: {len(self.optimal_costs)} optimal costs for {n} problems"
            )
        for k, problem in enumerate(self.problems):
            if not isinstance(problem, Problem):
                raise DataFormatError(
                    f"dataset {self.name!r}: problem {k} is a {type(problem).__name__}, "
                    "not a Problem"
                )
        for method, sols in self.solutions.items():
            if len(sols) != n:
                raise DataFormatError(
                    f"dataset {self.name!r}: method {method!r} has {len(sols)} solutions "
                    f"for {n} problems"
                )
            for k, (problem, sol) in enumerate(zip(self.problems, sols)):
                if sol is None:
                    continue
                if not isinstance(sol, Solution):
                    raise DataFormatError(
                        f"dataset {self.name!r}: entry {k} of method {method!r} is a "
                        f"{type(sol).__name__}, not a Solution (or None)"
                    )
                try:
                    sol.verify(problem)
                except Exception as exc:
                    raise DataFormatError(
                        f"dataset {self.name!r}: solution of method {method!r} for "
                        f"problem {k} does not fit it: {exc}"
                    ) from None
        for k, (problem, cost) in enumerate(zip(self.problems, self.optimal_costs)):
            try:
                check_optimal_cost(problem, cost, (s[k] for s in self.solutions.values()))
            except DataFormatError as exc:
                raise DataFormatError(f"dataset {self.name!r}: problem {k}: {exc}") from None

    def add_solutions(self, method: str, solutions: Sequence[Solution | None]) -> None:
        """Store one solution (or ``None``) per problem under ``method``.

        The whole dataset is validated with the new solutions first; if they
        are refused, the dataset is left exactly as it was (an earlier list
        under ``method`` included).

        Parameters
        ----------
        method : str
            The method (or row label) to store them under; replaces what was
            stored under it.
        solutions : sequence of Solution or None
            One entry per problem, in problem order.

        Raises
        ------
        InvalidOptionError
            If ``method`` is not a string or ``solutions`` is not a sequence.
        DataFormatError
            If the solutions do not fit the problems (count, routes, costs) or
            the stored optimal costs (see :meth:`validate`).
        """
        if not isinstance(method, str):
            raise InvalidOptionError(f"add_solutions: method must be a str, got {method!r}")
        if isinstance(solutions, (str, bytes)) or not isinstance(solutions, Sequence):
            raise InvalidOptionError(
                "add_solutions: solutions must be a sequence of one Solution (or None) per "
                f"problem, got {type(solutions).__name__}"
            )
        stored = self.solutions
        new = list(solutions)
        self.solutions = {**stored, method: new}  # validated on a copy of the dict
        try:
            self.validate()
        finally:
            self.solutions = stored  # the same dict object as before
        stored[method] = new
