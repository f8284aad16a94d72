"""Export and import refuse bad paths, files and options with named errors.

Every refusal is an :class:`~mrta_opt.errors.MrtaError` naming what is wrong
(the CLI turns it into exit code 2), never a raw ``OSError`` / ``KeyError``
/ ``ValueError`` from HiGHS, vrplib or numpy, and nothing is written.
"""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest
from test_export import TINY_CVRP

import mrta_opt
from mrta_opt.backends import to_cvxpy, to_pyomo, write_model
from mrta_opt.cli import main
from mrta_opt.errors import (
    DataFormatError,
    InvalidOptionError,
    MrtaError,
    PathError,
    ProblemTooLargeError,
)
from mrta_opt.export import read_routes_csv, read_vrplib, write_routes_csv, write_vrplib
from mrta_opt.worlds import random_problem

P = random_problem(2, 5, seed=1)


@pytest.fixture(scope="module")
def solved(tmp_path_factory):
    folder = tmp_path_factory.mktemp("solved")
    path = folder / "solved.json"
    mrta_opt.save(mrta_opt.solve(P, "milp"), path, problem=P)
    return path


def _copy(solved, tmp_path, name):
    target = tmp_path / name
    shutil.copyfile(solved, target)
    return target


# -- the input file is never an output --------------------------------------------
@pytest.mark.parametrize(
    ("name", "fmt", "extra"),
    [
        ("in.csv", "csv", []),
        ("in.mps", "mps", []),
        ("in.lp", "lp", []),
        ("in.vrp", "vrplib", []),
        ("in.sol", "vrplib", []),  # the instance is in.vrp, its solution would be in.sol
        ("in.json", "csv", ["-o", "in.json"]),
    ],
)
def test_cli_export_refuses_to_overwrite_its_input(solved, tmp_path, capsys, name, fmt, extra):
    source = _copy(solved, tmp_path, name)
    before = source.read_bytes()
    extra = [str(tmp_path / e) if e.endswith(".json") else e for e in extra]
    assert main(["export", str(source), "--to", fmt, *extra]) == 2
    assert "is the input file" in capsys.readouterr().err
    assert source.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # nothing half-written


def test_cli_export_refuses_a_solution_linked_to_its_input(solved, tmp_path, capsys):
    source = _copy(solved, tmp_path, "in.json")
    os.symlink(source, tmp_path / "out.sol")
    before = source.read_bytes()
    assert main(["export", str(source), "--to", "vrplib", "-o", str(tmp_path / "out.vrp")]) == 2
    assert "is the input file" in capsys.readouterr().err
    assert source.read_bytes() == before and not (tmp_path / "out.vrp").exists()


def test_writers_refuse_their_sources(tmp_path):
    target = tmp_path / "m.lp"
    target.write_text("keep")
    with pytest.raises(PathError, match="is the input file"):
        write_model(P, target, sources=[target])
    solved_instance = mrta_opt.SolvedInstance(P, mrta_opt.solve(P, "milp"))
    with pytest.raises(PathError, match="is the input file"):
        write_routes_csv(solved_instance, target, sources=[target])
    (tmp_path / "m.sol").write_text("keep")
    with pytest.raises(PathError, match="is the input file"):
        write_vrplib(solved_instance, tmp_path / "m.vrp", sources=[tmp_path / "m.sol"])
    with pytest.raises(PathError, match="overwritten by its solution"):
        write_vrplib(solved_instance, tmp_path / "x.sol")
    assert target.read_text() == "keep" and not (tmp_path / "m.vrp").exists()


