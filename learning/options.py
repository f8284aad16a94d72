"""The command-line options of a training run, shared by ``mrta-opt train`` and
``python -m learning.train`` (light: no torch)."""

from __future__ import annotations

import argparse

__all__ = ["add_arguments"]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``mrta-opt train`` and ``python -m learning.train``."""
    parser.add_argument(
        "--config", required=True,
        help="a TOML file, or the name of a shipped config (nam, lstm, lstm-team, "
        "set_transformer, hybrid: learning/configs/NAME.toml)",
    )  # fmt: skip
    parser.add_argument("--seed", type=int, help="override the config's seed")
    parser.add_argument("--updates", type=int, help="override the number of PPO updates")
    parser.add_argument("--out-dir", help="override the output folder")
    parser.add_argument("--data-dir", help="override where solved training sets are cached")
    parser.add_argument("--time-budget", type=float, dest="time_budget_s",
                        help="stop after this many seconds of wall time")  # fmt: skip
    parser.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
