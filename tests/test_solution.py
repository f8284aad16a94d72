"""Solution construction, verification and percent optimality."""

from __future__ import annotations

import dataclasses

import pytest

import mrta_opt
from mrta_opt import InvalidSolutionError, Problem, Solution, Status


@pytest.fixture
def problem() -> Problem:
    return Problem([[0, 0], [10, 0]], [[1, 0], [2, 0], [9, 0], [8, 0]], capacity=2)


def test_from_routes_recomputes_cost(problem):
    s = Solution.from_routes(problem, [[0, 1], [2, 3]])
    assert s.cost == pytest.approx(2.0 + 2.0)
    assert s.routes == ((0, 1), (2, 3))
    assert s.status is Status.FEASIBLE and s.status == "feasible"
    s.verify(problem)


@pytest.mark.parametrize(
    "routes, message",
    [
        ([[0, 1], [2]], "not assigned"),
        ([[0, 1], [2, 2]], "twice"),
        ([[0, 1], [1, 2, 3]], "above capacity"),
        ([[0, 1], [2, 1]], "agents 0 and 1"),
        ([[0, 1, 2, 3]], "2 agents"),
        ([[0, 1], [2, 7]], "out of range"),
        ([[0, -1], [2, 3]], "out of range"),
        ([[0, 1.5], [2, 3]], "non-integer"),
    ],
)
def test_invalid_routes_are_named(problem, routes, message):
    with pytest.raises(InvalidSolutionError, match=message):
        Solution.from_routes(problem, routes)


def test_verify_catches_tampered_solution(problem):
    s = Solution.from_routes(problem, [[0, 1], [2, 3]])
    with pytest.raises(InvalidSolutionError, match="stored cost"):
        dataclasses.replace(s, cost=s.cost - 1).verify(problem)
    with pytest.raises(InvalidSolutionError, match="not assigned"):
        dataclasses.replace(s, routes=((0,), (2, 3))).verify(problem)
    other = Problem([[0, 0]], [[1, 0]], None)
    with pytest.raises(InvalidSolutionError, match="agents"):
        s.verify(other)


def test_bound_gives_gap_and_percent_optimality(problem):
    s = Solution.from_routes(problem, [[1, 0], [3, 2]], bound=3.0)
    assert s.cost == pytest.approx(2.0 + 1.0 + 2.0 + 1.0)
    assert s.gap == pytest.approx((6.0 - 3.0) / 6.0)
    assert s.percent_optimality(4.0) == pytest.approx(100 * 4.0 / 6.0)
    with pytest.raises(ValueError):
        s.percent_optimality(float("nan"))


def test_zero_cost_solution_is_fully_optimal():
    p = Problem([[0, 0]], [[0, 0]], None)
    s = mrta_opt.solve(p, "greedy")
    assert s.cost == 0.0 and s.percent_optimality(0.0) == 100.0


def test_assignment_and_summary(problem):
    s = Solution.from_routes(problem, [[0, 1], [2, 3]], method="x")
    assert s.assignment.tolist() == [0, 0, 1, 1]
    assert "cost=4.0000" in s.summary()


def test_plot_draws_routes(problem):
    import matplotlib

    matplotlib.use("Agg")
    s = mrta_opt.solve(problem, "greedy")
    ax = s.plot(problem)
    assert len(ax.lines) == 2
    import matplotlib.pyplot as plt

    plt.close("all")


def test_an_unknown_task_is_named_before_capacity():
    p = Problem([[0, 0]], [[1, 0], [2, 0], [3, 0]], capacity=3)
    with pytest.raises(InvalidSolutionError, match="task 999, out of range"):
        Solution.from_routes(p, [[0, 1, 2, 999]])
