"""Bad input is named in one line, and no command writes over a file it reads."""

from __future__ import annotations

import hashlib
import math

import pytest

import mrta_opt
from mrta_opt import Problem, Solution, save
from mrta_opt.cli import main
from mrta_opt.datasets import Dataset
from mrta_opt.errors import DataFormatError, InvalidOptionError, InvalidSolutionError, PathError
from mrta_opt.export import read_vrplib
from mrta_opt.io import loads

P = Problem([[0, 0], [10, 0]], [[1, 1], [2, 3], [9, 2]], 2)


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture
def solved(tmp_path):
    world = tmp_path / "w.json"
    save(P, world)
    solved = tmp_path / "solved.json"
    assert main(["solve", str(world), "--method", "greedy", "-o", str(solved)]) == 0
    dataset = tmp_path / "ds.json"
    save(Dataset(name="ds", problems=[P, P]), dataset)
    return solved, dataset


def test_solve_refuses_to_write_over_its_input_even_through_a_link(solved, capsys, tmp_path):
    file, dataset = solved
    link = tmp_path / "link.json"
    link.symlink_to(file)
    for target, output in ((file, file), (file, link), (dataset, dataset)):
        before = _digest(target)
        assert main(["solve", str(target), "--method", "cbba", "-o", str(output)]) == 2
        assert "is the input file" in capsys.readouterr().err
        assert _digest(target) == before


def test_compare_refuses_to_write_over_a_file_it_compares(solved, capsys):
    _, dataset = solved
    before = _digest(dataset)
    assert main(["compare", str(dataset), "--methods", "greedy", "-o", str(dataset), "-q"]) == 2
    assert "is the input file" in capsys.readouterr().err
    assert _digest(dataset) == before


def test_dataset_build_refuses_to_write_over_the_file_it_builds_from(tmp_path, capsys):
    cache = tmp_path / "cache"
    cache.mkdir()
    source = cache / "mine.json"
    save(Dataset(name="mine", problems=[P]), source)
    before = _digest(source)
    code = main(["dataset", "build", "mine", "--input", str(source), "--cache", str(cache), "-q"])
    assert code == 2
    assert "is the input file" in capsys.readouterr().err
    assert _digest(source) == before


def test_an_option_given_twice_is_refused(solved, capsys):
    file, _ = solved
    assert main(["solve", str(file), "--method", "milp", "-O", "mip_gap=0.1",
                 "-O", "mip_gap=0.2"]) == 2  # fmt: skip
    assert "-O mip_gap is given twice" in capsys.readouterr().err


def test_an_empty_sweep_on_the_command_line_is_refused(tmp_path, capsys):
    code = main(["study", "--methods", "cbba", "--agents", "3", "--worlds", "1",
                 "-O", "cbba.drop_prob=[]", "-o", str(tmp_path / "out")])  # fmt: skip
    assert code == 2
    assert "sweep 'drop_prob' must be a non-empty list" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_scheduler_that_is_not_an_address_is_named(tmp_path, capsys):
    pytest.importorskip("distributed")
    source = tmp_path / "mine.json"
    save(Dataset(name="mine", problems=[P]), source)
    code = main(["dataset", "build", "mine", "--input", str(source), "--cache",
                 str(tmp_path / "c"), "--scheduler", "bogus://x", "-q"])  # fmt: skip
    assert code == 2
    assert "--scheduler bogus://x: cannot reach the Dask scheduler" in capsys.readouterr().err


@pytest.mark.parametrize("options, words", [
    ({"threads": 100_000}, "threads=100000 is invalid"),
    ({"solver": "bogus"}, "backend 'highs' has no solver 'bogus'"),
    ({"backend": "scip", "solver": "bogus"}, "backend 'scip' has no solver 'bogus'"),
])  # fmt: skip
def test_milp_refuses_solver_options_it_would_not_use_or_cannot_run(options, words):
    with pytest.raises(InvalidOptionError, match=words):
        mrta_opt.solve(P, "milp", **options)


