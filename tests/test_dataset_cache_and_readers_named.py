"""Dataset caches keep what they hold, readers refuse what they cannot read as written.

* a build never replaces cached records (or a dataset file) made with another
  method or other options: it is refused before anything is solved or written;
* a cache record that is a FIFO or a folder is refused by name, without blocking;
* ``dataset build --input`` refuses the flags that apply to paper sets only;
* ``Dataset.add_solutions`` changes nothing when it refuses;
* the file reader takes integers, objects and lists exactly as the format writes
  them (no ``true`` for 1, no ``2.0`` for 2, no ``0`` for ``{}``);
* ``compare``, ``Job``, ``run_jobs`` and ``save`` name bad arguments with the
  project's errors.
"""

from __future__ import annotations

import json
import os
import stat
import threading
from pathlib import Path

import pytest

import mrta_opt
from mrta_opt import DataFormatError, Dataset, InvalidOptionError, PathError, worlds
from mrta_opt.batch import MAX_WORKERS, Job, run_jobs
from mrta_opt.cli import main
from mrta_opt.compare import compare
from mrta_opt.dataset_builder import CacheConflictError, build_dataset, record_superseded
from mrta_opt.dataset_cache import record_path
from mrta_opt.io import ProblemMismatchError, SolvedInstance, from_dict, loads, save, to_dict
from mrta_opt.solution import Solution, Status

P = worlds.random_problem


def _worlds(n: int = 2) -> list[mrta_opt.Problem]:
    return [P(2, 4, seed=s, capacity=2) for s in range(n)]


def _snapshot(cache: Path) -> dict[str, bytes]:
    return {str(p.relative_to(cache)): p.read_bytes() for p in cache.rglob("*") if p.is_file()}


def _build(cache: Path, problems, name: str = "mini", **kwargs):
    kwargs = {"workers": 1, "progress": False, **kwargs}
    return build_dataset(name, problems, cache_dir=cache, **kwargs)


# -- a build keeps records made otherwise ---------------------------------------------------
def test_a_build_with_another_method_keeps_the_proven_optima(tmp_path):
    ps = _worlds()
    first = _build(tmp_path, ps, options={"time_limit": 5})
    assert all(c is not None for c in first.optimal_costs)
    before = _snapshot(tmp_path)
    with pytest.raises(CacheConflictError, match=r"2 solved with milp.*another name"):
        _build(tmp_path, ps, method="greedy")
    assert _snapshot(tmp_path) == before  # records and mini.json as they were
    again = _build(tmp_path, ps, options={"time_limit": 5})
    assert (again.metadata["solved_now"], again.metadata["from_cache"]) == (0, 2)
    assert again.optimal_costs == first.optimal_costs
    other = _build(tmp_path, ps, name="mini-greedy", method="greedy")  # another name: fine
    assert other.metadata["solved_now"] == 2 and _snapshot(tmp_path / "mini") == {
        k.removeprefix("mini/"): v for k, v in before.items() if k.startswith("mini/")
    }


def _weak_record(cache: Path, problem, index: int, request) -> None:
    g = mrta_opt.solve(problem, "greedy")
    weak = Solution(g.routes, g.cost, Status.TIME_LIMIT, method="milp")
    doc = {**to_dict(weak, problem)}
    if request is not None:
        doc["request"] = request
    record_path(cache, index).write_text(json.dumps(doc))


def test_a_time_limited_record_of_other_options_is_not_replaced(tmp_path):
    ps = _worlds()
    _build(tmp_path, ps)
    request = {"method": "milp", "options": {"time_limit": 0.01, "formulation": "mtz"}}
    _weak_record(tmp_path / "mini", ps[1], 1, request)
    (tmp_path / "mini.json").unlink()
    before = _snapshot(tmp_path)
    with pytest.raises(CacheConflictError, match=r"formulation.*worlds 1\)"):
        _build(tmp_path, ps, options={"formulation": "dfj"})
    assert _snapshot(tmp_path) == before
    # the same options with a longer limit (or none) supersede it
    ds = _build(tmp_path, ps, options={"formulation": "mtz"})
    assert (ds.metadata["solved_now"], ds.metadata["from_cache"]) == (1, 1)


