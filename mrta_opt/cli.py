"""The ``mrta-opt`` command: argument parsing and the driver of each command.

Commands: ``methods`` (the registered methods and their options),
``generate`` (seeded worlds as JSON), ``solve`` (a problem, or every problem
of a dataset), ``compare`` (a table of methods over worlds), ``dataset
build`` (solved datasets, resumably), ``study`` (methods x worlds -> a tidy
table and figures), ``export`` (MPS, LP, VRPLIB or CSV) and ``plot`` (the
routes of a solved file as an image). The library behind them is
:mod:`mrta_opt.compare`, :mod:`mrta_opt.studies`,
:mod:`mrta_opt.dataset_builder` and :mod:`mrta_opt.export`. The ``study``
command (its flags, driver and parser) lives in :mod:`mrta_opt._cli_study`
and ``dataset build`` in :mod:`mrta_opt.dataset_builder`, each added here by
its ``add_*_parser(subparsers)``.

Every failure the command can predict is an :class:`~mrta_opt.errors.MrtaError`,
printed as one line with exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mrta_opt import __version__
from mrta_opt._cli_args import chosen_methods as _chosen_methods
from mrta_opt._cli_args import command_line as _command_line
from mrta_opt._cli_args import method_options as _method_options
from mrta_opt._cli_args import output_file as _output_file
from mrta_opt._cli_args import parse_capacity as _parse_capacity
from mrta_opt._cli_args import parse_option as _parse_option
from mrta_opt._cli_args import unique_options as _unique_options
from mrta_opt._cli_plugins import add_plugin_commands
from mrta_opt._cli_study import STUDY_FLAGS as STUDY_FLAGS
from mrta_opt._cli_study import add_study_parser, config_from_flags
from mrta_opt.algorithms import method_specs
from mrta_opt.compare import (
    compare,
    default_worlds,
    reference_costs,
    summary_table,
)
from mrta_opt.dataset_builder import add_dataset_parser
from mrta_opt.datasets import Dataset
from mrta_opt.errors import (
    InvalidOptionError,
    MrtaError,
    PathError,
)
from mrta_opt.files import atomic_write, check_output_path
from mrta_opt.io import SolvedInstance, load, save
from mrta_opt.problem import Problem
from mrta_opt.solve import solve
from mrta_opt.studies.worlds import generate_worlds, read_world_files

__all__ = ["build_parser", "config_from_flags", "main"]

#: ``plot --dpi`` range: a readable image up to a poster (100000 would need gigabytes)
PLOT_DPI = (10, 1200)


# -- compare -----------------------------------------------------------------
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


def _cmd_compare(args: argparse.Namespace) -> int:
    from tabulate import tabulate

    output = _output_file(args, sources=args.files)
    dataset = read_world_files(args.files) if args.files else default_worlds()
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
    if output is not None:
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
        save(out, output)
        print(f"wrote {output}")
    return 0


# -- other commands ----------------------------------------------------------
def _cmd_methods(args: argparse.Namespace) -> int:
    for spec in method_specs():
        opts = ", ".join(f"{k}={v!r}" for k, v in spec.options.items()) or "no options"
        print(f"{spec.name:14s} {spec.description}\n{'':14s} options: {opts}")
    from mrta_opt.bidders import BIDDERS
    from mrta_opt.bidders.shipped import shipped_names

    learned = ", ".join(shipped_names()) or "none shipped"
    print(f"\ncbba bidders:  classic: {', '.join(BIDDERS)}; learned: {learned}; "
          "or a path to a trained model (.pt)")  # fmt: skip
    return 0


def _cmd_generate(args: argparse.Namespace) -> int:
    from mrta_opt.worlds import MAX_WORLDS

    for flag, value, low in (("--worlds", args.worlds, 1), ("--agents", args.agents, 1),
                             ("--tasks", args.tasks, 0), ("--seed", args.seed, 0)):  # fmt: skip
        if value is not None and value < low:
            raise MrtaError(f"{flag} must be an integer >= {low}, got {value}")
    if args.worlds > MAX_WORLDS:
        raise MrtaError(
            f"--worlds {args.worlds} is above the limit of {MAX_WORLDS:,} (worlds are built in "
            "memory)"
        )
    output = _output_file(args)
    if args.paper == "validation" and args.agents is None:
        raise MrtaError("--paper validation needs --agents (5, 10, 15 or 20 in the paper)")
    if args.paper is None and (args.agents is None or args.tasks is None):
        raise MrtaError("give --agents and --tasks, or --paper training|validation")
    unread = [flag for flag, value, reads in (
        ("--agents", args.agents, args.paper != "training"),
        ("--tasks", args.tasks, args.paper is None),
        ("--side", args.side, args.paper is None),
    ) if value is not None and not reads]  # fmt: skip
    if unread:
        raise MrtaError(
            f"{', '.join(unread)}: not read by --paper {args.paper} (the paper's worlds draw "
            f"their own sizes and sides); leave {'it' if len(unread) == 1 else 'them'} out"
        )
    source = args.paper or "random"
    problems = generate_worlds(
        source, args.worlds, agents=args.agents, tasks=args.tasks, capacity=args.capacity,
        seed=args.seed, side=args.side,
    )  # fmt: skip
    names = {"training": "paper-training", "validation": f"paper-validation-{args.agents}"}
    name = names.get(source, f"random-{args.agents}x{args.tasks}")
    meta = {"generator": name, "seed": args.seed, "capacity": args.capacity, "worlds": args.worlds}
    if len(problems) == 1 and args.paper is None:
        save(problems[0], output)
    else:
        save(Dataset(name=name, problems=problems, metadata=meta), output)
    print(f"wrote {len(problems)} world(s) to {output}")
    return 0


def _cmd_solve(args: argparse.Namespace) -> int:
    output = _output_file(args, sources=[args.file])
    obj = load(args.file)
    opts = _unique_options(args.option or [])
    if isinstance(obj, SolvedInstance):  # a solved file: solve its problem again
        print(f"{args.file}: holds a {obj.solution.method or 'stored'} solution "
              f"(cost {obj.solution.cost:.4f}); solving its problem")  # fmt: skip
        obj = obj.problem
    if isinstance(obj, Problem):
        sol = solve(obj, args.method, **opts)
        print(sol.summary())
        for a, route in enumerate(sol.routes):
            print(f"  agent {a}: {list(route)}")
        if output is not None:
            save(sol, output, problem=obj)
            print(f"wrote {output}")
        return 0
    if isinstance(obj, Dataset):
        sols = [solve(p, args.method, **opts) for p in obj.problems]
        for k, s in enumerate(sols):
            print(f"world {k}: {s.summary()}")
        if output is not None:
            obj.add_solutions(args.method, sols)
            save(obj, output)
            print(f"wrote {output}")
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


def _export_vrplib(
    args: argparse.Namespace, obj: Problem | SolvedInstance, sources: list[str]
) -> list[Path]:
    """``export --to vrplib``: the instance, and the solution of a solved file.

    The solution goes to ``--solution-out``, or beside the instance (the
    same name with ``.sol``), where an existing file is never replaced.
    """
    from mrta_opt.export import SolutionFileExistsError, write_vrplib

    if args.solution_out is not None and isinstance(obj, Problem):
        raise MrtaError(
            f"{args.file}: holds a problem only; --solution-out names the solution file of a "
            "solved file (leave it out to write the instance alone)"
        )
    out = _export_target(args, ".vrp")
    try:
        return write_vrplib(obj, out, sources=sources, solution_path=args.solution_out)
    except SolutionFileExistsError as exc:
        raise PathError(
            f"{exc.path}: exists; the solution beside {out} would replace it. Name it as output "
            f"(--solution-out {exc.path}) to replace it, name another file, or remove it"
        ) from None


def _cmd_export(args: argparse.Namespace) -> int:
    from mrta_opt.export import write_routes_csv

    if args.output is not None and args.output == "":
        raise MrtaError("-o/--output is empty; give a file name (or leave -o out)")
    if args.solution_out is not None and args.solution_out == "":
        raise MrtaError("--solution-out is empty; give a file name (or leave it out)")
    if args.solution_out is not None and args.to != "vrplib":
        raise MrtaError(
            f"--solution-out applies to --to vrplib only; --to {args.to} writes no solution file"
        )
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
        written = _export_vrplib(args, obj, sources)
    else:
        if isinstance(obj, Problem):
            raise MrtaError(
                f"{args.file}: holds a problem only; a CSV of routes needs a solved file "
                f"(mrta-opt solve {args.file} --method milp -o solved.json)"
            )
        written = [write_routes_csv(obj, _export_target(args, ".csv"), sources=sources)]
    print("wrote " + ", ".join(str(w) for w in written))
    return 0


def _plot_target(args: argparse.Namespace) -> Path:
    """``plot -o``: the image file written (``.png`` added to a name without a suffix,
    as matplotlib does), its suffix a format matplotlib writes; checked before drawing."""
    from matplotlib.backend_bases import FigureCanvasBase

    if args.output == "":
        raise PathError("-o: the output path is empty; give a file name")
    out = Path(args.file).with_suffix(".png") if args.output is None else Path(args.output)
    if not out.suffix:
        out = out.with_name(out.name + ".png")
    formats = FigureCanvasBase.get_supported_filetypes()
    if out.suffix[1:].lower() not in formats:
        raise InvalidOptionError(
            f"-o {out}: unknown image suffix {out.suffix!r}; use one of "
            f"{', '.join('.' + f for f in sorted(formats))}"
        )
    check_output_path(out, sources=[args.file])
    return out


def _cmd_plot(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    lo, hi = PLOT_DPI
    if not lo <= args.dpi <= hi:
        raise InvalidOptionError(f"--dpi must be an integer from {lo} to {hi}, got {args.dpi}")
    out = _plot_target(args)
    obj = load(args.file)
    if not isinstance(obj, SolvedInstance):
        raise MrtaError(
            f"{args.file}: a route plot needs a solved file, a problem with its solution "
            f"(mrta-opt solve WORLD.json --method milp -o solved.json)"
        )
    fig = obj.plot(labels=args.labels or False).figure
    atomic_write(
        out,
        lambda tmp: fig.savefig(
            tmp, dpi=args.dpi, bbox_inches="tight", format=out.suffix[1:].lower()
        ),
        sources=[args.file],
    )
    print(f"wrote {out}")
    return 0


def _option_flag(p: argparse.ArgumentParser, help: str) -> None:
    p.add_argument("-O", "--option", type=_parse_option, action="append", help=help)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``mrta-opt``."""
    parser = _Parser(prog="mrta-opt", description="Multi-robot task allocation (min-sum ST-SR-TA).")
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
    p.add_argument("--side", type=float, help="workspace side of random worlds (default: 50.0)")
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
    _option_flag(p, "method option KEY=VALUE (value parsed as JSON if it can be)")
    p.add_argument("-o", "--output", help="write the solution (or solved dataset) here")
    p.set_defaults(func=_cmd_solve)

    p = sub.add_parser("compare", help="table of methods over a set of worlds")
    p.add_argument("files", nargs="*", help="problem/dataset JSON files (default: embedded set)")
    p.add_argument(
        "--methods",
        help="comma-separated methods or variants METHOD[KEY=VALUE,...] (default: "
        "greedy, bruteforce, milp, cbba alone and with trade, warped and learned)",
    )
    _option_flag(p, "METHOD.KEY=VALUE, e.g. milp.time_limit=10")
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
    add_study_parser(sub)  # `mrta-opt study`

    p = sub.add_parser("export", help="write a problem or solved file as MPS, LP, VRPLIB or CSV")
    p.add_argument("file", help="problem or solved-instance JSON")
    p.add_argument("--to", required=True, choices=["mps", "lp", "vrplib", "csv"], help="format")
    p.add_argument("-o", "--output", help="file to write (default: FILE with the format's suffix)")
    p.add_argument(
        "--solution-out",
        metavar="SOL",
        help="vrplib of a solved file: the solution file to write, replaced if it exists "
        "(default: the output with .sol, never replacing an existing file)",
    )
    p.add_argument(
        "--formulation",
        default=None,
        choices=["flow", "mtz", "load", "dfj"],
        help="mps/lp: the complete model to write; dfj has every subset's row, small worlds "
        "only (default: flow)",
    )
    p.add_argument(
        "--cut-loop",
        action="store_true",
        help="mps/lp with dfj: WITHOUT subtour rows, a relaxation that needs a cut loop",
    )
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("plot", help="draw the routes of a solved file as a PNG")
    p.add_argument("file", help="solved-instance JSON (mrta-opt solve ... -o)")
    p.add_argument(
        "-o", "--output", help="image to write (default: FILE with .png; no suffix adds .png)"
    )
    p.add_argument(
        "--labels", choices=["agents", "tasks"], nargs="?", const=True, help="number the markers"
    )
    p.add_argument(
        "--dpi", type=int, default=150, help=f"resolution ({PLOT_DPI[0]} to {PLOT_DPI[1]})"
    )
    p.set_defaults(func=_cmd_plot)

    add_plugin_commands(sub)  # `mrta-opt train` (the `learning` package)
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
    except OSError as exc:  # permissions, a full disk: the system's words, one line
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"mrta-opt: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
