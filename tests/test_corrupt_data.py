"""Corrupt and inconsistent data is refused clearly.

* every corrupt file is a :class:`DataFormatError` (deep nesting, bad schema
  versions, impossible bounds and gaps, malformed coordinates), checked by a
  fuzz property over every field of valid documents;
* a dataset's optimal costs are checked against its own solutions;
* the dataset-build cache serves a record only when it is at least as strong
  as the request, checks options before reading it, and re-solves corrupt
  records;
* saving goes through symlinks and refuses folders.
"""

from __future__ import annotations

import copy
import json
import math
import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import mrta_opt
from mrta_opt import DataFormatError, Dataset, InvalidOptionError, Problem, Solution, worlds
from mrta_opt.cli import main
from mrta_opt.dataset_builder import build_dataset, check_dataset_name, record_serves
from mrta_opt.dataset_cache import read_record, record_path
from mrta_opt.datasets import check_optimal_cost, reference_cost
from mrta_opt.errors import InvalidSolutionError, UnknownMethodError
from mrta_opt.io import SolvedInstance, from_dict, loads, to_dict
from mrta_opt.solution import Status

DEEP = "[" * 100_000 + "]" * 100_000


@pytest.fixture(scope="module")
def problem() -> Problem:
    return worlds.random_problem(3, 6, seed=4, capacity=3)


@pytest.fixture(scope="module")
def exact(problem) -> Solution:
    return mrta_opt.solve(problem, "bruteforce")


@pytest.fixture(scope="module")
def milp(problem) -> Solution:
    return mrta_opt.solve(problem, "milp")


# -- corrupt files ------------------------------------------------------------------
def test_deeply_nested_json_is_a_format_error(tmp_path, problem):
    path = tmp_path / "deep.json"
    path.write_text(DEEP)
    with pytest.raises(DataFormatError, match="nested too deeply|corrupt"):
        mrta_opt.load(path)
    doc = to_dict(problem)
    text = json.dumps(doc).replace('"capacity": 3', '"capacity": ' + DEEP)
    with pytest.raises(DataFormatError):
        loads(text)
    doc["problem"]["tasks"] = [[[[[[1, 2]]]]]]
    with pytest.raises(DataFormatError, match="shape"):
        from_dict(doc)


@pytest.mark.parametrize("version", [True, 1.0, "1", None, [1], 2])
def test_schema_version_must_be_the_integer(problem, version):
    doc = to_dict(problem)
    doc["schema_version"] = version
    with pytest.raises(DataFormatError, match="schema version"):
        from_dict(doc)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("bound", "above", "above the cost"),
        ("gap", -5, "gap"),
        ("gap", 2.0, "gap"),
        ("gap", 0.5, "does not match"),
        ("iterations", -3, "iterations"),
        ("messages", -1, "messages"),
        ("runtime_s", -1.0, "runtime_s"),
        ("cost", -2.0, "cost"),
        ("method", 5, "method"),
        ("bound", math.nan, "bound"),
        ("bound", math.inf, "bound"),
    ],
)
def test_impossible_solution_fields(problem, milp, field, value, match):
    doc = to_dict(milp, problem)
    doc["solution"][field] = milp.cost * 1.5 if value == "above" else value
    text = json.dumps(doc)  # NaN / Infinity are written as JSON extensions
    with pytest.raises(DataFormatError, match=match):
        loads(text)


def test_bound_nan_no_longer_gives_gap_zero(problem, exact):
    with pytest.raises(InvalidSolutionError, match="bound"):
        Solution.from_routes(problem, exact.routes, "optimal", bound=math.nan)
    with pytest.raises(InvalidSolutionError, match="bound"):
        Solution.from_routes(problem, exact.routes, "optimal", bound=exact.cost * 2)
    s = Solution(exact.routes, exact.cost, bound=exact.cost * 2)
    with pytest.raises(InvalidSolutionError, match="bound"):
        s.verify(problem)
    with pytest.raises(InvalidSolutionError, match="gap"):
        Solution(exact.routes, exact.cost, gap=-5.0).verify(problem)
    with pytest.raises(InvalidSolutionError, match="iterations"):
        Solution(exact.routes, exact.cost, iterations=-3).verify(problem)


@pytest.mark.parametrize(
    "tasks",
    [[[]], [[1.0, 2.0, 3.0]], [[1.0]], [["1", "2"]], [[True, 0.0]], [[10**400, 0]], "ab", 5],
)
def test_malformed_coordinates_in_a_file(problem, tasks):
    doc = to_dict(problem)
    doc["problem"]["tasks"] = tasks
    with pytest.raises(DataFormatError):
        from_dict(doc)