@pytest.mark.parametrize("agent, route", [
    (-1, [0]), (2, [0]), (True, [0]), (0, [-1]), (0, [3]), (0, [0.5]), (0, [[0]]), (0, ["a"]),
])  # fmt: skip
def test_a_route_cost_of_what_is_not_an_agent_and_its_tasks_is_refused(agent, route):
    with pytest.raises(InvalidSolutionError, match="route_cost"):
        P.route_cost(agent, route)


def test_route_costs_of_valid_routes_are_unchanged():
    assert P.route_cost(0, (0, 1)) == pytest.approx(math.hypot(1, 1) + math.hypot(1, 2))
    assert P.route_cost(1, []) == 0.0


@pytest.mark.parametrize("fields, words", [
    ({"info": {"x": math.nan}}, "cannot write this Solution as JSON"),
    ({"info": {"x": object()}}, "cannot write this Solution as JSON"),
    ({"iterations": -1}, "field 'iterations' must be >= 0"),
    ({"info": [1]}, "field 'info' must be an object"),
])  # fmt: skip
def test_save_writes_only_what_load_reads_back(tmp_path, fields, words):
    sol = Solution.from_routes(P, ((0,), (1, 2)), "feasible", **fields)
    out = tmp_path / "s.json"
    with pytest.raises(DataFormatError, match=words):
        save(sol, out)
    assert not out.exists()




def test_an_integer_beyond_the_digit_limit_is_corrupt_json():
    with pytest.raises(DataFormatError, match="corrupt JSON"):
        loads('{"kind": "problem", "capacity": ' + "9" * 5000 + "}")


def test_a_name_too_long_for_the_file_system_is_named(tmp_path):
    with pytest.raises(PathError, match="cannot use this path"):
        save(P, tmp_path / ("a" * 5000 + ".json"))


def test_a_capacity_no_vehicle_can_fill_is_named(tmp_path):
    text = ("NAME : x\nTYPE : CVRP\nDIMENSION : 3\nEDGE_WEIGHT_TYPE : EUC_2D\nCAPACITY : 5\n"
            "NODE_COORD_SECTION\n1 0 0\n2 1 1\n3 2 2\nDEMAND_SECTION\n1 0\n2 1e-320\n3 1e-320\n"
            "DEPOT_SECTION\n1\n-1\nEOF\n")  # fmt: skip
    path = tmp_path / "a.vrp"
    path.write_text(text)
    with pytest.raises(DataFormatError, match="not a number of tasks a vehicle can do"):
        read_vrplib(path)


def test_a_solution_file_beside_the_instance_is_never_written_through_a_link(tmp_path):
    from mrta_opt.export import write_vrplib

    keep = tmp_path / "keep.txt"
    keep.write_text("mine")
    (tmp_path / "k.sol").symlink_to(keep)
    sol = mrta_opt.solve(P, "greedy")
    with pytest.raises(PathError, match="is a link"):
        write_vrplib(sol, tmp_path / "k.vrp", problem=P)
    assert keep.read_text() == "mine" and not (tmp_path / "k.vrp").exists()


@pytest.mark.parametrize("call", [
    lambda: mrta_opt.lower_bound([[0]], "lp"),
    lambda: mrta_opt.solve(P, "greedy").verify([[0]]),
    lambda: mrta_opt.solve(P, "greedy").plot("abc"),
    lambda: mrta_opt.CbbaEngine().reset([[0]]),
    lambda: Solution.from_routes("abc", ((0,), (1, 2))),
    lambda: save(mrta_opt.solve(P, "greedy"), "never-written.json", problem="abc"),
])  # fmt: skip
def test_a_problem_that_is_not_one_is_named(call):
    with pytest.raises(TypeError, match="expects a mrta_opt.Problem, got"):
        call()


