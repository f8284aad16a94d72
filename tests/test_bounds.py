"""lower_bound: every relaxation is valid, lp+cuts is the strongest."""

import math

import pytest

from mrta_opt import Problem, lower_bound, solve
from mrta_opt.errors import InvalidOptionError
from mrta_opt.worlds import random_problem

TOL = 1e-7


@pytest.mark.parametrize("capacity", ["loose", "tight", 3])
def test_bounds_below_optimum_and_ordered(capacity):
    for seed in range(3):
        p = random_problem(3, 9, seed=seed, capacity=capacity)
        opt = solve(p, "bruteforce").cost
        a = lower_bound(p, "assignment")
        lps = {f: lower_bound(p, "lp", formulation=f) for f in ("dfj", "flow", "mtz", "load", "sp")}
        cuts = lower_bound(p, "lp+cuts")
        assert a <= opt + TOL
        assert all(v <= opt + TOL for v in lps.values()), lps
        assert lps["dfj"] - TOL <= cuts <= opt + TOL
        assert a <= lps["dfj"] + TOL  # the 2-index LP contains the assignment LP


def test_bounds_beyond_bruteforce():
    p = random_problem(6, 24, seed=9, capacity="tight")
    opt = solve(p, "milp", formulation="load").cost
    lp, cuts = lower_bound(p, "lp"), lower_bound(p, "lp+cuts")
    assert lp <= cuts <= opt + 1e-6 and cuts > lp


def test_auto_bound_is_the_formulation_it_picks():
    loose = random_problem(3, 9, seed=4, capacity="loose")
    tight = random_problem(3, 9, seed=4, capacity="tight")
    barely = Problem(tight.agents, tight.tasks, capacity=7)  # binds, 7 > ceil(9/3) + 2 but <= 8
    for p, picked in ((loose, "dfj"), (tight, "sp"), (barely, "sp")):
        opt = solve(p, "bruteforce").cost
        for relaxation in ("lp", "lp+cuts"):
            auto = lower_bound(p, relaxation)
            assert math.isclose(auto, lower_bound(p, relaxation, formulation=picked), abs_tol=1e-9)
            assert auto <= opt + TOL
    # the load root starts from the dfj one, so it is never weaker
    load = lower_bound(tight, "lp+cuts", formulation="load")
    assert load >= lower_bound(tight, "lp+cuts", formulation="dfj") - TOL


def test_zero_tasks_and_bad_relaxation():
    assert lower_bound(Problem([[0, 0]], []), "lp+cuts") == 0.0
    with pytest.raises(InvalidOptionError, match="assignment, lp, lp\\+cuts"):
        lower_bound(random_problem(1, 3, seed=0), "sdp")
    with pytest.raises(InvalidOptionError, match="formulation=.miller. is invalid"):
        lower_bound(random_problem(1, 3, seed=0), "lp", formulation="miller")


@pytest.mark.parametrize(
    "options",
    [{"backend": "pulp"}, {"solver": "highs"}, {"time_limit": 5.0}, {"formulation": "load"},
     {"backend": "pyomo", "time_limit": 1.0}],
)  # fmt: skip
def test_the_assignment_bound_refuses_the_lp_options_it_never_reads(options):
    p = random_problem(3, 9, seed=0)
    with pytest.raises(InvalidOptionError, match="relaxation 'assignment' .* does not read"):
        lower_bound(p, "assignment", **options)
    assert lower_bound(p, "assignment", backend="highs", formulation="auto") == lower_bound(
        p, "assignment"
    )
