"""A linear term over a trained LSTM bidder: ``g(x) + w . x``, as a plain ``lstm`` network.

:func:`with_linear_term` makes the network's hidden size :data:`LINEAR_UNITS`
larger, the head's new units computing the term, so the result loads, bids
and ships as any other ``lstm`` model; :mod:`learning.es` fits ``w``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from numpy.typing import NDArray

from mrta_opt.bidders.neural import build_net
from mrta_opt.bidders.neural.nets import LstmNet

__all__ = ["LINEAR_UNITS", "with_linear_term"]

#: the hidden units a linear term takes in the head: ``relu(w . x) - relu(-w . x)``
LINEAR_UNITS = 2


def with_linear_term(net: LstmNet, w: Sequence[float] | NDArray[np.float64]) -> LstmNet:
    """An ``lstm`` network whose output is exactly ``net``'s plus ``w . x`` (before the gates).

    The new network is ``LINEAR_UNITS`` wider: the extra encoder and cell
    units have zero weights (their state stays 0), and the head's two extra
    units compute ``relu(w . x)`` and ``relu(-w . x)``, read with weights +1
    and -1. Everything else is ``net``'s, its load and layout gates included
    (the term is multiplied by them as the network's own output is), so
    ``w = 0`` bids exactly as ``net``.

    Parameters
    ----------
    net : LstmNet
        The network, of architecture ``lstm``.
    w : sequence of float
        One finite weight per feature ``net`` reads.

    Returns
    -------
    LstmNet
        The wider network, in eval mode.

    Raises
    ------
    TypeError
        If ``net`` is not an ``lstm`` network.
    ValueError
        If ``w`` is not one finite number per feature.
    """
    if not isinstance(net, LstmNet) or net.arch != "lstm":
        raise TypeError(f"a linear term needs an lstm network, got {type(net).__name__}")
    n_features = int(net.config["n_features"])
    weights = np.asarray(w, dtype=np.float64)
    if weights.shape != (n_features,) or not np.isfinite(weights).all():
        raise ValueError(f"w must be {n_features} finite numbers, got shape {weights.shape}")
    h, wide = net.hidden, net.hidden + LINEAR_UNITS
    # every other entry of the config (the gates) is the network's own
    kept = {k: v for k, v in net.config.items() if k not in ("n_features", "hidden")}
    out = build_net("lstm", n_features, **kept, hidden=wide)
    old = net.state_dict()
    new = {k: torch.zeros_like(v) for k, v in out.state_dict().items()}
    new["encode.0.weight"][:h] = old["encode.0.weight"]
    new["encode.0.bias"][:h] = old["encode.0.bias"]
    for gate_k in range(4):  # the cell's gates i, f, g, o, each a block of rows
        rows, src = slice(gate_k * wide, gate_k * wide + h), slice(gate_k * h, (gate_k + 1) * h)
        for name in ("weight_ih", "weight_hh"):
            new[f"cell.{name}"][rows, :h] = old[f"cell.{name}"][src]
        for name in ("bias_ih", "bias_hh"):
            new[f"cell.{name}"][rows] = old[f"cell.{name}"][src]
    head = old["head.0.weight"]  # (h, h + F): the state, then the features
    new["head.0.weight"][:h, :h] = head[:, :h]
    new["head.0.weight"][:h, wide:] = head[:, h:]
    new["head.0.bias"][:h] = old["head.0.bias"]
    term = torch.as_tensor(weights, dtype=new["head.0.weight"].dtype)
    new["head.0.weight"][h, wide:] = term
    new["head.0.weight"][h + 1, wide:] = -term
    new["head.2.weight"][0, :h] = old["head.2.weight"][0]
    new["head.2.weight"][0, h], new["head.2.weight"][0, h + 1] = 1.0, -1.0
    new["head.2.bias"][:] = old["head.2.bias"]
    out.load_state_dict(new)
    return out.eval()