@pytest.mark.parametrize("args, kwargs, words", [
    ((((0,), (1, 2)), "bogus"), {}, "status must be one of"),
    ((((0,), (1, 2)), "feasible"), {"bound": "x"}, "bound must be a real number"),
    ((5,), {}, "routes must be a sequence of routes"),
    (([5],), {}, "route 0 must be a sequence of task indices"),
])  # fmt: skip
def test_a_solution_of_bad_parts_is_named(args, kwargs, words):
    with pytest.raises(InvalidSolutionError, match=words):
        Solution.from_routes(P, *args, **kwargs)


def test_solution_helpers_name_arguments_of_the_wrong_kind():
    sol = mrta_opt.solve(P, "greedy")
    with pytest.raises(TypeError, match="optimal_cost must be a real number"):
        sol.percent_optimality("5")
    with pytest.raises(TypeError, match="ax must be matplotlib Axes"):
        sol.plot(P, ax="x")
    with pytest.raises(InvalidSolutionError, match="not of this problem"):
        sol.plot(Problem([[0, 0]], [[1, 1]], 1))


@pytest.mark.parametrize("agents", [[5], [-1], [0.5], ["a"], [[0]]])
def test_an_engine_observes_only_its_agents(agents):
    from mrta_opt.errors import InvalidOptionError

    engine = mrta_opt.CbbaEngine().reset(P)
    with pytest.raises(InvalidOptionError, match="agents must be indices in 0..1"):
        engine.observe(agents)
    assert engine.observe([1]) is not None
    assert engine.observe([]) is not None and engine.observe(range(0)) is not None


def test_ragged_bids_are_a_broken_bidder():
    from mrta_opt.errors import InvalidBidError

    engine = mrta_opt.CbbaEngine().reset(P)
    with pytest.raises(InvalidBidError, match="not a rectangular array"):
        engine.step(bids=[[1.0, 2.0], [1.0, 2.0, 3.0]])


def test_a_search_of_more_attempts_than_minutes_allow_is_refused():
    with pytest.raises(InvalidOptionError, match="attempts"):
        mrta_opt.solve(P, "cbba", improve="search", improve_options={"attempts": 10**12})


def test_an_instance_without_client_demands_is_named(tmp_path):
    text = ("NAME : x\nTYPE : CVRP\nDIMENSION : 3\nEDGE_WEIGHT_TYPE : EUC_2D\nCAPACITY : 5\n"
            "NODE_COORD_SECTION\n1 0 0\n2 1 1\n3 2 2\nDEPOT_SECTION\n1\n-1\nEOF\n")  # fmt: skip
    path = tmp_path / "a.vrp"
    path.write_text(text)
    with pytest.raises(DataFormatError, match="every client demand is 0"):
        read_vrplib(path)


@pytest.mark.parametrize("rel_tol", [-1, 1.5, float("nan"), "x", True])
def test_verify_names_a_tolerance_out_of_range(rel_tol):
    with pytest.raises(InvalidOptionError, match="rel_tol"):
        mrta_opt.solve(P, "greedy").verify(P, rel_tol=rel_tol)


def test_a_capacity_beyond_any_instance_is_read_as_not_binding(tmp_path):
    body = ("NAME : x\nTYPE : CVRP\nDIMENSION : 4\nEDGE_WEIGHT_TYPE : EUC_2D\nCAPACITY : {}\n"
            "NODE_COORD_SECTION\n1 0 0\n2 1 1\n3 2 2\n4 3 3\nDEMAND_SECTION\n1 0\n2 1\n3 1\n"
            "4 1\nDEPOT_SECTION\n1\n-1\nEOF\n")  # fmt: skip
    path = tmp_path / "a.vrp"
    path.write_text(body.format("1000000"))
    assert read_vrplib(path).capacity == 3
    path.write_text(body.format("50000"))
    assert read_vrplib(path).capacity == 50000


