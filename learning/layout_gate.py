"""Fit a layout gate to a trained bidder, ``python -m learning.layout_gate``.

::

    python -m learning.layout_gate \\
        --config learning/configs/set_transformer-gated-layout-gate.toml \\
        --model set_transformer-gated-distilled --out-dir runs/layout-gate \\
        [--thresholds 0.7,0.8,0.9,1] [--factors 0,0.25,0.5,0.75] [--data-dir mrta-datasets]

A trained bidder's correction may suit one layout of tasks and not another:
the shipped Set Transformer student gains on uniformly scattered tasks and
loses on a few large clusters, where a smaller correction does better. The
layout gate (:mod:`mrta_opt.bidders.neural.nets`) multiplies the correction
by ``factor`` on a world whose ``task_clumping`` (the tasks' Clark-Evans
ratio, public, the same for every agent) is below ``threshold``, and leaves
it whole elsewhere.

The model is run at every factor (its correction times the factor, which is
what the gate does on a clumped world) and in full on the training split of
each of the config's sets; each pair ``(threshold, factor)`` then gives
every world one of those outcomes, and the pair kept is the one whose worst
uniform set has the highest median paired difference against warped CBBA
(bids alone), ties broken by the worst set of another layout, then by
gating fewer worlds (so no gate wins every tie). The gated model is the
trained network, widened to the config's observation (``phi-v6``, with zero
weights on the new columns, so its bids are the model's own), with the gate
in its ``net_config``. The held-out split and the validation sets are not
used; ``learning.choose`` compares the result with other models.

Of the config, the fit reads ``obs_version``, ``datasets``, ``held_out`` and
``data_dir`` (:data:`READS`); the record's ``config`` holds these and
``eval_worlds`` (the held-out sample a re-ship evaluates, :mod:`learning.ship`),
and ``config_not_read`` names the other keys the file sets. The model is
``--model``'s: a config that sets ``arch``, ``[net]``, ``residual`` or
``warp`` must give the model's own, and ``init_from``, ``seed``,
``max_rounds``, ``objective`` or unequal ``dataset_weights`` other than their
defaults are refused, since the fit would not follow them.

The run folder holds ``best.pt`` and ``best.json`` (the pair kept, and its
rows and the ungated ones of the table) and ``gate.csv`` (every pair's
median per set).
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from learning.config import ConfigError, TrainConfig, load_config_and_keys, refuse_unread
from learning.data import TrainingWorld, load_worlds, split
from learning.recording import record_calls, widening
from learning.run_files import (
    csv_text,
    git_commit,
    new_run_folder,
    run_model_command,
    save_best,
)
from learning.train import widened_inputs
from mrta_opt.bidders.neural import BidNet, build_net, features_of, load_net, observe
from mrta_opt.bidders.shipped import model_aliases, shipped_models
from mrta_opt.consensus import CbbaEngine
from mrta_opt.errors import InvalidOptionError
from mrta_opt.files import atomic_write_text
from mrta_opt.registry import check_number

__all__ = ["READS", "GateSettings", "clumping_of", "gate_table", "run_layout_gate"]

GATE_FIELDS = ("threshold", "factor", "set", "family", "worlds", "gated", "median_delta")

#: the keys of a training config that the fit reads
READS = ("obs_version", "datasets", "held_out", "data_dir")
#: what the record's config holds besides: the held-out sample a re-ship evaluates
_RECORDED = (*READS, "eval_worlds")
#: the round cap of the model's episodes (:func:`learning.recording.record_calls`)
_ROUNDS = 100
#: the keys the fit does not follow that a config could set as if it did
_UNREAD = {
    "init_from": "the model is --model's",
    "seed": "nothing in the fit is drawn at random",
    "max_rounds": f"the model's episodes run to {_ROUNDS} rounds",
    "objective": "a pair is judged on the bids alone",
    "dataset_weights": "every set's training worlds count, and the worst set decides",
}
#: the keys that describe the gated model: given, they must be the model's own
_MODEL_KEYS = ("arch", "net", "residual", "warp")


@dataclasses.dataclass(frozen=True)
class GateSettings:
    """The pairs tried (see the module docstring); checked on construction."""

    #: ``task_clumping`` thresholds (uniform tasks read about 1, clustered ones less)
    thresholds: tuple[float, ...] = (0.7, 0.75, 0.8, 0.85, 0.9, 0.95, 1.0)
    #: the factors on the correction of a clumped world
    factors: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75)

    def __post_init__(self) -> None:
        for name, low, high in (("thresholds", 0.0, np.inf), ("factors", 0.0, 1.0)):
            values = getattr(self, name)
            if not isinstance(values, tuple) or not values:
                raise InvalidOptionError(
                    f"learning.layout_gate: {name} must be a non-empty tuple of numbers, "
                    f"got {values!r}"
                )
            for value in values:
                check_number("learning.layout_gate", name, value, low=low, high=high,
                             low_open=name == "thresholds")  # fmt: skip
            if len(set(values)) != len(values):
                raise InvalidOptionError(f"learning.layout_gate: {name} repeat a value: {values!r}")


def clumping_of(worlds: Sequence[TrainingWorld], obs_version: str) -> np.ndarray:
    """Each world's ``task_clumping``, as the network reads it (float32)."""
    column = features_of(obs_version).index("task_clumping")
    engine = CbbaEngine("warped")
    return np.array([
        observe(engine.reset(w.problem).observe([0]), version=obs_version).features[0, 0, column]
        if w.problem.n_tasks else 0.0
        for w in worlds
    ], dtype=np.float32)  # fmt: skip


