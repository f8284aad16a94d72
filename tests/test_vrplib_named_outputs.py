"""``write_vrplib`` (and ``mrta-opt export --to vrplib``) replaces only files named as output:
an existing ``.sol`` beside the named ``.vrp`` is kept, and ``solution_path=``
(``--solution-out``) names the solution file as output."""

from __future__ import annotations

import os

import pytest

import mrta_opt
from mrta_opt import worlds
from mrta_opt.cli import main
from mrta_opt.errors import InvalidOptionError, PathError
from mrta_opt.export import SolutionFileExistsError, read_vrplib, write_vrplib

P = worlds.random_problem(4, 9, seed=3, capacity="tight")
OLD_SOL = b"Route #1: 5\nCost 1\n# the user's own solution file\n"
OLD_VRP = b"NAME: the user's instance\n"


@pytest.fixture(scope="module")
def solved() -> mrta_opt.SolvedInstance:
    return mrta_opt.SolvedInstance(P, mrta_opt.solve(P, "greedy"))


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


# -- the solution file beside a named VRPLIB instance ----------------------------------------
def test_an_existing_solution_beside_the_named_instance_is_kept_and_nothing_is_written(
    tmp_path, solved
):
    (tmp_path / "k.sol").write_bytes(OLD_SOL)
    with pytest.raises(SolutionFileExistsError, match=r"k\.sol: exists.*solution_path=") as err:
        write_vrplib(solved, tmp_path / "k.vrp")
    assert isinstance(err.value, PathError) and err.value.path == tmp_path / "k.sol"
    assert "or remove it" in str(err.value)
    assert (tmp_path / "k.sol").read_bytes() == OLD_SOL
    assert _names(tmp_path) == ["k.sol"]  # no instance, no temporary file


def test_a_refused_solution_leaves_an_existing_instance_untouched(tmp_path, solved):
    (tmp_path / "k.sol").write_bytes(OLD_SOL)
    (tmp_path / "k.vrp").write_bytes(OLD_VRP)
    with pytest.raises(SolutionFileExistsError):
        write_vrplib(solved, tmp_path / "k.vrp")
    assert (tmp_path / "k.vrp").read_bytes() == OLD_VRP
    assert (tmp_path / "k.sol").read_bytes() == OLD_SOL
    assert _names(tmp_path) == ["k.sol", "k.vrp"]


def test_a_second_write_of_a_solved_instance_to_one_name_is_refused(tmp_path, solved):
    vrp, sol = write_vrplib(solved, tmp_path / "k.vrp")
    first = sol.read_bytes()
    with pytest.raises(SolutionFileExistsError):
        write_vrplib(solved, vrp)
    assert sol.read_bytes() == first
    # a problem alone writes no solution, so the named instance is replaced and k.sol kept
    assert write_vrplib(P, vrp) == [vrp]
    assert sol.read_bytes() == first


def test_a_named_solution_path_is_output_and_may_be_replaced(tmp_path, solved):
    (tmp_path / "k.sol").write_bytes(OLD_SOL)
    vrp, sol = write_vrplib(solved, tmp_path / "k.vrp", solution_path=tmp_path / "k.sol")
    assert sol == tmp_path / "k.sol" and sol.read_bytes() != OLD_SOL
    back = read_vrplib(vrp, sol)
    assert back.problem == P and back.solution.routes == solved.solution.routes


def test_a_solution_path_elsewhere_keeps_the_file_beside_the_instance(tmp_path, solved):
    (tmp_path / "k.sol").write_bytes(OLD_SOL)
    other = tmp_path / "sub" / "routes.sol"
    assert write_vrplib(solved, tmp_path / "k.vrp", solution_path=str(other)) == [
        tmp_path / "k.vrp",
        other,
    ]
    assert (tmp_path / "k.sol").read_bytes() == OLD_SOL
    assert read_vrplib(tmp_path / "k.vrp", other).solution.routes == solved.solution.routes


