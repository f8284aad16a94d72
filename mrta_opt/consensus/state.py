"""CBBA agent state, kept in arrays (agents x tasks), and the bundle/path edits.

Row ``i`` of every array is agent ``i``'s *own* belief; nothing here is
shared between agents except through the consensus phase.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mrta_opt.errors import InvalidOptionError
from mrta_opt.problem import Problem
from mrta_opt.routing import (
    insertion_advance,
    insertion_positions,
    insertion_values,
    path_edges,
)

__all__ = ["NO_AGENT", "AgentState", "check_warm_state", "route_lengths"]

NO_AGENT = -1  # "none" in z: no winner known


def route_lengths(
    problem: Problem, paths: NDArray[np.intp], agents: NDArray[np.intp]
) -> NDArray[np.float64]:
    """Open-route length of each padded path (``-1`` marks unused slots)."""
    if paths.shape[1] == 0:
        return np.zeros(paths.shape[0])
    safe = np.where(paths >= 0, paths, 0)
    out = np.where(paths[:, 0] >= 0, problem.agent_task_dist[agents, safe[:, 0]], 0.0)
    if paths.shape[1] > 1:
        legs = problem.task_task_dist[safe[:, :-1], safe[:, 1:]]
        out = out + np.where(paths[:, 1:] >= 0, legs, 0.0).sum(axis=1)
    return out


@dataclass
class AgentState:
    """Every agent's CBBA variables, one row per agent.

    Attributes
    ----------
    y : ndarray, shape (n_agents, n_tasks)
        ``y[i, j]``: winning bid on task ``j`` as agent ``i`` believes it (0: none).
    z : ndarray of int, shape (n_agents, n_tasks)
        ``z[i, j]``: the winner agent ``i`` believes in (``-1``: none).
    s : ndarray, shape (n_agents, n_agents)
        ``s[i, k]``: round of the latest information agent ``i`` has from ``k``.
    bundle, path : ndarray of int, shape (n_agents, capacity)
        Tasks in the order added / the order executed, padded with ``-1``.
    length : ndarray of int, shape (n_agents,)
        Number of tasks in each bundle (equal to the path's).
    in_bundle : ndarray of bool, shape (n_agents, n_tasks)
        Membership of each bundle.
    delta : ndarray, shape (n_agents, n_tasks)
        Cheapest insertion cost of every task into each path (``inf`` for
        tasks on the path), kept up to date incrementally (its position is
        found when a task is inserted; a bidder gets all of them from
        ``LocalView.insert_position``).
    inner, append : ndarray, shape (n_agents, n_tasks)
        The same over interior positions only, and the cost of appending
        (both ``inf`` on the path); ``delta = minimum(inner, append)``.
    blocked : ndarray, shape (n_agents, n_tasks)
        ``inf`` for tasks on the path, 0 otherwise (what the kernel adds).
    edges : ndarray, shape (n_agents, capacity)
        Length of the leg into each path position (``-inf`` past the end).
    route_len : ndarray, shape (n_agents,)
        Current length of each path.
    last_bids : ndarray, shape (n_agents, n_tasks)
        Each agent's bids from its latest bid request of the round (0 where
        it was not asked); kept only for a bid-report message.
    runner_up : ndarray, shape (n_agents, n_tasks)
        The highest bid on each task that the agent heard in the last bid
        reports from a neighbour that is neither itself nor the winner it
        believes in (0: none heard, or no bid reports sent); see
        :func:`~mrta_opt.consensus.bid_report.hear_runner_up`.
    """

    y: NDArray[np.float64]
    z: NDArray[np.intp]
    s: NDArray[np.float64]
    bundle: NDArray[np.intp]
    path: NDArray[np.intp]
    length: NDArray[np.intp]
    in_bundle: NDArray[np.bool_]
    delta: NDArray[np.float64]
    inner: NDArray[np.float64]
    append: NDArray[np.float64]
    blocked: NDArray[np.float64]
    edges: NDArray[np.float64]
    route_len: NDArray[np.float64]
    last_bids: NDArray[np.float64]
    runner_up: NDArray[np.float64]

    @classmethod
    def empty(cls, problem: Problem) -> AgentState:
        """The state before round 1: empty bundles, no winners known."""
        n_a, n_t, cap = problem.n_agents, problem.n_tasks, problem.max_route_length
        inner, append = insertion_values(
            problem, np.full((n_a, 0), -1, dtype=np.intp), np.arange(n_a)
        )
        return cls(
            y=np.zeros((n_a, n_t)),
            z=np.full((n_a, n_t), NO_AGENT, dtype=np.intp),
            s=np.zeros((n_a, n_a)),
            bundle=np.full((n_a, cap), -1, dtype=np.intp),
            path=np.full((n_a, cap), -1, dtype=np.intp),
            length=np.zeros(n_a, dtype=np.intp),
            in_bundle=np.zeros((n_a, n_t), dtype=bool),
            delta=np.minimum(inner, append),
            inner=inner,
            append=append,
            blocked=np.zeros((n_a, n_t)),
            edges=np.full((n_a, cap), -np.inf),
            route_len=np.zeros(n_a),
            last_bids=np.zeros((n_a, n_t)),
            runner_up=np.zeros((n_a, n_t)),
        )

    def copy(self) -> AgentState:
        """A deep copy (every array copied)."""
        return AgentState(**{k: v.copy() for k, v in self.__dict__.items()})

    # -- edits ----------------------------------------------------------------
    def insert(self, problem: Problem, rows: NDArray[np.intp], tasks: NDArray[np.intp]) -> None:
        """Append ``tasks[r]`` to bundle ``rows[r]`` and insert it in the path where it
        adds the least distance; cheapest insertions are updated incrementally.

        ``rows`` must be sorted and unique (all agents: no row copies are made)."""
        full = rows.size == self.length.size
        sel: slice | NDArray[np.intp] = slice(None) if full else rows
        n = self.length[rows]
        at = insertion_positions(
            problem,
            self.path[sel],
            self.edges[sel],
            n,
            rows,
            tasks,
            self.inner[rows, tasks],
            self.append[rows, tasks],
        )
        self.bundle[rows, n] = tasks
        self.in_bundle[rows, tasks] = True
        self.route_len[rows] += self.delta[rows, tasks]
        self.blocked[rows, tasks] = np.inf
        if full:
            insertion_advance(
                problem, self.inner, self.append, self.path, self.edges, self.length,
                rows, tasks, at, self.blocked,
            )  # fmt: skip
            self.delta = np.minimum(self.inner, self.append)
        else:
            inner, append = self.inner[rows], self.append[rows]
            path, edges, length = self.path[rows], self.edges[rows], self.length[rows]
            insertion_advance(
                problem, inner, append, path, edges, length, rows, tasks, at, self.blocked[rows]
            )
            self.inner[rows], self.append[rows] = inner, append
            self.path[rows], self.edges[rows], self.length[rows] = path, edges, length
            self.delta[rows] = np.minimum(inner, append)

    def truncate(self, problem: Problem, rows: NDArray[np.intp], keep: NDArray[np.intp]) -> None:
        """Cut bundle ``rows[r]`` to its first ``keep[r]`` tasks and drop the others
        from the path (order of the remaining path kept)."""
        if rows.size == 0:
            return
        old_len = self.length[rows]
        width = int(old_len.max())
        cols = np.arange(width)[None, :]
        bun = self.bundle[rows, :width]
        dropped = (cols >= keep[:, None]) & (cols < old_len[:, None])
        r_idx = np.repeat(rows, dropped.sum(axis=1))
        self.in_bundle[r_idx, bun[dropped]] = False
        bun[cols >= keep[:, None]] = -1
        self.bundle[rows, :width] = bun
        pth = self.path[rows, :width]
        alive = pth >= 0
        alive[alive] = self.in_bundle[np.broadcast_to(rows[:, None], pth.shape)[alive], pth[alive]]
        order = np.argsort(~alive, axis=1, kind="stable")
        pth = np.take_along_axis(pth, order, axis=1)
        pth[cols >= keep[:, None]] = -1
        self.path[rows, :width] = pth
        self.length[rows] = keep
        w = int(keep.max())
        self.route_len[rows] = route_lengths(problem, pth[:, :w], rows)
        inner, append = insertion_values(problem, pth[:, :w], rows)
        self.inner[rows], self.append[rows] = inner, append
        self.delta[rows] = np.minimum(inner, append)
        self.edges[rows] = path_edges(problem, pth[:, :w], rows, self.edges.shape[1])
        self.blocked[rows] = np.where(self.in_bundle[rows], np.inf, 0.0)


def check_warm_state(problem: Problem, warm: AgentState) -> AgentState:
    """A copy of ``warm`` after checking it fits ``problem`` (see ``CbbaEngine.reset``).

    The timestamps ``s`` are rounds on the new run's clock, whose rounds are
    1, 2, ...: every one must be at most 0 (``-inf``: never heard), as the
    last run's shifted so that the latest is 0 (what
    :mod:`mrta_opt.dynamic` starts from). A timestamp ``s[i, k] > 0`` would
    claim news from agent ``k`` of a round still to come: the consensus
    table takes the fresher timestamp, so real news about ``k`` would lose
    to it (and stale beliefs carrying it would win) until the run's clock
    passed it.

    Raises
    ------
    InvalidOptionError
        Naming the array and the offending entry, for a state that is not an
        :class:`AgentState`, arrays of the wrong shape or type, a NaN or
        ``-inf`` winning bid, a NaN timestamp, a winner that is not an agent
        (or ``-1``), a bundle length outside ``0 ..`` the agent's capacity,
        bundle or path slots that are not the agent's tasks followed by
        ``-1`` padding, a task twice in one bundle, a path that does not hold
        its bundle's tasks, or ``in_bundle`` that disagrees with the bundle;
        then, for a state sound otherwise, a timestamp above 0 (a round this
        run has not reached: see above), naming both agents.
    """
    n_a, n_t, cap = problem.n_agents, problem.n_tasks, problem.max_route_length
    if not isinstance(warm, AgentState):
        raise InvalidOptionError(f"cbba: warm must be an AgentState, got {type(warm).__name__}")
    shapes = {
        "y": (n_a, n_t), "z": (n_a, n_t), "s": (n_a, n_a), "bundle": (n_a, cap),
        "path": (n_a, cap), "length": (n_a,), "in_bundle": (n_a, n_t),
    }  # fmt: skip
    kinds = {"y": "fiu", "z": "iu", "s": "fiu", "bundle": "iu", "path": "iu", "length": "iu"}
    for name, shape in shapes.items():
        arr = getattr(warm, name)
        if not isinstance(arr, np.ndarray) or arr.shape != shape:
            raise InvalidOptionError(
                f"cbba: warm state {name} has shape {np.shape(arr)}, expected "
                f"{shape} for {problem!r}"
            )
        if arr.dtype.kind not in kinds.get(name, "b"):
            raise InvalidOptionError(f"cbba: warm state {name} holds {arr.dtype} values")

    def refuse(name: str, bad: NDArray[np.bool_], expected: str) -> None:
        if bad.any():
            at = tuple(int(k) for k in np.argwhere(bad)[0])
            shown = at[0] if len(at) == 1 else at
            value = getattr(warm, name)[at].item()
            raise InvalidOptionError(
                f"cbba: warm state {name} holds {value!r} at {shown}; expected {expected}"
            )

    refuse("y", np.isnan(warm.y) | np.isneginf(warm.y), "a real number or +inf")
    refuse("s", np.isnan(warm.s), "a round number")
    refuse("z", (warm.z < NO_AGENT) | (warm.z >= n_a), f"an agent -1..{n_a - 1}")
    limit = problem.route_limits
    refuse("length", (warm.length < 0) | (warm.length > limit), "0 .. the agent's capacity")
    used = np.arange(cap)[None, :] < warm.length[:, None]
    for name in ("bundle", "path"):
        arr = getattr(warm, name)
        refuse(name, used & ((arr < 0) | (arr >= n_t)), f"a task 0..{n_t - 1}")
        refuse(name, ~used & (arr != -1), "-1 past the bundle's length")
    member = np.zeros((n_a, n_t + 1), dtype=np.intp)  # column n_t counts the -1 padding
    np.add.at(member, (np.repeat(np.arange(n_a), cap), warm.bundle.reshape(-1)), 1)
    twice = np.argwhere(member[:, :n_t] > 1)
    if twice.size:
        a, t = twice[0].tolist()
        raise InvalidOptionError(f"cbba: warm state bundle of agent {a} holds task {t} twice")
    refuse("in_bundle", (member[:, :n_t] > 0) != warm.in_bundle, "the bundle's membership")
    on_path = np.zeros((n_a, n_t + 1), dtype=bool)
    on_path[np.repeat(np.arange(n_a), cap), warm.path.reshape(-1)] = True
    missing = used & ~np.take_along_axis(on_path, warm.bundle, axis=1)
    refuse("bundle", missing, "a task that is also on the agent's path")
    future = np.argwhere(warm.s > 0)
    if future.size:
        i, k = future[0].tolist()
        raise InvalidOptionError(
            f"cbba: warm state s holds {warm.s[i, k].item()!r} at ({i}, {k}): agent {i}'s "
            f"timestamp of agent {k} is after round 0, a round the new run has not reached, "
            "so it would beat every real update until then; timestamps must be at most 0 "
            "(shift them so that the latest is 0: s - s.max())"
        )
    return warm.copy()
