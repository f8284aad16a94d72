"""The ``mrta-opt`` command: generate worlds, solve, compare methods, list methods."""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from collections.abc import Sequence
from contextlib import closing
from importlib import resources
from pathlib import Path
from typing import Any

from mrta_opt import __version__, worlds
from mrta_opt.algorithms import method_specs, methods
from mrta_opt.batch import Job, run_jobs
from mrta_opt.dataset_builder import add_dataset_parser
from mrta_opt.datasets import Dataset, reference_cost
from mrta_opt.errors import (
    InvalidOptionError,
    MrtaError,
    ProblemTooLargeError,
    SolverUnavailableError,
)
from mrta_opt.io import SolvedInstance, from_dict, load, save
from mrta_opt.problem import Problem
from mrta_opt.solution import Solution
from mrta_opt.solve import solve

__all__ = ["build_parser", "compare", "default_worlds", "main"]

DEFAULT_COMPARE_METHODS = ("greedy", "bruteforce", "milp", "cbba")


def default_worlds() -> Dataset:
    """The small embedded set of worlds ``mrta-opt compare`` runs on by default."""
    text = resources.files("mrta_opt.data").joinpath("default_worlds.json").read_text("utf-8")
    ds = from_dict(json.loads(text), where="embedded default_worlds.json")
    assert isinstance(ds, Dataset)
    return ds


def _parse_capacity(text: str) -> worlds.CapacityPolicy:
    if text in ("loose", "tight"):
        return text
    if text.lower() in ("none", "unlimited"):
        return None
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"capacity must be 'loose', 'tight', 'none' or an integer, got {text!r}"
        ) from None


def _parse_option(text: str) -> tuple[str, Any]:
    key, sep, raw = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"options are KEY=VALUE, got {text!r}")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key, value


def _read_problems(paths: Sequence[str]) -> Dataset:
    problems: list[Problem] = []
    optimal: list[float | None] = []
    names = []
    for path in paths:
        obj = load(path)
        if isinstance(obj, (Problem, SolvedInstance)):
            problems.append(obj if isinstance(obj, Problem) else obj.problem)
            optimal.append(None)
        elif isinstance(obj, Dataset):
            problems.extend(obj.problems)
            optimal.extend(obj.optimal_costs)
        else:
            raise MrtaError(f"{path}: holds a solution; give problem or dataset files")
        names.append(Path(path).name)
    return Dataset(name="+".join(names), problems=problems, optimal_costs=optimal)


