"""The command-line options of a training run, shared by ``mrta-opt train`` and
``python -m learning.train``, and the most each count of a run may be (light: no torch).

The limits are far above any run made (300-400 updates, 4 epochs, 8 rollouts
per world, a few workers and threads), so that a typo is refused by name
before a run allocates or spawns more than a machine has, not found as a
``MemoryError`` or a hung machine later.
"""

from __future__ import annotations

import argparse

__all__ = [
    "MAX_EPOCHS",
    "MAX_MINIBATCHES",
    "MAX_ROLLOUTS_PER_WORLD",
    "MAX_SEED",
    "MAX_THREADS",
    "MAX_UPDATES",
    "MAX_WORKERS",
    "add_arguments",
]

#: most PPO updates of a run (``updates``)
MAX_UPDATES = 10**6
#: most passes over one batch: PPO epochs per update, or distillation epochs
MAX_EPOCHS = 1000
#: most minibatches one PPO epoch is cut into
MAX_MINIBATCHES = 10**4
#: most sampled episodes of one world per update: every episode of an update is held in
#: memory with its observations, so ``worlds_per_update * rollouts_per_world`` sets the memory
MAX_ROLLOUTS_PER_WORLD = 1024
#: most rollout worker processes (``workers``): each holds the training worlds
MAX_WORKERS = 256
#: most torch threads of an update (``update_threads``, a distillation's ``threads``); more
#: threads than the machine has cores only slow it down
MAX_THREADS = 256
#: the largest seed: torch and numpy take it as a 64-bit integer
MAX_SEED = 2**63 - 1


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
    parser.add_argument("--fresh", action="store_true",
                        help="start over: ignore an existing checkpoint, and once the inputs "
                        "are checked remove it and the old run's logs")  # fmt: skip
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
