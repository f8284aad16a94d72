"""The exact layer, its solutions and its writers name bad input before any work.

Each refusal is an :class:`~mrta_opt.errors.MrtaError` naming the argument
and the value; nothing is written, no solution that contradicts itself is
accepted, and a time limit bounds the start heuristic too.
"""

from __future__ import annotations

import dataclasses
import time

import matplotlib
import numpy as np
import pytest

import mrta_opt
from mrta_opt import Solution, Status
from mrta_opt.backends import write_model
from mrta_opt.cut_loop import SolverSetup, start_loop
from mrta_opt.errors import (
    InvalidOptionError,
    InvalidSolutionError,
    PathError,
    ProblemTooLargeError,
)
from mrta_opt.export import write_routes_csv, write_vrplib
from mrta_opt.heuristics.insertion import sequential_greedy
from mrta_opt.heuristics.local_search import improve_routes, improve_until
from mrta_opt.worlds import random_problem

matplotlib.use("Agg")

P = random_problem(3, 6, seed=0, capacity="tight")
#: per-agent capacities 1, 2 and 3
PER_AGENT = mrta_opt.Problem(
    agents=[[0, 0], [1, 1], [5, 5]],
    tasks=[[0, 1], [1, 0], [2, 2], [3, 3], [4, 1]],
    capacity=3,
    capacities=[1, 2, 3],
)


@pytest.fixture(scope="module")
def greedy():
    return mrta_opt.solve(P, "greedy")


# -- writers ---------------------------------------------------------------------------
def test_a_single_source_path_is_protected_from_the_vrplib_writer(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "in.vrp").write_text("precious\n")
    with pytest.raises(PathError, match="sources must be a list of the files read, got 'in.vrp'"):
        write_vrplib(P, "in.vrp", sources="in.vrp")
    assert (tmp_path / "in.vrp").read_text() == "precious\n"


@pytest.mark.parametrize("sources, words", [
    (None, "got None"),
    ([3], "entry 3 is not a file name"),
    ([None], "entry None is not a file name"),
    ([""], "entry '' is not a file name"),
])  # fmt: skip
def test_sources_that_are_not_file_names_are_named_by_every_writer(tmp_path, sources, words):
    sol = mrta_opt.solve(P, "greedy")
    writers = [
        lambda: write_vrplib(P, tmp_path / "y.vrp", sources=sources),
        lambda: write_routes_csv(sol, tmp_path / "y.csv", problem=P, sources=sources),
        lambda: write_model(P, tmp_path / "y.mps", sources=sources),
    ]
    for write in writers:
        with pytest.raises(PathError, match=words):
            write()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["x\nCAPACITY: 1\nz.vrp", "a\rb.vrp", "a\u2028b.vrp"])
def test_a_line_break_in_the_vrplib_file_name_is_refused_before_writing(tmp_path, name):
    with pytest.raises(PathError, match="holds a line break"):
        write_vrplib(P, tmp_path / name)
    assert list(tmp_path.iterdir()) == []


def test_a_vrplib_name_must_be_one_line_of_text():
    with pytest.raises(InvalidOptionError, match="name="):
        mrta_opt.export.vrplib_instance(P, name="a\nb")
    with pytest.raises(InvalidOptionError, match="name=3"):
        mrta_opt.export.vrplib_instance(P, name=3)


@pytest.mark.parametrize("call", [
    lambda tmp: write_vrplib("p", tmp / "x.vrp"),
    lambda tmp: write_routes_csv(3, tmp / "a.csv"),
    lambda tmp: write_vrplib(mrta_opt.solve(P, "greedy"), tmp / "x.vrp", problem="p"),
])  # fmt: skip
def test_an_export_of_something_else_is_an_option_error(tmp_path, call):
    with pytest.raises(InvalidOptionError, match="got str|got int"):
        call(tmp_path)