# -- compare ---------------------------------------------------------------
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

    Returns the solutions per method (``None`` where the method skipped the
    world) and, per method, why worlds were skipped.
    """
    from tqdm.auto import tqdm

    options = options or {}
    jobs = [Job(p, m, options.get(m, {})) for m in method_names for p in dataset.problems]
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


def _chosen_methods(text: str | None) -> list[str]:
    """``--methods``: known names, at least one, no repeats; default the compare set."""
    available = set(methods())
    if text is None:
        return [m for m in DEFAULT_COMPARE_METHODS if m in available]
    chosen = [m.strip() for m in text.split(",") if m.strip()]
    if not chosen:
        raise MrtaError(
            f"--methods {text!r} names no method; give a comma-separated list of: "
            f"{', '.join(sorted(available))}"
        )
    for m in chosen:
        if m not in available:
            raise MrtaError(
                f"unknown method {m!r} in --methods; available methods: "
                f"{', '.join(sorted(available))}"
            )
    if len(set(chosen)) != len(chosen):
        raise MrtaError(f"--methods {text!r} names a method twice")
    return chosen


def _method_options(
    pairs: Sequence[tuple[str, Any]], chosen: Sequence[str]
) -> dict[str, dict[str, Any]]:
    """``-O METHOD.KEY=VALUE``: the method must be in the run and take the option."""
    specs = {spec.name: spec for spec in method_specs()}
    opts: dict[str, dict[str, Any]] = {}
    for key, value in pairs:
        method, dot, name = key.partition(".")
        if not dot or not method or not name:
            raise InvalidOptionError(f"compare options are METHOD.KEY=VALUE, got {key!r}")
        if method not in chosen:
            where = "an unknown method" if method not in specs else "a method not in this run"
            raise InvalidOptionError(
                f"-O {key}: {method!r} is {where}; the run's methods are: {', '.join(chosen)}"
            )
        allowed = specs[method].options
        if name not in allowed:
            raise InvalidOptionError(
                f"-O {key}: method {method!r} does not take option {name!r}; its options "
                f"are: {', '.join(sorted(allowed)) or 'none'}"
            )
        opts.setdefault(method, {})[name] = value
    return opts


def _percent_header(kinds: Sequence[str]) -> str:
    """What "% of optimal" means in the table, and which reference it is on these worlds."""
    n, proven = len(kinds), sum(k == "optimal" for k in kinds)
    if proven == n:
        which = f"D* is the proven optimum on all {n} worlds"
    else:
        which = (
            f"D* is the proven optimum on {proven} of {n} worlds and the best cost found by any "
            f"method on the other {n - proven} (columns say 'best')"
        )
    return f'"% of optimal" = 100 D*/D_hat per world (D_hat: the method\'s cost); {which}'


def _command_line(args: argparse.Namespace) -> str:
    """The full command that ran, as a shell line."""
    import shlex

    return shlex.join(["mrta-opt", *getattr(args, "argv", sys.argv[1:])])


def _cmd_compare(args: argparse.Namespace) -> int:
    from tabulate import tabulate

    dataset = _read_problems(args.files) if args.files else default_worlds()
    chosen = _chosen_methods(args.methods)
    opts = _method_options(args.option or [], chosen)
    if args.jobs < 1:
        raise MrtaError(f"--jobs must be an integer >= 1, got {args.jobs}")
    solutions, skipped = compare(
        dataset, chosen, opts, progress=None if not args.quiet else False, workers=args.jobs
    )
    rows, headers, _ = summary_table(dataset, solutions)
    refs, kinds = reference_costs(dataset, solutions)
    print(
        f"{len(dataset)} worlds ({dataset.name or 'embedded default set'}), methods: "
        f"{', '.join(chosen)}"
    )
    print(_percent_header(kinds))
    covered = {m: sum(s is not None for s in sols) for m, sols in solutions.items()}
    most = max(covered.values(), default=0)
    fewer = [m for m, n in covered.items() if n < most]
    for row in rows:
        if row[0] in fewer:
            row[0] = f"{row[0]} *"
    print(tabulate(rows, headers=headers, floatfmt=".3f"))
    if fewer:
        counts = ", ".join(f"{m}: {covered[m]}" for m in fewer)
        print(
            f"* covers fewer worlds than the other rows ({counts} of {most}): its medians are "
            "over a different, smaller set of worlds"
        )
    for m, why in skipped.items():
        if why:
            print(f"{m}: skipped {len(why)} world(s): {why[0]}")
    if args.output:
        out = Dataset(
            name=dataset.name or "default_worlds",
            problems=dataset.problems,
            optimal_costs=[r if k == "optimal" else None for r, k in zip(refs, kinds)],
            solutions=solutions,
            metadata={
                **dataset.metadata,
                "command": _command_line(args),
                "methods": chosen,
                "options": opts,
                "jobs": args.jobs,
                "files": list(args.files),
                "version": __version__,
            },
        )
        save(out, args.output)
        print(f"wrote {args.output}")
    return 0


# -- other commands ----------------------------------------------------------
def _cmd_methods(args: argparse.Namespace) -> int:
    for spec in method_specs():
        opts = ", ".join(f"{k}={v!r}" for k, v in spec.options.items()) or "no options"
        print(f"{spec.name:14s} {spec.description}\n{'':14s} options: {opts}")
    from mrta_opt.bidders import BIDDERS, shipped_models

    learned = ", ".join(shipped_models()) or "none shipped"
    print(f"\ncbba bidders:  classic: {', '.join(BIDDERS)}; learned: {learned}; "
          "or a path to a trained model (.pt)")  # fmt: skip
    return 0


def _cmd_generate(args: argparse.Namespace) -> int:
    for flag, value, low in (("--worlds", args.worlds, 1), ("--agents", args.agents, 1),
                             ("--tasks", args.tasks, 0), ("--seed", args.seed, 0)):  # fmt: skip
        if value is not None and value < low:
            raise MrtaError(f"{flag} must be an integer >= {low}, got {value}")
    if args.paper == "training":
        problems = worlds.training_set(
            args.worlds,
            capacity=args.capacity,
            **({"seed": args.seed} if args.seed is not None else {}),
        )
        name = "paper-training"
    elif args.paper == "validation":
        if args.agents is None:
            raise MrtaError("--paper validation needs --agents (5, 10, 15 or 20 in the paper)")
        problems = worlds.validation_set(
            args.agents, args.worlds, seed=args.seed, capacity=args.capacity
        )
        name = f"paper-validation-{args.agents}"
    else:
        if args.agents is None or args.tasks is None:
            raise MrtaError("give --agents and --tasks, or --paper training|validation")
        base = 0 if args.seed is None else args.seed
        problems = [
            worlds.random_problem(
                args.agents, args.tasks, side=args.side, seed=base + k, capacity=args.capacity
            )
            for k in range(args.worlds)
        ]
        name = f"random-{args.agents}x{args.tasks}"
    meta = {"generator": name, "seed": args.seed, "capacity": args.capacity, "worlds": args.worlds}
    if len(problems) == 1 and args.paper is None:
        save(problems[0], args.output)
    else:
        save(Dataset(name=name, problems=problems, metadata=meta), args.output)
    print(f"wrote {len(problems)} world(s) to {args.output}")
    return 0


def _cmd_solve(args: argparse.Namespace) -> int:
    obj = load(args.file)
    opts = dict(args.option or [])
    if isinstance(obj, SolvedInstance):  # a solved file: solve its problem again
        print(f"{args.file}: holds a {obj.solution.method or 'stored'} solution "
              f"(cost {obj.solution.cost:.4f}); solving its problem")  # fmt: skip
        obj = obj.problem
    if isinstance(obj, Problem):
        sol = solve(obj, args.method, **opts)
        print(sol.summary())
        for a, route in enumerate(sol.routes):
            print(f"  agent {a}: {list(route)}")
        if args.output:
            save(sol, args.output, problem=obj)
            print(f"wrote {args.output}")
        return 0
    if isinstance(obj, Dataset):
        sols = [solve(p, args.method, **opts) for p in obj.problems]
        for k, s in enumerate(sols):
            print(f"world {k}: {s.summary()}")
        if args.output:
            obj.add_solutions(args.method, sols)
            save(obj, args.output)
            print(f"wrote {args.output}")
        return 0
    raise MrtaError(
        f"{args.file}: holds a solution without its problem; give a problem, dataset or "
        "solved-instance file"
    )


class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Shows ``(default: X)`` where an option has a real default its help does not name."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if "default" in text or action.default in (None, False, argparse.SUPPRESS):
            return text
        return super()._get_help_string(action) or text


class _Parser(argparse.ArgumentParser):
    """Every (sub)command's parser shows its defaults in ``--help``."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", _DefaultsFormatter)
        super().__init__(*args, **kwargs)


