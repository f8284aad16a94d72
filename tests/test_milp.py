"""The milp method: every formulation x backend equals the bruteforce oracle."""

import math

import pytest

import mrta_opt
from mrta_opt import Problem, solve
from mrta_opt.backends import available_backends, to_cvxpy, to_pyomo, write_model
from mrta_opt.cut_loop import LOAD_SLACK, SP_MAX_ROUTE, capacity_tight, resolve_formulation
from mrta_opt.errors import InvalidOptionError, SolverUnavailableError
from mrta_opt.formulation import FORMULATIONS
from mrta_opt.worlds import random_problem

CI_BACKENDS = [b for b in ("highs", "pulp", "pyomo", "cvxpy") if b in available_backends()]


def _instances():
    out = []
    for cap in ("loose", "tight"):
        for a, t, seed in ((1, 5, 0), (2, 7, 1), (3, 9, 2), (4, 10, 3)):
            out.append(random_problem(a, t, seed=seed, capacity=cap))
    out.append(random_problem(3, 6, seed=5, capacity=2))
    out.append(random_problem(6, 5, seed=6, capacity=1))  # capacity 1, more agents than tasks
    out.append(random_problem(5, 3, seed=7))  # more agents than tasks
    out.append(Problem([[0, 0], [0, 0], [5, 5]], [[1, 1], [2, 2], [4, 5], [6, 6]], capacity=2))
    return out


INSTANCES = _instances()
ORACLE = [solve(p, "bruteforce").cost for p in INSTANCES]


def _close(a, b):
    return math.isclose(a, b, rel_tol=1e-6, abs_tol=1e-7)


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_highs_equals_bruteforce(formulation):
    for p, best in zip(INSTANCES, ORACLE):
        s = solve(p, "milp", formulation=formulation)
        assert s.status == "optimal", (p, formulation)
        assert _close(s.cost, best), (p, formulation, s.cost, best)
        assert s.bound is not None and s.bound <= s.cost + 1e-9
        assert s.info["formulation"] == formulation and s.info["rows"] > 0


@pytest.mark.parametrize("backend", [b for b in CI_BACKENDS if b != "highs"])
@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_backends_equal_bruteforce(backend, formulation):
    for p, best in list(zip(INSTANCES, ORACLE))[::3]:
        s = solve(p, "milp", formulation=formulation, backend=backend)
        assert s.status == "optimal"
        assert _close(s.cost, best), (backend, formulation, p, s.cost, best)


@pytest.mark.parametrize("backend", CI_BACKENDS)
def test_backends_agree_on_a_medium_instance(backend):
    p = random_problem(4, 16, seed=11, capacity="tight")
    ref = solve(p, "milp", formulation="load").cost
    s = solve(p, "milp", backend=backend)
    assert s.status == "optimal" and _close(s.cost, ref)


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_formulations_agree_beyond_bruteforce(formulation):
    for cap in ("loose", "tight"):
        p = random_problem(5, 18, seed=3, capacity=cap)
        ref = solve(p, "milp", formulation="dfj").cost
        assert _close(solve(p, "milp", formulation=formulation).cost, ref)


def test_auto_picks_sp_or_load_only_when_the_capacity_is_tight():
    loose = random_problem(3, 9, seed=1, capacity="loose")
    tight = random_problem(3, 9, seed=1, capacity="tight")
    assert not loose.capacity_binding and tight.capacity_binding
    # ceil(9 / 3) = 3: sp on HiGHS (load elsewhere) up to L = 3 + LOAD_SLACK = 5;
    # sp on HiGHS still up to SP_MAX_ROUTE = 8 (here every binding L), dfj when it does not bind
    assert LOAD_SLACK == 2 and SP_MAX_ROUTE == 8
    cases = [(loose, "dfj", "dfj"), (tight, "sp", "load")]
    cases += [(Problem(tight.agents, tight.tasks, capacity=L), "sp", "load") for L in (3, 5)]
    cases += [(Problem(tight.agents, tight.tasks, capacity=L), "sp", "dfj") for L in (6, 8)]
    cases += [(Problem(tight.agents, tight.tasks, capacity=9), "dfj", "dfj")]
    for p, picked, elsewhere in cases:
        assert capacity_tight(p) == (elsewhere == "load")
        assert resolve_formulation(p, "auto", "scip") == "dfj"
        assert resolve_formulation(p, "auto", "pulp") == elsewhere
        best = solve(p, "bruteforce").cost
        for s in (solve(p, "milp"), solve(p, "milp", formulation="auto")):
            assert s.info["formulation"] == picked
            assert s.status == "optimal" and _close(s.cost, best)
    # beyond SP_MAX_ROUTE and c + 2 (c = 10 here): dfj
    wide = random_problem(2, 20, seed=1)
    for L, picked in ((12, "sp"), (13, "dfj"), (19, "dfj"), (20, "dfj")):
        assert resolve_formulation(Problem(wide.agents, wide.tasks, L), "auto") == picked
    assert solve(Problem([[0, 0]], [], capacity=1), "milp").info["formulation"] == "dfj"