def test_a_record_of_unrecorded_options_is_not_replaced(tmp_path):
    ps = _worlds()
    _build(tmp_path, ps)
    _weak_record(tmp_path / "mini", ps[0], 0, None)
    with pytest.raises(CacheConflictError, match="options not recorded"):
        _build(tmp_path, ps)


def test_a_dataset_file_of_another_method_is_not_replaced(tmp_path):
    ps = _worlds()
    _build(tmp_path, ps)
    for rec in (tmp_path / "mini" / "worlds").iterdir():
        rec.unlink()
    before = (tmp_path / "mini.json").read_bytes()
    with pytest.raises(CacheConflictError, match=r"mini\.json: holds solutions of milp"):
        _build(tmp_path, ps, method="greedy")
    assert (tmp_path / "mini.json").read_bytes() == before
    assert not any((tmp_path / "mini" / "worlds").iterdir())


def test_record_superseded_rule():
    req = lambda **o: {"method": "milp", "options": o}  # noqa: E731
    assert record_superseded(req(time_limit=1), "milp", {})
    assert record_superseded(req(time_limit=1, threads=1), "milp", {"time_limit": 2})
    assert not record_superseded(req(time_limit=2), "milp", {"time_limit": 1})
    assert not record_superseded(req(time_limit=1), "milp", {"formulation": "mtz"})
    assert not record_superseded(req(), "greedy", {})
    assert not record_superseded(None, "milp", {})
    assert not record_superseded({"method": "milp", "options": None}, "milp", {})


# -- records that are not regular files ------------------------------------------------------
def test_a_fifo_record_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "mini" / "worlds" / "000000.json"
    fifo.parent.mkdir(parents=True)
    os.mkfifo(fifo)
    caught: list[BaseException] = []

    def run() -> None:
        try:
            _build(tmp_path, [P(2, 3, seed=0)], method="greedy")
        except BaseException as exc:  # handed to the test
            caught.append(exc)

    worker = threading.Thread(target=run, daemon=True)
    worker.start()
    worker.join(30)
    blocked = worker.is_alive()
    if blocked:  # give the blocked reader an end of file, so the thread ends
        os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        worker.join(30)
    assert not blocked, "the build blocked on the FIFO"
    assert len(caught) == 1 and isinstance(caught[0], PathError)
    assert "FIFO" in str(caught[0]) and "cache record" in str(caught[0])
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert not (tmp_path / "mini.json").exists()


def test_a_folder_record_is_refused_before_solving(tmp_path):
    folder = tmp_path / "mini" / "worlds" / "000001.json"
    folder.mkdir(parents=True)
    with pytest.raises(PathError, match=r"cache record.*regular file"):
        _build(tmp_path, _worlds(), method="greedy")
    assert not (tmp_path / "mini" / "worlds" / "000000.json").exists()


# -- dataset build --input ---------------------------------------------------------------
@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (["--capacity", "tight", "--worlds", "1"], "--worlds and --capacity"),
        (["--capacity", "tight"], "--capacity"),
        (["--worlds", "1"], "--worlds"),
        (["--capacity", "loose"], "--capacity"),
    ],
)
def test_input_builds_refuse_paper_set_flags(tmp_path, capsys, flags, named):
    source = tmp_path / "in.json"
    save(Dataset("in", [P(2, 3, seed=s, capacity=3) for s in range(3)]), source)
    cache = tmp_path / "c"
    argv = ["dataset", "build", "mine", "--input", str(source), "--cache", str(cache), "-q"]
    assert main([*argv, *flags]) == 2
    err = capsys.readouterr().err
    assert named in err and "paper sets" in err
    assert not cache.exists()


def test_an_input_build_under_the_four_validation_sets_name_is_refused(tmp_path, capsys):
    source = tmp_path / "in.json"
    save(P(2, 3, seed=0, capacity=3), source)
    cache = tmp_path / "c"
    argv = ["dataset", "build", "paper-validation", "--input", str(source), "--cache", str(cache)]
    assert main([*argv, "-q"]) == 2
    assert "names the four paper validation sets" in capsys.readouterr().err
    assert not cache.exists()