def test_zero_by_three_task_array_in_a_file(problem):
    doc = to_dict(problem)
    doc["problem"]["tasks"] = [[], [], []]  # a (3, 0) list; np.zeros((0, 3)) has no JSON form
    with pytest.raises(DataFormatError, match="shape"):
        from_dict(doc)


# Coordinates whose distances overflow float (|x| > ~1e154) are refused by Problem
# itself (tests/test_invalid_input.py): the fuzz keeps finite values below that, plus the
# non-finite ones and integers too large for any float, which the format refuses.
JSON = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**6), max_value=10**6)
    | st.sampled_from([10**400, -(10**400), math.nan, math.inf, -math.inf])
    | st.floats(min_value=-1e100, max_value=1e100)
    | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=5), inner),
    max_leaves=12,
)


def _paths(doc, prefix=()):
    yield prefix
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(doc, list):
        for k, v in enumerate(doc[:3]):
            yield from _paths(v, (*prefix, k))


def _replace(doc, path, value):
    doc = copy.deepcopy(doc)
    if not path:
        return value
    node = doc
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return doc


def _documents():
    p = worlds.random_problem(2, 3, seed=1, capacity=2)
    s = mrta_opt.solve(p, "milp")
    ds = Dataset("d", [p], [s.cost], {"milp": [s]})
    return [to_dict(p), to_dict(s, p), to_dict(ds)]


DOCS = _documents()
PATHS = [(k, path) for k, d in enumerate(DOCS) for path in _paths(d)]


@settings(max_examples=5 * settings().max_examples, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(PATHS), JSON)
def test_fuzz_any_field_any_value_is_valid_or_a_format_error(where, value):
    """Replace any field of a valid document by any JSON value: valid or DataFormatError."""
    k, path = where
    doc = _replace(DOCS[k], path, value)
    text = json.dumps(doc)
    try:
        obj = loads(text)
    except DataFormatError:
        return
    assert isinstance(obj, (Problem, Solution, Dataset, SolvedInstance))
    if isinstance(obj, SolvedInstance):
        obj.solution.verify(obj.problem)
        assert obj.problem == from_dict({**doc, "kind": "problem"})


# -- datasets: optimal costs ---------------------------------------------------------
def _dataset_doc(problem, milp, cost):
    doc = to_dict(Dataset("d", [problem], [None], {"milp": [milp]}))
    doc["optimal_costs"] = [cost]
    return json.dumps(doc)


@pytest.mark.parametrize(
    ("factor", "match"),
    [
        (0.019, "below"),  # an "optimum" at 1.9 % of the proven one
        (0.9, "differs|below"),  # a proven optimum is stored: they must agree
        (1.5, "above"),  # a stored allocation is cheaper than the "optimum"
        (-1.0, ">= 0"),
        (math.nan, "number"),
        (math.inf, "number"),
    ],
)
def test_inconsistent_optimal_costs_are_rejected(tmp_path, problem, milp, factor, match):
    path = tmp_path / "d.json"
    path.write_text(_dataset_doc(problem, milp, milp.cost * factor))
    with pytest.raises(DataFormatError, match=match):
        mrta_opt.load(path)
    if math.isfinite(factor) and factor >= 0:
        with pytest.raises(DataFormatError, match=match):
            Dataset("d", [problem], [milp.cost * factor], {"milp": [milp]})


def test_optimal_cost_below_any_allocation_is_rejected_without_solutions(problem):
    floor = mrta_opt.lower_bound(problem, "assignment")
    with pytest.raises(DataFormatError, match="assignment lower bound"):
        Dataset("d", [problem], [floor * 0.5])
    with pytest.raises(DataFormatError, match="finite"):
        Dataset("d", [problem], [True])
    Dataset("d", [problem], [floor])  # allowed: not below any bound we know


def test_optimal_cost_checks_against_bounds_and_other_optima(problem, exact, milp):
    greedy = mrta_opt.solve(problem, "greedy")
    check_optimal_cost(problem, exact.cost, [greedy, milp, None])
    bounded = Solution.from_routes(problem, greedy.routes, "feasible", bound=exact.cost)
    with pytest.raises(DataFormatError, match="lower bound"):
        check_optimal_cost(problem, exact.cost * 0.95, [bounded])
    wrong_optimum = Solution.from_routes(problem, greedy.routes, "optimal")
    if greedy.cost > exact.cost * 1.001:
        with pytest.raises(DataFormatError, match="above"):
            check_optimal_cost(problem, None, [wrong_optimum, exact])


