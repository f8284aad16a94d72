"""Mission events and what each does to the world, checked before anything changes.

An event names agents by their *stable* identifier (``Mission.agent_ids``:
the original index, then ``n_agents, n_agents + 1, ...`` for agents that
join). :func:`transition` turns a :class:`World` and an event into the next
world without touching the first; a bad event raises a
:class:`MissionEventError` subclass and the mission keeps its state.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrta_opt.errors import CommunicationGraphError, InvalidProblemError, MrtaError
from mrta_opt.problem import Problem

__all__ = [
    "AgentFails",
    "AgentJoins",
    "DisconnectedTeamError",
    "Event",
    "InfeasibleMissionError",
    "InvalidEventError",
    "MissionEventError",
    "TasksAppear",
    "TasksDone",
    "Transition",
    "UnknownAgentError",
    "World",
    "transition",
]

Routes = tuple[tuple[int, ...], ...]


class MissionEventError(MrtaError, ValueError):
    """An event the mission cannot apply; the mission's state is unchanged."""


class UnknownAgentError(MissionEventError, KeyError):
    """The event names an agent that never existed or has failed already."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class InvalidEventError(MissionEventError):
    """Malformed event: a count beyond the agent's route, a NaN task position, ..."""


class InfeasibleMissionError(MissionEventError):
    """After the event the remaining tasks exceed the remaining capacity (or no agent is left)."""


class DisconnectedTeamError(MissionEventError, CommunicationGraphError):
    """After the event the agents' communication graph is disconnected, so CBBA cannot agree.

    E.g. the middle agent of an explicit line graph fails, or an agent moves
    or joins beyond a fixed ``comm_range`` of ``graph="geometric"``. It is a
    :class:`MissionEventError` (the mission keeps its state; ``simulate``
    records it in the row) and a
    :class:`~mrta_opt.errors.CommunicationGraphError`.
    """


@dataclass(frozen=True)
class TasksDone:
    """Agent ``agent`` finished the first ``count`` tasks of its route and stands at the last.

    Its start moves there, the tasks leave the problem and its remaining
    capacity drops by ``count``.
    """

    agent: int
    count: int = 1


@dataclass(frozen=True)
class TasksAppear:
    """New tasks at ``tasks`` (shape ``(k, 2)``), given fresh task identifiers."""

    tasks: Any


@dataclass(frozen=True)
class AgentFails:
    """Agent ``agent`` stops; its unfinished tasks must be re-allocated, its links go."""

    agent: int


@dataclass(frozen=True)
class AgentJoins:
    """A new agent at ``start`` with full capacity, linked by the mission's graph rule."""

    start: Any


Event = TasksDone | TasksAppear | AgentFails | AgentJoins


@dataclass(frozen=True)
class World:
    """The mission's state between events (immutable; every array read-only by convention).

    Attributes
    ----------
    problem : Problem
        The current problem (per-agent ``capacities`` once an agent has done tasks).
    task_ids, agent_ids : ndarray of int
        Stable identifier of each current task / agent.
    routes : tuple of tuple of int
        The current allocation (indices of ``problem``).
    bids : ndarray, shape (n_tasks,)
        The winning bid each task was allocated with (0: none known).
    clock : ndarray, shape (n_agents, n_agents)
        CBBA timestamps, shifted so that the latest is 0.
    adjacency : ndarray of bool or None
        Explicit communication graph on the current agents (``None``: a named rule).
    next_task_id, next_agent_id : int
        Identifiers the next new task / agent gets.
    failed : frozenset of int
        Identifiers of agents that have failed.
    """

    problem: Problem
    task_ids: NDArray[np.intp]
    agent_ids: NDArray[np.intp]
    routes: Routes
    bids: NDArray[np.float64]
    clock: NDArray[np.float64]
    adjacency: NDArray[np.bool_] | None
    next_task_id: int
    next_agent_id: int
    failed: frozenset[int] = field(default_factory=frozenset)


