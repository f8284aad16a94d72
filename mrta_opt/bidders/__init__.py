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
    run_bidder,
)
from mrta_opt.bidders.classic import PathTimeBidder, TimeDiscountedBidder
from mrta_opt.bidders.marginal import MarginalBidder, WarpedBidder
from mrta_opt.bidders.shipped import shipped_models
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
    "run_bidder",
    "shipped_models",
]

BIDDERS: dict[str, type[BaseBidder]] = {
    "warped": WarpedBidder,
    "marginal": MarginalBidder,
    "time_discounted": TimeDiscountedBidder,
    "path_time": PathTimeBidder,
}
DEFAULT_BIDDER = "warped"


def available_bidders() -> tuple[str, ...]:
    """Names accepted by :func:`make_bidder`: the classic bidders, then the shipped models."""
    return (*BIDDERS, *(n for n in shipped_models() if n not in BIDDERS))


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
        if spec in shipped_models() or spec.endswith(".pt"):
            return _neural(spec, options)
        raise InvalidOptionError(
            f"unknown bidder {spec!r}; available bidders: {', '.join(available_bidders())}, "
            "or a path to a trained model (.pt)"
        )
    try:
        return BIDDERS[spec](**options)
    except (TypeError, ValueError) as exc:
        raise InvalidOptionError(f"bad options for bidder {spec!r}: {exc}") from None


def _neural(spec: str, options: dict[str, Any]) -> Bidder:
    """A trained bidder by shipped name or path (imports torch only here)."""
    unknown = sorted(set(options) - {"warp", "residual"})
    if unknown:
        raise InvalidOptionError(
            f"bad options for bidder {spec!r}: {', '.join(unknown)}; a trained bidder takes "
            "warp and residual (True or False)"
        )
    for key, value in options.items():
        if not isinstance(value, bool):
            raise InvalidOptionError(f"bidder option {key} must be True or False, got {value!r}")
    from mrta_opt.bidders.neural.store import load_bidder

    return load_bidder(spec, **options)
