"""Comparing methods on a set of worlds: solve all, reference costs, summary rows.

The library behind ``mrta-opt compare``: :func:`compare` solves every world
with every method (in this process, a process pool or on Dask),
:func:`reference_costs` gives each world the cost to measure against, and
:func:`summary_table` the per-method rows the command prints.
"""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Sequence
from contextlib import closing
from importlib import resources
from typing import Any

from mrta_opt.batch import Job, run_jobs
from mrta_opt.datasets import Dataset, reference_cost
from mrta_opt.errors import ProblemTooLargeError, SolverUnavailableError
from mrta_opt.solution import Solution

__all__ = [
    "DEFAULT_COMPARE_METHODS",
    "compare",
    "default_worlds",
    "reference_costs",
    "summary_table",
]

DEFAULT_COMPARE_METHODS = ("greedy", "bruteforce", "milp", "cbba[improve=none]", "cbba")
#: the rows added to the default set when the default learned bidder can run (torch installed):
#: bids alone, then with trade, each alone and in a portfolio beside ``lstm-partner``
LEARNED_COMPARE_METHODS = (
    "cbba[bidder=learned,improve=none]",
    "cbba[bidder=learned,portfolio=lstm-partner,improve=none]",
    "cbba[bidder=learned]",
    "cbba[bidder=learned,portfolio=lstm-partner]",
)


def method_of(label: str) -> str:
    """The method a row label runs: ``"cbba[bidder=learned]"`` runs ``"cbba"``."""
    return label.partition("[")[0]


def default_worlds() -> Dataset:
    """The small embedded set of worlds ``mrta-opt compare`` runs on by default."""
    text = resources.files("mrta_opt.data").joinpath("default_worlds.json").read_text("utf-8")
    from mrta_opt.io import from_dict

    ds = from_dict(json.loads(text), where="embedded default_worlds.json")
    assert isinstance(ds, Dataset)
    return ds


def compare(
    dataset: Dataset,
    method_names: Sequence[str],
    options: dict[str, dict[str, Any]] | None = None,
    progress: bool | None = None,
    workers: int = 1,
    executor: Any = None,
) -> tuple[dict[str, list[Solution | None]], dict[str, list[str]]]:
    """Solve every problem of ``dataset`` with every method.

    ``method_names`` are row labels: a method name, or a variant of one such
    as ``"cbba[bidder=learned]"`` (see :func:`method_of`); ``options`` maps a
    label to the options its row runs with.

    ``workers > 1`` (or an ``executor``, see :func:`mrta_opt.batch.run_jobs`)
    solves in parallel; runtimes are then measured under that contention.

    Returns the solutions per method (``None`` where the method skipped the
    world) and, per method, why worlds were skipped.
    """
    from tqdm.auto import tqdm

    options = options or {}
    jobs = [Job(p, method_of(m), options.get(m, {})) for m in method_names
            for p in dataset.problems]  # fmt: skip
    n = len(dataset)
    solutions: dict[str, list[Solution | None]] = {m: [None] * n for m in method_names}
    skipped: dict[str, list[str]] = {m: [] for m in method_names}
    disable = None if progress is None else not progress
    bar = tqdm(total=len(jobs), desc="solving", disable=disable, leave=False)
    finished = run_jobs(
        jobs,
        executor=executor,
        workers=workers,
        skip=(ProblemTooLargeError, SolverUnavailableError),
    )
    with bar, closing(finished):
        for done in finished:
            method, world = method_names[done.index // n], done.index % n
            solutions[method][world] = done.solution
            if done.error is not None:
                skipped[method].append(done.error)
            bar.update()
    return solutions, skipped


def reference_costs(
    dataset: Dataset, solutions: dict[str, list[Solution | None]]
) -> tuple[list[float | None], list[str]]:
    """Per world: the lowest of the stored optimum and every cost found in this run.

    Its kind is ``"optimal"`` when a proven optimum (stored, or a solution
    with status ``optimal``) attains it, else ``"best"`` (see
    :func:`mrta_opt.datasets.reference_cost`). Every eta against it is at
    most 100, and a fresh proven optimum is never ranked below a stored one.
    """
    refs: list[float | None] = []
    kinds: list[str] = []
    for k in range(len(dataset)):
        ref, kind = reference_cost(dataset.optimal_costs[k], (s[k] for s in solutions.values()))
        refs.append(ref)
        kinds.append(kind)
    return refs, kinds


def _pct(values: list[float], q: float) -> float:
    values = sorted(values)
    idx = min(len(values) - 1, max(0, math.ceil(q * len(values)) - 1))
    return values[idx]


def summary_table(
    dataset: Dataset, solutions: dict[str, list[Solution | None]]
) -> tuple[list[list[Any]], list[str], str]:
    """Rows per method: worlds solved, percent of reference, cost, runtime, iterations."""
    refs, kinds = reference_costs(dataset, solutions)
    ref_name = "optimal" if all(k == "optimal" for k in kinds) else "best"
    headers = [
        "method",
        "solved",
        f"median % of {ref_name}",
        f"p10 % of {ref_name}",
        "median cost",
        "median runtime s",
        "max runtime s",
        "iters med/p95",
        "statuses",
    ]
    rows = []
    for m, sols in solutions.items():
        done = [(s, r) for s, r in zip(sols, refs) if s is not None and r is not None]
        if not done:
            rows.append([m, f"0/{len(sols)}", "-", "-", "-", "-", "-", "-", "skipped"])
            continue
        eta = [min(100.0, s.percent_optimality(r)) for s, r in done]  # r <= s.cost
        times = [s.runtime_s for s, _ in done]
        iters = [s.iterations for s, _ in done if s.iterations is not None]
        statuses: dict[str, int] = {}
        for s, _ in done:
            statuses[s.status.value] = statuses.get(s.status.value, 0) + 1
        rows.append(
            [
                m,
                f"{len(done)}/{len(sols)}",
                statistics.median(eta),
                _pct(eta, 0.1),
                statistics.median(s.cost for s, _ in done),
                statistics.median(times),
                max(times),
                f"{statistics.median(iters):g}/{_pct(iters, 0.95):g}" if iters else "-",
                " ".join(f"{k}:{v}" for k, v in sorted(statuses.items())),
            ]
        )
    return rows, headers, ref_name
