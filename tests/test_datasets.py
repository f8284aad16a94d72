"""Dataset build: incremental records, resume after a real kill, Dask path, CLI."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from mrta_opt import Dataset, load, solve
from mrta_opt.dataset_builder import build_dataset, paper_problems
from mrta_opt.worlds import random_problem

ROOT = Path(__file__).resolve().parents[1]


def _small(n, seed=0):
    return [random_problem(2, 5 + k % 4, seed=seed + k, capacity="tight") for k in range(n)]


def test_build_solves_and_caches(tmp_path):
    problems = _small(6)
    ds = build_dataset("small", problems, cache_dir=tmp_path, workers=2, progress=False)
    assert isinstance(ds, Dataset) and len(ds) == 6
    for p, c in zip(problems, ds.optimal_costs):
        assert c == pytest.approx(solve(p, "bruteforce").cost, rel=1e-6)
    assert len(list((tmp_path / "small" / "worlds").glob("*.json"))) == 6
    again = load(tmp_path / "small.json")
    assert again.optimal_costs == ds.optimal_costs
    ds2 = build_dataset("small", problems, cache_dir=tmp_path, progress=False)
    assert ds2.metadata["from_cache"] == 6 and ds2.metadata["solved_now"] == 0


def test_build_uses_the_auto_formulation(tmp_path):
    problems = [random_problem(2, 6, seed=1, capacity=c) for c in ("tight", "loose")]
    ds = build_dataset("auto", problems, cache_dir=tmp_path, workers=1, progress=False)
    assert [s.info["formulation"] for s in ds.solutions["milp"]] == ["sp", "dfj"]


def test_corrupt_or_foreign_records_are_redone(tmp_path):
    problems = _small(3)
    build_dataset("s", problems, cache_dir=tmp_path, workers=1, progress=False)
    rec = tmp_path / "s" / "worlds" / "000001.json"
    rec.write_text("{not json")
    other = tmp_path / "s" / "worlds" / "000002.json"
    doc = json.loads(other.read_text())
    doc["problem"]["capacity"] = 99
    other.write_text(json.dumps(doc))
    ds = build_dataset("s", problems, cache_dir=tmp_path, workers=1, progress=False)
    assert ds.metadata["solved_now"] == 2 and all(c is not None for c in ds.optimal_costs)


SCRIPT = textwrap.dedent(
    """
    import sys
    from mrta_opt.dataset_builder import build_dataset
    from mrta_opt.worlds import validation_set
    build_dataset("kill", validation_set(5, 40, seed=7, capacity="tight"),
                  cache_dir=sys.argv[1], workers=2, progress=False)
    """
)


def test_resume_after_kill(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-c", SCRIPT, str(tmp_path)], env=env, start_new_session=True
    )
    worlds = tmp_path / "kill" / "worlds"
    deadline = time.time() + 60
    while time.time() < deadline and len(list(worlds.glob("*.json"))) < 3:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # the build and its pool workers
    proc.wait()
    done = {p.name: p.read_text() for p in worlds.glob("*.json")}
    assert 3 <= len(done) < 40, "the kill must land mid-build"
    assert not (tmp_path / "kill.json").exists()
    from mrta_opt.worlds import validation_set

    problems = validation_set(5, 40, seed=7, capacity="tight")
    ds = build_dataset("kill", problems, cache_dir=tmp_path, workers=2, progress=False)
    assert ds.metadata["from_cache"] == len(done)
    assert ds.metadata["solved_now"] == 40 - len(done)
    for name, text in done.items():  # finished records were kept as they were
        assert (worlds / name).read_text() == text
    assert all(c is not None for c in ds.optimal_costs)
    assert (tmp_path / "kill.json").exists()


def test_dask_local_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    problems = _small(4, seed=3)
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        ds = build_dataset("dask", problems, cache_dir=tmp_path, executor=client, progress=False)
    ref = build_dataset("local", problems, cache_dir=tmp_path, workers=1, progress=False)
    assert ds.optimal_costs == pytest.approx(ref.optimal_costs, rel=1e-9)


def test_paper_sets_and_cli(tmp_path):
    assert len(paper_problems("paper-validation-10", 3)) == 3
    from mrta_opt.cli import main

    rc = main(
        [
            "dataset",
            "build",
            "paper-training",
            "--worlds",
            "3",
            "--cache",
            str(tmp_path),
            "--workers",
            "1",
            "-q",
        ]
    )
    assert rc == 0
    ds = load(tmp_path / "paper-training.json")
    assert len(ds) == 3 and all(c is not None for c in ds.optimal_costs)
    assert main(["dataset", "build", "paper-validation-3x", "--cache", str(tmp_path)]) == 2
