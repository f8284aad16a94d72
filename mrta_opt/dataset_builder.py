"""Datasets of solved worlds: solve every world of a set, cache each on disk, resume.

``build_dataset`` (and ``mrta-opt dataset build``) runs the worlds through the
one batch executor (:func:`mrta_opt.batch.run_jobs`), writes each finished
world at once as an atomic JSON record and, on a restart, solves only the rest.
A build never replaces a record (or a dataset file) made with another method or
other options (:class:`CacheConflictError`). The records themselves (reading
them, whether one serves a request, the refusals) are
:mod:`mrta_opt.dataset_cache`, whose public names are importable from here too.
"""

from __future__ import annotations

import json
import numbers
import re
import time
from collections.abc import Sequence
from contextlib import closing
from pathlib import Path
from typing import Any

from mrta_opt import worlds
from mrta_opt.batch import MAX_WORKERS, Job, run_jobs
from mrta_opt.dataset_cache import (
    CacheConflictError,
    check_dataset_file,
    conflict_message,
    describe_record,
    plain_options,
    read_record,
    record_path,
    record_serves,
    record_superseded,
)
from mrta_opt.datasets import Dataset
from mrta_opt.errors import DataFormatError, InvalidOptionError, MrtaError, PathError
from mrta_opt.files import check_output_path
from mrta_opt.io import SolvedInstance, atomic_write_text, load, save, to_dict
from mrta_opt.problem import Problem
from mrta_opt.solution import Solution

__all__ = [
    "PAPER_SETS",
    "CacheConflictError",
    "add_dataset_parser",
    "build_dataset",
    "check_build_options",
    "check_dataset_name",
    "paper_problems",
    "record_serves",
    "record_superseded",
]

#: a dataset name: letters, digits, ``.``, ``_`` and ``-``, starting with a letter or digit
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,199}")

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


def check_dataset_name(name: Any) -> str:
    """``name`` if it is a plain dataset name, else :class:`InvalidOptionError`.

    A plain name is letters, digits, ``.``, ``_`` and ``-`` (at most 200),
    starting with a letter or digit: no path separators, no ``..``, so the
    cache folder and the dataset file stay inside ``cache_dir``.
    """
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise InvalidOptionError(
            f"dataset name {name!r} is not a plain name: use letters, digits, '.', '_' and '-', "
            "starting with a letter or digit (no path separators)"
        )
    return name