# -- model files: suffixes, folders, parents, links -----------------------------------
def test_write_model_names_bad_paths(tmp_path):
    (tmp_path / "file").write_text("x")
    cases = [
        (tmp_path, "is a folder"),
        (tmp_path / "model", "has no suffix"),
        (tmp_path / "model.txt", "suffix '.txt'"),
        (tmp_path / "model.mps.gz", "suffix '.gz'"),
        (tmp_path / "file" / "m.mps", "not a folder"),
        ("", "empty"),
    ]
    for path, message in cases:
        with pytest.raises(PathError, match=message):
            write_model(P, path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_write_model_creates_parents_follows_links_and_takes_any_case(tmp_path):
    out = write_model(P, tmp_path / "new" / "dir" / "m.mps")
    assert out.read_text().startswith("* mrta-opt")
    os.symlink(tmp_path / "target" / "t.lp", tmp_path / "dangling.lp")
    write_model(P, tmp_path / "dangling.lp")  # writes through the link, as open() would
    assert (tmp_path / "target" / "t.lp").read_text().startswith("\\ mrta-opt")
    assert (tmp_path / "dangling.lp").is_symlink()
    write_model(P, tmp_path / "UPPER.LP")
    assert (tmp_path / "UPPER.LP").read_text().startswith("\\ mrta-opt")
    leftovers = [p.name for p in tmp_path.rglob(".*")]
    assert leftovers == []  # no temporary files left beside them


@pytest.mark.parametrize("fmt", ["mps", "lp"])
def test_cli_model_export_bad_outputs_exit_2(solved, tmp_path, capsys, fmt):
    (tmp_path / "file").write_text("x")
    os.mkdir(tmp_path / "folder")
    for out, message in [
        (tmp_path / "folder", "is a folder"),
        (tmp_path / "noext", "has no suffix"),
        (tmp_path / "m.txt", "suffix '.txt'"),
        (tmp_path / "file" / f"m.{fmt}", "not a folder"),
        (tmp_path / ("m.lp" if fmt == "mps" else "m.mps"), f"writes a '.{fmt}' file"),
    ]:
        assert main(["export", str(solved), "--to", fmt, "-o", str(out)]) == 2, out
        assert message in capsys.readouterr().err, out
    assert main(["export", str(solved), "--to", fmt, "-o", str(tmp_path / "a" / f"m.{fmt}")]) == 0
    assert (tmp_path / "a" / f"m.{fmt}").exists()


@pytest.mark.parametrize(("fmt", "suffix"), [("vrplib", "vrp"), ("csv", "csv")])
def test_outputs_under_a_regular_file_are_named(solved, tmp_path, capsys, fmt, suffix):
    (tmp_path / "file").write_text("x")
    out = tmp_path / "file" / f"x.{suffix}"
    assert main(["export", str(solved), "--to", fmt, "-o", str(out)]) == 2
    assert "not a folder" in capsys.readouterr().err
    solved_instance = mrta_opt.load(solved)
    write = write_vrplib if fmt == "vrplib" else write_routes_csv
    with pytest.raises(PathError, match="not a folder"):
        write(solved_instance, out)


# -- CLI options the format ignores, empty names ------------------------------------------
@pytest.mark.parametrize(
    ("fmt", "flags", "named"),
    [
        ("vrplib", ["--cut-loop"], "--cut-loop applies"),
        ("csv", ["--formulation", "mtz"], "--formulation applies"),
        ("vrplib", ["--formulation", "dfj", "--cut-loop"], "--formulation and --cut-loop apply"),
    ],
)
def test_cli_refuses_flags_the_format_ignores(solved, tmp_path, capsys, fmt, flags, named):
    out = tmp_path / "out"
    assert main(["export", str(solved), "--to", fmt, "-o", str(out), *flags]) == 2
    assert named in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_cli_refuses_an_empty_output_name(solved, capsys):
    assert main(["export", str(solved), "--to", "mps", "-o", ""]) == 2
    assert "-o/--output is empty" in capsys.readouterr().err
    assert not solved.with_suffix(".mps").exists()


# -- options of the wrong type, worlds without tasks ------------------------------------
def test_export_options_of_the_wrong_type(tmp_path):
    for bad in ("yes", 1, None):
        with pytest.raises(InvalidOptionError, match="cut_loop"):
            write_model(P, tmp_path / "m.mps", "dfj", cut_loop=bad)
    with pytest.raises(InvalidOptionError, match="relax"):
        to_pyomo(P, relax="no")
    with pytest.raises(InvalidOptionError, match="relax"):
        to_cvxpy(P, relax=1)
    with pytest.raises(InvalidOptionError, match="unknown formulation"):
        write_model(P, tmp_path / "m.mps", ["flow"])
    with pytest.raises(InvalidOptionError, match="Problem or a MilpModel"):
        write_model("world.json", tmp_path / "m.mps")
    assert list(tmp_path.iterdir()) == []


def test_cvxpy_model_of_a_world_without_tasks_solves_to_zero():
    import cvxpy as cp

    from mrta_opt.problem import Problem

    empty = Problem(np.zeros((3, 2)), np.zeros((0, 2)), 2)
    for relax in (False, True):
        prob, v = to_cvxpy(empty, relax=relax)
        prob.solve(solver=cp.HIGHS)
        assert prob.value == 0.0 and v["x"].shape == (3, 0)


# -- VRPLIB and CSV readers ---------------------------------------------------------------
VRP = TINY_CVRP


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("DEPOT_SECTION\n1\n", "DEPOT_SECTION\n9\n", "DEPOT_SECTION names location 9, outside"),
        ("DEPOT_SECTION\n1\n", "DEPOT_SECTION\n0\n", "DEPOT_SECTION names location 0, outside"),
        ("CAPACITY: 20\n", "CAPACITY: 20\nMRTA_CAPACITY: abc\n", "MRTA_CAPACITY is 'abc'"),
        ("CAPACITY: 20\n", "CAPACITY: 20\nMRTA_CAPACITY: 0\n", "MRTA_CAPACITY is 0"),
        ("VEHICLES: 2", "VEHICLES: 1000000000", "VEHICLES is 1000000000; a count from 0"),
        ("VEHICLES: 2", "VEHICLES: -2", "VEHICLES is -2"),
        ("VEHICLES: 2", "VEHICLES: many", "VEHICLES is 'many', not a count"),
        ("CAPACITY: 20", "CAPACITY: abc", "CAPACITY is 'abc', not a number"),
        ("CAPACITY: 20", "CAPACITY: 0", "CAPACITY must be a positive number"),
        ("2 1 0", "2 x 0", "NODE_COORD_SECTION holds entries that are not numbers"),
        ("2 10", "2 q", "DEMAND_SECTION holds entries that are not numbers"),
        (
            "DEPOT_SECTION",
            "VEHICLES_DEPOT_SECTION\n1 7\n2 1\nDEPOT_SECTION",
            "VEHICLES_DEPOT_SECTION names location 7",
        ),
    ],
)
def test_read_vrplib_names_what_does_not_fit(tmp_path, old, new, message):
    assert old in VRP
    (tmp_path / "bad.vrp").write_text(VRP.replace(old, new))
    with pytest.raises(DataFormatError, match=message):
        read_vrplib(tmp_path / "bad.vrp")


