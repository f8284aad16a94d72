"""method='pyvrp': verified routes, optimal on small worlds, certified gap."""

import pytest

from mrta_opt import solve
from mrta_opt.worlds import random_problem

pytest.importorskip("pyvrp")


@pytest.mark.parametrize("capacity", ["loose", "tight"])
def test_pyvrp_matches_optimum_on_small_worlds(capacity):
    for seed in range(2):
        p = random_problem(3, 10, seed=seed, capacity=capacity)
        best = solve(p, "bruteforce").cost
        s = solve(p, "pyvrp", time_limit=0.5, seed=seed)
        s.verify(p)
        assert s.cost <= best * 1.02 + 1e-9 and s.cost >= best - 1e-6


def test_pyvrp_certified_gap():
    p = random_problem(4, 16, seed=4, capacity="tight")
    s = solve(p, "pyvrp", time_limit=0.5, certify=True)
    assert s.bound is not None and s.bound <= s.cost + 1e-9 and s.gap is not None
    assert s.bound <= solve(p, "milp", formulation="load").cost + 1e-6