def test_input_builds_without_those_flags_still_run(tmp_path, capsys):
    source = tmp_path / "in.json"
    save(P(2, 3, seed=0, capacity=3), source)
    cache = tmp_path / "c"
    argv = ["dataset", "build", "mine", "--input", str(source), "--cache", str(cache), "-q"]
    assert main([*argv, "--workers", "1"]) == 0
    assert len(mrta_opt.load(cache / "mine.json")) == 1


# -- Dataset.add_solutions ---------------------------------------------------------------
def test_refused_solutions_leave_the_dataset_as_it_was():
    ps = _worlds()
    ds = Dataset("x", ps)
    good = [mrta_opt.solve(p, "greedy") for p in ps]
    ds.add_solutions("greedy", good)
    held = ds.solutions
    with pytest.raises(DataFormatError, match="does not fit"):
        ds.add_solutions("greedy", good[::-1])
    assert ds.solutions is held and ds.solutions["greedy"] == good
    ds.validate()
    with pytest.raises(DataFormatError, match="1 solutions for 2"):
        ds.add_solutions("cbba", good[:1])
    assert list(ds.solutions) == ["greedy"]
    with pytest.raises(DataFormatError, match="not a Solution"):
        ds.add_solutions("cbba", [good[0], "x"])
    with pytest.raises(InvalidOptionError, match="method must be a str"):
        ds.add_solutions(3, good)
    with pytest.raises(InvalidOptionError, match="sequence"):
        ds.add_solutions("cbba", 5)
    assert list(ds.solutions) == ["greedy"]
    ds.add_solutions("again", good)
    assert ds.solutions is held and list(held) == ["greedy", "again"]


# -- the reader takes values as written -------------------------------------------------------
def _problem_doc(**fields):
    doc = to_dict(P(2, 3, seed=0, capacity=3))
    doc["problem"].update(fields)
    return doc


@pytest.mark.parametrize(
    ("fields", "named"),
    [
        ({"capacities": [True, 3]}, "'capacities' entry 0"),
        ({"capacities": [1.0, 3.0]}, "'capacities' entry 0"),
        ({"capacities": [3, 2.0]}, "'capacities' entry 1"),
        ({"capacities": "13"}, "'capacities'"),
        ({"capacities": {"0": 1}}, "'capacities'"),
        ({"capacity": 2.0}, "'capacity'"),
        ({"capacity": True}, "'capacity'"),
        ({"capacity": "3"}, "'capacity'"),
    ],
)
def test_capacities_must_be_integers_in_a_file(fields, named):
    with pytest.raises(DataFormatError, match=named):
        from_dict(_problem_doc(**fields))


def test_integer_capacities_and_null_still_load():
    p = from_dict(_problem_doc(capacities=[1, 3]))
    assert p.capacity == 3 and p.capacities.tolist() == [1, 3]
    assert from_dict(_problem_doc(capacity=None)).capacity is None
    assert from_dict(_problem_doc(capacities=None)).capacities is None


@pytest.fixture(scope="module")
def solved():
    p = P(2, 3, seed=0, capacity=3)
    return p, mrta_opt.solve(p, "greedy")


@pytest.mark.parametrize("info", [0, [], "", False, 1.5])
def test_info_must_be_an_object_in_a_file(solved, info):
    doc = to_dict(*reversed(solved))
    doc["solution"]["info"] = info
    with pytest.raises(DataFormatError, match="'info' must be an object"):
        loads(json.dumps(doc))


def test_absent_or_null_info_is_empty(solved):
    doc = to_dict(*reversed(solved))
    doc["solution"]["info"] = None
    assert loads(json.dumps(doc)).solution.info == {}
    del doc["solution"]["info"]
    assert loads(json.dumps(doc)).solution.info == {}


