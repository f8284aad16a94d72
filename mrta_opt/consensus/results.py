"""What the CBBA engine returns: a consensus round, a Phase-3 round, a finished run."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from mrta_opt.consensus.trading import TradeRecord
from mrta_opt.solution import Status

__all__ = ["CbbaResult", "StepResult", "TradeStepResult"]


@dataclass(frozen=True)
class StepResult:
    """What one consensus round (Phase 1 then Phase 2) did.

    Attributes
    ----------
    round : int
        The round just run (1 for the first).
    changed : ndarray of bool, shape (n_agents,)
        Agents whose ``y``, ``z`` or bundle differ from the start of the round.
    added, released : ndarray of int, shape (n_agents,)
        Tasks each agent took in Phase 1 / dropped when outbid in Phase 2.
    picks : ndarray of int, shape (n_agents, capacity)
        The tasks each agent took in Phase 1, in the order taken (``-1`` padded).
    messages, delivered : int
        Messages sent and received this round.
    assignment : ndarray of int, shape (n_tasks,)
        Lowest agent holding each task in its bundle (``-1``: none).
    n_conflicts : int
        Tasks held by more than one bundle.
    agreed : bool
        Every agent holds the same ``y`` and ``z``.
    converged : bool
        Nothing changed for ``patience`` rounds and the agents agree.
    phase : str
        ``"consensus"`` (a class constant; :class:`TradeStepResult` has ``"improve"``).
    """

    phase: ClassVar[str] = "consensus"

    round: int
    changed: NDArray[np.bool_]
    added: NDArray[np.intp]
    released: NDArray[np.intp]
    picks: NDArray[np.intp]
    messages: int
    delivered: int
    assignment: NDArray[np.intp]
    n_conflicts: int
    agreed: bool
    converged: bool


@dataclass(frozen=True)
class TradeStepResult:
    """What one Phase-3 round (route re-ordering, neighbour trades) did.

    Attributes
    ----------
    round : int
        The engine's round just run (consensus rounds included).
    improve_round : int
        The Phase-3 round (1 for the first).
    trades : tuple of TradeRecord
        Trades committed this round (at most one per agent).
    messages, delivered : int
        Messages sent (lost ones too) and received this round.
    routes : tuple of tuple of int
        The decided allocation after the round: every task on exactly one
        route, each within ``L_t``.
    changed : ndarray of bool, shape (n_agents,)
        Agents whose route changed this round (re-ordered or traded).
    cost : float
        Total distance of ``routes``.
    cost_change : float
        ``cost`` minus the total distance before the round (never positive).
    status : {"trading", "local_optimum", "message_cap", "round_cap"}
        ``"local_optimum"`` after a quiet round (Phase 3 is over;
        ``"message_cap"`` when the message budget held a message back in
        it), ``"round_cap"`` once ``improve_rounds`` rounds have run without
        one, else ``"trading"``.
    phase : str
        ``"improve"`` (a class constant, as :attr:`StepResult.phase`).
    """

    phase: ClassVar[str] = "improve"

    round: int
    improve_round: int
    trades: tuple[TradeRecord, ...]
    messages: int
    delivered: int
    routes: tuple[tuple[int, ...], ...]
    changed: NDArray[np.bool_]
    cost: float
    cost_change: float
    status: str

    @property
    def done(self) -> bool:
        """Phase 3 has stopped: a local optimum or the round cap."""
        return self.status != "trading"


@dataclass(frozen=True)
class CbbaResult:
    """A finished run: valid routes and its accounting."""

    routes: tuple[tuple[int, ...], ...]
    status: Status
    iterations: int
    messages: int
    info: dict[str, Any] = field(default_factory=dict)
