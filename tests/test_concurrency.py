"""Concurrency: threads in one interpreter, and pool workers whose parent dies.

- The first ``solve`` calls of a fresh interpreter come from 4 threads at once,
  for every registered method (and milp's pyomo backend, which ``solve``
  serialises): the registry used to set its loaded flag before the imports
  finished, so every thread but one saw no methods; pyomo deadlocked.
- ``dataset build`` is SIGKILLed: its pool workers used to outlive it by
  more than 60 s, blocked on their task queue.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

import mrta_opt

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}

THREADS = textwrap.dedent(
    """
    import json, sys, threading
    method, opts = sys.argv[1], json.loads(sys.argv[2])
    import mrta_opt
    from mrta_opt import worlds
    problems = [worlds.random_problem(3, 6, seed=k, capacity=3) for k in range(4)]
    barrier = threading.Barrier(4)
    costs, errors = [None] * 4, []

    def run(k):
        barrier.wait()  # the first solve() of this interpreter, from 4 threads at once
        try:
            costs[k] = mrta_opt.solve(problems[k], method, **opts).cost
        except mrta_opt.SolverUnavailableError as exc:
            costs[k] = "unavailable"
        except BaseException as exc:
            errors.append(f"{type(exc).__name__}: {exc}")

    threads = [threading.Thread(target=run, args=(k,), daemon=True) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(40)
    hung = sum(t.is_alive() for t in threads)
    print(json.dumps({"costs": costs, "errors": errors, "hung": hung}), flush=True)
    """
)


def _cases() -> list[tuple[str, dict]]:
    cases = [(m, {"time_limit": 1.0} if m == "pyvrp" else {}) for m in mrta_opt.methods()]
    return [*cases, ("milp", {"backend": "pyomo"})]


def test_first_solves_from_four_threads_in_fresh_interpreters():
    procs = {
        (m, json.dumps(o)): subprocess.Popen(
            [sys.executable, "-c", THREADS, m, json.dumps(o)],
            env=ENV,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for m, o in _cases()
    }
    expected = {}
    for (m, o), proc in procs.items():
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, (m, o, err[-2000:])
        report = json.loads(out.strip().splitlines()[-1])
        assert report["hung"] == 0, f"{m} {o}: threads hung (deadlock)"
        assert report["errors"] == [], (m, o, report["errors"])
        assert None not in report["costs"], (m, o, report)
        if "unavailable" not in report["costs"] and m in ("milp", "bruteforce"):
            expected.setdefault("exact", report["costs"])
            assert report["costs"] == pytest.approx(expected["exact"]), (m, o)


BUILD = textwrap.dedent(
    """
    import sys
    from mrta_opt.dataset_builder import build_dataset
    from mrta_opt.worlds import validation_set
    build_dataset("orphans", validation_set(5, 40, seed=7, capacity="tight"),
                  cache_dir=sys.argv[1], workers=2, progress=False)
    """
)


def test_pool_workers_exit_when_the_build_is_sigkilled(tmp_path):
    psutil = pytest.importorskip("psutil")
    proc = subprocess.Popen(
        [sys.executable, "-c", BUILD, str(tmp_path)], env=ENV, start_new_session=True
    )
    try:
        parent = psutil.Process(proc.pid)
        records = tmp_path / "orphans" / "worlds"
        deadline = time.time() + 60
        children: list = []
        while time.time() < deadline:
            children = parent.children(recursive=True)
            if len(children) >= 2 and len(list(records.glob("*.json"))) >= 1:
                break
            time.sleep(0.05)
        assert len(children) >= 2, "the build never started its pool"
        os.kill(proc.pid, signal.SIGKILL)  # the parent only, not its process group
        proc.wait()
        _, alive = psutil.wait_procs(children, timeout=5)
        assert not alive, f"workers outlived their SIGKILLed parent: {alive}"
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