@pytest.mark.parametrize("entry", [1.0, True, "1"])
def test_route_entries_must_be_integers_in_a_file(solved, entry):
    doc = to_dict(*reversed(solved))
    route = next(a for a, r in enumerate(doc["solution"]["routes"]) if r)
    doc["solution"]["routes"][route][0] = entry
    with pytest.raises(DataFormatError, match="'routes' entry"):
        loads(json.dumps(doc))


def test_what_the_project_writes_still_loads(tmp_path):
    p = mrta_opt.Problem([[0, 0], [5, 5]], [[1, 1], [2, 2], [3, 3]], 2, capacities=[2, 1])
    s = mrta_opt.solve(p, "greedy")
    ds = Dataset("d", [p], solutions={"greedy": [s]})
    for obj in (p, SolvedInstance(p, s), ds):
        save(obj, tmp_path / "x.json")
        doc = json.loads((tmp_path / "x.json").read_text())
        prob = doc.get("problem") or doc["problems"][0]
        assert type(prob["capacity"]) is int
        assert all(type(c) is int for c in prob["capacities"])
        mrta_opt.load(tmp_path / "x.json")
    from mrta_opt.compare import default_worlds

    assert len(default_worlds()) > 0


# -- compare, Job, run_jobs, save -------------------------------------------------------------
@pytest.fixture(scope="module")
def small_set() -> Dataset:
    return Dataset("s", [P(2, 3, seed=s, capacity=3) for s in range(2)])


def test_compare_names_bad_arguments(small_set):
    with pytest.raises(InvalidOptionError, match=r"the string 'greedy'.*\['greedy'\]"):
        compare(small_set, "greedy", progress=False)
    with pytest.raises(InvalidOptionError, match="must be a mrta_opt.Dataset.*list"):
        compare(list(small_set.problems), ["greedy"], progress=False)
    with pytest.raises(InvalidOptionError, match="'grredy', not among the methods run"):
        compare(small_set, ["greedy"], {"grredy": {"seed": 1}}, progress=False)
    with pytest.raises(InvalidOptionError, match="given twice"):
        compare(small_set, ["greedy", "greedy"], progress=False)
    with pytest.raises(InvalidOptionError, match="labels must be strings"):
        compare(small_set, ["greedy", 3], progress=False)
    with pytest.raises(InvalidOptionError, match=r"options\['greedy'\] must be a dict"):
        compare(small_set, ["greedy"], {"greedy": 3}, progress=False)
    sols, _ = compare(small_set, ["greedy"], {"greedy": {}}, progress=False)
    assert all(s is not None for s in sols["greedy"])


def test_job_option_names_must_be_strings():
    with pytest.raises(InvalidOptionError, match="option names must be strings.*1"):
        Job(P(2, 3, seed=0), "greedy", {1: 2})


def test_workers_have_a_ceiling(tmp_path):
    job = Job(P(2, 3, seed=0), "greedy")
    with pytest.raises(InvalidOptionError, match=f"<= {MAX_WORKERS}"):
        next(run_jobs([job], workers=10**9))
    assert len(list(run_jobs([job], workers=1))) == 1
    with pytest.raises(InvalidOptionError, match=f"at most {MAX_WORKERS}"):
        _build(tmp_path, _worlds(), name="w", method="greedy", workers=MAX_WORKERS + 1)
    assert not (tmp_path / "w").exists()


def test_save_names_bad_arguments_with_project_errors(tmp_path, solved):
    p, s = solved
    q = P(2, 3, seed=1, capacity=3)
    out = tmp_path / "o.json"
    with pytest.raises(ProblemMismatchError, match="carries its own problem") as info:
        save(SolvedInstance(p, s), out, problem=q)
    assert isinstance(info.value, InvalidOptionError) and isinstance(info.value, ValueError)
    with pytest.raises(InvalidOptionError, match="cannot save dict") as info:
        save({"a": 1}, out)
    assert isinstance(info.value, TypeError)
    assert not out.exists()
    save(SolvedInstance(p, s), out, problem=p)  # the same problem is fine
    assert mrta_opt.load(out).problem == p
