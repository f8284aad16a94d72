"""The bidder interface: what an agent sees (``LocalView``) and what it returns.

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
from functools import cached_property
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mrta_opt.errors import InvalidBidError
from mrta_opt.problem import Problem
from mrta_opt.routing import insertion_cost_table, insertion_costs

__all__ = [
    "AgentArrays",
    "BaseBidder",
    "Bidder",
    "Bids",
    "LocalView",
    "as_bids",
    "bid_scale",
    "bid_views",
    "check_bids",
    "length_margin",
    "mission_scale",
    "run_bidder",
]


def mission_scale(problem: Problem) -> float:
    """A length every agent may know: the diagonal of the mission area.

    The bounding box of all starts and tasks. Bidders use it to turn costs
    into positive bids with a constant that is the same for every agent.
    """
    pts = np.vstack([problem.agents, problem.tasks])
    return float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))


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
    arr = x if isinstance(x, np.ndarray) else np.asarray(x)
    if arr.dtype.kind not in "fiu":
        raise InvalidBidError(
            f"{_who(bidder)} returned {name} of dtype {arr.dtype} ({type(x).__name__}); "
            "bids must be real numbers"
        )
    return arr if arr.dtype == np.float64 else arr.astype(np.float64)


class AgentArrays(Protocol):
    """The per-agent arrays a :class:`LocalView` reads, one row per agent.

    The consensus engine's :class:`~mrta_opt.consensus.state.AgentState`
    provides them; bidders depend on this shape only, so they sit below the
    engine in the package layers.
    """

    y: NDArray[np.float64]
    z: NDArray[np.intp]
    s: NDArray[np.float64]
    bundle: NDArray[np.intp]
    path: NDArray[np.intp]
    length: NDArray[np.intp]
    in_bundle: NDArray[np.bool_]
    delta: NDArray[np.float64]
    route_len: NDArray[np.float64]


class LocalView:
    """Agent-local information for a batch of agents of one world.

    Every array has one row per agent in ``agents`` and is computed on first
    access (a bidder pays only for what it reads). Nothing about other agents
    is exposed except what consensus put into the agent's own ``y``, ``z``
    and timestamps, and (in :attr:`team_dist_to_tasks`) the team's start
    positions.

    Attributes
    ----------
    agents : ndarray of int, shape (m,)
        Which agents the rows are.
    round : int
        Consensus round (1 for the first).
    step : int
        Bundle-building step within the round: 0 for the first bids of the
        round, ``k`` after the agent's ``k``-th insertion of the round.
    scale : float
        The common length scale (:func:`mission_scale`).
    capacity : int
        ``L_t``, the most tasks a bundle may hold.

    Notes
    -----
    ``rows`` selects the state rows when they are not the agent indices (a
    one-agent state); ``live=True`` lets the engine hand out read-only views
    of its arrays instead of copies (valid until the state next changes); the
    engine's rows are then sorted and unique, so all of them means every agent.
    """

    def __init__(
        self,
        problem: Problem,
        state: AgentArrays,
        agents: NDArray[np.intp],
        *,
        rows: NDArray[np.intp] | None = None,
        round: int = 0,
        step: int = 0,
        scale: float | None = None,
        live: bool = False,
    ) -> None:
        self._problem = problem
        self._state = state
        self.agents = np.asarray(agents, dtype=np.intp)
        ids = self.agents if rows is None else np.asarray(rows, dtype=np.intp)
        self._ids = ids
        self._rows: slice | NDArray[np.intp] = ids
        if live and ids.size == state.length.size:
            self._rows = slice(None)  # every agent (sorted, unique): read-only views, no copies
        self.round = round
        self.step = step
        self.scale = mission_scale(problem) if scale is None else scale
        self.capacity = problem.max_route_length

    def _row(self, name: str) -> NDArray[Any]:
        out = getattr(self._state, name)[self._rows]
        if isinstance(self._rows, slice):
            out = out.view()
            out.flags.writeable = False
        return out

    @property
    def n_agents(self) -> int:
        """Rows in this view."""
        return int(self.agents.size)

    @property
    def n_tasks(self) -> int:
        """Number of tasks."""
        return self._problem.n_tasks

    # -- public world data -------------------------------------------------
    @property
    def tasks(self) -> NDArray[np.float64]:
        """Task positions, shape ``(n_tasks, 2)``."""
        return self._problem.tasks

    @property
    def task_dist(self) -> NDArray[np.float64]:
        """Task-to-task distances, shape ``(n_tasks, n_tasks)``."""
        return self._problem.task_task_dist

    @cached_property
    def position(self) -> NDArray[np.float64]:
        """Each agent's own start position, shape ``(m, 2)``."""
        return self._problem.agents[self.agents]

    @cached_property
    def dist_to_tasks(self) -> NDArray[np.float64]:
        """Distance from each agent's start to every task, ``(m, n_tasks)``."""
        return self._problem.agent_task_dist[self.agents]

    @property
    def team_dist_to_tasks(self) -> NDArray[np.float64]:
        """Distance from *every* agent's start to every task, ``(N_u, n_tasks)``.

        Public team knowledge (the start positions), more than the reference
        paper's agents know: read only by observation ``phi-v2``.
        """
        return self._problem.agent_task_dist

    # -- the agent's own CBBA state ---------------------------------------
    @cached_property
    def y(self) -> NDArray[np.float64]:
        """Winning bids as each agent believes them, ``(m, n_tasks)``."""
        return self._row("y")

    @cached_property
    def z(self) -> NDArray[np.intp]:
        """Believed winners (``-1``: none), ``(m, n_tasks)``."""
        return self._row("z")

    @cached_property
    def timestamps(self) -> NDArray[np.float64]:
        """Each agent's timestamps ``s_i``, ``(m, n_agents)``."""
        return self._row("s")

    @cached_property
    def length(self) -> NDArray[np.intp]:
        """Tasks in each bundle, ``(m,)``."""
        return self._row("length")

    @cached_property
    def bundle(self) -> NDArray[np.intp]:
        """Bundles in the order added, padded with ``-1``, ``(m, capacity)``."""
        return self._row("bundle")

    @cached_property
    def path(self) -> NDArray[np.intp]:
        """Paths in execution order, padded with ``-1``, ``(m, capacity)``."""
        return self._row("path")

    @cached_property
    def in_bundle(self) -> NDArray[np.bool_]:
        """Bundle membership, ``(m, n_tasks)``."""
        return self._row("in_bundle")

    @cached_property
    def delta(self) -> NDArray[np.float64]:
        """Cheapest insertion cost of each task into each path (``inf`` on the path)."""
        return self._row("delta")

    @cached_property
    def insert_position(self) -> NDArray[np.intp]:
        """Path position of the cheapest insertion, ``(m, n_tasks)``."""
        width = int(self.length.max(initial=0))
        return insertion_costs(self._problem, self.path[:, :width], self.agents)[1]

    @cached_property
    def route_length(self) -> NDArray[np.float64]:
        """Length of each agent's current path, ``(m,)``."""
        return self._row("route_len")

    @cached_property
    def last_bid(self) -> NDArray[np.float64]:
        """Own bid on the last task of each bundle (``inf`` for an empty bundle)."""
        st, rows = self._state, self._ids
        if st.bundle.shape[1] == 0 or self.n_tasks == 0:
            return np.full(self.n_agents, np.inf)
        n = st.length[rows]
        last = st.bundle[rows, n - 1]  # an empty bundle reads padding: set to inf below
        out = st.y[rows, last]
        out[n == 0] = np.inf
        return out

    @cached_property
    def dist_from_end(self) -> NDArray[np.float64]:
        """Distance from the end of each path (its start if empty) to every task."""
        n = self.length
        if self.path.shape[1] == 0:
            return self.dist_to_tasks.copy()
        last = self.path[np.arange(self.n_agents), np.maximum(n - 1, 0)]
        out = self.task_dist[np.maximum(last, 0)]
        empty = n == 0
        if empty.any():
            out[empty] = self.dist_to_tasks[empty]
        return out

    def insertion_table(self) -> NDArray[np.float64]:
        """Added length of every task at every path position, ``(m, width + 1, n_tasks)``.

        ``width`` is the longest path in the view; see
        :func:`mrta_opt.routing.insertion_cost_table`.
        """
        width = int(self.length.max(initial=0))
        return insertion_cost_table(self._problem, self.path[:, :width], self.agents)

    def arrival_times(self) -> NDArray[np.float64]:
        """Distance travelled on reaching each path position, ``(m, width)``; nan past the end."""
        width = int(self.length.max(initial=0))
        pth = self.path[:, :width]
        safe = np.where(pth >= 0, pth, 0)
        legs = np.empty(pth.shape)
        if width:
            legs[:, 0] = self.dist_to_tasks[np.arange(self.n_agents), safe[:, 0]]
            legs[:, 1:] = self.task_dist[safe[:, :-1], safe[:, 1:]]
        out = np.cumsum(legs, axis=1)
        out[pth < 0] = np.nan
        return out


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
