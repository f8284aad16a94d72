"""SCIP branch-and-cut backend: lazy subtour / rounded-capacity cuts inside the search."""

import math

import pytest

pytest.importorskip("pyscipopt")

from mrta_opt import Problem, lower_bound, solve
from mrta_opt.worlds import random_problem


def _close(a, b):
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-7)


def _tiny():
    out = [
        random_problem(a, t, seed=seed, capacity=cap)
        for cap in ("loose", "tight")
        for a, t, seed in ((1, 5, 0), (2, 7, 1), (3, 9, 2), (4, 10, 3))
    ]
    out.append(random_problem(3, 6, seed=5, capacity=2))
    out.append(random_problem(6, 5, seed=6, capacity=1))  # capacity 1: no y arcs
    out.append(Problem([[0, 0], [0, 0], [5, 5]], [[1, 1], [2, 2], [4, 5], [6, 6]], capacity=2))
    return out


@pytest.mark.parametrize("root_cuts", [None, False])
def test_scip_equals_bruteforce(root_cuts):
    for p in _tiny():
        s = solve(p, "milp", backend="scip", root_cuts=root_cuts)
        s.verify(p)
        assert s.status == "optimal" and _close(s.cost, solve(p, "bruteforce").cost), p
        assert s.info["formulation"] == "dfj" and s.info["backend"] == "scip"
        if root_cuts is False:  # nothing proven on HiGHS's root: SCIP solved it
            assert s.info["solver"].startswith("SCIP")
        assert s.bound is not None and s.bound <= s.cost + 1e-9


def test_lazy_cuts_do_the_work_without_root_cuts():
    # no root loop and no separation at the root's LP: only SCIP's search cuts
    p = random_problem(3, 12, seed=4, capacity="tight")
    s = solve(p, "milp", backend="scip", root_cuts=False)
    assert s.status == "optimal" and _close(s.cost, solve(p, "milp").cost)
    assert s.info["lazy_cuts"] + s.info["separated_cuts"] > 0 and s.info["cuts"] == 0


@pytest.mark.parametrize("root_cuts", [None, False])
def test_scip_equals_highs_on_tight_5x15_worlds(root_cuts):
    for seed in range(4):
        p = random_problem(5, 15, seed=seed, capacity="tight")
        assert p.capacity_binding
        s = solve(p, "milp", backend="scip", root_cuts=root_cuts)
        assert s.status == "optimal"
        assert _close(s.cost, solve(p, "milp").cost), p


def test_scip_explicit_formulations():
    p = random_problem(3, 9, seed=2, capacity="tight")
    best = solve(p, "bruteforce").cost
    for formulation in ("load", "flow", "mtz"):
        s = solve(p, "milp", backend="scip", formulation=formulation)
        assert s.status == "optimal" and _close(s.cost, best), formulation


def test_scip_time_limit_returns_verified_incumbent_and_bound():
    p = random_problem(12, 44, seed=2, capacity="tight")
    s = solve(p, "milp", backend="scip", time_limit=1.0, threads=1)
    s.verify(p)
    assert s.status in ("time_limit", "optimal")
    assert s.bound is not None and s.bound <= s.cost + 1e-9
    assert s.bound <= solve(p, "milp").cost + 1e-6


def test_scip_lower_bound_is_valid():
    p = random_problem(3, 9, seed=1, capacity="tight")
    opt = solve(p, "bruteforce").cost
    assert lower_bound(p, "lp", backend="scip") <= lower_bound(p, "lp+cuts", backend="scip")
    assert lower_bound(p, "lp+cuts", backend="scip") <= opt + 1e-7