def gate_table(
    etas: dict[float, np.ndarray], clumping: np.ndarray, worlds: Sequence[TrainingWorld],
    settings: GateSettings,
) -> tuple[list[dict[str, Any]], tuple[float, float] | None]:  # fmt: skip
    """Every pair's median paired difference against warped CBBA per set, and the pair
    kept (``None``: no gate).

    ``etas`` maps each factor, ``0`` (warped CBBA) and ``1`` (the model as it
    is) to the worlds' optimality in percent.
    """
    sets = sorted({w.source for w in worlds})
    member = {name: np.array([w.source == name for w in worlds]) for name in sets}
    family = {w.source: w.family for w in worlds}
    pairs: list[tuple[float, float] | None] = [None] + [
        (t, f) for t in settings.thresholds for f in settings.factors
    ]
    rows: list[dict[str, Any]] = []
    best: tuple[tuple[float, float, int], tuple[float, float] | None] | None = None
    for pair in pairs:
        gated = np.zeros(len(worlds), dtype=bool) if pair is None else (
            clumping < np.float32(pair[0]))  # fmt: skip
        eta = etas[1.0] if pair is None else np.where(gated, etas[pair[1]], etas[1.0])
        worst = {"uniform": np.inf, "other": np.inf}
        for name in sets:
            m = member[name]
            median = float(np.median(eta[m] - etas[0.0][m]))
            kind = "uniform" if family[name] == "uniform" else "other"
            worst[kind] = min(worst[kind], median)
            rows.append({
                "threshold": "" if pair is None else pair[0],
                "factor": "" if pair is None else pair[1], "set": name, "family": family[name],
                "worlds": int(m.sum()), "gated": int(gated[m].sum()),
                "median_delta": round(median, 4),
            })  # fmt: skip
        key = (worst["uniform"], worst["other"], -int(gated.sum()))
        if best is None or key > best[0]:
            best = (key, pair)
    assert best is not None
    return rows, best[1]


