"""Results do not depend on the units: a world scaled by 1e-9 .. 1e9 solves the same.

Solver tolerances are absolute, so a MILP solved in raw units can report
``optimal`` with a 3.3 % gap at 1e-7. The MILP is therefore solved in mission
units (:func:`mrta_opt.cut_loop.normalise`) and ``optimal`` needs a proven
*relative* gap. The property: every method gives the same routes and the
same status for ``f * world`` at every factor ``f``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import mrta_opt
from mrta_opt import InvalidOptionError, Problem, solve, worlds
from mrta_opt.cut_loop import OPTIMALITY_TOL
from mrta_opt.formulation.scale import milp_unit

FACTORS = (1e-9, 1e-6, 1e-3, 1.0, 1e3, 1e6, 1e9)
FORMULATIONS = ("auto", "dfj", "load", "flow", "mtz")


def scaled(p: Problem, f: float) -> Problem:
    return Problem(p.agents * f, p.tasks * f, capacity=p.capacity)


def small_worlds() -> list[Problem]:
    """Bruteforce-sized worlds, capacities loose and tight, plus the issue's example."""
    out = [worlds.random_problem(3, 7, seed=2, capacity=3)]  # the issue's world
    rng = np.random.default_rng(8)
    for seed in range(3):
        n_a = int(rng.integers(2, 4))
        n_t = int(rng.integers(4, 9))
        cap = ("tight", "loose", None)[seed]
        out.append(worlds.random_problem(n_a, n_t, seed=100 + seed, capacity=cap))
    return out


def same_everywhere(p: Problem, method: str, **options) -> None:
    """Routes and status of ``method`` agree at every scale; costs scale with ``f``."""
    base = solve(p, method, **options)
    for f in FACTORS:
        s = solve(scaled(p, f), method, **options)
        where = f"{method} {options} at scale {f:g}"
        assert s.routes == base.routes, where
        assert s.status == base.status, where
        assert math.isclose(s.cost, base.cost * f, rel_tol=1e-9), where
        if s.bound is not None:
            assert s.gap is not None and s.gap <= max(OPTIMALITY_TOL, base.gap or 0) + 1e-12


def test_issue_example_is_optimal_at_every_scale():
    b = worlds.random_problem(3, 7, seed=2, capacity=3)
    exact = solve(b, "bruteforce").cost
    for f in FACTORS:
        s = solve(scaled(b, f), "milp")
        assert s.status == "optimal"
        assert s.gap is not None and s.gap <= OPTIMALITY_TOL
        assert math.isclose(s.cost, exact * f, rel_tol=1e-9), f


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_milp_highs_unit_free(formulation):
    for p in small_worlds():
        exact = solve(p, "bruteforce")
        same_everywhere(p, "milp", formulation=formulation)
        s = solve(scaled(p, 1e-7), "milp", formulation=formulation)
        assert s.status == "optimal" and math.isclose(s.cost, exact.cost * 1e-7, rel_tol=1e-6)


@pytest.mark.parametrize("formulation", ("auto", "dfj"))
def test_milp_unit_free_5x15(formulation):
    for seed, cap in ((1, 4), (2, None)):
        same_everywhere(
            worlds.random_problem(5, 15, seed=seed, capacity=cap), "milp", formulation=formulation
        )


@pytest.mark.parametrize("backend", ("pulp", "pyomo", "cvxpy", "scip"))
def test_milp_other_backends_unit_free(backend):
    if backend not in mrta_opt.backends.available_backends():
        pytest.skip(f"{backend} not installed")
    p = worlds.random_problem(3, 7, seed=2, capacity=3)
    exact = solve(p, "bruteforce")
    for f in (1e-9, 1.0, 1e9):
        s = solve(scaled(p, f), "milp", backend=backend)
        assert s.status == "optimal", (backend, f)
        assert s.routes == exact.routes and math.isclose(s.cost, exact.cost * f, rel_tol=1e-6)


