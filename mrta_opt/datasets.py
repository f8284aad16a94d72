"""The Dataset container: many problems, each method's solutions, and optimal costs.

Building one (solving every world, resumably) is :mod:`mrta_opt.dataset_builder`.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from mrta_opt.errors import DataFormatError
from mrta_opt.problem import Problem
from mrta_opt.solution import Solution

__all__ = ["Dataset"]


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
        """Check lengths and that every stored solution fits its problem.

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
        for method, sols in self.solutions.items():
            if len(sols) != n:
                raise DataFormatError(
                    f"dataset {self.name!r}: method {method!r} has {len(sols)} solutions "
                    f"for {n} problems"
                )
            for k, (problem, sol) in enumerate(zip(self.problems, sols)):
                if sol is None:
                    continue
                try:
                    sol.verify(problem)
                except Exception as exc:
                    raise DataFormatError(
                        f"dataset {self.name!r}: solution of method {method!r} for "
                        f"problem {k} does not fit it: {exc}"
                    ) from None

    def add_solutions(self, method: str, solutions: Sequence[Solution | None]) -> None:
        """Store one solution (or ``None``) per problem under ``method``."""
        self.solutions[method] = list(solutions)
        self.validate()
