"""Batch solving: in-process, process pool and bad executors give what they should."""

from __future__ import annotations

import pytest

import mrta_opt
from mrta_opt import ProblemTooLargeError
from mrta_opt.batch import Job, run_jobs
from mrta_opt.compare import compare


@pytest.fixture(scope="module")
def jobs() -> list[Job]:
    problems = mrta_opt.worlds.validation_set(5, 4, seed=3)
    return [Job(p, m) for m in ("greedy", "cbba") for p in problems]


def test_pool_gives_the_same_solutions_as_in_process(jobs):
    serial = {r.index: r.solution for r in run_jobs(jobs)}
    pooled = {r.index: r.solution for r in run_jobs(jobs, workers=2)}
    assert sorted(serial) == sorted(pooled) == list(range(len(jobs)))
    for k, job in enumerate(jobs):
        assert pooled[k].routes == serial[k].routes
        assert pooled[k].method == job.method
        pooled[k].verify(job.problem)


def test_skip_marks_the_job_and_other_errors_stop_the_batch():
    big = mrta_opt.worlds.random_problem(2, 14, seed=0)
    done = list(
        run_jobs([Job(big, "bruteforce"), Job(big, "greedy")], skip=(ProblemTooLargeError,))
    )
    assert done[0].solution is None and "at most 11 tasks" in done[0].error
    assert done[1].solution is not None and done[1].error is None
    with pytest.raises(ProblemTooLargeError):
        list(run_jobs([Job(big, "bruteforce")]))


def test_bad_executor_is_named():
    p = mrta_opt.worlds.random_problem(2, 3, seed=0)
    with pytest.raises(TypeError, match="executor must be"):
        list(run_jobs([Job(p, "greedy")], executor=object()))


def test_parallel_compare_equals_sequential():
    ds = mrta_opt.Dataset("d", mrta_opt.worlds.validation_set(5, 3, seed=4))
    seq, _ = compare(ds, ["greedy", "cbba"], progress=False)
    par, _ = compare(ds, ["greedy", "cbba"], progress=False, workers=2)
    for m in seq:
        assert [s.routes for s in seq[m]] == [s.routes for s in par[m]]


def test_pool_after_a_solve_in_the_parent_does_not_hang():
    """A forked worker inherited HiGHS's thread pool mid-state and deadlocked."""
    import subprocess
    import sys

    code = (
        "import mrta_opt\n"
        "from mrta_opt import worlds\n"
        "from mrta_opt.batch import Job, run_jobs\n"
        "ps = [worlds.random_problem(3, 8, seed=k) for k in range(4)]\n"
        "mrta_opt.solve(ps[0], 'milp')\n"
        "mrta_opt.lower_bound(ps[0], 'lp+cuts')\n"
        "done = list(run_jobs([Job(p, 'milp') for p in ps], workers=2))\n"
        "print(len(done))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True)  # fmt: skip
    assert out.stdout.strip() == "4"
