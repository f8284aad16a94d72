"""bruteforce against a literal enumeration and a hand-checked optimum; greedy never below it."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import mrta_opt
from mrta_opt import Problem, ProblemTooLargeError, Status
from mrta_opt.heuristics import sequential_greedy
from mrta_opt.routing import insert_at, insertion_costs


def enumerate_optimum(p: Problem) -> float:
    """Every assignment of tasks to agents, every order: the literal brute force."""
    best = np.inf
    for owners in itertools.product(range(p.n_agents), repeat=p.n_tasks):
        groups = [[t for t in range(p.n_tasks) if owners[t] == a] for a in range(p.n_agents)]
        if any(len(g) > p.max_route_length for g in groups):
            continue
        cost = sum(
            min(p.route_cost(a, perm) for perm in itertools.permutations(g))
            for a, g in enumerate(groups)
        )
        best = min(best, cost)
    return best


def test_hand_checked_optimum():
    # Two agents on a line; tasks at 1, 2 (near agent 0) and 9 (near agent 1).
    p = Problem([[0, 0], [10, 0]], [[2, 0], [1, 0], [9, 0]], capacity=None)
    s = mrta_opt.solve(p, "bruteforce")
    assert s.status is Status.OPTIMAL
    assert s.cost == pytest.approx(2.0 + 1.0)
    assert s.routes == ((1, 0), (2,))
    # Capacity 1, agents at 0, 10, 20: one task each; the best is 1 + 8 + 11 (or 1 + 1 + 18).
    q = Problem([[0, 0], [10, 0], [20, 0]], [[2, 0], [1, 0], [9, 0]], capacity=1)
    assert mrta_opt.solve(q, "bruteforce").cost == pytest.approx(20.0)


@pytest.mark.parametrize("seed", range(12))
def test_bruteforce_equals_literal_enumeration(seed):
    rng = np.random.default_rng(seed)
    n_agents, n_tasks = int(rng.integers(1, 4)), int(rng.integers(0, 6))
    cap = [None, 1, 2, 3][seed % 4]
    if cap is not None and cap * n_agents < n_tasks:
        cap = None
    p = Problem(rng.uniform(0, 10, (n_agents, 2)), rng.uniform(0, 10, (n_tasks, 2)), cap)
    s = mrta_opt.solve(p, "bruteforce")
    assert s.cost == pytest.approx(enumerate_optimum(p), rel=1e-12, abs=1e-12)
    assert s.bound == pytest.approx(s.cost) and s.gap == pytest.approx(0.0)


@pytest.mark.parametrize("seed", range(25))
def test_greedy_is_never_below_bruteforce(seed):
    policy = ["loose", "tight", 2, None, "tight"][seed % 5]
    n_agents = 1 + seed % 4
    n_tasks = 4 + seed % 6
    if policy == 2 and 2 * n_agents < n_tasks:
        policy = "tight"
    p = mrta_opt.worlds.random_problem(n_agents, n_tasks, side=30, seed=seed, capacity=policy)
    exact = mrta_opt.solve(p, "bruteforce")
    greedy = mrta_opt.solve(p, "greedy")
    greedy.verify(p)
    exact.verify(p)
    assert greedy.cost >= exact.cost - 1e-9
    assert 0 < greedy.percent_optimality(exact.cost) <= 100 + 1e-9


def test_bruteforce_edge_cases():
    shared_start = Problem([[1, 1], [1, 1]], [[2, 2], [0, 0], [1, 3]], capacity=2)
    assert mrta_opt.solve(shared_start, "bruteforce").cost == pytest.approx(
        enumerate_optimum(shared_start)
    )
    many_agents = mrta_opt.worlds.random_problem(6, 3, seed=1)
    assert mrta_opt.solve(many_agents, "bruteforce").cost == pytest.approx(
        enumerate_optimum(many_agents)
    )
    empty = Problem([[0, 0]], [])
    assert mrta_opt.solve(empty, "bruteforce").routes == ((),)


def test_bruteforce_refuses_large_instances():
    p = mrta_opt.worlds.random_problem(3, 12, seed=0)
    with pytest.raises(ProblemTooLargeError, match="at most 11 tasks"):
        mrta_opt.solve(p, "bruteforce")


def test_insertion_kernel_matches_explicit_insertion():
    rng = np.random.default_rng(3)
    for _ in range(30):
        n_agents, n_tasks = int(rng.integers(1, 4)), int(rng.integers(1, 8))
        p = Problem(rng.random((n_agents, 2)), rng.random((n_tasks, 2)))
        order = rng.permutation(n_tasks)
        cuts = np.sort(rng.integers(0, n_tasks + 1, n_agents - 1))
        paths = [list(x) for x in np.split(order, cuts)]
        delta, pos = insertion_costs(p, paths)
        for a, path in enumerate(paths):
            for j in range(n_tasks):
                if j in path:
                    assert delta[a, j] == np.inf
                    continue
                base = p.route_cost(a, path)
                best = min(
                    p.route_cost(a, insert_at(path, j, q)) - base for q in range(len(path) + 1)
                )
                assert delta[a, j] == pytest.approx(best, abs=1e-12)
                assert p.route_cost(a, insert_at(path, j, pos[a, j])) - base == pytest.approx(best)


def test_greedy_takes_a_custom_score():
    p = mrta_opt.worlds.random_problem(3, 9, seed=4)

    def everything_to_agent_two(problem, agent, path, delta):
        return -delta + (1e6 if agent == 2 else 0.0)

    routes = sequential_greedy(p, everything_to_agent_two)
    assert routes[0] == () and routes[1] == () and sorted(routes[2]) == list(range(9))