def run_layout_gate(
    config: str | Path, model: str, out_dir: str | Path, settings: GateSettings,
    *, data_dir: str | Path | None = None,
) -> Path:  # fmt: skip
    """Fit the layout gate of ``model`` on the training split of the config's sets.

    Parameters
    ----------
    config : str or path
        A training config: its ``datasets``, ``held_out`` share, ``data_dir``,
        and the ``obs_version`` of the gated model, which must read
        ``task_clumping`` and begin with the model's own features (see the
        module docstring for the keys refused).
    model : str
        A trained bidder: a shipped model's name (or alias) or a ``.pt`` path.
    out_dir : str or path
        The run folder; it must not hold files yet.
    settings : GateSettings
    data_dir : str or path, optional
        The solved training sets, instead of the config's.

    Returns
    -------
    Path
        The run folder (see the module docstring).

    Raises
    ------
    ConfigError
        For a bad config, one whose model keys are not the model's, or one
        that sets a key the fit would not follow (naming it), before anything runs.
    """
    cfg, given = load_config_and_keys(
        config, **({"data_dir": str(data_dir)} if data_dir is not None else {}))
    refuse_unread(cfg, given, "learning.layout_gate", _UNREAD)
    if "task_clumping" not in features_of(cfg.obs_version):
        raise ValueError(
            f"the config's observation {cfg.obs_version!r} has no task_clumping column; the "
            "layout gate reads it (phi-v6 does)"
        )
    out = new_run_folder(out_dir)
    net, doc = load_net(str(shipped_models().get(model, model)))
    _check_model_keys(cfg, given, net, doc, model)
    widening(doc["obs_version"], cfg.obs_version)  # refuse it before the long runs
    train: list[TrainingWorld] = []
    for name in cfg.datasets:
        train += split({name: load_worlds(name, cfg.data_dir)}, cfg.held_out)[0]
    clumping = clumping_of(train, cfg.obs_version)
    etas: dict[float, np.ndarray] = {}
    for factor in sorted({0.0, 1.0, *settings.factors}):
        got: list[float] = []
        record_calls(net, doc, train, scale=factor, etas=got)
        etas[factor] = np.array(got)
    rows, pair = gate_table(etas, clumping, train, settings)
    wide = _widened(net, doc, cfg, pair)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "gate.csv", csv_text(GATE_FIELDS, rows))
    used = cfg.to_dict()
    record = {"training": {
        "method": "layout_gate", "config": {k: used[k] for k in _RECORDED},
        "config_not_read": sorted(set(given) - set(_RECORDED)),
        "gate": dataclasses.asdict(settings),
        "model": {"model": model_aliases().get(model, {}).get("model", model),
                  "weights_sha256": doc.get("weights_sha256")},
        "widened_from": doc["obs_version"], "commit": git_commit(),
        "worlds": {"train": len(train)}, "layout_gate": None if pair is None else list(pair),
        "kept": [r for r in rows if (r["threshold"], r["factor"]) in (("", ""), pair or ("", ""))],
    }}  # fmt: skip
    save_best(out, wide.eval(), residual=doc["residual"], warp=doc["warp"],
              obs_version=cfg.obs_version, record=record)  # fmt: skip
    return out


def _check_model_keys(cfg: TrainConfig, given: frozenset[str], net: BidNet,
                      doc: dict[str, Any], model: str) -> None:  # fmt: skip
    """Refuse a config whose ``arch``, ``[net]`` sizes, ``residual`` or ``warp`` (those it
    sets) are not the model's: the gated model is the model's network, not the config's."""
    sizes = {k: v for k, v in net.config.items() if k not in ("n_features", "layout_gate")}
    theirs = {"arch": net.arch, "residual": doc["residual"], "warp": doc["warp"]}
    bad = [f"{k} {getattr(cfg, k)!r} (the model's: {theirs[k]!r})"
           for k in ("arch", "residual", "warp") if k in given and getattr(cfg, k) != theirs[k]]
    if "net" in given:
        bad += [f"net.{k} {v!r} (the model's: {sizes.get(k)!r})"
                for k, v in cfg.net.items() if sizes.get(k) != v]  # fmt: skip
    if bad:
        raise ConfigError(
            f"learning.layout_gate: the config does not describe the model {model!r}: "
            f"{'; '.join(bad)}; the gated model is the model's network, so give its own "
            f"values or leave {', '.join(_MODEL_KEYS)} out"
        )


def _widened(net: BidNet, doc: dict[str, Any], cfg: TrainConfig,
             layout_gate: tuple[float, float] | None) -> BidNet:  # fmt: skip
    """``net`` reading the config's observation (zero weights on the added columns), with
    ``layout_gate``."""
    old, new = features_of(doc["obs_version"]), widening(doc["obs_version"], cfg.obs_version)
    sizes = {k: v for k, v in net.config.items() if k not in ("n_features", "layout_gate")}
    wide = build_net(net.arch, len(new), **sizes,
                     **({"layout_gate": list(layout_gate)} if layout_gate else {}))  # fmt: skip
    wide.load_state_dict(widened_inputs(net.state_dict(), wide.state_dict(), len(new) - len(old)))
    return wide


def _written(run: Path) -> str:
    gate = load_net(run / "best.pt")[0].layout_gate
    return f"layout gate {gate if gate is not None else 'none'}: model written to {run}/best.pt"


def main(argv: list[str] | None = None) -> int:
    return run_model_command(
        argv, prog="python -m learning.layout_gate", description=__doc__ or "",
        model=("--model", "a trained bidder: a shipped name or a .pt"),
        config_help="the training sets and the observation", settings=GateSettings,
        run=lambda config, model, out, settings, data: run_layout_gate(
            config, model, out, settings, data_dir=data),
        done=_written,
    )  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