# -- solutions -------------------------------------------------------------------------
@pytest.mark.parametrize("change, words", [
    ({"status": Status.OPTIMAL, "bound": 0.5, "gap": 0.5}, "status optimal, but bound"),
    ({"status": Status.OPTIMAL, "bound": 0.5, "gap": 0.0}, "gap 0.0 does not match"),
    ({"gap": 0.1}, "needs a bound"),
    ({"status": "bogus"}, "status must be a Status"),
    ({"status": "optimal"}, "status must be a Status"),
    ({"iterations": "3"}, "iterations must be an integer"),
    ({"iterations": True}, "iterations must be an integer"),
    ({"messages": 2.0}, "messages must be an integer"),
    ({"bound": "1"}, "bound must be a finite number"),
    ({"gap": "0"}, "gap must be a finite number"),
    ({"runtime_s": "x"}, "runtime_s must be a finite number"),
    ({"runtime_s": -1.0}, "runtime_s must be a finite number"),
    ({"info": 3}, "info must be a dict"),
    ({"method": 3}, "method must be a str"),
    ({"cost": "1"}, "cost must be a real number"),
])  # fmt: skip
def test_verify_refuses_a_solution_that_contradicts_itself(greedy, change, words):
    if "bound" in change and isinstance(change["bound"], float):
        change = {**change, "bound": greedy.cost * change["bound"]}
    with pytest.raises(InvalidSolutionError, match=words):
        dataclasses.replace(greedy, **change).verify(P)


def test_verify_keeps_accepting_what_the_solvers_return(greedy):
    exact = mrta_opt.solve(P, "milp", formulation="dfj")
    exact.verify(P)
    assert exact.status == Status.OPTIMAL and exact.gap == pytest.approx(0.0, abs=1e-6)
    loose = mrta_opt.solve(P, "milp", formulation="dfj", time_limit=1e-6)
    loose.verify(P)
    dataclasses.replace(greedy, bound=greedy.cost / 2).verify(P)  # a bound without a gap
    Solution.from_routes(P, greedy.routes, Status.FEASIBLE, bound=greedy.cost / 2).verify(P)


@pytest.mark.parametrize("routes, words", [
    (lambda s: [set(r) for r in s.routes], "route 0 must be an ordered sequence .got set."),
    (lambda s: [frozenset(r) for r in s.routes], "got frozenset"),
    (lambda s: dict(enumerate(s.routes)), "routes must be an ordered sequence.*got dict"),
    (lambda s: {tuple(r) for r in s.routes}, "got set"),
])  # fmt: skip
def test_from_routes_refuses_routes_without_an_order(greedy, routes, words):
    with pytest.raises(InvalidSolutionError, match=words):
        Solution.from_routes(P, routes(greedy))


@pytest.mark.parametrize("fields, words", [
    ({"gap": 5}, "computes gap"),
    ({"cost": 1}, "computes cost"),
])  # fmt: skip
def test_from_routes_names_the_fields_it_computes_itself(greedy, fields, words):
    with pytest.raises(InvalidSolutionError, match=words):
        Solution.from_routes(P, greedy.routes, **fields)


@pytest.mark.parametrize("fields, words", [
    ({"iterations": -3}, "iterations -3 is negative"),
    ({"runtime_s": "x"}, "runtime_s must be"),
    ({"info": 3}, "info must be a dict"),
])  # fmt: skip
def test_verify_names_the_fields_from_routes_was_given_of_the_wrong_kind(greedy, fields, words):
    sol = Solution.from_routes(P, greedy.routes, **fields)
    with pytest.raises(InvalidSolutionError, match=words):
        sol.verify(P)


@pytest.mark.parametrize("options, words", [
    ({"arrows": "no"}, "arrows must be True or False, got 'no'"),
    ({"legend": "no"}, "legend must be True, False or None, got 'no'"),
    ({"labels": 1}, "labels must be a bool, 'agents' or 'tasks', got 1"),
    ({"labels": "x"}, "labels must be"),
    ({"title": 3}, "title must be a str or None, got 3"),
    ({"ax": "x"}, "ax must be matplotlib Axes"),
])  # fmt: skip
def test_plot_options_of_the_wrong_kind_are_named(greedy, options, words):
    with pytest.raises(InvalidOptionError, match=words):
        greedy.plot(P, **options)


def test_an_empty_plot_title_stays_empty_and_none_gives_the_default(greedy):
    import matplotlib.pyplot as plt

    assert greedy.plot(P, title="").get_title() == ""
    assert greedy.plot(P).get_title() == f"greedy: cost {greedy.cost:.2f}"
    ax = greedy.plot(P, labels=np.True_, arrows=np.False_, legend=None)
    assert len(ax.texts) == P.n_agents + P.n_tasks
    plt.close("all")


