"""Subcommands that other installed packages add to ``mrta-opt``.

A package registers ``register(subparsers)`` as an entry point of the group
:data:`PLUGIN_GROUP`; ``mrta-opt train`` comes this way from the training
package ``learning``, which ``mrta_opt`` itself never imports. A plugin that
fails to load leaves a subcommand that says why, and the other commands work.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

__all__ = ["PLUGIN_GROUP", "add_plugin_commands"]

PLUGIN_GROUP = "mrta_opt.commands"
_TRAIN_HINT = (
    "mrta-opt train needs the training package `learning`, registered as the "
    f"`train` entry point of {PLUGIN_GROUP!r}: install it with "
    "pip install -e '.[train]' in a source checkout (or pip install 'mrta-opt[train]')"
)


def add_plugin_commands(sub: Any) -> None:
    """Let each ``mrta_opt.commands`` entry point add its subcommand: ``register(sub)``."""
    import importlib.metadata

    names = set()
    for ep in importlib.metadata.entry_points(group=PLUGIN_GROUP):
        if ep.name in names or ep.name in sub.choices:
            continue
        try:
            ep.load()(sub)
        except Exception as exc:  # a broken plugin must not break the other commands
            p = _any_arguments(sub, ep.name, f"(unavailable: {exc})")
            p.set_defaults(func=_unavailable(f"mrta-opt {ep.name}: cannot load {ep.value}: {exc}"))
        names.add(ep.name)
    if "train" not in names:
        p = _any_arguments(sub, "train", "train a neural bidder (needs the training package)")
        p.set_defaults(func=_unavailable(_TRAIN_HINT))


def _any_arguments(sub: Any, name: str, help: str) -> argparse.ArgumentParser:
    """A subcommand that takes whatever follows it (to explain why it cannot run)."""
    p = sub.add_parser(name, help=help, add_help=False, prefix_chars="\0")
    p.add_argument("rest", nargs=argparse.REMAINDER)
    return p


def _unavailable(message: str) -> Any:
    def command(args: argparse.Namespace) -> int:
        print(f"mrta-opt: error: {message}", file=sys.stderr)
        return 2

    return command
