"""The ``mrta-opt study`` command: its flags, its config, its driver and its parser.

A study runs from a config file (:func:`mrta_opt.studies.config.load_config`)
or from flags (:func:`config_from_flags`, with the defaults of
:data:`STUDY_FLAGS`); with a config, the flags that describe worlds and
methods are refused by name. :func:`add_study_parser` adds the command to the
CLI's subparsers; the study itself is :func:`mrta_opt.studies.run.run_study`.
"""

from __future__ import annotations

import argparse
from typing import Any

from mrta_opt._cli_args import capacity as _capacity
from mrta_opt._cli_args import chosen_methods as _chosen_methods
from mrta_opt._cli_args import command_line as _command_line
from mrta_opt._cli_args import csv_items as _csv_items
from mrta_opt._cli_args import dask_client
from mrta_opt._cli_args import int_items as _int_items
from mrta_opt._cli_args import method_options as _method_options
from mrta_opt._cli_args import parse_option as _parse_option
from mrta_opt.compare import method_of
from mrta_opt.errors import MrtaError, PathError
from mrta_opt.studies.config import (
    MethodEntry,
    StudyConfig,
    WorldSet,
    load_config,
)

__all__ = ["STUDY_FLAGS", "add_study_parser", "config_from_flags"]


# -- driver ------------------------------------------------------------------
#: the ``mrta-opt study`` flags that describe worlds and methods, with their defaults
#: (None: the world set's own); a study from a config file sets these in the file
STUDY_FLAGS: dict[str, tuple[str, Any]] = {
    "methods": ("--methods", "greedy,cbba,milp"),
    "paper": ("--paper", "validation"),
    "agents": ("--agents", "5,10"),
    "worlds": ("--worlds", 5),
    "capacity": ("--capacity", "loose,tight"),
    "seed": ("--seed", None),
    "option": ("-O", None),
}


def config_from_flags(args: Any) -> StudyConfig:
    """The study that the flags of ``mrta-opt study`` (without a config) describe.

    A flag left out (``None``) takes its default (:data:`STUDY_FLAGS`). A
    ``-O METHOD.KEY=[...]`` JSON list sweeps the option.
    """
    flags = {
        name: default if getattr(args, name, None) is None else getattr(args, name)
        for name, (_, default) in STUDY_FLAGS.items()
    }
    chosen = _chosen_methods(flags["methods"])
    given = _method_options(flags["option"] or [], chosen)
    entries = {}
    for m in chosen:  # built whole, so that MethodEntry checks every option and sweep
        opts = given.get(m, {})
        entries[m] = MethodEntry(
            method_of(m), label=m,
            options={k: v for k, v in opts.items() if not isinstance(v, list)},
            sweep={k: v for k, v in opts.items() if isinstance(v, list)},
        )  # fmt: skip
    agents = None
    if flags["paper"] == "training":
        if getattr(args, "agents", None) is not None:
            raise MrtaError("--agents: --paper training has 5 agents (10-20 tasks); leave it out")
    else:
        agents = _int_items("--agents", flags["agents"], "swarm size")
    ws = WorldSet(
        source=flags["paper"],
        agents=agents,
        worlds=flags["worlds"],
        capacity=[_capacity(c) for c in _csv_items("--capacity", flags["capacity"], "policy")],
        seed=flags["seed"],
    )
    out = "study-out" if args.output is None else args.output
    return StudyConfig(name="cli", worlds=[ws], methods=list(entries.values()), out_dir=out)


def _refuse_study_flags(args: argparse.Namespace) -> None:
    """With a config file, the flags that describe worlds and methods are refused by name
    (the file says what to run)."""
    given = [flag for name, (flag, _) in STUDY_FLAGS.items() if getattr(args, name) is not None]
    if given:
        raise MrtaError(
            f"{', '.join(given)}: not read with a config file ({args.config} says which worlds "
            "and methods to run, by its [[worlds]] / [[methods]] tables or their defaults); set "
            "them in the file, or leave the config out to run a study from flags"
        )


def _cmd_study(args: argparse.Namespace) -> int:
    from mrta_opt.studies.run import run_study

    if args.output == "":
        raise PathError("-o: the output folder name is empty; give a folder")
    if args.config:
        _refuse_study_flags(args)
        cfg = load_config(args.config)
    else:
        cfg = config_from_flags(args)
    if args.output is not None:
        cfg.out_dir = args.output
    if args.jobs is not None:
        if args.jobs < 1:
            raise MrtaError(f"--jobs must be an integer >= 1, got {args.jobs}")
        cfg.workers = args.jobs
    if args.no_figures:
        cfg.figures = False
    client = dask_client(args.scheduler) if args.scheduler else None
    try:
        table = run_study(
            cfg,
            executor=client,
            progress=False if args.quiet else None,
            command=_command_line(args),
        )
    finally:
        if client is not None:
            client.close()
    solved = table[table["status"] != "skipped"]
    summary = solved.groupby("variant")["eta"].median().round(2).to_dict() if len(solved) else {}
    print(f"{len(table)} rows -> {cfg.out_dir}/results.csv, results.parquet, study.json")
    medians = ", ".join(f"{k} {v}" for k, v in summary.items())
    print(f"median eta (% of optimal) per method: {medians}")
    return 0


# -- parser ------------------------------------------------------------------
def add_study_parser(sub: Any) -> None:
    """Add ``mrta-opt study ...`` to the CLI's subparsers."""
    p = sub.add_parser(
        "study",
        help="methods x worlds -> results table (CSV + Parquet) and figures in one folder",
        description=(
            "Run a study from CONFIG.toml (or .json), or from flags. With a config, -o, -j and "
            "--no-figures override its out_dir, workers and figures; the flags that describe "
            "worlds and methods (--methods, --paper, --agents, --worlds, --capacity, --seed, "
            "-O) are for a study without a config, and refused with one. "
            "Writes results.csv, results.parquet, study.json and PNG figures into --output; "
            "running it again resumes (finished rows are not recomputed)."
        ),
    )
    p.add_argument("config", nargs="?", help="study TOML (see docs: [[worlds]], [[methods]])")
    p.add_argument("-o", "--output", help="output folder (default: the config's out_dir)")
    for flag, kw, text in (
        ("--methods", {}, "comma-separated methods"),
        ("--paper", {"choices": ["validation", "training"]}, "world set"),
        ("--agents", {}, "comma-separated swarm sizes (validation only)"),
        ("--worlds", {"type": int}, "worlds per (agents, capacity) block"),
        ("--capacity", {}, "comma-separated capacity policies"),
    ):
        default = STUDY_FLAGS[flag[2:]][1]
        p.add_argument(flag, **kw, help=f"{text} (default: {default}; not with a config)")
    p.add_argument("--seed", type=int, help="world seed (default: the paper's; not with a config)")
    p.add_argument(
        "-O",
        "--option",
        type=_parse_option,
        action="append",
        help="METHOD.KEY=VALUE (a JSON list sweeps it: cbba.drop_prob=[0,0.1,0.3]; not with a "
        "config)",
    )
    p.add_argument(
        "-j", "--jobs", type=int, default=None, help="worker processes (default: the config's, 1)"
    )
    p.add_argument("--scheduler", help="address of a Dask scheduler (instead of local workers)")
    p.add_argument("--no-figures", action="store_true", help="write the table only")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_study)