@dataclass(frozen=True)
class Transition:
    """The next world and what the event touched (indices of the new world).

    ``freed``: tasks no agent holds (new tasks, a failed agent's tasks);
    ``newcomer``: the index of an agent that joined (else ``None``);
    ``moved``: agents whose start moved.
    """

    world: World
    freed: tuple[int, ...] = ()
    newcomer: int | None = None
    moved: tuple[int, ...] = ()


def _agent_index(world: World, agent: Any) -> int:
    if isinstance(agent, (bool, np.bool_)) or not isinstance(agent, (int, np.integer)):
        raise InvalidEventError(f"an agent is named by its integer identifier, got {agent!r}")
    agent = int(agent)
    if agent in world.failed:
        raise UnknownAgentError(f"agent {agent} has failed already")
    hits = np.flatnonzero(world.agent_ids == agent)
    if hits.size == 0:
        known = world.agent_ids.tolist()
        raise UnknownAgentError(f"unknown agent {agent}; the mission's agents are {known}")
    return int(hits[0])


def short_repr(value: Any) -> str:
    """``repr(value)``, cut to about 60 characters (for messages)."""
    try:
        text = repr(value)
    except Exception:  # a value whose repr raises is still named by its type
        text = f"<{type(value).__name__}>"
    return text if len(text) <= 60 else text[:45] + "..." + text[-12:]


def _ndim(value: Any, what: str) -> int:
    """``np.ndim(value)``, or :class:`InvalidEventError` for ragged rows (numpy refuses them)."""
    try:
        return int(np.ndim(value))
    except (ValueError, TypeError):
        raise InvalidEventError(
            f"{what}; its rows differ in length (ragged): {short_repr(value)}"
        ) from None


def _start_point(value: Any) -> NDArray[np.float64]:
    """An :class:`AgentJoins` start as an array of shape ``(1, 2)``, checked."""
    nd = _ndim(value, "AgentJoins start must be one point (x, y) of real numbers")
    if nd not in (1, 2):
        raise InvalidEventError(
            f"AgentJoins start must be one point (x, y), got {nd} dimensions: {short_repr(value)}"
        )
    start = _points([value] if nd == 1 else value, "AgentJoins start")
    if start.shape[0] != 1:
        raise InvalidEventError(
            f"AgentJoins start must be one point (x, y), got {start.shape[0]} points: "
            f"{short_repr(value)}"
        )
    return start


def _points(value: Any, what: str) -> NDArray[np.float64]:
    _ndim(value, f"{what} must have shape (k, 2) of real numbers (x, y)")
    try:
        pts = Problem(np.zeros((1, 2)), value).tasks  # the problem's own coordinate checks
    except InvalidProblemError as exc:
        raise InvalidEventError(f"{what}: {exc}") from None
    return pts


def _problem(
    agents: NDArray[np.float64],
    tasks: NDArray[np.float64],
    capacity: int | None,
    capacities: NDArray[np.intp] | None,
) -> Problem:
    if agents.shape[0] == 0:
        raise InfeasibleMissionError("no agent is left to do the remaining tasks")
    if capacity is not None:
        left = int(capacities.sum()) if capacities is not None else capacity * agents.shape[0]
        if left < tasks.shape[0]:
            raise InfeasibleMissionError(
                f"{tasks.shape[0]} tasks remain but the agents have only {left} places left"
            )
    return Problem(agents, tasks, capacity, capacities=capacities)


def _caps(problem: Problem) -> NDArray[np.intp] | None:
    if problem.capacity is None:
        return None
    if problem.capacities is None:
        return np.full(problem.n_agents, problem.capacity, dtype=np.intp)
    return np.array(problem.capacities, dtype=np.intp)


def _remap(routes: Routes, task_map: NDArray[np.intp]) -> Routes:
    return tuple(tuple(int(task_map[t]) for t in r if task_map[t] >= 0) for r in routes)


