"""The min-sum ST-SR-TA problem: agents, tasks, capacity, cached distances."""

from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mrta_opt.errors import InvalidOptionError, InvalidProblemError, InvalidSolutionError

__all__ = ["MAX_COORDINATE", "MIN_EXTENT", "Problem", "is_index", "require_problem"]


#: Largest absolute coordinate accepted. Differences are then at most 2e150 and
#: squared distances 8e300, below the float maximum (1.8e308), so every pairwise
#: distance, route length and bid is finite.
MAX_COORDINATE = 1e150
#: Smallest extent (largest coordinate difference) of a world whose points do not all
#: coincide. Below it squared distances fall under the smallest normal float, distances
#: computed as ``sqrt(dx**2 + dy**2)`` round to 0 and every route would cost nothing.
MIN_EXTENT = 1e-150


def _as_points(name: str, value: ArrayLike, allow_empty: bool) -> NDArray[np.float64]:
    try:
        # Lists are read element by element (as objects): numpy would turn a bool
        # among ints into an int, and a numeric string into a string array.
        raw = value if isinstance(value, np.ndarray) else np.asarray(value, dtype=object)
    except (TypeError, ValueError) as exc:
        raise InvalidProblemError(
            f"{name} must have shape (n, 2) of numbers (x, y): {exc}"
        ) from None
    if raw.dtype.kind == "O":
        flat = raw.ravel().tolist()
        if not all(
            isinstance(x, (int, float, np.integer, np.floating))
            and not isinstance(x, (bool, np.bool_))
            for x in flat
        ):
            kinds = sorted({type(x).__name__ for x in flat})
            raise InvalidProblemError(
                f"{name} must have shape (n, 2) of real numbers (x, y); got values of type "
                f"{', '.join(kinds)}"
            )
    elif raw.dtype.kind not in "fiu":
        raise InvalidProblemError(
            f"{name} must have shape (n, 2) of real numbers (x, y); got {raw.dtype} values "
            "(strings, booleans, bytes and complex numbers are not coordinates)"
        )
    try:
        arr = np.array(raw, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InvalidProblemError(
            f"{name} must have shape (n, 2) of numbers (x, y): {exc}"
        ) from None
    if arr.shape == (0,) and allow_empty:
        arr = arr.reshape(0, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InvalidProblemError(f"{name} must have shape (n, 2), got shape {arr.shape}")
    if arr.shape[0] == 0 and not allow_empty:
        raise InvalidProblemError(f"{name} must contain at least one point")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)[:5].tolist()
        raise InvalidProblemError(
            f"{name} must have finite coordinates; rows {rows} contain NaN or inf"
        )
    big = (np.abs(arr) > MAX_COORDINATE).any(axis=1)
    if big.any():
        rows = np.flatnonzero(big)[:5].tolist()
        raise InvalidProblemError(
            f"{name} coordinates must lie within +-{MAX_COORDINATE:g} so that every distance "
            f"is finite; rows {rows} exceed it"
        )
    arr.setflags(write=False)
    return arr


def _as_capacity(capacity: Any) -> int | None:
    if capacity is None:
        return None
    if isinstance(capacity, (bool, np.bool_)) or not isinstance(capacity, (int, np.integer)):
        if isinstance(capacity, (float, np.floating)) and float(capacity).is_integer():
            capacity = int(capacity)
        else:
            raise InvalidProblemError(
                f"capacity must be a positive integer or None, got {capacity!r}"
            )
    capacity = int(capacity)
    if capacity < 1:
        raise InvalidProblemError(f"capacity must be a positive integer or None, got {capacity}")
    return capacity


def _as_capacities(capacities: Any, capacity: int | None, n_agents: int) -> NDArray[np.intp] | None:
    if capacities is None:
        return None
    if capacity is None:
        raise InvalidProblemError(
            "capacities (per agent) need a capacity: each agent's capacity is at most L_t"
        )
    try:
        raw = np.asarray(capacities)
    except (TypeError, ValueError) as exc:  # pragma: no cover - numpy accepts most input
        raise InvalidProblemError(f"capacities must be integers: {exc}") from None
    if raw.dtype.kind not in "iuf" or raw.shape != (n_agents,):
        raise InvalidProblemError(
            f"capacities must be {n_agents} integers (one per agent), got {capacities!r}"
        )
    if raw.dtype.kind == "f" and not (np.isfinite(raw).all() and (raw == np.round(raw)).all()):
        raise InvalidProblemError(
            f"capacities must be {n_agents} integers (one per agent), got {capacities!r}"
        )
    # compared before any cast, so a value beyond the integer range is named as given
    if (raw < 0).any() or (raw > capacity).any():
        raise InvalidProblemError(
            f"capacities must lie in [0, capacity={capacity}], got {raw.tolist()}"
        )
    arr = raw.astype(np.intp)
    arr.setflags(write=False)
    return arr


class Problem:
    """An immutable, validated min-sum ST-SR-TA instance.

    Parameters
    ----------
    agents : array_like, shape (n_agents, 2)
        Start positions of the agents. At least one agent.
    tasks : array_like, shape (n_tasks, 2)
        Task positions. May be empty.
    capacity : int or None, optional
        ``L_t``, the most tasks one agent may do; ``None`` means no limit.
    capacities : array_like of int, shape (n_agents,), optional
        Remaining capacity of each agent, each in ``[0, capacity]`` (needs a
        ``capacity``), e.g. after an agent has done some of its tasks in a
        mission (:mod:`mrta_opt.dynamic`). :attr:`route_limits` gives the
        limits in force; methods that cannot honour limits that differ
        between agents refuse such a problem (see :attr:`uniform_capacity`).

    Raises
    ------
    InvalidProblemError
        On wrong shapes, coordinates that are not real numbers (strings,
        booleans, bytes, complex), non-finite coordinates or coordinates
        beyond ``MAX_COORDINATE`` (1e150, so every distance is finite), a
        capacity that is not a positive integer, per-agent capacities that
        are not integers in ``[0, capacity]``, or fewer places than tasks
        (``n_agents * capacity``, or the sum of ``capacities``, below
        ``n_tasks``: infeasible).

    Examples
    --------
    >>> p = Problem(agents=[[0, 0]], tasks=[[3, 4]], capacity=None)
    >>> float(p.agent_task_dist[0, 0])
    5.0
    """

    def __init__(
        self,
        agents: ArrayLike,
        tasks: ArrayLike,
        capacity: int | None = None,
        *,
        capacities: ArrayLike | None = None,
    ) -> None:
        set_field = object.__setattr__
        set_field(self, "_agents", _as_points("agents", agents, allow_empty=False))
        set_field(self, "_tasks", _as_points("tasks", tasks, allow_empty=True))
        pts = np.vstack([self._agents, self._tasks])
        extent = float(np.max(pts.max(axis=0) - pts.min(axis=0)))
        if 0.0 < extent < MIN_EXTENT:
            raise InvalidProblemError(
                f"the points span only {extent:g}, below {MIN_EXTENT:g}: distances would round "
                "to 0; scale the coordinates up (the toolkit is unit-free)"
            )
        set_field(self, "_capacity", _as_capacity(capacity))
        set_field(self, "_capacities", _as_capacities(capacities, self._capacity, self.n_agents))
        if self._capacities is not None and int(self._capacities.sum()) < self.n_tasks:
            raise InvalidProblemError(
                f"infeasible instance: the agents' remaining capacities sum to "
                f"{int(self._capacities.sum())} < {self.n_tasks} tasks"
            )
        if self._capacity is not None and self.n_agents * self._capacity < self.n_tasks:
            raise InvalidProblemError(
                f"infeasible instance: {self.n_agents} agents x capacity "
                f"{self._capacity} = {self.n_agents * self._capacity} < "
                f"{self.n_tasks} tasks"
            )

    # -- data -------------------------------------------------------------
    @property
    def agents(self) -> NDArray[np.float64]:
        """Agent start positions, shape ``(n_agents, 2)``, read-only."""
        return self._agents

    @property
    def tasks(self) -> NDArray[np.float64]:
        """Task positions, shape ``(n_tasks, 2)``, read-only."""
        return self._tasks

    @property
    def capacity(self) -> int | None:
        """``L_t`` as given (``None``: unlimited)."""
        return self._capacity

    @property
    def capacities(self) -> NDArray[np.intp] | None:
        """Per-agent capacities as given (``None``: every agent has ``capacity``)."""
        return self._capacities

    @cached_property
    def route_limits(self) -> NDArray[np.intp]:
        """Most tasks each agent's route may hold now, shape ``(n_agents,)``, read-only.

        ``min(capacities[i], n_tasks)``, or :attr:`max_route_length` for every
        agent without per-agent capacities.
        """
        if self._capacities is None:
            out = np.full(self.n_agents, self.max_route_length, dtype=np.intp)
        else:
            out = np.minimum(self._capacities, self.n_tasks).astype(np.intp)
        out.setflags(write=False)
        return out

    @property
    def uniform_capacity(self) -> bool:
        """Every agent has the same route limit (always true without ``capacities``).

        A method that knows only one ``L_t`` (``max_route_length``) is exact
        on a problem where this holds, whatever ``capacities`` says.
        """
        lim = self.route_limits
        return bool((lim == lim[0]).all())

    @property
    def n_agents(self) -> int:
        """Number of agents ``N_u``."""
        return int(self._agents.shape[0])

    @property
    def n_tasks(self) -> int:
        """Number of tasks ``N_t``."""
        return int(self._tasks.shape[0])

    @property
    def max_route_length(self) -> int:
        """Effective capacity: ``capacity``, or ``n_tasks`` when unlimited.

        With per-agent ``capacities``, the largest route limit (so it bounds
        every route; :attr:`route_limits` has each agent's own).
        """
        if self._capacities is not None:
            return int(min(int(self._capacities.max()), self.n_tasks))
        return self.n_tasks if self._capacity is None else min(self._capacity, self.n_tasks)

    @property
    def capacity_binding(self) -> bool:
        """True when the capacity can actually restrict a route."""
        if self._capacities is not None:
            return bool((self._capacities < self.n_tasks).any())
        return self._capacity is not None and self._capacity < self.n_tasks

    # -- distances (computed once) ----------------------------------------
    @cached_property
    def diagonal(self) -> float:
        """The diagonal of the bounding box of every start and task.

        A length every agent may know (the mission area): bidders turn costs
        into positive bids with it and make tie tolerances relative to it.
        ``0`` when every point coincides.
        """
        pts = np.vstack([self._agents, self._tasks])
        return float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))

    @cached_property
    def agent_task_dist(self) -> NDArray[np.float64]:
        """Euclidean distances agent start -> task, shape ``(n_agents, n_tasks)``."""
        d = np.linalg.norm(self._agents[:, None, :] - self._tasks[None, :, :], axis=2)
        d.setflags(write=False)
        return d

    @cached_property
    def task_task_dist(self) -> NDArray[np.float64]:
        """Euclidean distances task -> task, shape ``(n_tasks, n_tasks)``."""
        d = np.linalg.norm(self._tasks[:, None, :] - self._tasks[None, :, :], axis=2)
        d.setflags(write=False)
        return d

    # -- routes -----------------------------------------------------------
    def route_cost(self, agent: int, route: tuple[int, ...] | list[int]) -> float:
        """Length of the open route of ``agent`` visiting ``route`` in order.

        Raises
        ------
        InvalidSolutionError
            If ``agent`` is not an agent's index or ``route`` holds anything
            but task indices (negative indices do not count from the end).
        """
        if not (is_index(agent) and 0 <= agent < self.n_agents):
            raise InvalidSolutionError(
                f"route_cost: agent must be an index in 0..{self.n_agents - 1}, got {agent!r}"
            )
        if len(route) == 0:
            return 0.0
        n = self.n_tasks
        if isinstance(route, np.ndarray):
            ok = route.ndim == 1 and route.dtype.kind in "iu"
            ok = ok and 0 <= route.min() and route.max() < n
        else:  # a plain loop: cheaper than numpy reductions on the short routes of the hot paths
            ok = all(is_index(t) and 0 <= t < n for t in route)
        if not ok:
            raise InvalidSolutionError(
                f"route_cost: a route is a sequence of task indices in 0..{n - 1}, "
                f"got {list(route)!r}"
            )
        idx = np.asarray(route, dtype=np.intp)
        cost = self.agent_task_dist[agent, idx[0]]
        if idx.size > 1:
            cost += self.task_task_dist[idx[:-1], idx[1:]].sum()
        return float(cost)

    def total_cost(self, routes: tuple[tuple[int, ...], ...] | list[list[int]]) -> float:
        """Total team travel distance of ``routes`` (one route per agent)."""
        return float(sum(self.route_cost(a, r) for a, r in enumerate(routes)))

    # -- value semantics --------------------------------------------------
    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("Problem is immutable")

    def __delattr__(self, name: str) -> None:
        raise AttributeError("Problem is immutable")

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Problem):
            return NotImplemented
        mine, theirs = self._capacities, other._capacities
        return (
            self._capacity == other._capacity
            and (mine is None) == (theirs is None)
            and (mine is None or np.array_equal(mine, theirs))
            and np.array_equal(self._agents, other._agents)
            and np.array_equal(self._tasks, other._tasks)
        )

    def __hash__(self) -> int:
        caps = None if self._capacities is None else self._capacities.tobytes()
        return hash((self._agents.tobytes(), self._tasks.tobytes(), self._capacity, caps))

    def __repr__(self) -> str:
        caps = "" if self._capacities is None else f", capacities={self._capacities.tolist()}"
        return (
            f"Problem(n_agents={self.n_agents}, n_tasks={self.n_tasks}, "
            f"capacity={self._capacity}{caps})"
        )

    def scaled(self, divisor: float) -> Problem:
        """The same problem with every coordinate divided by ``divisor`` (capacities kept)."""
        return Problem(
            self._agents / divisor, self._tasks / divisor, self._capacity,
            capacities=self._capacities,
        )  # fmt: skip

    def __reduce__(self) -> tuple[Any, ...]:
        if self._capacities is None:
            return (Problem, (self._agents, self._tasks, self._capacity))
        return (_rebuild, (self._agents, self._tasks, self._capacity, self._capacities))


def is_index(value: Any) -> bool:
    """An int or numpy integer that is not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def require_problem(where: str, value: Any) -> Problem:
    """``value`` if it is a :class:`Problem`, else :class:`InvalidOptionError` (a
    ``TypeError``) naming ``where``."""
    if not isinstance(value, Problem):
        raise InvalidOptionError(f"{where} expects a mrta_opt.Problem, got {type(value).__name__}")
    return value


def _rebuild(
    agents: NDArray[np.float64], tasks: NDArray[np.float64], capacity: int | None,
    capacities: NDArray[np.intp],
) -> Problem:  # fmt: skip
    """Unpickle a problem with per-agent capacities (keyword-only in ``Problem``)."""
    return Problem(agents, tasks, capacity, capacities=capacities)
