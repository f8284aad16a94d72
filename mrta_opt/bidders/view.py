"""What an agent sees: :class:`LocalView`, its own state and the public task positions.

One view covers a batch of agents (any subset of one world), each row
holding that agent's own ``y``, ``z``, timestamps, bundle, path, start
position and the public task positions; derived arrays (insertion costs,
route lengths, arrival times) are computed once, when first read.
"""

from __future__ import annotations

from functools import cached_property
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from mrta_opt.problem import Problem
from mrta_opt.routing import insertion_cost_table, insertion_costs

__all__ = ["AgentArrays", "LocalView"]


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
    runner_up: NDArray[np.float64]


class LocalView:
    """Agent-local information for a batch of agents of one world.

    Every array has one row per agent in ``agents`` and is computed on first
    access (a bidder pays only for what it reads). Nothing about other agents
    is exposed except what consensus put into the agent's own ``y``, ``z``
    and timestamps (and, with the bid report, :attr:`runner_up`), and (in
    :attr:`team_dist_to_tasks`) the team's start positions.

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
        The common length scale (:attr:`Problem.diagonal`).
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
        self.scale = problem.diagonal if scale is None else scale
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
    def runner_up(self) -> NDArray[np.float64]:
        """The highest bid each agent heard on each task from a neighbour that is
        neither itself nor the believed winner, ``(m, n_tasks)`` (0: none).

        Filled only when the bidder asks for the bid report (``message =
        "bid_report"``, :mod:`mrta_opt.consensus.bid_report`); 0 otherwise.
        """
        return self._row("runner_up")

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