def _export_target(args: argparse.Namespace, suffix: str) -> Path:
    return Path(args.output) if args.output else Path(args.file).with_suffix(suffix)


def _cmd_export(args: argparse.Namespace) -> int:
    from mrta_opt.export import write_routes_csv, write_vrplib

    if args.output is not None and args.output == "":
        raise MrtaError("-o/--output is empty; give a file name (or leave -o out)")
    model_format = args.to in ("mps", "lp")
    if not model_format:
        ignored = [
            flag
            for flag, given in (("--formulation", args.formulation), ("--cut-loop", args.cut_loop))
            if given
        ]
        if ignored:
            raise MrtaError(
                f"{' and '.join(ignored)} {'apply' if len(ignored) > 1 else 'applies'} to "
                "--to mps or lp only; "
                f"--to {args.to} writes no model"
            )
    obj = load(args.file)
    if isinstance(obj, Dataset):
        raise MrtaError(f"{args.file}: holds a dataset; export one problem or solved file")
    if not isinstance(obj, (Problem, SolvedInstance)):
        raise MrtaError(f"{args.file}: holds a solution without its problem; nothing to export")
    sources = [args.file]
    if model_format:
        from mrta_opt.backends import write_model

        problem = obj if isinstance(obj, Problem) else obj.problem
        out = _export_target(args, f".{args.to}")
        given = Path(args.output).suffix.lower() if args.output is not None else f".{args.to}"
        if given in (".mps", ".lp") and given != f".{args.to}":  # other names: write_model says
            raise MrtaError(
                f"{args.output}: --to {args.to} writes a '.{args.to}' file; name the output so"
            )
        write_model(
            problem, out, args.formulation or "flow", cut_loop=args.cut_loop, sources=sources
        )
        written = [out]
    elif args.to == "vrplib":
        written = write_vrplib(obj, _export_target(args, ".vrp"), sources=sources)
    else:
        if isinstance(obj, Problem):
            raise MrtaError(
                f"{args.file}: holds a problem only; a CSV of routes needs a solved file "
                f"(mrta-opt solve {args.file} --method milp -o solved.json)"
            )
        written = [write_routes_csv(obj, _export_target(args, ".csv"), sources=sources)]
    print("wrote " + ", ".join(str(w) for w in written))
    return 0


