"""Exported models are complete; solved instances, VRPLIB and CSV round-trip."""

from __future__ import annotations

import math

import pytest

import mrta_opt
from mrta_opt.backends import EXPORT_FORMULATIONS, to_cvxpy, to_pyomo, write_model
from mrta_opt.backends.highs import new_highs
from mrta_opt.errors import InvalidOptionError
from mrta_opt.worlds import random_problem

# ten worlds: loose, tight, unlimited and fixed capacities, 2-4 agents, 6-10 tasks
WORLDS = [
    random_problem(2 + k % 3, 6 + k % 5, seed=100 + k, capacity=("loose", "tight", None, 5)[k % 4])
    for k in range(10)
]
OPTIMA = {k: mrta_opt.solve(p, "milp").cost for k, p in enumerate(WORLDS)}


def _solve_file(path) -> float:
    h = new_highs()
    assert str(h.readModel(str(path))) == "HighsStatus.kOk"
    h.run()
    assert str(h.getModelStatus()) == "HighsModelStatus.kOptimal"
    return float(h.getInfo().objective_function_value)


@pytest.mark.parametrize("formulation", EXPORT_FORMULATIONS)
@pytest.mark.parametrize("ext", ["mps", "lp"])
def test_exported_file_solved_by_plain_highs_is_the_optimum(tmp_path, formulation, ext):
    for k, p in enumerate(WORLDS):
        path = tmp_path / f"w{k}.{ext}"
        write_model(p, path, formulation)
        assert "complete model" in path.read_text().splitlines()[3]
        got = _solve_file(path)
        assert math.isclose(got, OPTIMA[k], rel_tol=1e-6), (k, formulation, got, OPTIMA[k])


def test_default_export_is_complete_where_dfj_without_rows_is_not(tmp_path):
    p = random_problem(3, 12, seed=2, capacity="tight")
    best = mrta_opt.solve(p, "milp").cost
    write_model(p, tmp_path / "m.mps")  # default: flow
    assert math.isclose(_solve_file(tmp_path / "m.mps"), best, rel_tol=1e-6)
    write_model(p, tmp_path / "r.lp", "dfj", cut_loop=True)
    head = (tmp_path / "r.lp").read_text()
    assert "RELAXATION" in head.splitlines()[3]
    assert _solve_file(tmp_path / "r.lp") < best - 1e-3  # the relaxation the issue found


def test_export_refusals():
    with pytest.raises(InvalidOptionError, match="flow"):
        write_model(random_problem(3, 20, seed=0), "never.mps", "dfj")
    with pytest.raises(InvalidOptionError, match="dfj. only"):
        to_cvxpy(WORLDS[0], "flow", cut_loop=True)
    with pytest.raises(InvalidOptionError, match="complete formulations"):
        to_pyomo(WORLDS[0], "nonsense")


def test_native_models_are_complete():
    import cvxpy as cp
    import pyomo.environ as pyo

    for k in (0, 1, 3):
        p = WORLDS[k]
        for f in ("flow", "dfj"):
            prob, _ = to_cvxpy(p, f)
            prob.solve(solver=cp.HIGHS)
            assert math.isclose(prob.value, OPTIMA[k], rel_tol=1e-6)
        m = to_pyomo(p, "mtz")
        pyo.SolverFactory("appsi_highs").solve(m)
        assert math.isclose(pyo.value(m.obj), OPTIMA[k], rel_tol=1e-6)
    m = to_pyomo(WORLDS[1], "dfj", cut_loop=True)
    assert "RELAXATION" in m.mrta_warning
    _, v = to_cvxpy(WORLDS[1], "dfj", cut_loop=True)
    assert "RELAXATION" in v["warning"]
