"""Exported models are complete; solved instances, VRPLIB and CSV round-trip."""

from __future__ import annotations

import math

import numpy as np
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


def file_scale(path) -> float:
    """The scale an exported model's header gives: objective x scale = total distance."""
    line = path.read_text().splitlines()[4]
    assert "objective x " in line and "= total distance" in line, line
    return float(line.split("objective x ")[1].split(" = ")[0])


def _solve_file(path) -> float:
    """The total distance plain HiGHS finds in an exported file (objective x its scale)."""
    h = new_highs()
    assert str(h.readModel(str(path))) == "HighsStatus.kOk"
    h.run()
    assert str(h.getModelStatus()) == "HighsModelStatus.kOptimal"
    return float(h.getInfo().objective_function_value) * file_scale(path)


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
            prob, v = to_cvxpy(p, f)
            prob.solve(solver=cp.HIGHS)
            assert v["scale"] == prob.mrta_scale
            assert math.isclose(prob.value * v["scale"], OPTIMA[k], rel_tol=1e-6)
        m = to_pyomo(p, "mtz")
        pyo.SolverFactory("appsi_highs").solve(m)
        assert math.isclose(pyo.value(m.obj) * m.mrta_scale, OPTIMA[k], rel_tol=1e-6)
    m = to_pyomo(WORLDS[1], "dfj", cut_loop=True)
    assert "RELAXATION" in m.mrta_warning
    _, v = to_cvxpy(WORLDS[1], "dfj", cut_loop=True)
    assert "RELAXATION" in v["warning"]


# -- solved instances, VRPLIB, CSV ----------------------------------------------------
def test_solved_instance_file_loads_as_both_and_plots(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    p = WORLDS[2]
    s = mrta_opt.solve(p, "milp")
    mrta_opt.save(s, tmp_path / "s.json", problem=p)
    back = mrta_opt.load(tmp_path / "s.json")
    assert isinstance(back, mrta_opt.SolvedInstance)
    problem, solution = back
    assert problem == p and solution == s
    ax = back.plot(labels=True)
    assert ax.get_legend() is not None and ax.get_xlabel() == "x"
    assert len(ax.texts) == p.n_agents + p.n_tasks + p.n_tasks  # labels + one arrow per leg


@pytest.mark.parametrize("capacity", ["tight", None, 4])
def test_vrplib_round_trip_and_pyvrp_reads_it(tmp_path, capacity):
    import pyvrp

    from mrta_opt.export import read_vrplib, write_vrplib

    p = random_problem(3, 9, seed=4, capacity=capacity)
    s = mrta_opt.solve(p, "milp")
    vrp, sol = write_vrplib(mrta_opt.SolvedInstance(p, s), tmp_path / "w.vrp")
    back = read_vrplib(vrp, sol)
    assert back.problem == p and back.solution.routes == s.routes
    assert read_vrplib(vrp) == p
    # PyVRP reads the open multi-depot instance and the solution, route k on vehicle k
    data = pyvrp.read(vrp, round_func="exact")
    assert data.num_depots == 3 and data.num_clients == 9 and data.num_vehicles == 3
    ps = pyvrp.read_solution(sol, data)
    assert ps.is_feasible()
    # integer weights in the unit the file names: PyVRP's "exact" reads them x 1000
    from mrta_opt.export import vrplib_unit

    unit = vrplib_unit(p)
    assert f"MRTA_DISTANCE_UNIT: {unit!r}" in vrp.read_text()
    assert math.isclose(ps.distance() / 1000 * unit, s.cost, rel_tol=1e-8)


#: a plain CVRP instance (one depot, four customers), as VRPLIB writes them
TINY_CVRP = """NAME: tiny
TYPE: CVRP
DIMENSION: 5
VEHICLES: 2
CAPACITY: 20
EDGE_WEIGHT_TYPE: EUC_2D
NODE_COORD_SECTION
1 0 0
2 1 0
3 2 0
4 0 3
5 0 4
DEMAND_SECTION
1 0
2 10
3 10
4 10
5 10
DEPOT_SECTION
1
-1
EOF
"""


def test_vrplib_import_of_a_plain_cvrp_instance(tmp_path):
    from mrta_opt.errors import DataFormatError
    from mrta_opt.export import read_vrplib

    (tmp_path / "tiny.vrp").write_text(TINY_CVRP)
    p = read_vrplib(tmp_path / "tiny.vrp")
    assert p.n_agents == 2 and p.n_tasks == 4 and p.capacity == 2
    assert np.allclose(p.agents, 0.0)
    assert math.isclose(mrta_opt.solve(p, "milp").cost, 2.0 + 4.0)  # open routes
    (tmp_path / "bad.vrp").write_text(TINY_CVRP.replace("5 10\nDEPOT", "5 7\nDEPOT"))
    with pytest.raises(DataFormatError, match="demands differ"):
        read_vrplib(tmp_path / "bad.vrp")


def test_routes_csv(tmp_path):
    import csv

    from mrta_opt.export import read_routes_csv, write_routes_csv

    p = WORLDS[0]
    s = mrta_opt.solve(p, "milp")
    write_routes_csv(s, tmp_path / "r.csv", problem=p)
    with open(tmp_path / "r.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["agent", "order", "task", "x", "y"]
    assert len(rows) == p.n_agents + p.n_tasks
    back = read_routes_csv(tmp_path / "r.csv")
    assert tuple(tuple(back[a]) for a in range(p.n_agents)) == s.routes
    first = next(r for r in rows if r["order"] == "1")
    j = int(first["task"])
    assert math.isclose(float(first["x"]), p.tasks[j, 0])
    with pytest.raises(ValueError, match="needs a solution"):
        write_routes_csv(p, tmp_path / "x.csv")


# -- command line ---------------------------------------------------------------------
def test_cli_solve_export_and_plot_a_solved_file(tmp_path, capsys):
    from mrta_opt.cli import main

    world = tmp_path / "w.json"
    mrta_opt.save(WORLDS[1], world)
    solved = tmp_path / "solved.json"
    assert main(["solve", str(world), "--method", "milp", "-o", str(solved)]) == 0
    assert isinstance(mrta_opt.load(solved), mrta_opt.SolvedInstance)
    # solve accepts the solved file (its problem is solved again)
    assert main(["solve", str(solved), "--method", "greedy"]) == 0
    assert "solving its problem" in capsys.readouterr().out
    for fmt, suffix in (("mps", ".mps"), ("lp", ".lp"), ("vrplib", ".vrp"), ("csv", ".csv")):
        assert main(["export", str(solved), "--to", fmt]) == 0, fmt
        assert solved.with_suffix(suffix).stat().st_size > 0
    assert solved.with_suffix(".sol").exists()  # the VRPLIB solution beside the instance
    assert math.isclose(_solve_file(solved.with_suffix(".mps")), OPTIMA[1], rel_tol=1e-6)
    assert main(["export", str(world), "--to", "lp", "--formulation", "dfj", "--cut-loop",
                 "-o", str(tmp_path / "relax.lp")]) == 0  # fmt: skip
    assert "RELAXATION" in (tmp_path / "relax.lp").read_text()
    assert main(["export", str(world), "--to", "csv"]) == 2
    assert "needs a solved file" in capsys.readouterr().err
    assert main(["plot", str(solved), "--labels", "-o", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").stat().st_size > 5000
    assert main(["plot", str(world)]) == 2
