"""Recording a trained bidder's network inside the CBBA engine, call by call.

:func:`record_calls` runs a bidder on worlds (bids alone) and keeps every
call of its network: the agents asked, their observations, the real tasks
and the output, optionally scaled. ``learning.distill`` fits students to
these calls and ``learning.layout_gate`` reads the outcomes they lead to.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
import torch
from numpy.typing import NDArray

from learning.data import TrainingWorld
from mrta_opt.bidders.neural import BidNet, NeuralBidder, features_of
from mrta_opt.bidders.view import LocalView
from mrta_opt.consensus import CbbaEngine

__all__ = ["Call", "PrefixNet", "record_calls", "widening"]


class Call(NamedTuple):
    """One call of the teacher's network inside the engine."""

    #: the agents asked (rows of the world's agent axis), shape ``(B,)``
    agents: NDArray[np.intp]
    #: their observations, shape ``(B, N, F)``
    features: NDArray[np.float32]
    #: which tasks are real, shape ``(B, N)``
    real: NDArray[np.bool_]
    #: the network's output ``g``, shape ``(B, N)``
    output: NDArray[np.float32]


class PrefixNet(BidNet):
    """A network that reads the first columns of a wider observation: ``inner``,
    run on the features of its own version, which the wider version's first
    columns are. Its outputs are exactly ``inner``'s; a student reading the wider
    version records its own features while the teacher bids."""

    def __init__(self, inner: BidNet, n_features: int) -> None:
        sizes = {k: v for k, v in inner.config.items() if k not in ("load_gate", "layout_gate")}
        super().__init__(inner.load_gate, **{**sizes, "n_features": n_features})
        self.layout_gate = inner.layout_gate  # its column is among the shared first ones
        self.inner = inner
        self.arch = inner.arch
        self.recurrent = inner.recurrent
        self._columns = int(inner.config["n_features"])

    def initial_state(self, batch: int, n_tasks: int) -> Any:
        return self.inner.initial_state(batch, n_tasks)

    def correction(self, x: torch.Tensor, real: torch.Tensor, state: Any) -> tuple[Any, Any]:
        return self.inner.correction(x[..., : self._columns].contiguous(), real, state)


class _RecordingBidder(NeuralBidder):
    """A :class:`NeuralBidder` that notes which agents each network call is for."""

    def __init__(self, *args: Any, asked: list[NDArray[np.intp]], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._asked = asked  # shared with the run copies the engine makes

    def _evaluate(self, view: LocalView) -> None:
        self._asked.append(view.agents.copy())
        super()._evaluate(view)


def record_calls(
    net: BidNet, doc: dict[str, Any], worlds: Sequence[TrainingWorld], *, max_rounds: int = 100,
    scale: float = 1.0, etas: list[float] | None = None, obs_version: str | None = None,
) -> list[list[Call]]:  # fmt: skip
    """Every network call of the bidder ``net`` (record ``doc``) in the engine, world by world.

    With ``scale`` the network's output is multiplied by it before the bidder
    uses it, and the recorded output is the scaled one. ``etas``, when
    given, receives each world's optimality in percent (its optimum over the
    cost of the allocation, bids alone). A call that the load gate skips
    (its output would be 0) is not recorded. With ``obs_version``, a version
    whose first columns are the bidder's own, the recorded features are that
    version's (the bids are the bidder's own all the same).
    """
    version = doc["obs_version"] if obs_version is None else obs_version
    if version != doc["obs_version"]:
        net = PrefixNet(net, len(widening(doc["obs_version"], version)))
    asked: list[NDArray[np.intp]] = []
    calls: list[Call] = []

    def hook(_module: Any, args: tuple[Any, ...], output: tuple[Any, ...]) -> tuple[Any, ...]:
        g = output[0] * scale if scale != 1.0 else output[0]
        calls.append(Call(asked[-1], args[0].numpy().copy(), args[1].numpy().copy(),
                          g.detach().numpy().copy()))  # fmt: skip
        return (g, *output[1:])

    bidder = _RecordingBidder(net, residual=doc["residual"], warp=doc["warp"],
                              obs_version=version, asked=asked)  # fmt: skip
    engine = CbbaEngine(bidder, improve="none")
    out = []
    handle = net.register_forward_hook(hook)
    try:
        for world in worlds:
            asked.clear()
            calls.clear()
            result = engine.reset(world.problem).run(max_rounds)
            out.append(list(calls))
            if etas is not None:
                etas.append(100.0 * world.optimum / world.problem.total_cost(result.routes))
    finally:
        handle.remove()
    return out


def widening(model_version: str, version: str) -> tuple[str, ...]:
    """The features of ``version``, refused unless its first columns are ``model_version``'s
    (the observation of the model whose network reads them)."""
    theirs, mine = features_of(model_version), features_of(version)
    if mine[: len(theirs)] != theirs:
        raise ValueError(
            f"observation {version!r} does not begin with the model's {model_version!r} "
            "features: a wider reader must read what the model reads first"
        )
    return mine