def test_read_vrplib_refuses_folders_garbage_and_bad_solutions(tmp_path):
    (tmp_path / "ok.vrp").write_text(VRP)
    with pytest.raises(PathError, match="is a folder"):
        read_vrplib(tmp_path)
    (tmp_path / "junk.vrp").write_bytes(b"hello\nworld\x00\n")
    with pytest.raises(DataFormatError, match="not a readable VRPLIB instance"):
        read_vrplib(tmp_path / "junk.vrp")
    (tmp_path / "a.sol").write_text("Route #1: a b\n")
    with pytest.raises(DataFormatError, match="not a readable VRPLIB solution"):
        read_vrplib(tmp_path / "ok.vrp", tmp_path / "a.sol")
    (tmp_path / "b.sol").write_text("Route #1: 99\n")
    with pytest.raises(DataFormatError, match="visits 99, not a client"):
        read_vrplib(tmp_path / "ok.vrp", tmp_path / "b.sol")
    with pytest.raises(PathError, match="is a folder"):
        read_vrplib(tmp_path / "ok.vrp", tmp_path)


def test_vrplib_writer_checks_the_matrix_size_before_allocating(monkeypatch, tmp_path):
    import mrta_opt.export.vrplib as export

    monkeypatch.setattr(export, "VRPLIB_MAX_MATRIX_LOCATIONS", 6)
    with pytest.raises(ProblemTooLargeError, match="at most 6 locations"):
        write_vrplib(P, tmp_path / "big.vrp")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("agent,order\n0,0\n", "no column task"),
        ("agent,order,task,x,y\nzero,0,,0,0\n", "line 2: agent, order and task must be integers"),
        ("agent,order,task,x,y\n0,1,-3,0,0\n", "line 2: negative"),
    ],
)
def test_read_routes_csv_names_bad_rows(tmp_path, text, message):
    (tmp_path / "r.csv").write_text(text)
    with pytest.raises(DataFormatError, match=message):
        read_routes_csv(tmp_path / "r.csv")


def test_every_refusal_is_an_mrta_error():
    # the CLI's main turns these into exit code 2
    for cls in (PathError, DataFormatError, InvalidOptionError, ProblemTooLargeError):
        assert issubclass(cls, MrtaError)


def test_missing_optional_libraries_are_named(monkeypatch, tmp_path):
    import sys

    from mrta_opt.errors import SolverUnavailableError

    (tmp_path / "ok.vrp").write_text(VRP)
    for name in ("vrplib", "vrplib.parse", "pyomo.environ", "pyomo", "cvxpy"):
        monkeypatch.setitem(sys.modules, name, None)  # import raises ImportError
    with pytest.raises(SolverUnavailableError, match="mrta-opt\\[vrplib\\]"):
        write_vrplib(P, tmp_path / "w.vrp")
    with pytest.raises(SolverUnavailableError, match="vrplib"):
        read_vrplib(tmp_path / "ok.vrp")
    with pytest.raises(SolverUnavailableError, match="pip install pyomo"):
        to_pyomo(P)
    with pytest.raises(SolverUnavailableError, match="pip install cvxpy"):
        to_cvxpy(P)
    assert not (tmp_path / "w.vrp").exists()