def transition(world: World, event: Event) -> Transition:
    """The world after ``event`` (``world`` itself is not changed).

    Raises
    ------
    UnknownAgentError
        An agent that does not exist or has failed.
    InvalidEventError
        A malformed event (bad count, positions that are not finite points).
    InfeasibleMissionError
        Remaining tasks above remaining capacity, or no agent left.
    """
    p = world.problem
    caps = _caps(p)
    if isinstance(event, TasksDone):
        a = _agent_index(world, event.agent)
        c = event.count
        if isinstance(c, (bool, np.bool_)) or not isinstance(c, (int, np.integer)) or c < 1:
            raise InvalidEventError(f"TasksDone count must be an integer >= 1, got {c!r}")
        route = world.routes[a]
        if c > len(route):
            raise InvalidEventError(
                f"agent {event.agent} has {len(route)} tasks on its route; it cannot have done {c}"
            )
        done = np.array(route[:c], dtype=np.intp)
        keep = np.ones(p.n_tasks, dtype=bool)
        keep[done] = False
        task_map = np.where(keep, np.cumsum(keep) - 1, -1)
        agents = p.agents.copy()
        agents[a] = p.tasks[done[-1]]
        if caps is not None:
            caps[a] -= c
        problem = _problem(agents, p.tasks[keep], p.capacity, caps)
        new = replace(
            world,
            problem=problem,
            task_ids=world.task_ids[keep],
            routes=_remap(world.routes, task_map),
            bids=world.bids[keep],
        )
        return Transition(new, moved=(a,))
    if isinstance(event, TasksAppear):
        pts = _points(event.tasks, "TasksAppear tasks")
        k = pts.shape[0]
        problem = _problem(p.agents, np.vstack([p.tasks, pts]), p.capacity, caps)
        ids = np.arange(world.next_task_id, world.next_task_id + k, dtype=np.intp)
        new = replace(
            world,
            problem=problem,
            task_ids=np.concatenate([world.task_ids, ids]),
            bids=np.concatenate([world.bids, np.zeros(k)]),
            next_task_id=world.next_task_id + k,
        )
        return Transition(new, freed=tuple(range(p.n_tasks, p.n_tasks + k)))
    if isinstance(event, AgentFails):
        a = _agent_index(world, event.agent)
        alive = np.ones(p.n_agents, dtype=bool)
        alive[a] = False
        problem = _problem(
            p.agents[alive], p.tasks, p.capacity, None if caps is None else caps[alive]
        )
        orphans = world.routes[a]
        bids = world.bids.copy()
        bids[list(orphans)] = 0.0
        adj = None if world.adjacency is None else world.adjacency[np.ix_(alive, alive)]
        new = replace(
            world,
            problem=problem,
            agent_ids=world.agent_ids[alive],
            routes=tuple(r for i, r in enumerate(world.routes) if i != a),
            bids=bids,
            clock=world.clock[np.ix_(alive, alive)],
            adjacency=adj,
            failed=world.failed | {int(event.agent)},
        )
        return Transition(new, freed=tuple(sorted(orphans)))
    if isinstance(event, AgentJoins):
        start = _start_point(event.start)
        n = p.n_agents
        caps2 = None if caps is None else np.append(caps, p.capacity)
        problem = _problem(np.vstack([p.agents, start]), p.tasks, p.capacity, caps2)
        clock = np.full((n + 1, n + 1), float(world.clock.min(initial=0.0)) - 1.0)
        clock[:n, :n] = world.clock
        adj = None
        if world.adjacency is not None:  # an explicit graph: link to the nearest agent
            adj = np.zeros((n + 1, n + 1), dtype=bool)
            adj[:n, :n] = world.adjacency
            near = int(np.argmin(np.linalg.norm(p.agents - start[0], axis=1)))
            adj[n, near] = adj[near, n] = True
        new = replace(
            world,
            problem=problem,
            agent_ids=np.append(world.agent_ids, world.next_agent_id),
            routes=(*world.routes, ()),
            clock=clock,
            adjacency=adj,
            next_agent_id=world.next_agent_id + 1,
        )
        return Transition(new, newcomer=n)
    raise InvalidEventError(
        f"unknown event {event!r}; events are TasksDone, TasksAppear, AgentFails, AgentJoins"
    )


def agent_order(world: World, agent: int) -> list[int]:
    """Agent ``agent``'s tasks in bundle order: highest winning bid first (path order on ties)."""
    route = world.routes[agent]
    return sorted(route, key=lambda t: (-world.bids[t], route.index(t)))
