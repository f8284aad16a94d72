"""Datasets of solved worlds: solve every world of a set, cache each on disk, resume.

``build_dataset`` (and ``mrta-opt dataset build``) runs the worlds through the
one batch executor (:func:`mrta_opt.batch.run_jobs`), writes each finished
world at once as an atomic JSON record and, on a restart, solves only the rest.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from contextlib import closing
from pathlib import Path
from typing import Any

from mrta_opt import worlds
from mrta_opt.batch import Job, run_jobs
from mrta_opt.datasets import Dataset
from mrta_opt.errors import DataFormatError
from mrta_opt.io import atomic_write_text, from_dict, load, save, to_dict
from mrta_opt.problem import Problem
from mrta_opt.solution import Solution

__all__ = ["PAPER_SETS", "add_dataset_parser", "build_dataset", "paper_problems"]

PAPER_SETS: tuple[str, ...] = (
    "paper-training",
    "paper-validation-5",
    "paper-validation-10",
    "paper-validation-15",
    "paper-validation-20",
)


def paper_problems(name: str, n_worlds: int = 1000, capacity: Any = "loose") -> list[Problem]:
    """The worlds of one of the paper's sets (``PAPER_SETS``), from :mod:`mrta_opt.worlds`."""
    if name == "paper-training":
        return worlds.training_set(n_worlds, capacity=capacity)
    prefix = "paper-validation-"
    if name.startswith(prefix) and name[len(prefix) :].isdigit():
        return worlds.validation_set(int(name[len(prefix) :]), n_worlds, capacity=capacity)
    raise DataFormatError(f"unknown paper set {name!r}; known sets: {', '.join(PAPER_SETS)}")


def _record_path(cache: Any, index: int) -> Any:
    return cache / "worlds" / f"{index:06d}.json"


def _read_record(path: Any, problem: Problem) -> Solution | None:
    """A finished world from the cache, or ``None`` if missing, corrupt or for another world."""
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
        if doc.get("problem") != to_dict(problem)["problem"]:
            return None
        sol = from_dict(doc, where=str(path))
    except (OSError, ValueError, DataFormatError):
        return None
    return sol if isinstance(sol, Solution) else None


def build_dataset(
    name: str,
    problems: Sequence[Problem] | None = None,
    *,
    paper_set: str | None = None,
    cache_dir: Any = "mrta-datasets",
    n_worlds: int = 1000,
    capacity: Any = "loose",
    method: str = "milp",
    options: dict[str, Any] | None = None,
    executor: Any = None,
    workers: int = 2,
    progress: bool | None = None,
) -> Dataset:
    """Solve every world of a set and cache the results on disk, resumably.

    Each finished world is written at once, atomically, as one small JSON
    file (``<cache_dir>/<name>/worlds/NNNNNN.json``, the solution with its
    problem); a build that is interrupted and started again reloads those
    files and solves only the rest. When all worlds are done the whole set
    is saved as ``<cache_dir>/<name>.json`` (the project's dataset format).

    Parameters
    ----------
    name : str
        Dataset name (cache folder and file name).
    problems : sequence of Problem, optional
        The worlds. Default: the paper set ``paper_set`` (or ``name``).
    paper_set : str, optional
        One of ``PAPER_SETS``, when ``name`` is not.
    cache_dir : path-like
        Where records and the final dataset go.
    n_worlds, capacity :
        Size and capacity policy of a paper set.
    method : str
        Solver method (``"milp"``: proven optima; its default
        ``formulation="auto"`` is ``"load"`` where the capacity is tight, else ``"dfj"``).
    options : dict, optional
        Method options, e.g. ``{"time_limit": 60}``. ``milp`` defaults to
        ``threads=1`` (one process per core).
    executor : concurrent.futures.Executor or distributed.Client, optional
        Where to solve (see :func:`mrta_opt.batch.run_jobs`). Default: a local
        process pool of ``workers`` processes.
    workers : int
        Size of the default pool (1: solve in this process).
    progress : bool, optional
        Show a tqdm bar (default: when attached to a terminal).

    Returns
    -------
    Dataset
        With ``optimal_costs`` (``None`` where not proven), the solutions under
        ``method``, and metadata on how it was built (``solved_now``, ``from_cache``).
    """
    from tqdm.auto import tqdm

    options = dict(options or {})
    if method == "milp":
        options.setdefault("threads", 1)
    generated = problems is None
    if problems is None:
        problems = paper_problems(paper_set or name, n_worlds, capacity)
    problems = list(problems)
    cache = Path(cache_dir) / name
    (cache / "worlds").mkdir(parents=True, exist_ok=True)
    results: list[Solution | None] = [
        _read_record(_record_path(cache, k), p) for k, p in enumerate(problems)
    ]
    todo = [k for k, s in enumerate(results) if s is None]
    from_cache = len(problems) - len(todo)
    start = time.perf_counter()
    disable = None if progress is None else not progress
    jobs = [Job(problems[k], method, options) for k in todo]
    bar = tqdm(total=len(problems), initial=from_cache, desc=name, disable=disable, leave=False)
    with bar, closing(run_jobs(jobs, executor=executor, workers=workers)) as finished:
        for done in finished:
            index = todo[done.index]
            assert done.solution is not None
            doc = to_dict(done.solution, problems[index])
            atomic_write_text(_record_path(cache, index), json.dumps(doc, allow_nan=False))
            results[index] = done.solution
            bar.update()
    elapsed = time.perf_counter() - start
    solutions = [s for s in results if s is not None]
    dataset = Dataset(
        name=name,
        problems=problems,
        optimal_costs=[s.cost if s.status == "optimal" else None for s in solutions],
        solutions={method: list(solutions)},
        metadata={
            "method": method,
            "options": options,
            "paper_set": (paper_set or name) if generated else None,
            "capacity": capacity if generated else None,
            "n_worlds": len(problems),
            "solved_now": len(todo),
            "from_cache": from_cache,
            "build_seconds": elapsed,
            "solve_seconds": sum(s.runtime_s for s in solutions),
        },
    )
    save(dataset, Path(cache_dir) / f"{name}.json")
    return dataset


