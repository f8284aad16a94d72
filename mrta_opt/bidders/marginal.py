"""Marginal-distance bidders: ``C - Delta D`` and its bid-warped form.

Both recompute after every insertion: the engine keeps each agent's
cheapest insertion costs up to date incrementally (only the split edge of
the path changes), and these bidders read them from the view, so a
re-bid costs ``O(n_tasks)`` per agent.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from mrta_opt.bidders.base import BaseBidder, Bids, length_margin
from mrta_opt.bidders.view import LocalView
from mrta_opt.registry import check_number

__all__ = ["MarginalBidder", "WarpedBidder"]


class MarginalBidder(BaseBidder):
    """``c_ij = C - Delta D_ij``: a constant minus the cheapest insertion cost.

    Not diminishing-marginal-gain: adding a task next to ``j`` makes ``j``
    cheaper to insert, so its bid can rise as the bundle grows, and CBBA
    with this bidder can oscillate between allocations forever. The engine's
    ``max_iterations`` cap catches that and reports ``not_converged``.

    Parameters
    ----------
    reward : float, optional
        ``C``, a finite number > 0. Default ``2 * scale + min(1, scale)``
        (``scale`` the mission diagonal; 1 when it is 0), which keeps every
        bid positive since no insertion adds more than ``2 * scale``: ``2 *
        scale + 1`` on worlds of scale at least 1, ``3 * scale`` on smaller
        ones, so the bids scale with the world (see
        :func:`~mrta_opt.bidders.base.length_margin`). ``C <= 0`` is refused:
        insertion costs are never negative, so every bid would be at most 0,
        no agent would ever win a task, and the allocation would be the
        engine's greedy completion instead of this bidder's.
    """

    name = "marginal"
    recompute = True

    def __init__(self, reward: float | None = None) -> None:
        self.reward = check_number(
            self.name, "reward", reward, low=0.0, low_open=True, allow_none=True
        )

    def constant(self, scale: float) -> float:
        """``C`` on a world of mission scale ``scale``: ``reward``, or its default."""
        if self.reward is None:
            return 2.0 * scale + length_margin(scale)
        return float(self.reward)

    def _score(self, view: LocalView) -> NDArray[np.float64]:
        return self.constant(view.scale) - view.delta

    def bid_scale(self, scale: float) -> float:
        """Bids are lengths: ties are relative to the mission scale (1 if it is 0)."""
        return scale if scale > 0 else 1.0

    def bid(self, view: LocalView) -> Bids:
        """``C - delta`` for every task (``-inf`` for tasks on the path)."""
        return Bids(self._score(view))


class WarpedBidder(MarginalBidder):
    """Marginal bid with bid warping: a new bid never exceeds the agent's last bid.

    ``c_ij = min(C - Delta D_ij, y_i[last task of b_i])``; the task to take
    is chosen by the unwarped score ``C - Delta D_ij`` among those whose
    warped bid outbids the current winner. Bids along a bundle are then
    non-increasing, which is what CBBA's convergence argument needs, while
    the path is still built by cheapest insertion.

    Parameters
    ----------
    reward : float, optional
        ``C``, as for :class:`MarginalBidder`.
    """

    name = "warped"
    recompute = True

    def bid(self, view: LocalView) -> Bids:
        """Warped values, unwarped priority."""
        score = self._score(view)
        return Bids(np.minimum(score, view.last_bid[:, None]), priority=score)