def test_reference_cost_never_beats_a_solution(problem, exact, milp):
    greedy = mrta_opt.solve(problem, "greedy")
    assert reference_cost(None, []) == (None, "none")
    assert reference_cost(None, [greedy]) == (greedy.cost, "best")
    assert reference_cost(None, [greedy, milp]) == (milp.cost, "optimal")
    assert reference_cost(exact.cost, [greedy]) == (exact.cost, "optimal")
    # a stored "optimum" above a fresh proven one: the fresh one is the reference
    ref, kind = reference_cost(milp.cost * 1.2, [milp, greedy])
    assert ref == milp.cost and kind == "optimal"
    assert milp.percent_optimality(ref) == 100.0
    # a stored "optimum" above an unproven solution is not an optimum
    ref, kind = reference_cost(greedy.cost * 2, [greedy])
    assert ref == greedy.cost and kind == "best"


# -- dataset builds: cache strength, options first, corrupt records ------------------
def _worlds():
    return [worlds.random_problem(2, 4, seed=s, capacity=2) for s in range(3)]


def test_options_are_checked_before_the_cache_is_read(tmp_path):
    probs = _worlds()
    bad = [
        dict(options={"formulation": "bogus"}),
        dict(options={"time_limit": 0}),
        dict(options={"time_limit": -1}),
        dict(options={"formulation": "dfj", "timelimit": 3}),
        dict(n_worlds=-1),
        dict(workers=0),
    ]
    for kwargs in bad:
        kwargs = {"workers": 1, **kwargs}
        with pytest.raises(InvalidOptionError):
            build_dataset("d", probs, cache_dir=tmp_path, progress=False, **kwargs)
    with pytest.raises(UnknownMethodError):
        build_dataset("d", probs, cache_dir=tmp_path, method="milpp", progress=False)
    assert not (tmp_path / "d").exists()  # nothing read, nothing written


@pytest.mark.parametrize(
    "name", ["../../escape", "a/b", "/abs", "..", ".", "", "a\\b", "x\n", 5, "-x"]
)
def test_dataset_names_must_be_plain(tmp_path, name):
    with pytest.raises(InvalidOptionError, match="plain name"):
        check_dataset_name(name)
    with pytest.raises(InvalidOptionError):
        build_dataset(name, _worlds(), cache_dir=tmp_path / "c", workers=1, progress=False)
    assert not any(p.name == "escape" for p in tmp_path.parent.rglob("escape"))


def test_record_strength_rule(problem, exact, milp):
    greedy = mrta_opt.solve(problem, "greedy")
    timed = Solution(greedy.routes, greedy.cost, Status.TIME_LIMIT, method="milp")
    req = lambda **o: {"method": "milp", "options": o}  # noqa: E731
    assert record_serves(milp, None, "milp", {"formulation": "mtz"})  # optimum: any
    assert not record_serves(milp, None, "greedy", {})  # another method
    assert not record_serves(timed, None, "milp", {"time_limit": 1.0})  # options unknown
    assert not record_serves(timed, req(time_limit=0.01), "milp", {})  # optimum asked
    assert not record_serves(timed, req(time_limit=5), "milp", {"time_limit": 10})
    assert record_serves(timed, req(time_limit=5, threads=1), "milp", {"time_limit": 2})
    assert not record_serves(
        timed, req(time_limit=5), "milp", {"time_limit": 2, "formulation": "mtz"}
    )
    assert record_serves(greedy, {"method": "greedy", "options": {}}, "greedy", {})


def test_time_limited_record_does_not_serve_an_optimum_request(tmp_path):
    probs = _worlds()
    ds = build_dataset("d", probs, cache_dir=tmp_path, workers=1, progress=False)
    assert ds.metadata["solved_now"] == 3
    # make world 1's record a time-limited greedy incumbent
    g = mrta_opt.solve(probs[1], "greedy")
    weak = Solution(g.routes, g.cost, Status.TIME_LIMIT, method="milp")
    rec = {
        **to_dict(weak, probs[1]),
        "request": {"method": "milp", "options": {"time_limit": 0.01}},
    }
    record_path(tmp_path / "d", 1).write_text(json.dumps(rec))
    ds = build_dataset("d", probs, cache_dir=tmp_path, workers=1, progress=False)
    assert (ds.metadata["solved_now"], ds.metadata["from_cache"]) == (1, 2)
    assert all(c is not None for c in ds.optimal_costs)
    # a proven optimum serves a request for another formulation, and says so honestly
    ds = build_dataset(
        "d",
        probs,
        cache_dir=tmp_path,
        workers=1,
        progress=False,
        options={"formulation": "mtz"},
    )
    assert ds.metadata["from_cache"] == 3
    used = ds.metadata["solved_with"]
    assert all("formulation" not in (g["options"] or {}) for g in used)
    assert sum(g["worlds"] for g in used) == 3
    assert all(s.info.get("formulation") != "mtz" for s in ds.solutions["milp"])


