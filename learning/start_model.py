"""The start of a training run: the weights of the model ``init_from`` names.

:func:`start_weights` loads a shipped model or a ``.pt`` file into the
config's new network, refusing one that does not fit; a start whose
observation's features are the first columns of the config's is widened
(:func:`widened_inputs`), and a start's layout gate is carried over.
:mod:`learning.train` starts a run with it and :mod:`learning.distill` a
student; :mod:`learning.layout_gate` widens a model with :func:`widened_inputs`.
"""

from __future__ import annotations

from typing import Any

import torch

from learning.config import ConfigError, TrainConfig
from mrta_opt.bidders.neural import BidNet, features_of, shipped_models
from mrta_opt.bidders.neural.store import load_net

__all__ = ["start_weights", "widened_inputs"]


def start_weights(cfg: TrainConfig, net: BidNet) -> dict[str, Any] | None:
    """Load ``cfg.init_from``'s weights into ``net``; what the record says of the start.

    A start whose observation's features are the first columns of the
    config's (``phi-v4`` to ``phi-v5``) is widened: each input matrix gets
    zero weights on the new columns, so the run starts from the model's
    exact bids and learns what the new features add.

    A start's layout gate (``layout_gate`` in its ``net_config``, fitted by
    ``python -m learning.layout_gate``) is carried over to ``net`` when
    ``net`` has none: it has no weights and is not trained (a config may not
    name one), so the network is trained under the start's fixed gate and
    saved with it, and the run starts from the start model's exact bids.
    The record says so (``layout_gate``).

    Raises
    ------
    ConfigError
        When the model does not fit the config: another architecture,
        observation version (other than a widening), bid form or network
        size (a ``load_gate`` may be added or changed: it has no weights).
    """
    if cfg.init_from is None:
        return None
    shipped = shipped_models()
    path = shipped.get(cfg.init_from, cfg.init_from)
    start, doc = load_net(path)
    gates = ("load_gate", "layout_gate", "n_features")
    sizes = {k: v for k, v in start.config.items() if k not in gates}
    wanted = {k: v for k, v in net.config.items() if k not in gates}
    mine = {"arch": cfg.arch, "obs_version": cfg.obs_version, "residual": cfg.residual,
            "warp": cfg.warp, "net": wanted}  # fmt: skip
    theirs = {"arch": doc["arch"], "obs_version": doc["obs_version"],
              "residual": doc["residual"], "warp": doc["warp"], "net": sizes}  # fmt: skip
    diff = [k for k in mine if mine[k] != theirs[k]]

    def refuse(keys: list[str], why: str = "") -> ConfigError:
        return ConfigError(
            f"config: init_from={cfg.init_from!r} does not fit this config: "
            + "; ".join(f"{k} {theirs[k]!r} (config: {mine[k]!r})" for k in keys) + why
        )

    old, new = features_of(doc["obs_version"]), features_of(cfg.obs_version)
    widen = diff == ["obs_version"] and len(new) > len(old) and new[: len(old)] == old
    if diff and not widen:
        raise refuse(diff)
    state = start.state_dict()
    if widen:
        try:
            state = widened_inputs(state, net.state_dict(), len(new) - len(old))
        except ValueError as exc:
            raise refuse(diff, f" (its inputs cannot be widened: {exc})") from None
    net.load_state_dict(state)
    entry = {"model": cfg.init_from, "weights_sha256": doc.get("weights_sha256")}
    if widen:
        entry["widened_from"] = doc["obs_version"]
    if start.layout_gate is not None and net.layout_gate is None:
        # the gate's column, task_clumping, is among the start's own, which a widened
        # network reads first: the same gate reads the same column
        net.layout_gate = start.layout_gate
        net.config["layout_gate"] = list(start.layout_gate)
        entry["layout_gate"] = list(start.layout_gate)
    return entry


def widened_inputs(
    start: dict[str, torch.Tensor], target: dict[str, torch.Tensor], added: int
) -> dict[str, torch.Tensor]:
    """``start``'s weights for a network that reads ``added`` more features, appended.

    Every tensor whose shape differs from ``target``'s must be a matrix whose
    last (input) dimension is ``added`` columns short; those columns are 0.

    Raises
    ------
    ValueError
        Naming a tensor that differs in another way.
    """
    out = {}
    for key, value in start.items():
        want = target[key].shape
        if value.shape == want:
            out[key] = value
            continue
        if value.dim() != 2 or value.shape[0] != want[0] or want[1] - value.shape[1] != added:
            raise ValueError(f"{key} has shape {tuple(value.shape)}, the config's {tuple(want)}")
        out[key] = torch.cat([value, value.new_zeros(want[0], added)], dim=1)
    return out
