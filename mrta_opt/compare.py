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
from collections.abc import Mapping, Sequence
from contextlib import closing
from importlib import resources
from typing import Any

from mrta_opt.batch import Job, run_jobs
from mrta_opt.datasets import Dataset, reference_cost
from mrta_opt.errors import InvalidOptionError, ProblemTooLargeError, SolverUnavailableError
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

    ``workers > 1`` (or an ``executor``, see :func:`mrta_opt.batch.run_jobs`)
    solves in parallel; runtimes are then measured under that contention.

    Parameters
    ----------
    dataset : Dataset
        The worlds (e.g. ``mrta_opt.load(path)`` of a dataset file, or
        ``Dataset(name, problems)``).
    method_names : sequence of str
        Row labels, distinct: a method name, or a variant of one such as
        ``"cbba[bidder=learned]"`` (see :func:`method_of`). A list even for
        one method (``["greedy"]``).
    options : dict of str to dict, optional
        Per row label, the options its row runs with; every key must be
        one of ``method_names``.
    progress : bool, optional
        Show a tqdm bar (default: when attached to a terminal).
    workers : int
        Local worker processes (1: this process), at most
        :data:`mrta_opt.batch.MAX_WORKERS`.
    executor : concurrent.futures.Executor or distributed.Client, optional
        Where to solve instead.

    Returns
    -------
    solutions : dict of str to list of (Solution or None)
        Per label, one entry per world (``None`` where the method skipped it).
    skipped : dict of str to list of str
        Per label, why worlds were skipped.

    Raises
    ------
    InvalidOptionError
        For a ``dataset`` that is not a :class:`Dataset`, ``method_names``
        that is a single string or holds a non-string or repeated label,
        ``options`` that is not a dict of dicts or names a label not in
        ``method_names``, or bad option names (see :class:`Job`).
    """
    from tqdm.auto import tqdm

    _check_request(dataset, method_names, options)
    method_names = list(method_names)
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


def _check_request(dataset: Any, method_names: Any, options: Any) -> None:
    """Refuse, naming it, what :func:`compare` cannot run as asked."""
    if not isinstance(dataset, Dataset):
        raise InvalidOptionError(
            f"compare: dataset must be a mrta_opt.Dataset (e.g. Dataset(name, problems) or "
            f"mrta_opt.load(path) of a dataset file), got {type(dataset).__name__}"
        )
    if isinstance(method_names, str):
        raise InvalidOptionError(
            f"compare: method_names must be a list of method labels, got the string "
            f"{method_names!r}; for one method write [{method_names!r}]"
        )
    if not isinstance(method_names, Sequence):
        raise InvalidOptionError(
            f"compare: method_names must be a list of method labels, got "
            f"{type(method_names).__name__}"
        )
    seen: set[str] = set()
    for label in method_names:
        if not isinstance(label, str):
            raise InvalidOptionError(
                f"compare: method labels must be strings, got {label!r} in {list(method_names)}"
            )
        if label in seen:
            raise InvalidOptionError(f"compare: method label {label!r} is given twice")
        seen.add(label)
    if options is None:
        return
    if not isinstance(options, dict):
        raise InvalidOptionError(
            f"compare: options must be a dict of row label -> option dict, got "
            f"{type(options).__name__}"
        )
    unknown = [k for k in options if k not in seen]
    if unknown:
        raise InvalidOptionError(
            f"compare: options given for {', '.join(repr(k) for k in unknown)}, not among the "
            f"methods run ({', '.join(method_names) or 'none'})"
        )
    for label, opts in options.items():
        if not isinstance(opts, Mapping):
            raise InvalidOptionError(
                f"compare: options[{label!r}] must be a dict of option values, got {opts!r}"
            )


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