def check_build_options(method: Any, options: dict[str, Any]) -> None:
    """Check the method and its options of a build before any record is read.

    Raises
    ------
    UnknownMethodError
        If ``method`` is not registered.
    InvalidOptionError
        For an option the method does not take, or (``milp``) a bad value.
    """
    from mrta_opt.algorithms import check_request, get_method

    if not isinstance(method, str):
        raise InvalidOptionError(f"method must be a method name (str), got {method!r}")
    get_method(method)
    if not isinstance(options, dict):
        raise InvalidOptionError(f"options must be a dict of option values, got {options!r}")
    check_request(method, options)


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

    A cached record is used only when it is at least as strong as this
    request (:func:`record_serves`): a proven optimum serves any request, a
    time-limited incumbent does not serve a request for an optimum or for a
    longer limit. Such weaker records of the same method and options are
    solved again and overwritten (:func:`record_superseded`); missing,
    corrupt records and records of other worlds are solved again too. A
    build never replaces results made otherwise: if a record that does not
    serve this request was made with another method or other options (or
    options not recorded), or the dataset file holds solutions of another
    method, the build is refused (:class:`CacheConflictError`) before
    anything is solved or written; use another ``name`` or ``cache_dir``
    for them. The name, method and options are checked before the cache is
    read.

    Parameters
    ----------
    name : str
        Dataset name (cache folder and file name): a plain name
        (:func:`check_dataset_name`).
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
        ``formulation="auto"``: see :func:`mrta_opt.cut_loop.resolve_formulation`).
    options : dict, optional
        Method options, e.g. ``{"time_limit": 60}``. ``milp`` defaults to
        ``threads=1`` (one process per core).
    executor : concurrent.futures.Executor or distributed.Client, optional
        Where to solve (see :func:`mrta_opt.batch.run_jobs`). Default: a local
        process pool of ``workers`` processes.
    workers : int
        Size of the default pool (1: solve in this process), at most
        :data:`mrta_opt.batch.MAX_WORKERS`.
    progress : bool, optional
        Show a tqdm bar (default: when attached to a terminal).

    Returns
    -------
    Dataset
        With ``optimal_costs`` (``None`` where not proven), the solutions under
        ``method``, and metadata on how it was built (``solved_now``,
        ``from_cache``, and ``solved_with``: each distinct method and options
        the records were solved with, and how many worlds).

    Raises
    ------
    InvalidOptionError
        For a name that is not plain, a bad option, ``n_worlds`` or
        ``workers`` below 1 (``workers`` above ``MAX_WORKERS``), or a world
        that is not a Problem.
    UnknownMethodError
        For an unknown method.
    CacheConflictError
        When the build would replace records or a dataset file made with
        another method or other options (a :class:`PathError`).
    PathError
        When a record's path or the dataset file is a FIFO, device, socket
        or folder, or the cache folder cannot be made.
    """
    from tqdm.auto import tqdm

    # everything is checked before a record is read or a world solved
    check_dataset_name(name)
    if options is not None and not isinstance(options, dict):
        raise InvalidOptionError(f"options must be a dict of option values, got {options!r}")
    options = dict(options or {})
    if method == "milp":
        options.setdefault("threads", 1)
    check_build_options(method, options)
    for what, value in (("n_worlds", n_worlds), ("workers", workers)):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
            raise InvalidOptionError(f"{what} must be an integer >= 1, got {value!r}")
    if workers > MAX_WORKERS:
        raise InvalidOptionError(f"workers must be at most {MAX_WORKERS}, got {workers!r}")
    generated = problems is None
    if problems is None:
        problems = paper_problems(paper_set or name, n_worlds, capacity)
    problems = list(problems)
    for k, p in enumerate(problems):
        if not isinstance(p, Problem):
            raise InvalidOptionError(f"world {k} is a {type(p).__name__}, not a Problem")
    cache = Path(cache_dir) / name
    out = Path(cache_dir) / f"{name}.json"
    check_output_path(out)
    try:
        (cache / "worlds").mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PathError(f"{cache / 'worlds'}: cannot create the cache folder: {exc}") from None
    request = {"method": method, "options": plain_options(options)}
    results: list[Solution | None] = []
    solved_with: list[Any] = []
    conflicts: dict[str, list[int]] = {}
    for k, p in enumerate(problems):
        record = read_record(record_path(cache, k), p)
        if record is not None and record_serves(record[0], record[1], method, options):
            results.append(record[0])
            solved_with.append(record[1])
            continue
        if record is not None and not record_superseded(record[1], method, options):
            conflicts.setdefault(describe_record(record[1], record[0]), []).append(k)
        # missing, corrupt, for another world, or weaker than this request: solve it
        results.append(None)
        solved_with.append(request)
    if conflicts:
        raise CacheConflictError(conflict_message(cache, conflicts, method, options, name))
    check_dataset_file(out, method)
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
            doc = {**to_dict(done.solution, problems[index]), "request": request}
            atomic_write_text(record_path(cache, index), json.dumps(doc, allow_nan=False))
            results[index] = done.solution
            bar.update()
    elapsed = time.perf_counter() - start
    solutions = [s for s in results if s is not None]
    groups: dict[str, dict[str, Any]] = {}
    for used in solved_with:
        used = used if isinstance(used, dict) else {"method": method, "options": None}
        key = json.dumps(used, sort_keys=True, default=str)
        groups.setdefault(key, {**used, "worlds": 0})["worlds"] += 1
    dataset = Dataset(
        name=name,
        problems=problems,
        optimal_costs=[s.cost if s.status == "optimal" else None for s in solutions],
        solutions={method: list(solutions)},
        metadata={
            "method": method,
            "options": options,
            # what the records were actually solved with (cached ones included;
            # options None: a record from before records kept them)
            "solved_with": list(groups.values()),
            "paper_set": (paper_set or name) if generated else None,
            "capacity": capacity if generated else None,
            "n_worlds": len(problems),
            "solved_now": len(todo),
            "from_cache": from_cache,
            "build_seconds": elapsed,
            "solve_seconds": sum(s.runtime_s for s in solutions),
        },
    )
    save(dataset, out)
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
    b.add_argument(
        "--input",
        help="problem/dataset JSON to solve instead of a paper set (its worlds as they are: "
        "not with --worlds or --capacity)",
    )
    b.add_argument(
        "--worlds", type=int, help="worlds per paper set (default 1000; not with --input)"
    )
    b.add_argument(
        "--capacity",
        help="capacity policy of a paper set: loose (default), tight or an integer; a policy "
        "other than loose is added to the name (not with --input)",
    )
    b.add_argument("--cache", default="mrta-datasets", help="cache folder (records + datasets)")
    b.add_argument("--workers", type=int, default=2, help="local worker processes")
    b.add_argument("--scheduler", help="address of a Dask scheduler (instead of local workers)")
    b.add_argument("--time-limit", type=float, help="seconds per world (milp time_limit)")
    b.add_argument(
        "--formulation",
        help="milp formulation (default: auto = sp where the capacity binds tightly, else dfj)",
    )
    b.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    b.set_defaults(func=_cmd_dataset_build)


def _cmd_dataset_build(args: Any) -> int:
    if args.input:  # the file's worlds are built as they are
        given = [f for f, v in (("--worlds", args.worlds), ("--capacity", args.capacity))
                 if v is not None]  # fmt: skip
        if given:
            raise InvalidOptionError(
                f"{' and '.join(given)} {'apply' if len(given) > 1 else 'applies'} to paper "
                f"sets only; with --input {args.input} the worlds and their capacities are the "
                "file's: leave them out (or build a paper set without --input)"
            )
    if args.worlds is None:
        args.worlds = 1000
    if args.capacity is None:
        args.capacity = "loose"
    capacity: Any = int(args.capacity) if str(args.capacity).isdigit() else args.capacity
    options: dict[str, Any] = {}
    if args.time_limit is not None:  # 0 or below is an error, not "no limit"
        options["time_limit"] = args.time_limit
    if args.formulation is not None:
        options["formulation"] = args.formulation
    for flag, value in (("--worlds", args.worlds), ("--workers", args.workers)):
        if value < 1:
            raise InvalidOptionError(f"{flag} must be an integer >= 1, got {value}")
    check_build_options("milp", {"threads": 1, **options})
    names = [args.name]
    if args.name == "paper-validation":
        if args.input:  # four sets of one file's worlds would be four copies
            raise InvalidOptionError(
                f"'paper-validation' names the four paper validation sets; with --input "
                f"{args.input} give the one dataset a name of its own"
            )
        names = [f"paper-validation-{n}" for n in (5, 10, 15, 20)]
    names = [n if args.capacity == "loose" or args.input else f"{n}-{args.capacity}" for n in names]
    for n in names:
        check_dataset_name(n)
    sources = [args.input] if args.input else []
    for n in names:  # a build never writes over the file it builds from
        check_output_path(Path(args.cache) / f"{n}.json", sources=sources)
    problems = None
    if args.input:
        obj = load(args.input)
        if isinstance(obj, (Solution, SolvedInstance)):
            raise MrtaError(
                f"{args.input}: holds a solution; give a problem or dataset file to build from"
            )
        problems = obj.problems if isinstance(obj, Dataset) else [obj]
    client = None
    if args.scheduler:
        from mrta_opt._cli_args import dask_client

        client = dask_client(args.scheduler)
    try:
        for name in names:
            ds = build_dataset(
                name,
                problems,
                paper_set=None if args.input else _paper_name(name, args),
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


def _paper_name(name: str, args: Any) -> str:
    """The paper set behind a dataset name that may carry a ``-<capacity>`` suffix."""
    suffix = f"-{args.capacity}"
    if args.capacity != "loose" and name.endswith(suffix):
        return name[: -len(suffix)]
    return name
