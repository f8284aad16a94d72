"""Bidders: what a CBBA agent bids on each task, from its local view only.

Select one by name with :func:`make_bidder` (``solve(..., bidder="warped")``)
or pass any object that satisfies :class:`Bidder`.

========================  =========  ===================================================
name                      DMG        what it recomputes after each insertion
========================  =========  ===================================================
``"warped"`` (default)    warped     ``min(C - delta, last bid)`` from the kept insertion costs
``"marginal"``            no         ``C - delta`` from the kept insertion costs
``"time_discounted"``     no [1]_    best-position discounted-reward gain over the new path
``"path_time"``           yes        ``R - (path length + distance from the path's end)``
========================  =========  ===================================================

.. [1] The original CBBA's score; not strictly DMG with insertion paths.
"""

from __future__ import annotations

from typing import Any

from mrta_opt.bidders.base import (
    AgentArrays,
    BaseBidder,
    Bidder,
    Bids,
    LocalView,
    as_bids,
    bid_scale,
    bid_views,
    mission_scale,
)
from mrta_opt.bidders.classic import PathTimeBidder, TimeDiscountedBidder
from mrta_opt.bidders.marginal import MarginalBidder, WarpedBidder
from mrta_opt.errors import InvalidOptionError

__all__ = [
    "BIDDERS",
    "DEFAULT_BIDDER",
    "AgentArrays",
    "BaseBidder",
    "Bidder",
    "Bids",
    "LocalView",
    "MarginalBidder",
    "PathTimeBidder",
    "TimeDiscountedBidder",
    "WarpedBidder",
    "as_bids",
    "available_bidders",
    "bid_scale",
    "bid_views",
    "make_bidder",
    "mission_scale",
]

BIDDERS: dict[str, type[BaseBidder]] = {
    "warped": WarpedBidder,
    "marginal": MarginalBidder,
    "time_discounted": TimeDiscountedBidder,
    "path_time": PathTimeBidder,
}
DEFAULT_BIDDER = "warped"


def available_bidders() -> tuple[str, ...]:
    """Names accepted by :func:`make_bidder`."""
    return tuple(BIDDERS)


def make_bidder(spec: str | Bidder | None = None, **options: Any) -> Bidder:
    """A bidder from a name (with constructor options) or a bidder object.

    Raises
    ------
    InvalidOptionError
        For an unknown name (listing the available ones), options the
        bidder does not take, or options given with a bidder object.
    """
    if spec is None:
        spec = DEFAULT_BIDDER
    if not isinstance(spec, str):
        if not isinstance(spec, Bidder):
            raise InvalidOptionError(
                f"bidder must be a name ({', '.join(BIDDERS)}) or an object with "
                f"name, recompute, reset() and bid(); got {type(spec).__name__}"
            )
        if options:
            raise InvalidOptionError("bidder_options only apply to a bidder given by name")
        return spec
    if spec not in BIDDERS:
        raise InvalidOptionError(
            f"unknown bidder {spec!r}; available bidders: {', '.join(BIDDERS)}"
        )
    try:
        return BIDDERS[spec](**options)
    except (TypeError, ValueError) as exc:
        raise InvalidOptionError(f"bad options for bidder {spec!r}: {exc}") from None