def test_zero_tasks():
    p = Problem([[0, 0], [1, 1]], [], capacity=None)
    s = solve(p, "milp")
    assert s.routes == ((), ()) and s.cost == 0 and s.status == "optimal"


def test_time_limit_returns_verified_incumbent_with_bound():
    p = random_problem(12, 44, seed=2, capacity="tight")
    s = solve(p, "milp", formulation="dfj", time_limit=0.3)
    assert s.status in ("time_limit", "optimal")
    s.verify(p)
    assert s.bound is not None and s.bound <= s.cost + 1e-9 and 0 <= s.gap < 1
    if s.status == "time_limit":
        assert s.gap > 0
    assert s.bound <= solve(p, "milp", formulation="load").cost + 1e-6


def test_mip_gap_gives_feasible_with_gap():
    p = random_problem(3, 9, seed=1)
    s = solve(p, "milp", mip_gap=0.5)
    assert s.status in ("feasible", "optimal") and s.gap <= 0.5 + 1e-9


def test_bad_options_are_clear():
    p = random_problem(2, 4, seed=0)
    with pytest.raises(InvalidOptionError, match="option backend='gurobi' .* one of 'highs'"):
        solve(p, "milp", backend="gurobi")
    with pytest.raises(InvalidOptionError, match="formulation='miller' .* 'auto', 'dfj'"):
        solve(p, "milp", formulation="miller")
    with pytest.raises(InvalidOptionError, match="formulation 'sp' runs on HiGHS"):
        solve(p, "milp", formulation="sp", backend="pulp")
    with pytest.raises(InvalidOptionError, match="its solvers are"):
        solve(p, "milp", backend="pulp", solver="XPRESS")
    with pytest.raises(InvalidOptionError, match="time_limit"):
        solve(p, "milp", time_limit=-1)
    with pytest.raises(InvalidOptionError, match="does not take"):
        solve(p, "milp", gap=0.1)


def test_missing_solver_names_the_package():
    pytest.importorskip("cvxpy")
    import cvxpy as cp

    if "GLPK_MI" in cp.installed_solvers():
        pytest.skip("GLPK_MI is installed here")
    with pytest.raises(SolverUnavailableError, match="cvxopt"):
        solve(random_problem(2, 4, seed=0), "milp", backend="cvxpy", solver="GLPK_MI")


def test_scip_backend_is_optional():
    p = random_problem(2, 6, seed=0, capacity="tight")
    if "scip" not in available_backends():
        with pytest.raises(SolverUnavailableError, match="pyscipopt"):
            solve(p, "milp", backend="scip")
    else:
        assert _close(solve(p, "milp", backend="scip").cost, solve(p, "bruteforce").cost)


def test_native_objects_accept_user_constraints(tmp_path):
    import pyomo.environ as pyo

    p = random_problem(2, 5, seed=3)
    best = solve(p, "milp").cost
    m = to_pyomo(p)
    m.extra = pyo.Constraint(expr=sum(m.x[0, j] for j in range(5)) == 0)  # agent 0 idle
    pyo.SolverFactory("appsi_highs").solve(m)
    assert pyo.value(m.obj) * m.mrta_scale >= best - 1e-6  # objective in mission units

    import cvxpy as cp

    prob, v = to_cvxpy(p, relax=True)
    prob.solve(solver=cp.HIGHS)
    assert prob.value * v["scale"] <= best + 1e-6
    assert v["x"].shape == (2, 5)

    write_model(p, tmp_path / "m.mps")
    write_model(p, tmp_path / "m.lp")
    assert "ROWS" in (tmp_path / "m.mps").read_text()
    assert (tmp_path / "m.lp").stat().st_size > 0


def test_milp_is_registered_and_import_stays_light():
    assert "milp" in mrta_opt.methods()
    import subprocess
    import sys

    code = "import sys, mrta_opt; print(any(m in sys.modules for m in ('cvxpy','pyomo','pulp')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"
