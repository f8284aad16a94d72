"""The bidder interface: what an agent returns for what it sees.

What it sees is a :class:`~mrta_opt.bidders.view.LocalView`.

A bidder is shared by every agent of a run but only ever sees agent-local
information: one :class:`LocalView` covers a batch of agents (any subset
of one world), each row holding that agent's own ``y``, ``z``, timestamps,
bundle, path, start position and the public task positions. A bidder
evaluates all rows in one call, which is what a torch module wants: stack
the view's arrays into an ``(agents, tasks, features)`` tensor and return
``(agents, tasks)`` bids. :func:`bid_views` evaluates views of several
worlds in one call when the bidder defines ``bid_many``.

Bids must be positive to count: a task's winning bid is 0 when nobody has
it, and a bid only takes a task when it beats the winning bid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mrta_opt.bidders.view import LocalView
from mrta_opt.errors import InvalidBidError

__all__ = [
    "BaseBidder",
    "Bidder",
    "Bids",
    "as_bids",
    "bid_scale",
    "bid_views",
    "check_bids",
    "length_margin",
    "run_bidder",
]


def length_margin(scale: float) -> float:
    """The positive margin the distance bidders add to their constant: ``min(1, scale)``.

    It keeps bids positive when every point coincides (``scale = 0``: 1). On
    worlds whose scale is at least 1 it is the historical ``+1``; below, it
    shrinks with the world (``scale``), so a small world's bids are not
    swamped by an absolute constant and the auction does not depend on the
    units.
    """
    return 1.0 if not scale > 0 else min(1.0, float(scale))


def bid_scale(bidder: object, scale: float) -> float:
    """The size of ``bidder``'s bids on a world of mission scale ``scale``.

    The engine's tie tolerance is ``tie_eps * bid_scale(bidder, scale)``. A
    bidder states it with an optional method ``bid_scale(scale)``: the distance
    bidders bid lengths and return ``scale`` (1 when it is 0), which makes
    the tolerance relative to the mission scale. Without the method the
    tolerance is absolute (``1``), right for bids that are not lengths.
    """
    own = getattr(bidder, "bid_scale", None)
    if own is None:
        return 1.0
    value = float(own(scale))
    if not (math.isfinite(value) and value > 0):
        raise InvalidBidError(
            f"{_who(bidder)}: bid_scale({scale!r}) returned {value!r}, expected a positive number"
        )
    return value


@dataclass(frozen=True)
class Bids:
    """A bidder's answer for the agents of a view.

    Attributes
    ----------
    values : ndarray, shape (n_view_agents, n_tasks)
        The bid placed on each task: compared with the winning bid and,
        when the task is taken, stored as the agent's winning bid.
    priority : ndarray or None
        Which outbidding task to take first (highest first); defaults to
        ``values``. Bid warping uses it to pick by the unwarped score.
    """

    values: NDArray[np.float64]
    priority: NDArray[np.float64] | None = None


def as_bids(
    out: Bids | ArrayLike,
    shape: tuple[int, int],
    *,
    bidder: object = None,
    in_bundle: NDArray[np.bool_] | None = None,
    check: bool = True,
) -> Bids:
    """Normalise a bidder's return value (``Bids``, ndarray, tensor) to checked ``Bids``.

    Parameters
    ----------
    out : Bids or array_like
        What the bidder returned.
    shape : tuple of int
        The expected ``(agents, tasks)`` shape.
    bidder : object, optional
        The bidder, named in the error message.
    in_bundle : ndarray of bool, optional
        The rows' bundle membership: ``-inf`` is allowed only on tasks
        already in the agent's own bundle (a bid there is never used).
        Without it, ``-inf`` is allowed anywhere.
    check : bool, optional
        Check the values for NaN and ``-inf`` (default). The consensus
        engine passes ``False`` and checks, in Phase 1, the rows whose
        top-priority task fails to outbid (a NaN is always the top of
        ``argmax``), which costs nothing on the common path.

    Returns
    -------
    Bids
        ``values`` (and ``priority``) as float64 arrays of ``shape``.

    Raises
    ------
    InvalidBidError
        For a wrong shape, non-numeric or complex bids, NaN, or ``-inf`` on a
        task outside the bundle. ``+inf`` is a legal claim.
    """
    if not isinstance(out, Bids):
        out = Bids(_as_array(out, "bids", bidder))
    values = _as_array(out.values, "bids", bidder)
    priority = None if out.priority is None else _as_array(out.priority, "priority", bidder)
    for name, arr in (("bids", values), ("priority", priority)):
        if arr is not None and arr.shape != shape:
            raise InvalidBidError(
                f"{_who(bidder)} returned {name} of shape {arr.shape}, expected {shape}"
            )
    if check:
        # One reduction per array: NaN propagates through min, -inf is its minimum.
        lo = values.min(initial=np.inf) if in_bundle is None else _min_outside(values, in_bundle)
        if not lo > -np.inf:
            check_bids(values, in_bundle, bidder)
        if priority is not None and np.isnan(priority.min(initial=np.inf)):
            check_bids(priority, None, bidder, name="priority")
    return Bids(values, priority)


def _min_outside(values: NDArray[np.float64], in_bundle: NDArray[np.bool_]) -> float:
    if values.size == 0:
        return np.inf
    return float(np.where(in_bundle, np.inf, values).min())


def _who(bidder: object) -> str:
    if bidder is None:
        return "bidder"
    if isinstance(bidder, str):
        return bidder
    name = getattr(bidder, "name", None)
    return f"bidder {name!r} ({type(bidder).__name__})"


def check_bids(
    arr: NDArray[np.float64],
    in_bundle: NDArray[np.bool_] | None,
    bidder: object = None,
    *,
    name: str = "bids",
) -> None:
    """Raise :class:`InvalidBidError` if ``arr`` holds NaN, or ``-inf`` outside the bundle.

    Parameters
    ----------
    arr : ndarray, shape (m, n_tasks)
        Bids (or priorities, ``name="priority"``, where only NaN is wrong).
    in_bundle : ndarray of bool or None
        Bundle membership of the rows; entries there are never used and not
        checked. ``None``: every entry is checked, ``-inf`` allowed.
    bidder : object, optional
        Named in the message.
    name : str
        What ``arr`` is, for the message.
    """
    nan = np.isnan(arr)
    neg = np.isneginf(arr) if name == "bids" and in_bundle is not None else np.zeros_like(nan)
    if in_bundle is not None:
        nan, neg = nan & ~in_bundle, neg & ~in_bundle
    if not (nan.any() or neg.any()):
        return
    bad, what = (nan, "NaN") if nan.any() else (neg, "-inf")
    where = np.argwhere(bad)[:5].tolist()
    raise InvalidBidError(
        f"{_who(bidder)} returned {what} {name} at (row, task) {where}; bids must be "
        "real numbers or +inf (-inf only on tasks already in the bundle): the bidder is broken"
    )


def _as_array(x: Any, name: str = "bids", bidder: object = None) -> NDArray[np.float64]:
    if hasattr(x, "detach"):  # torch tensors
        x = x.detach().cpu().numpy()
    try:
        arr = x if isinstance(x, np.ndarray) else np.asarray(x)
    except ValueError:  # ragged rows
        raise InvalidBidError(
            f"{_who(bidder)} returned {name} that are not a rectangular array "
            f"({type(x).__name__}); bids must be real numbers, one row per agent"
        ) from None
    if arr.dtype.kind not in "fiu":
        raise InvalidBidError(
            f"{_who(bidder)} returned {name} of dtype {arr.dtype} ({type(x).__name__}); "
            "bids must be real numbers"
        )
    return arr if arr.dtype == np.float64 else arr.astype(np.float64)


@runtime_checkable
class Bidder(Protocol):
    """What the consensus engine asks for bids.

    Attributes
    ----------
    name : str
        Short name (for reports).
    recompute : bool
        ``True``: during bundle building the engine asks again after every
        insertion (for the agents that inserted); ``False``: bids are
        computed once per round and reused while the bundle fills, as in
        the reference paper's Algorithm 1.

    Notes
    -----
    A bidder may also define ``bid_scale(scale) -> float``, the size of its
    bids on a world of mission scale ``scale``; the engine's tie tolerance is
    ``tie_eps`` times it (see :func:`bid_scale`). Without it the tolerance
    is absolute.

    A bidder may define ``message = "bid_report"`` to have the engine send
    the bid report with every consensus message, which fills
    :attr:`LocalView.runner_up` (see :mod:`mrta_opt.consensus.bid_report`);
    without it messages are standard CBBA's. A bidder whose need depends on
    the world defines ``message_for(problem) -> str`` as well, which the
    engine asks on every ``reset``; it may only use what every agent knows
    (the world's size and capacity), so that all agents send the same
    message.

    A bidder object is shareable across threads and runs. One that keeps
    memory during a run (a recurrent state, a ratchet) defines
    ``for_run(n_agents, n_tasks) -> Bidder``, which returns a light copy
    holding that run's memory (sharing whatever is only read, such as a
    network's weights); the engine calls it on every ``reset`` and bids with
    the copy (see :func:`run_bidder`). Without it the engine calls
    ``reset`` on the object itself, which is then not shareable.
    """

    name: str
    recompute: bool

    def reset(self, n_agents: int, n_tasks: int) -> None:
        """Called when the engine starts on a new world (clear any memory)."""

    def bid(self, view: LocalView) -> Bids | ArrayLike:
        """Bids of the view's agents on every task, ``(view.n_agents, n_tasks)``."""


class BaseBidder:
    """Convenience base class: a stateless bidder that recomputes after insertions."""

    name = "bidder"
    recompute = True

    def reset(self, n_agents: int, n_tasks: int) -> None:
        """Nothing to clear by default."""

    def for_run(self, n_agents: int, n_tasks: int) -> BaseBidder:
        """The bidder of one run: ``self`` after :meth:`reset` (a stateless bidder is
        shared by every run). A subclass with per-run memory returns a copy."""
        self.reset(n_agents, n_tasks)
        return self

    def bid(self, view: LocalView) -> Bids | ArrayLike:  # pragma: no cover - abstract
        """Return the bids of ``view``'s agents."""
        raise NotImplementedError

    def __repr__(self) -> str:
        params = ", ".join(f"{k}={v!r}" for k, v in vars(self).items() if not k.startswith("_"))
        return f"{type(self).__name__}({params})"


def run_bidder(bidder: Bidder, n_agents: int, n_tasks: int) -> Bidder:
    """The object that bids in one run of ``bidder`` on a world of this size.

    ``bidder.for_run(n_agents, n_tasks)`` when the bidder defines it (a copy
    holding the run's memory, so the bidder itself can serve other runs and
    threads at the same time), else ``bidder`` itself after
    ``bidder.reset(n_agents, n_tasks)``.

    Raises
    ------
    InvalidBidError
        If ``for_run`` returns something that is not a :class:`Bidder`.
    """
    for_run = getattr(bidder, "for_run", None)
    if not callable(for_run):
        bidder.reset(n_agents, n_tasks)
        return bidder
    out = for_run(n_agents, n_tasks)
    if not isinstance(out, Bidder):
        raise InvalidBidError(
            f"{_who(bidder)}: for_run() returned {type(out).__name__}, expected a bidder"
        )
    return out


def bid_views(bidder: Bidder, views: Sequence[LocalView]) -> list[Bids]:
    """Bids for views of several worlds: one ``bidder.bid_many(views)`` call if the
    bidder defines it (e.g. a torch module batching worlds), else one call per view."""
    many = getattr(bidder, "bid_many", None)
    outs = many(views) if callable(many) else [bidder.bid(v) for v in views]
    return [
        as_bids(o, (v.n_agents, v.n_tasks), bidder=bidder, in_bundle=v.in_bundle)
        for o, v in zip(outs, views)
    ]