@pytest.mark.parametrize("value, error, words", [
    ("5", InvalidOptionError, "must be a real number"),
    (float("nan"), InvalidSolutionError, "finite and >= 0"),
    (-1, InvalidSolutionError, "finite and >= 0"),
    pytest.param(10**400, InvalidSolutionError, "beyond the float range", id="huge-int"),
    (1e308, InvalidSolutionError, "not a finite percentage"),
])  # fmt: skip
def test_percent_optimality_names_a_reference_cost_it_cannot_use(greedy, value, error, words):
    with pytest.raises(error, match=words):
        greedy.percent_optimality(value)
    assert greedy.percent_optimality(greedy.cost) == pytest.approx(100.0)


@pytest.mark.parametrize("call", [
    lambda: mrta_opt.solve("x", "milp"),
    lambda: mrta_opt.lower_bound("x"),
    lambda: mrta_opt.solve(P, "greedy").verify("x"),
])  # fmt: skip
def test_a_problem_that_is_not_one_is_an_option_error(call):
    with pytest.raises(InvalidOptionError, match="expects a mrta_opt.Problem, got str"):
        call()


# -- exact methods ---------------------------------------------------------------------
def test_bruteforce_refuses_many_agents_before_any_work():
    rng = np.random.default_rng(0)
    big = mrta_opt.Problem(agents=rng.random((100, 2)), tasks=rng.random((11, 2)), capacity=None)
    t0 = time.perf_counter()
    with pytest.raises(ProblemTooLargeError, match="100 agents and 11 tasks"):
        mrta_opt.solve(big, "bruteforce")
    assert time.perf_counter() - t0 < 1.0


def test_the_start_heuristic_keeps_to_a_short_time_limit():
    p = random_problem(3, 30, seed=2)
    greedy = sequential_greedy(p)
    assert improve_routes(p, greedy) != greedy  # the local search has work here
    loop = start_loop(p, "dfj", SolverSetup(), time_limit=1e-4)
    assert loop.incumbent == greedy


def test_the_start_heuristic_is_unchanged_when_its_passes_fit():
    p = random_problem(3, 30, seed=2)
    greedy = sequential_greedy(p)
    far = time.perf_counter() + 600.0
    assert improve_until(p, greedy, far) == improve_routes(p, greedy)
    assert improve_until(p, greedy, None) == improve_routes(p, greedy)
    assert start_loop(p, "dfj", SolverSetup(), time_limit=600.0).incumbent == improve_routes(
        p, greedy
    )


@pytest.mark.parametrize("call", [
    lambda: mrta_opt.solve(PER_AGENT, "milp", formulation="sp"),
    lambda: mrta_opt.lower_bound(PER_AGENT, "sp"),
])  # fmt: skip
def test_the_route_formulation_refuses_per_agent_capacities_up_front(call):
    with pytest.raises(InvalidOptionError, match="formulation 'sp' knows one capacity"):
        call()


def test_pyomo_highs_solves_like_the_highs_backend():
    pytest.importorskip("pyomo")
    pytest.importorskip("highspy")
    reference = mrta_opt.solve(P, "milp")
    sol = mrta_opt.solve(P, "milp", backend="pyomo", solver="highs", formulation="dfj")
    assert sol.status == Status.OPTIMAL and sol.cost == pytest.approx(reference.cost)
    bound = mrta_opt.lower_bound(P, "lp", backend="pyomo", solver="highs", formulation="dfj")
    assert bound <= reference.cost * (1 + 1e-9)


@pytest.mark.parametrize("call", [
    lambda: mrta_opt.solve(P, "milp", backend="scip", root_cuts=False, time_limit=1e21),
    lambda: mrta_opt.solve(P, "milp", backend="cvxpy", solver="SCIP", time_limit=1e300),
    lambda: mrta_opt.lower_bound(P, "lp+cuts", backend="scip", time_limit=1e21),
    lambda: mrta_opt.lower_bound(P, "lp", backend="cvxpy", solver="SCIP", time_limit=1e300),
])  # fmt: skip
def test_a_time_limit_beyond_scips_range_means_no_limit(call):
    pytest.importorskip("pyscipopt")
    pytest.importorskip("cvxpy")
    result = call()
    reference = mrta_opt.solve(P, "milp")
    value = result if isinstance(result, float) else result.cost
    assert value <= reference.cost * (1 + 1e-6)
    if not isinstance(result, float):
        assert result.status == Status.OPTIMAL
