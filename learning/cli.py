"""``mrta-opt train``: the training command, added to the CLI as a plugin.

``mrta_opt`` never imports :mod:`learning`; its CLI discovers this module
through the ``mrta_opt.commands`` entry point group (``pyproject.toml``):

    [project.entry-points."mrta_opt.commands"]
    train = "learning.cli:register"

Registering is light (no torch); the trainer is imported when the command runs.
"""

from __future__ import annotations

import argparse
from typing import Any

from learning.options import add_arguments

__all__ = ["register"]


def _run(args: argparse.Namespace) -> int:
    from learning.train import run_command

    return run_command(args, prog="mrta-opt train")


def register(subparsers: Any) -> None:
    """Add ``train`` to ``mrta-opt``'s subcommands (an ``add_subparsers`` object)."""
    p = subparsers.add_parser(
        "train",
        help="train a neural bidder with PPO (learning/; same options as python -m learning.train)",
        description="Train a neural bidder for CBBA with PPO under CTDE; resumes from the run "
        "folder's checkpoint unless --fresh.",
    )
    add_arguments(p)
    p.set_defaults(func=_run)