def add_dataset_parser(subparsers: Any) -> None:
    """Add ``mrta-opt dataset build ...`` to the CLI's subparsers."""
    p = subparsers.add_parser("dataset", help="build datasets of solved worlds")
    sub = p.add_subparsers(dest="dataset_command", required=True)
    b = sub.add_parser("build", help="solve a paper set (or a JSON set) to optimality, resumably")
    b.add_argument(
        "name",
        help=f"one of {', '.join(PAPER_SETS)}, 'paper-validation' (all four), "
        "or a name for --input",
    )
    b.add_argument("--input", help="problem/dataset JSON to solve instead of a paper set")
    b.add_argument("--worlds", type=int, default=1000, help="worlds per paper set")
    b.add_argument("--capacity", default="loose", help="loose, tight or an integer")
    b.add_argument("--cache", default="mrta-datasets", help="cache folder (records + datasets)")
    b.add_argument("--workers", type=int, default=2, help="local worker processes")
    b.add_argument("--scheduler", help="address of a Dask scheduler (instead of local workers)")
    b.add_argument("--time-limit", type=float, help="seconds per world (milp time_limit)")
    b.add_argument(
        "--formulation",
        help="milp formulation (default: auto = load when the capacity is tight, else dfj)",
    )
    b.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=_cmd_dataset_build)


def _cmd_dataset_build(args: Any) -> int:
    capacity: Any = int(args.capacity) if str(args.capacity).isdigit() else args.capacity
    options: dict[str, Any] = {}
    if args.time_limit:
        options["time_limit"] = args.time_limit
    if args.formulation:
        options["formulation"] = args.formulation
    names = [args.name]
    if args.name == "paper-validation":
        names = [f"paper-validation-{n}" for n in (5, 10, 15, 20)]
    problems = None
    if args.input:
        obj = load(args.input)
        problems = obj.problems if isinstance(obj, Dataset) else [obj]
    client = None
    if args.scheduler:
        from distributed import Client

        client = Client(args.scheduler)
    try:
        for name in names:
            ds = build_dataset(
                name if args.capacity == "loose" or args.input else f"{name}-{args.capacity}",
                problems,
                paper_set=None if args.input else name,
                cache_dir=args.cache,
                n_worlds=args.worlds,
                capacity=capacity,
                options=options,
                executor=client,
                workers=args.workers,
                progress=False if args.quiet else None,
            )
            md = ds.metadata
            proven = sum(c is not None for c in ds.optimal_costs)
            print(
                f"{ds.name}: {len(ds)} worlds, {proven} proven optimal, "
                f"{md['solved_now']} solved now, {md['from_cache']} from cache, "
                f"{md['build_seconds']:.1f} s wall, {md['solve_seconds']:.1f} s solver time "
                f"-> {args.cache}/{ds.name}.json"
            )
    finally:
        if client is not None:
            client.close()
    return 0