@pytest.mark.parametrize("method", ("greedy", "bruteforce"))
def test_baselines_unit_free(method):
    for p in small_worlds():
        same_everywhere(p, method)
    if method == "greedy":
        same_everywhere(worlds.random_problem(5, 15, seed=3, capacity="tight"), method)


def test_cbba_unit_free():
    # holds because the tie tolerance is relative and the warped constant scale-free
    for p in [*small_worlds(), worlds.random_problem(5, 15, seed=3, capacity="tight")]:
        same_everywhere(p, "cbba")
        same_everywhere(p, "cbba", graph="line")


@pytest.mark.parametrize("relaxation", ("assignment", "lp", "lp+cuts"))
def test_lower_bound_unit_free(relaxation):
    p = worlds.random_problem(3, 7, seed=2, capacity=3)
    base = mrta_opt.lower_bound(p, relaxation)
    exact = solve(p, "bruteforce").cost
    for f in FACTORS:
        b = mrta_opt.lower_bound(scaled(p, f), relaxation)
        assert math.isclose(b, base * f, rel_tol=1e-6), (relaxation, f)
        assert b <= exact * f * (1 + 1e-9)


def test_milp_unit_is_equivariant():
    p = worlds.random_problem(4, 9, seed=5, capacity="tight")
    s = milp_unit(p)
    for f in FACTORS:
        assert math.isclose(milp_unit(scaled(p, f)), s * f, rel_tol=1e-9)
    one_point = Problem([[2.0, 3.0]], [[2.0, 3.0]])
    assert milp_unit(one_point) == 1.0
    assert solve(one_point, "milp").status == "optimal"


# -- milp / lower_bound option checks ------------------------------------------------
BAD_MILP = [
    ("threads", "x"),
    ("threads", 0),
    ("threads", -2),
    ("threads", 1.5),
    ("threads", True),
    ("time_limit", True),
    ("time_limit", math.nan),
    ("time_limit", math.inf),
    ("time_limit", 0),
    ("time_limit", -1.0),
    ("time_limit", "5"),
    ("mip_gap", "0.1"),
    ("mip_gap", None),
    ("mip_gap", True),
    ("mip_gap", -0.1),
    ("mip_gap", 1.0),
    ("mip_gap", math.nan),
    ("formulation", "mtzz"),
    ("formulation", 3),
    ("formulation", ["dfj"]),
    ("formulation", None),
    ("backend", "gurobi"),
    ("backend", ["highs"]),
    ("backend", None),
    ("solver", 5),
    ("root_cuts", 1),
    ("root_cuts", "yes"),
    ("warm_start", None),
    ("warm_start", 0),
    ("presolve", "off"),
]


@pytest.mark.parametrize(("name", "value"), BAD_MILP)
def test_milp_rejects_bad_option_values(name, value):
    p = worlds.random_problem(2, 4, seed=0)
    empty = Problem([[0.0, 0.0]], [])
    for q in (p, empty):  # checked before anything else, even with nothing to solve
        with pytest.raises(InvalidOptionError, match=name):
            solve(q, "milp", **{name: value})


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("time_limit", True),
        ("time_limit", math.inf),
        ("formulation", 3),
        ("backend", [1]),
        ("solver", 2),
        ("relaxation", 5),
        ("relaxation", "lpp"),
    ],
)
def test_lower_bound_rejects_bad_option_values(name, value):
    p = worlds.random_problem(2, 4, seed=0)
    with pytest.raises(InvalidOptionError, match=name):
        if name == "relaxation":
            mrta_opt.lower_bound(p, value)
        else:
            mrta_opt.lower_bound(p, **{name: value})


def test_milp_accepts_good_option_values():
    p = worlds.random_problem(2, 4, seed=0)
    for opts in (
        {"threads": 1},
        {"threads": np.int64(1)},
        {"time_limit": 5},
        {"time_limit": np.float64(2.5)},
        {"mip_gap": 0},
        {"mip_gap": 0.01},
        {"root_cuts": False, "warm_start": False, "presolve": True},
    ):
        assert solve(p, "milp", **opts).status in ("optimal", "feasible")
