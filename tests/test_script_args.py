"""The scripts' flag converters, and benchmarks refusing bad flags in one line before a run."""

from __future__ import annotations

import argparse

import pytest

from mrta_opt._script_args import count, int_list, milp_configs, names, probability, seconds


def test_the_converters_read_good_values_in_order():
    assert int_list("sizes")("5, 10,20") == [5, 10, 20]
    assert int_list("counts", minimum=0)("0,3") == [0, 3]
    assert names("rules", ("a", "b"))("b,a") == ["b", "a"]
    assert names("sets")("x") == ["x"]
    assert count(0)("0") == 0 and count(1)("7") == 7
    assert seconds("0") == 0.0 and seconds("2.5") == 2.5
    assert probability("0") == 0.0 and probability("0.2") == 0.2
    assert milp_configs("highs:dfj,pulp:mtz") == ["highs:dfj", "pulp:mtz"]


@pytest.mark.parametrize(
    ("convert", "text", "words"),
    [
        (int_list("sizes"), "x", "'x' is not an integer >= 1 (sizes)"),
        (int_list("sizes"), "5,x", "'5,x': 'x' is not an integer"),
        (int_list("sizes"), "0", "not an integer >= 1"),
        (int_list("sizes"), "5,,10", "'5,,10': has an empty entry"),
        (int_list("sizes"), "", "names no sizes"),
        (names("models"), "a,,b", "has an empty entry"),
        (milp_configs, "highs:dfj,", "has an empty entry"),
        (names("rules", ("a", "b")), "a,c", "unknown rules 'c'; known: a, b"),
        (count(1), "0", "'0' is not an integer >= 1"),
        (count(0), "2.5", "not an integer"),
        (seconds, "nan", "not a finite number of seconds"),
        (seconds, "-1", "not a finite number of seconds"),
        (probability, "1", "not a probability in [0, 1)"),
        (milp_configs, "highs", "'highs' is not BACKEND:FORMULATION"),
        (milp_configs, "gurobi:dfj", "'gurobi:dfj' is not BACKEND:FORMULATION"),
        (milp_configs, "highs:tsp", "'highs:tsp' is not BACKEND:FORMULATION"),
    ],
)  # fmt: skip
def test_a_bad_value_is_refused_naming_it(convert, text, words):
    with pytest.raises(argparse.ArgumentTypeError) as info:
        convert(text)
    assert words in str(info.value)


@pytest.mark.parametrize(
    ("script", "argv", "words"),
    [
        ("bench_generalise", ["--model", "learned", "--sizes", "x"], "argument --sizes"),
        ("bench_generalise", ["--model", "learned", "--families", "moon"], "unknown world fam"),
        ("bench_generalise", ["--model", "nobody"], "unknown bidder 'nobody'"),
        ("bench_generalise", ["--model", "learned,,lstm"], "has an empty entry"),
        ("bench_portfolio", ["--graph", "bogus"], "argument --graph: invalid choice"),
        ("bench_portfolio", ["--tight-worlds", "-1"], "argument --tight-worlds"),
        ("bench_learned", ["--worlds", "x"], "argument --worlds"),
        ("bench_learned", ["--bidders", "learned+nobody", "--worlds", "0", "--tight-worlds", "0",
                           "--nowarp-worlds", "0", "--loss-worlds", "0"], "unknown bidder"),
        ("bench_milp", ["--configs", "highs:dfj,bogus:x"], "argument --configs"),
        ("bench_milp", ["--large", "50"], "'50' is not AGENTSxTASKS"),
        ("bench_milp", ["--large", "50x200,"], "has an empty entry"),
        ("bench_learned", ["--bidders", "learned,"], "has an empty entry"),
        ("bench_dynamic", ["--policies", "warm,x"], "unknown policies 'x'"),
        ("bench_improve", ["--sizes", "5,10", "--tight-worlds", "1,2,3"], "one per size"),
    ],
)  # fmt: skip
def test_a_benchmark_refuses_a_bad_flag_in_one_line_before_any_run(
    benchmark_script, capsys, script, argv, words
):
    with pytest.raises(SystemExit) as info:
        benchmark_script(script).main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err
    lines = err.strip().splitlines()  # argparse's usage, then the one error line
    assert lines[0].startswith("usage:") and words in lines[-1]
    assert [line for line in lines if "error:" in line] == [lines[-1]]


def test_a_project_error_of_the_run_is_refused_in_one_line_and_others_propagate(capsys):
    from mrta_opt._script_args import run_or_refuse
    from mrta_opt.errors import SolverUnavailableError

    parser = argparse.ArgumentParser(prog="bench_x")

    def missing_solver():
        raise SolverUnavailableError("backend 'scip' needs pyscipopt")

    with pytest.raises(SystemExit) as info:
        run_or_refuse(parser, missing_solver)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("bench_x: error: backend 'scip' needs pyscipopt")
    assert run_or_refuse(parser, lambda n: n + 1, 4) == 5

    def bug():
        raise ZeroDivisionError

    with pytest.raises(ZeroDivisionError):  # a defect is not dressed up as bad input
        run_or_refuse(parser, bug)
