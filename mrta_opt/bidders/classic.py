"""Classic CBBA scores for comparison: time-discounted reward and path time.

Both recompute after every insertion from the agent's own path.
``path_time`` is diminishing-marginal-gain (DMG) for any insertion rule, so
CBBA with it reproduces sequential greedy exactly. ``time_discounted`` is the
original CBBA score (best-position marginal gain of a discounted reward);
with insertion paths it is *not* strictly DMG (a task placed next to ``j``
can shrink ``j``'s detour penalty), so it is bid-warped by default.
"""

from __future__ import annotations

import numpy as np

from mrta_opt.bidders.base import BaseBidder, Bids, length_margin
from mrta_opt.bidders.view import LocalView
from mrta_opt.registry import check_bool, check_number

__all__ = ["PathTimeBidder", "TimeDiscountedBidder"]


class PathTimeBidder(BaseBidder):
    """Reward minus path time (RPT-like): ``c_ij = R - (D(p_i) + d(end(p_i), j))``.

    The bid falls with the time the agent would reach ``j`` after finishing
    its current path. Adding tasks only lengthens the path and, by the
    triangle inequality, never brings the end closer in travel time, so the
    bid never rises: DMG.

    Parameters
    ----------
    reward : float, optional
        ``R``, a finite number > 0. Default ``(capacity + 1) * scale +
        min(1, scale)`` (1 when the scale is 0), above any arrival time and
        proportional to the world below scale 1 (see
        :func:`~mrta_opt.bidders.base.length_margin`). ``R <= 0`` is refused:
        arrival times are never negative, so every bid would be at most 0,
        no agent would ever win a task, and the allocation would be the
        engine's greedy completion instead of this bidder's.
    """

    name = "path_time"
    recompute = True

    def __init__(self, reward: float | None = None) -> None:
        self.reward = check_number(
            self.name, "reward", reward, low=0.0, low_open=True, allow_none=True
        )

    def bid(self, view: LocalView) -> Bids:
        """``R`` minus the arrival time at each task appended to the path."""
        if self.reward is None:
            r = (view.capacity + 1) * view.scale + length_margin(view.scale)
        else:
            r = float(self.reward)
        return Bids(r - (view.route_length[:, None] + view.dist_from_end))

    def bid_scale(self, scale: float) -> float:
        """Bids are lengths: ties are relative to the mission scale (1 if it is 0)."""
        return scale if scale > 0 else 1.0


class TimeDiscountedBidder(BaseBidder):
    """Original CBBA time-discounted reward: best marginal gain over insertion positions.

    The path score is ``sum_j R * 2**(-tau_j / h)`` (``tau_j`` the distance
    travelled on reaching task ``j``, ``h`` the half-life); the bid for ``j``
    is the largest gain of inserting ``j`` at any position: its own discounted
    reward minus the discount its detour puts on every later task.

    With insertion paths this score is not strictly DMG and plain CBBA can
    cycle on it (about a quarter of 10-agent paper worlds, measured), so by
    default the bid is warped like :class:`~mrta_opt.bidders.WarpedBidder`:
    capped at the agent's last bid, the task chosen by the unwarped gain.

    Parameters
    ----------
    half_life : float
        ``h`` in units of the mission scale (diagonal of the area).
    reward : float
        ``R``, the undiscounted value of a task: a finite number > 0. With
        ``R <= 0`` every gain on an empty path is at most 0, so no agent would
        ever win a task and the allocation would be the engine's greedy
        completion instead of this bidder's; it is refused.
    warp : bool
        Cap bids at the last bid in the bundle (default ``True``).
    """

    name = "time_discounted"
    recompute = True

    def __init__(self, half_life: float = 1.0, reward: float = 100.0, warp: bool = True) -> None:
        self.half_life = check_number(self.name, "half_life", half_life, low=0.0, low_open=True)
        self.reward = check_number(self.name, "reward", reward, low=0.0, low_open=True)
        self.warp = check_bool(self.name, "warp", warp)

    def bid(self, view: LocalView) -> Bids:
        """Best-position marginal gain for every task."""
        h = self.half_life * (view.scale if view.scale > 0 else 1.0)
        table = view.insertion_table()  # (m, W+1, n_t) detours
        m, w1, _ = table.shape
        width = w1 - 1
        tau = view.arrival_times()  # (m, W)
        tau_prev = np.zeros((m, w1))
        tau_prev[:, 1:] = np.nan_to_num(tau, nan=0.0)
        pth = view.path[:, :width]
        safe = np.where(pth >= 0, pth, 0)
        d_prev = np.empty(table.shape)
        d_prev[:, 0] = view.dist_to_tasks
        d_prev[:, 1:] = view.task_dist[safe]
        value = np.where(pth >= 0, self.reward * np.exp2(-np.nan_to_num(tau, nan=0.0) / h), 0.0)
        suffix = np.zeros((m, w1))
        suffix[:, :width] = np.cumsum(value[:, ::-1], axis=1)[:, ::-1]
        with np.errstate(invalid="ignore", over="ignore"):
            own = self.reward * np.exp2(-(tau_prev[:, :, None] + d_prev) / h)
            penalty = (1.0 - np.exp2(-table / h)) * suffix[:, :, None]
            gain = np.where(np.isfinite(table), own - penalty, -np.inf)
        out = gain.max(axis=1)
        out[view.in_bundle] = -np.inf
        if self.warp:
            return Bids(np.minimum(out, view.last_bid[:, None]), priority=out)
        return Bids(out)