def _cmd_plot(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    obj = load(args.file)
    if not isinstance(obj, SolvedInstance):
        raise MrtaError(
            f"{args.file}: a route plot needs a solved file, a problem with its solution "
            f"(mrta-opt solve WORLD.json --method milp -o solved.json)"
        )
    ax = obj.plot(labels=args.labels or False)
    out = _export_target(args, ".png")
    ax.figure.savefig(out, dpi=args.dpi, bbox_inches="tight")
    print(f"wrote {out}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mrta-opt``."""
    parser = _Parser(
        prog="mrta-opt", description="Multi-robot task allocation (min-sum ST-SR-TA)."
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("methods", help="list registered methods and their options")
    p.set_defaults(func=_cmd_methods)

    p = sub.add_parser("generate", help="generate seeded worlds as JSON")
    p.add_argument("-o", "--output", required=True, help="JSON file to write")
    p.add_argument(
        "--paper",
        choices=["training", "validation"],
        help="the reference paper's training or validation distribution",
    )
    p.add_argument("--agents", type=int, help="number of agents")
    p.add_argument("--tasks", type=int, help="number of tasks (random worlds)")
    p.add_argument("--side", type=float, default=50.0, help="workspace side (random worlds)")
    p.add_argument("--worlds", type=int, default=1, help="how many worlds")
    p.add_argument("--seed", type=int, default=None, help="seed")
    p.add_argument(
        "--capacity",
        type=_parse_capacity,
        default="loose",
        help="loose (L_t = N_t), tight (ceil(N_t/N_u)+1), none, or an integer",
    )
    p.set_defaults(func=_cmd_generate)

    p = sub.add_parser("solve", help="solve a problem (or every problem of a dataset)")
    p.add_argument("file", help="problem, dataset or solved-instance JSON")
    p.add_argument("--method", required=True, help="method name (see `mrta-opt methods`)")
    p.add_argument(
        "-O",
        "--option",
        type=_parse_option,
        action="append",
        help="method option KEY=VALUE (value parsed as JSON if it can be)",
    )
    p.add_argument("-o", "--output", help="write the solution (or solved dataset) here")
    p.set_defaults(func=_cmd_solve)

    p = sub.add_parser("compare", help="table of methods over a set of worlds")
    p.add_argument("files", nargs="*", help="problem/dataset JSON files (default: embedded set)")
    p.add_argument(
        "--methods",
        help=f"comma-separated (default: {','.join(DEFAULT_COMPARE_METHODS)} where registered)",
    )
    p.add_argument(
        "-O",
        "--option",
        type=_parse_option,
        action="append",
        help="METHOD.KEY=VALUE, e.g. milp.time_limit=10",
    )
    p.add_argument("-o", "--output", help="write every solution as a dataset JSON")
    p.add_argument(
        "-j",
        "--jobs",
        type=int,
        default=1,
        help="worker processes (default 1: sequential, the fairest runtimes)",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_compare)

    add_dataset_parser(sub)  # `mrta-opt dataset build`

    from mrta_opt.studies import add_study_parser

    add_study_parser(sub)  # `mrta-opt study`

    p = sub.add_parser("export", help="write a problem or solved file as MPS, LP, VRPLIB or CSV")
    p.add_argument("file", help="problem or solved-instance JSON")
    p.add_argument("--to", required=True, choices=["mps", "lp", "vrplib", "csv"], help="format")
    p.add_argument("-o", "--output", help="file to write (default: FILE with the format's suffix)")
    p.add_argument(
        "--formulation",
        default=None,
        choices=["flow", "mtz", "load", "dfj"],
        help="mps/lp: the complete model to write (default flow; dfj: every subset's row, "
        "small worlds only)",
    )
    p.add_argument(
        "--cut-loop",
        action="store_true",
        help="mps/lp with dfj: WITHOUT subtour rows, a relaxation that needs a cut loop",
    )
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("plot", help="draw the routes of a solved file as a PNG")
    p.add_argument("file", help="solved-instance JSON (mrta-opt solve ... -o)")
    p.add_argument("-o", "--output", help="PNG to write (default: FILE with .png)")
    p.add_argument(
        "--labels", choices=["agents", "tasks"], nargs="?", const=True, help="number the markers"
    )
    p.add_argument("--dpi", type=int, default=150, help="resolution")
    p.set_defaults(func=_cmd_plot)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``mrta-opt``; returns the exit status."""
    args = build_parser().parse_args(argv)
    args.argv = list(sys.argv[1:] if argv is None else argv)  # recorded by compare and study
    try:
        return int(args.func(args))
    except (MrtaError, FileNotFoundError) as exc:
        print(f"mrta-opt: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