def test_sources_given_as_one_path_are_refused_not_read_letter_by_letter(tmp_path):
    from mrta_opt.export import write_routes_csv

    out = tmp_path / "r.csv"
    out.write_text("mine")
    sol = mrta_opt.solve(P, "greedy")
    for sources in (str(out), out, None):
        with pytest.raises(PathError, match="sources must be a list"):
            write_routes_csv(sol, out, problem=P, sources=sources)
    assert out.read_text() == "mine"


@pytest.mark.parametrize("kwargs, words", [
    ({"workers": 0}, "workers"), ({"workers": True}, "workers"), ({"workers": "2"}, "workers"),
    ({"workers": 2.5}, "workers"), ({"skip": [ValueError]}, "skip must be a tuple"),
    ({"skip": ("x",)}, "skip must be a tuple"),
])  # fmt: skip
def test_run_jobs_names_bad_arguments_before_any_solve(kwargs, words):
    from mrta_opt.batch import Job, run_jobs

    with pytest.raises(InvalidOptionError, match=words):
        list(run_jobs([Job(P, "greedy")], **kwargs))


def test_jobs_are_jobs_of_a_problem():
    from mrta_opt.batch import Job, run_jobs

    with pytest.raises(InvalidOptionError, match="entry 0 is Problem"):
        list(run_jobs([P]))
    with pytest.raises(InvalidOptionError, match="jobs must be a sequence"):
        list(run_jobs(None))
    with pytest.raises(TypeError, match="Job expects a mrta_opt.Problem"):
        Job("abc", "greedy")
    with pytest.raises(InvalidOptionError, match="options must be a mapping"):
        Job(P, "greedy", None)


@pytest.mark.parametrize("kwargs", [
    {"name": 5}, {"name": ""}, {"name": "a b/c"}, {"name": "ok", "replace": 1},
    {"name": "ok", "thread_safe": "yes"}, {"name": "ok", "description": 3},
])  # fmt: skip
def test_a_method_is_registered_only_under_a_plain_name_and_settings(kwargs):
    from mrta_opt.registry import register_method

    with pytest.raises(InvalidOptionError):
        register_method(**kwargs)
    assert all(isinstance(m, str) for m in mrta_opt.methods())


def test_engines_and_graphs_name_a_missing_or_wrong_problem():
    from mrta_opt.consensus.graphs import communication_graph

    with pytest.raises(RuntimeError, match="call reset"):
        mrta_opt.CbbaEngine().run(5)
    with pytest.raises(TypeError, match="communication_graph expects a mrta_opt.Problem"):
        communication_graph("ring", "x")
    with pytest.raises(TypeError, match="labels must be"):
        mrta_opt.solve(P, "greedy").plot(P, labels="bogus")


@pytest.mark.parametrize("body, words", [
    ("0,0,,0,0\n0,1,2,0,0\n1,0,,0,0\n1,1,2,0,0\n", "task 2 is visited twice"),
    ("0,0,,0,0\n0,1,2,0,0\n0,1,1,0,0\n", "agent 0 has order 1 twice"),
    ("0,0,2,0,0\n", "order 0 is the start row"),
    ("0,1\n", "must be integers written in digits"),
    ("0,+1,2,0,0\n", "must be integers written in digits"),
    ("0,1_0,2,0,0\n", "must be integers written in digits"),
    ('0,0,,"0,0\n', "not a readable CSV"),
])  # fmt: skip
def test_a_routes_csv_that_is_not_an_allocation_is_named(tmp_path, body, words):
    from mrta_opt.export import read_routes_csv

    path = tmp_path / "r.csv"
    path.write_text("agent,order,task,x,y\n" + body)
    with pytest.raises(DataFormatError, match=words):
        read_routes_csv(path)


def test_a_routes_csv_written_is_read_back():
    import tempfile
    from pathlib import Path

    from mrta_opt.export import read_routes_csv, write_routes_csv

    sol = mrta_opt.solve(P, "greedy")
    with tempfile.TemporaryDirectory() as d:
        out = write_routes_csv(sol, Path(d) / "r.csv", problem=P)
        assert read_routes_csv(out) == {a: list(r) for a, r in enumerate(sol.routes)}
