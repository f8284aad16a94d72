"""Per-agent capacities on Problem: validation, value semantics, and every method."""

from __future__ import annotations

import itertools
import pickle

import numpy as np
import pytest

import mrta_opt
import mrta_opt.io
from mrta_opt import Problem
from mrta_opt.errors import InvalidOptionError, InvalidProblemError, InvalidSolutionError
from mrta_opt.solution import check_routes as verify


def _tiny() -> Problem:
    rng = np.random.default_rng(3)
    return Problem(rng.random((3, 2)) * 10, rng.random((5, 2)) * 10, 3, capacities=[0, 2, 3])


def _exhaustive(problem: Problem) -> float:
    """Optimum by enumeration (assignment of tasks to agents, then every order)."""
    n_a, n_t = problem.n_agents, problem.n_tasks
    best = np.inf
    for owners in itertools.product(range(n_a), repeat=n_t):
        groups = [[t for t in range(n_t) if owners[t] == a] for a in range(n_a)]
        if any(len(g) > problem.route_limits[a] for a, g in enumerate(groups)):
            continue
        cost = sum(
            min(problem.route_cost(a, list(p)) for p in itertools.permutations(g)) if g else 0.0
            for a, g in enumerate(groups)
        )
        best = min(best, cost)
    return float(best)


def test_limits_and_validation() -> None:
    p = _tiny()
    assert p.route_limits.tolist() == [0, 2, 3]
    assert p.max_route_length == 3 and not p.uniform_capacity and p.capacity_binding
    assert Problem([[0, 0], [1, 1]], [[1, 0]], 2, capacities=[2, 2]).uniform_capacity
    with pytest.raises(InvalidProblemError, match="need a capacity"):
        Problem([[0, 0]], [[1, 0]], None, capacities=[1])
    with pytest.raises(InvalidProblemError, match=r"\[0, capacity=2\]"):
        Problem([[0, 0]], [[1, 0]], 2, capacities=[3])
    with pytest.raises(InvalidProblemError, match="one per agent"):
        Problem([[0, 0]], [[1, 0]], 2, capacities=[1, 1])
    with pytest.raises(InvalidProblemError, match="sum to 1 < 2 tasks"):
        Problem([[0, 0], [1, 1]], [[1, 0], [2, 0]], 2, capacities=[1, 0])


def test_value_semantics_and_io(tmp_path) -> None:
    p = _tiny()
    same = Problem(p.agents, p.tasks, 3, capacities=[0, 2, 3])
    plain = Problem(p.agents, p.tasks, 3)
    assert p == same and hash(p) == hash(same) and p != plain
    assert pickle.loads(pickle.dumps(p)) == p
    assert p.scaled(2.0).route_limits.tolist() == [0, 2, 3]
    mrta_opt.io.save(p, tmp_path / "p.json")
    assert mrta_opt.io.load(tmp_path / "p.json") == p
    assert "capacities=[0, 2, 3]" in repr(p)


def test_verify_reads_each_agents_limit() -> None:
    p = _tiny()
    with pytest.raises(InvalidSolutionError, match="agent 0 does 1 tasks, above capacity 0"):
        verify(p, [(0,), (1, 2), (3, 4)])
    verify(p, [(), (0, 1), (2, 3, 4)])
    with pytest.raises(InvalidSolutionError, match="agent 1 does 3 tasks, above capacity 2"):
        verify(p, [(), (0, 1, 2), (3, 4)])


@pytest.mark.parametrize("formulation", ["auto", "load", "flow"])
def test_milp_is_exact(formulation: str) -> None:
    p = _tiny()
    sol = mrta_opt.solve(p, "milp", formulation=formulation)
    assert sol.status.value == "optimal"
    assert sol.cost == pytest.approx(_exhaustive(p), rel=1e-6)
    assert len(sol.routes[0]) == 0


@pytest.mark.parametrize("method", ["greedy", "cbba"])
def test_heuristics_respect_limits(method: str) -> None:
    p = _tiny()
    sol = mrta_opt.solve(p, method)  # verified on return
    assert all(len(r) <= lim for r, lim in zip(sol.routes, p.route_limits))


@pytest.mark.parametrize("improve", ["trade", "search"])
@pytest.mark.parametrize("seed", range(6))
def test_phase3_group_moves_and_search_respect_each_agents_limit(improve: str, seed: int) -> None:
    # cycles, chains and ruin-and-recreate move tasks between three or more agents:
    # each receiving route must stay within its own agent's limit, not the largest
    rng = np.random.default_rng(seed)
    n_a, n_t = 6, 16
    limits = rng.integers(1, 5, size=n_a)
    limits[0] = n_t  # one roomy agent, so the limits are unequal and feasible
    p = Problem(rng.random((n_a, 2)) * 50, rng.random((n_t, 2)) * 50, n_t, capacities=limits)
    sol = mrta_opt.solve(p, "cbba", improve=improve, seed=seed)  # verified on return
    assert all(len(r) <= lim for r, lim in zip(sol.routes, p.route_limits))


def test_methods_that_know_one_capacity_refuse() -> None:
    p = _tiny()
    with pytest.raises(InvalidProblemError, match="per-agent"):
        mrta_opt.solve(p, "bruteforce")
    for f in ("dfj", "mtz"):
        with pytest.raises(InvalidOptionError, match="per-agent"):
            mrta_opt.solve(p, "milp", formulation=f)
