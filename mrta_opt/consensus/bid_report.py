"""The bid report: an optional extension of the consensus message.

Standard CBBA passes on only the winning bid of each task (``y``, ``z``)
and the timestamps, so an agent learns who wins a task but not how much
the team would lose without the winner. With the bid report each message
also carries the sender's own bid on every task: its claim on the tasks of
its bundle, its latest bid from Phase 1 on the others while it has room,
and 0 where it can take no more tasks. Each receiver keeps, per task, the
highest reported bid of a neighbour that is neither itself nor the winner
it believes in: the *runner-up* (:attr:`AgentState.runner_up`, read by a
bidder through :attr:`~mrta_opt.bidders.LocalView.runner_up`). On a
complete graph that is the best bid of every other agent; on a sparser
graph, of the neighbours heard this round (the report is not relayed).

The report changes no rule of the consensus table: winners, timestamps
and releases are those of standard CBBA. A bidder asks for it with the
attribute ``message = "bid_report"``; the engine then adds one 8-byte float
per task to every consensus message (:func:`message_bytes`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mrta_opt.consensus.state import AgentState
from mrta_opt.problem import Problem

__all__ = ["MESSAGES", "bid_report", "hear_runner_up", "message_bytes"]

#: the consensus messages a bidder may ask for
MESSAGES: tuple[str, ...] = ("standard", "bid_report")


def message_bytes(n_agents: int, n_tasks: int, message: str = "standard") -> int:
    """Size of one consensus message: 8-byte floats for ``y``, the timestamps and
    the bid report, 4-byte agent indices for ``z``."""
    size = 8 * n_tasks + 4 * n_tasks + 8 * n_agents
    return size + 8 * n_tasks if message == "bid_report" else size


def bid_report(problem: Problem, state: AgentState) -> NDArray[np.float64]:
    """Every agent's report at the end of Phase 1, ``(n_agents, n_tasks)``.

    Its own bid ``y`` on its bundle tasks; elsewhere its latest Phase-1 bid
    (``state.last_bids``) while it has room, else 0. Bids that are not
    finite and positive are reported as 0 (no bid).
    """
    room = (state.length < problem.route_limits)[:, None]
    report = np.where(state.in_bundle, state.y, np.where(room, state.last_bids, 0.0))
    return np.where(np.isfinite(report) & (report > 0.0), report, 0.0)


def hear_runner_up(
    state: AgentState, report: NDArray[np.float64], delivered: NDArray[np.bool_]
) -> None:
    """Set ``state.runner_up`` from the reports delivered this round (in place).

    ``runner_up[i, j]`` is the highest ``report[k, j]`` over the neighbours
    ``k`` whose message ``i`` received (``delivered[i, k]``), leaving out
    ``i`` itself and the winner ``z[i, j]`` it believes in at the end of the
    round (after the exchange and the release of outbid tasks).
    """
    n_a = report.shape[0]
    heard = delivered & ~np.eye(n_a, dtype=bool)  # (receiver, sender)
    vals = np.where(heard[:, :, None], report[None, :, :], 0.0)  # (i, k, j)
    winner = state.z  # (i, j), -1: none
    has = winner >= 0
    i_idx, j_idx = np.nonzero(has)
    vals[i_idx, winner[i_idx, j_idx], j_idx] = 0.0
    state.runner_up = vals.max(axis=1)
