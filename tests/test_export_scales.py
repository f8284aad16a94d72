"""Exported models and VRPLIB files are exact at every coordinate scale.

Costs are written in mission units (the greedy start costs 1000), so a
model of a world at 1e-9 or 1e9 solves, read back by a plain solver, to the
optimum ``solve(p, "milp")`` finds, once multiplied by the scale the model
carries.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import mrta_opt
from mrta_opt.backends import EXPORT_FORMULATIONS, export_model, to_cvxpy, to_pyomo, write_model
from mrta_opt.backends.highs import new_highs
from mrta_opt.problem import Problem
from mrta_opt.worlds import random_problem

SCALES = (1e-9, 1e-4, 1.0, 1e4, 1e9)
BASE = [random_problem(3, 7, seed=21), random_problem(2, 8, seed=22, capacity="tight")]


def scaled(p: Problem, f: float) -> Problem:
    return Problem(p.agents * f, p.tasks * f, p.capacity)


def header_scale(path) -> float:
    line = path.read_text().splitlines()[4]
    assert line[2:].startswith("objective in mission units: objective x "), line
    return float(line.split("objective x ")[1].split(" = ")[0])


def solve_file(path) -> float:
    h = new_highs()
    assert str(h.readModel(str(path))) == "HighsStatus.kOk"
    h.run()
    assert str(h.getModelStatus()) == "HighsModelStatus.kOptimal"
    return float(h.getInfo().objective_function_value)


@pytest.mark.parametrize("f", SCALES)
def test_model_files_solve_to_the_optimum_at_every_scale(tmp_path, f):
    for k, base in enumerate(BASE):
        p = scaled(base, f)
        best = mrta_opt.solve(p, "milp").cost
        for formulation in EXPORT_FORMULATIONS:
            for ext in ("mps", "lp"):
                path = tmp_path / f"w{k}-{formulation}.{ext}"
                write_model(p, path, formulation)
                got = solve_file(path) * header_scale(path)
                assert math.isclose(got, best, rel_tol=1e-6), (f, k, formulation, ext, got, best)


@pytest.mark.parametrize("f", SCALES)
def test_pyomo_and_cvxpy_models_solve_to_the_optimum_at_every_scale(f):
    import cvxpy as cp
    import pyomo.environ as pyo

    solvers = [s for s in ("appsi_highs", "highs") if pyo.SolverFactory(s).available(False)]
    assert "appsi_highs" in solvers
    for k, base in enumerate(BASE):
        p = scaled(base, f)
        best = mrta_opt.solve(p, "milp").cost
        for formulation in EXPORT_FORMULATIONS:
            for solver in solvers:
                m = to_pyomo(p, formulation)
                pyo.SolverFactory(solver).solve(m)
                got = pyo.value(m.obj) * m.mrta_scale
                assert math.isclose(got, best, rel_tol=1e-6), (f, k, formulation, solver, got)
            prob, v = to_cvxpy(p, formulation)
            prob.solve(solver=cp.HIGHS)
            assert prob.mrta_scale == v["scale"]
            got = prob.value * v["scale"]
            assert math.isclose(got, best, rel_tol=1e-6), (f, k, formulation, "cvxpy", got)


def test_the_export_unit_is_the_milp_unit_and_scales_with_the_world():
    from mrta_opt.cut_loop import normalise
    from mrta_opt.formulation.scale import milp_unit

    for base in BASE:
        unit = milp_unit(base)
        assert unit == normalise(base)[1]
        for f in SCALES:
            model = export_model(scaled(base, f))
            assert math.isclose(model.scale, unit * f, rel_tol=1e-12)
            # the greedy start costs 1000 units, so costs stay ~1..1000 at any scale
            assert 1e-3 < float(np.max(model.c)) < 1e4


def test_export_of_an_exported_model_keeps_its_units():
    from mrta_opt.formulation import build_model

    p = scaled(BASE[0], 1e-9)
    raw = build_model(p, "flow")
    assert raw.scale == 1.0
    once = export_model(raw)
    twice = export_model(once)
    assert twice.scale == once.scale and np.array_equal(twice.c, once.c)
    assert np.allclose(once.c * once.scale, raw.c, rtol=1e-12, atol=0)
    assert raw.scale == 1.0 and raw.c is not once.c  # the given model is left alone


def test_zero_task_world_exports_a_trivial_model(tmp_path):
    import cvxpy as cp
    import pyomo.environ as pyo

    p = Problem(np.array([[0.0, 0.0], [1.0, 2.0]]), np.zeros((0, 2)), None)
    prob, v = to_cvxpy(p)
    prob.solve(solver=cp.HIGHS)
    assert prob.status == cp.OPTIMAL and prob.value == 0.0
    assert v["x"].shape == (2, 0) and v["z"].shape == (0,)
    m = to_pyomo(p)
    assert m.mrta_scale > 0 and pyo.value(m.obj) == 0
    write_model(p, tmp_path / "z.lp")
    h = new_highs()
    assert str(h.readModel(str(tmp_path / "z.lp"))) == "HighsStatus.kOk"
    assert h.getNumCol() == 0 and header_scale(tmp_path / "z.lp") > 0


@pytest.mark.parametrize("f", SCALES)
def test_vrplib_weights_are_exact_integers_at_every_scale(tmp_path, f):
    import pyvrp
    import vrplib

    from mrta_opt.export import read_vrplib, vrplib_unit, write_vrplib

    base = BASE[1]
    reference = pyvrp.read(write_vrplib(base, tmp_path / "ref.vrp")[0], round_func="exact")
    p = scaled(base, f)
    s = mrta_opt.solve(p, "milp")
    vrp, sol = write_vrplib(mrta_opt.SolvedInstance(p, s), tmp_path / "w.vrp")
    unit = vrplib_unit(p)
    inst = vrplib.read_instance(str(vrp))
    assert float(inst["mrta_distance_unit"]) == unit and repr(unit) in inst["comment"]
    weights = np.asarray(inst["edge_weight"])
    assert weights.dtype.kind == "i" and weights[p.n_agents :, p.n_agents :].min() >= 0
    n_a = p.n_agents
    true = np.hypot(*(p.tasks[:, None, :] - p.tasks[None, :, :]).transpose(2, 0, 1))
    assert np.allclose(weights[n_a:, n_a:] * unit, true, rtol=1e-8, atol=unit)
    assert weights[:, :n_a].max() == 0  # legs into a depot are free (open routes)
    # the same integers at every scale: the unit follows the world
    data = pyvrp.read(vrp, round_func="exact")
    assert np.array_equal(data.distance_matrix(0), reference.distance_matrix(0))
    ps = pyvrp.read_solution(sol, data)
    assert ps.is_feasible()
    assert math.isclose(ps.distance() / 1000 * unit, s.cost, rel_tol=1e-8)
    cost_line, distance_line = sol.read_text().splitlines()[-2:]
    assert int(cost_line.split()[1]) * 1000 == ps.distance()
    assert float(distance_line.split()[1]) == s.cost
    back = read_vrplib(vrp, sol)
    assert back.problem == p and back.solution.routes == s.routes


def test_vrplib_refuses_a_world_its_integer_weights_cannot_hold(tmp_path):
    from mrta_opt.errors import DataFormatError
    from mrta_opt.export import write_vrplib

    near = random_problem(2, 5, seed=3)
    far = Problem(np.vstack([near.agents, [[1e12, 0.0]]]), near.tasks, near.capacity)
    with pytest.raises(DataFormatError, match="longest leg .* greedy route cost"):
        write_vrplib(far, tmp_path / "far.vrp")
    assert not (tmp_path / "far.vrp").exists()
