"""JSON round trips, atomic writes, and clear errors on corrupt input."""

from __future__ import annotations

import json

import pytest

import mrta_opt
from mrta_opt import DataFormatError, Dataset, Problem
from mrta_opt.io import from_dict, to_dict


@pytest.fixture
def problem() -> Problem:
    return mrta_opt.worlds.random_problem(3, 7, seed=2, capacity="tight")


def test_problem_round_trip_is_exact(tmp_path, problem):
    path = tmp_path / "p.json"
    mrta_opt.save(problem, path)
    assert mrta_opt.load(path) == problem
    unlimited = Problem([[0.1, 0.2]], [])
    mrta_opt.save(unlimited, path)
    assert mrta_opt.load(path) == unlimited


def test_solution_round_trip(tmp_path, problem):
    s = mrta_opt.solve(problem, "bruteforce")
    path = tmp_path / "s.json"
    mrta_opt.save(s, path, problem=problem)
    back = mrta_opt.load(path)
    assert isinstance(back, mrta_opt.SolvedInstance)  # the problem is kept
    p, sol = back
    assert p == problem and sol == s  # every field but info compared; cost exact
    assert back.cost == s.cost and back.status == s.status  # reads through to the solution
    sol.verify(p)
    mrta_opt.save(back, tmp_path / "again.json")
    assert mrta_opt.load(tmp_path / "again.json") == back
    mrta_opt.save(s, path)  # without its problem
    assert mrta_opt.load(path) == s


def test_dataset_round_trip(tmp_path):
    problems = mrta_opt.worlds.validation_set(5, 3)
    sols = [mrta_opt.solve(p, "greedy") for p in problems]
    ds = Dataset("val5", problems, [s.cost * 0.9 for s in sols], {"greedy": sols}, {"seed": 1})
    path = tmp_path / "d.json"
    mrta_opt.save(ds, path)
    back = mrta_opt.load(path)
    assert isinstance(back, Dataset)
    assert back.problems == ds.problems and back.optimal_costs == ds.optimal_costs
    assert back.solutions["greedy"] == sols and back.metadata == {"seed": 1}


def test_corrupt_and_foreign_files(tmp_path, problem):
    path = tmp_path / "x.json"
    path.write_text('{"format": "mrta-opt", "schema_ver')
    with pytest.raises(DataFormatError, match="corrupt JSON"):
        mrta_opt.load(path)
    path.write_text(json.dumps({"hello": 1}))
    with pytest.raises(DataFormatError, match="not an mrta-opt"):
        mrta_opt.load(path)
    doc = to_dict(problem)
    doc["schema_version"] = 99
    with pytest.raises(DataFormatError, match="schema version 99"):
        from_dict(doc)
    doc = to_dict(problem)
    doc["problem"]["tasks"][0] = [1.0]
    with pytest.raises(DataFormatError, match="tasks must have shape"):
        from_dict(doc)
    doc = to_dict(problem)
    del doc["problem"]["capacity"]
    with pytest.raises(DataFormatError, match="missing field 'capacity'"):
        from_dict(doc)
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(DataFormatError, match="cannot read"):
        mrta_opt.load(path)


def test_a_file_too_large_for_memory_is_named_with_its_size(tmp_path, problem, monkeypatch):
    """The decoder runs out of memory (forced here: a real one needs a file of gigabytes)."""
    import mrta_opt.io as io_module

    path = tmp_path / "big.json"
    mrta_opt.save(problem, path)

    def out_of_memory(text, *args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(io_module.json, "loads", out_of_memory)
    with pytest.raises(DataFormatError, match=r"big.json: cannot read: the file \(0 MiB\) does "
                       "not fit in this machine's memory"):  # fmt: skip
        mrta_opt.load(path)


def test_solution_that_does_not_fit_its_problem(problem):
    s = mrta_opt.solve(problem, "greedy")
    doc = to_dict(s, problem)
    doc["solution"]["routes"][0] = doc["solution"]["routes"][0] + [0, 0]
    with pytest.raises(DataFormatError, match="does not fit"):
        from_dict(doc)
    doc = to_dict(s, problem)
    doc["solution"]["cost"] = 1.0
    with pytest.raises(DataFormatError, match="stored cost"):
        from_dict(doc)
    doc = to_dict(s, problem)
    doc["solution"]["status"] = "great"
    with pytest.raises(DataFormatError, match="status"):
        from_dict(doc)


def test_dataset_with_mismatched_lengths(problem):
    ds = Dataset("d", [problem])
    doc = to_dict(ds)
    doc["optimal_costs"] = [1.0, 2.0]
    with pytest.raises(DataFormatError, match="one entry per problem"):
        from_dict(doc)
    doc = to_dict(ds)
    doc["solutions"] = {"greedy": []}
    with pytest.raises(DataFormatError, match="one solution"):
        from_dict(doc)
    with pytest.raises(DataFormatError, match="2 optimal costs"):
        Dataset("d", [problem], [1.0, 2.0])


def test_atomic_write_keeps_old_file_on_failure(tmp_path, problem):
    path = tmp_path / "p.json"
    mrta_opt.save(problem, path)
    before = path.read_text()
    bad = Dataset("d", [problem], metadata={"not json": object()})
    with pytest.raises(DataFormatError, match="cannot write this Dataset as JSON"):
        mrta_opt.save(bad, path)
    assert path.read_text() == before
    assert [p.name for p in tmp_path.iterdir()] == ["p.json"]  # no temp file left
