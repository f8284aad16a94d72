"""The checks of a training config's counts and of its list and table keys.

:data:`LIMITS` bounds every count; :func:`check_datasets`,
:func:`check_dataset_weights` and :func:`check_net` check ``datasets``,
``dataset_weights`` and the ``[net]`` table. Each raises
:class:`~mrta_opt.errors.InvalidOptionError` naming the key, which
:class:`learning.config.TrainConfig` reports as its ``ConfigError``.
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

from learning.options import (
    MAX_EPOCHS,
    MAX_MINIBATCHES,
    MAX_ROLLOUTS_PER_WORLD,
    MAX_SEED,
    MAX_THREADS,
    MAX_UPDATES,
    MAX_WORKERS,
)
from mrta_opt.consensus.options import MAX_ROUNDS
from mrta_opt.errors import InvalidOptionError
from mrta_opt.registry import check_int, check_number
from mrta_opt.worlds import MAX_WORLDS

__all__ = ["LIMITS", "check_dataset_weights", "check_datasets", "check_net"]

#: the most each count of a run may be (:mod:`learning.options`; ``max_rounds``:
#: the consensus engine's :data:`~mrta_opt.consensus.options.MAX_ROUNDS`, ``eval_worlds``
#: and ``worlds_per_update``: a set's :data:`~mrta_opt.worlds.MAX_WORLDS`)
LIMITS: dict[str, int] = {
    "updates": MAX_UPDATES, "worlds_per_update": MAX_WORLDS, "epochs": MAX_EPOCHS,
    "minibatches": MAX_MINIBATCHES, "max_rounds": MAX_ROUNDS,
    "rollouts_per_world": MAX_ROLLOUTS_PER_WORLD, "eval_worlds": MAX_WORLDS,
    "workers": MAX_WORKERS, "update_threads": MAX_THREADS, "seed": MAX_SEED,
}  # fmt: skip


def check_datasets(datasets: Any) -> list[str]:
    """``datasets`` as a list: training set names or dataset files, each set once.

    Raises
    ------
    InvalidOptionError
        For anything but a non-empty list of names, a set named twice (one
        file twice, or two sets of one name), or a set kept for choosing
        among finished models (:data:`learning.data.SELECTION_SETS`).
    """
    if (
        not isinstance(datasets, (list, tuple))
        or not datasets
        or not all(isinstance(d, str) and d for d in datasets)
    ):
        raise InvalidOptionError(
            f"config: option datasets={datasets!r} is invalid; accepted: a non-empty "
            "list of training set names or dataset files"
        )
    datasets = list(datasets)
    _check_repeats(datasets)
    from learning.data import SELECTION_SETS

    kept = [d for d in datasets if d in SELECTION_SETS]
    if kept:
        raise InvalidOptionError(
            f"config: option datasets names {', '.join(kept)}, kept for choosing among "
            "finished models (python -m learning.choose --extra), not for training"
        )
    return datasets


def _set_name(dataset: str) -> str:
    """The name a record gives a set: a dataset file's stem, else the set's own name."""
    return Path(dataset).stem if dataset.endswith(".json") else dataset


def _file_key(dataset: str) -> str:
    """What tells two dataset files apart: the path, resolved where it can be."""
    try:
        return str(Path(dataset).resolve())
    except (OSError, RuntimeError, ValueError):  # a symlink loop, a NUL in the name
        return dataset


def _check_repeats(datasets: list[str]) -> None:
    """Refuse a set named twice: one file twice (by its resolved path), or two sets that
    the records and per-set choices would call by one name."""
    seen: dict[str, str] = {}
    for dataset in datasets:
        files = (_file_key(dataset),) if dataset.endswith(".json") else ()
        for key in (*files, _set_name(dataset)):
            other = seen.get(key)
            if other is None:
                seen[key] = dataset
                continue
            if other == dataset:
                what = f"names {dataset!r} twice"
            elif key in files:
                what = f"names {other!r} and {dataset!r}, the same file"
            else:
                what = f"names {other!r} and {dataset!r}, both the set {key!r}"
            raise InvalidOptionError(f"config: option datasets {what}; give each training set once")


def check_dataset_weights(weights: Any, datasets: list[str]) -> list[float] | None:
    """``weights`` as floats: ``None``, or one finite weight >= 0 per dataset, not all 0.

    Raises
    ------
    InvalidOptionError
        Naming ``dataset_weights``.
    """
    if weights is None:
        return None
    accepted = f"accepted: a list of {len(datasets)} weights >= 0 (one per dataset), not all 0"
    if not isinstance(weights, (list, tuple)) or len(weights) != len(datasets):
        raise InvalidOptionError(
            f"config: option dataset_weights={weights!r} is invalid; {accepted}"
        )
    out = [check_number("config", "dataset_weights", x, low=0.0) for x in weights]
    if not max(out) > 0:  # (a sum of large weights can overflow to inf)
        raise InvalidOptionError(
            f"config: option dataset_weights={weights!r} is invalid; {accepted}"
        )
    return [float(x) for x in out]


def check_net(arch: str, net: Any) -> dict[str, Any]:
    """``net`` if it names sizes the architecture's constructor takes, with sane values.

    Raises
    ------
    InvalidOptionError
        Naming the key of ``[net]``.
    """
    from mrta_opt.bidders.neural.nets import ARCHITECTURES, check_net_config

    if not isinstance(net, dict):
        raise InvalidOptionError(
            f"config: option net={net!r} is invalid; accepted: a table of sizes"
        )
    params = inspect.signature(ARCHITECTURES[arch].__init__).parameters
    known = [p for p in params if p not in ("self", "n_features")]
    for key, value in net.items():
        if key not in known:
            raise InvalidOptionError(
                f"config: [net] {key!r} is not a size of {arch!r}; known: {', '.join(known)}"
            )
        if key == "layout_gate":
            raise InvalidOptionError(
                "config: [net] layout_gate is fitted to a trained model "
                "(python -m learning.layout_gate), not trained; a start (init_from) "
                "that has one keeps it"
            )
        if isinstance(value, str) or key == "load_gate":
            continue
        check_int("config", f"net.{key}", value, minimum=0)
    try:
        check_net_config(arch, 1, net)
    except ValueError as exc:
        raise InvalidOptionError(f"config: [net] {exc}") from None
    return dict(net)