def _link_to_keep(tmp_path):
    keep = tmp_path / "keep.txt"
    keep.write_bytes(OLD_SOL)
    os.symlink(keep, tmp_path / "link.sol")
    return tmp_path / "link.sol"


@pytest.mark.parametrize(
    ("make", "words"),
    [
        (lambda tmp: tmp / "in.json", "is the input file"),
        (_link_to_keep, "is a link"),
        (lambda tmp: tmp / "k.vrp", "is the instance file"),
        (lambda tmp: tmp, "is a folder"),
        (lambda tmp: tmp / "in.json" / "x.sol", "not a folder"),
        (lambda tmp: "", "empty"),
        (lambda tmp: 7, "must be a str or path-like"),
    ],
)
def test_a_named_solution_path_still_passes_every_output_check(tmp_path, solved, make, words):
    source = tmp_path / "in.json"
    mrta_opt.save(solved.solution, source, problem=P)
    named = make(tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    with pytest.raises(PathError, match=words):
        write_vrplib(solved, tmp_path / "k.vrp", sources=[source], solution_path=named)
    assert not (tmp_path / "k.vrp").exists()
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before


def test_a_solution_path_with_no_solution_to_write_is_refused(tmp_path):
    with pytest.raises(InvalidOptionError, match="solution_path=.*no solution to write"):
        write_vrplib(P, tmp_path / "k.vrp", solution_path=tmp_path / "k.sol")
    assert _names(tmp_path) == []


# -- mrta-opt export --to vrplib -------------------------------------------------------------
@pytest.fixture
def solved_file(tmp_path, solved):
    path = tmp_path / "s.json"
    mrta_opt.save(solved.solution, path, problem=P)
    return path


def test_cli_export_keeps_an_existing_solution_and_says_how_to_name_it(solved_file, capsys):
    sol, vrp = solved_file.with_suffix(".sol"), solved_file.with_suffix(".vrp")
    sol.write_bytes(OLD_SOL)
    vrp.write_bytes(OLD_VRP)
    assert main(["export", str(solved_file), "--to", "vrplib"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{sol}: exists" in err and f"--solution-out {sol}" in err
    assert sol.read_bytes() == OLD_SOL and vrp.read_bytes() == OLD_VRP
    # named, it is output: replaced
    assert main(["export", str(solved_file), "--to", "vrplib", "--solution-out", str(sol)]) == 0
    assert read_vrplib(vrp, sol).solution.routes == mrta_opt.load(solved_file).solution.routes


def test_cli_export_writes_the_solution_where_solution_out_names_it(solved_file, tmp_path):
    out, routes = tmp_path / "x.vrp", tmp_path / "routes.sol"
    assert main(["export", str(solved_file), "--to", "vrplib", "-o", str(out),
                 "--solution-out", str(routes)]) == 0  # fmt: skip
    assert not out.with_suffix(".sol").exists()
    assert read_vrplib(out, routes).solution.routes == mrta_opt.load(solved_file).solution.routes


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--to", "csv", "--solution-out", "x.sol"], "--solution-out applies to --to vrplib"),
        (["--to", "lp", "--solution-out", "x.sol"], "--solution-out applies to --to vrplib"),
        (["--to", "vrplib", "--solution-out", ""], "--solution-out is empty"),
    ],
)
def test_cli_export_refuses_a_solution_out_it_would_not_write(
    solved_file, tmp_path, capsys, args, words
):
    before = _names(tmp_path)
    assert main(["export", str(solved_file), *args]) == 2
    assert words in capsys.readouterr().err
    assert _names(tmp_path) == before


def test_cli_export_refuses_a_solution_out_for_a_problem_alone(tmp_path, capsys):
    world = tmp_path / "w.json"
    mrta_opt.save(P, world)
    sol = tmp_path / "x.sol"
    assert main(["export", str(world), "--to", "vrplib", "--solution-out", str(sol)]) == 2
    assert "holds a problem only; --solution-out" in capsys.readouterr().err
    assert _names(tmp_path) == ["w.json"]