@pytest.mark.parametrize(
    "content", ["null", "[1]", DEEP, '{"problem": null}', "{", "\xff", '"x"', "1e999", ""]
)
def test_corrupt_records_are_solved_again(tmp_path, content):
    probs = _worlds()
    build_dataset("d", probs, cache_dir=tmp_path, workers=1, progress=False)
    path = record_path(tmp_path / "d", 0)
    path.write_text(content, encoding="utf-8")
    assert read_record(path, probs[0]) is None
    ds = build_dataset("d", probs, cache_dir=tmp_path, workers=1, progress=False)
    assert (ds.metadata["solved_now"], ds.metadata["from_cache"]) == (1, 2)
    assert read_record(path, probs[0]) is not None


def test_record_with_an_impossible_bound_is_solved_again(tmp_path):
    probs = _worlds()
    build_dataset("d", probs, cache_dir=tmp_path, workers=1, progress=False)
    path = record_path(tmp_path / "d", 2)
    doc = json.loads(path.read_text())
    doc["solution"]["bound"] = doc["solution"]["cost"] * 3
    path.write_text(json.dumps(doc))
    ds = build_dataset("d", probs, cache_dir=tmp_path, workers=1, progress=False)
    assert ds.metadata["solved_now"] == 1


def test_cli_build_errors_are_clear(tmp_path, capsys):
    p = worlds.random_problem(2, 3, seed=0, capacity=2)
    sol_path, prob_path = tmp_path / "s.json", tmp_path / "p.json"
    mrta_opt.save(mrta_opt.solve(p, "greedy"), sol_path, problem=p)
    mrta_opt.save(p, prob_path)
    cache = str(tmp_path / "c")
    for argv, match in [
        (["--input", str(sol_path)], "holds a solution"),
        (["--input", str(prob_path), "--time-limit", "0"], "time_limit"),
        (["--input", str(prob_path), "--time-limit", "-3"], "time_limit"),
        (["--input", str(prob_path), "--worlds", "-1"], "--worlds"),
        (["--input", str(prob_path), "--formulation", "bogus"], "formulation"),
        (["--input", str(tmp_path)], "cannot read"),
    ]:
        assert main(["dataset", "build", "x", "--cache", cache, "-q", *argv]) == 2
        err = capsys.readouterr().err
        assert match in err and "Traceback" not in err, (argv, err)
    assert (
        main(
            ["dataset", "build", "../../escape", "--input", str(prob_path), "--cache", cache, "-q"]
        )
        == 2
    )
    assert "plain name" in capsys.readouterr().err
    assert not (tmp_path / "escape").exists() and not (tmp_path.parent / "escape").exists()


# -- saving --------------------------------------------------------------------------
def test_save_writes_through_a_symlink(tmp_path, problem):
    target = tmp_path / "real" / "p.json"
    target.parent.mkdir()
    target.write_text("old")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    mrta_opt.save(problem, link)
    assert link.is_symlink() and os.path.realpath(link) == str(target)
    assert mrta_opt.load(target) == problem
    chain = tmp_path / "chain.json"
    chain.symlink_to(link)
    mrta_opt.save(problem, chain)
    assert chain.is_symlink() and link.is_symlink() and mrta_opt.load(target) == problem
    assert not list(tmp_path.glob(".*.tmp")) and not list(target.parent.glob(".*.tmp"))


def test_save_to_a_folder_is_a_clear_error(tmp_path, problem, capsys):
    with pytest.raises(DataFormatError, match="folder"):
        mrta_opt.save(problem, tmp_path)
    prob_path = tmp_path / "p.json"
    mrta_opt.save(problem, prob_path)
    code = main(["solve", str(prob_path), "--method", "greedy", "-o", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "folder" in err and "Traceback" not in err
