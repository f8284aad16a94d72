"""Event generators: the benchmark's standard sequence and seeded random sequences.

::

    events = standard_events(problem, seed=0)   # done, +10 % tasks, failure, join, +10 %
    events = random_events(problem, seed=1, n_events=20, arrival_rate=2.0)

A step is an :class:`~mrta_opt.dynamic.Event`, or a callable choosing one
from the mission when applied (:class:`DoneByRandomAgent`,
:class:`FailRandomAgent`); :func:`~mrta_opt.dynamic.simulate` runs them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from mrta_opt.dynamic.events import AgentFails, AgentJoins, Event, TasksAppear, TasksDone
from mrta_opt.dynamic.mission import Mission
from mrta_opt.errors import InvalidOptionError
from mrta_opt.problem import Problem, require_problem
from mrta_opt.registry import check_int, check_number
from mrta_opt.worlds import MAX_TASKS

__all__ = [
    "MAX_EVENTS",
    "MAX_EVENT_TASKS",
    "DoneByRandomAgent",
    "FailRandomAgent",
    "RandomEventsArgs",
    "Step",
    "random_events",
    "random_events_args",
    "standard_events",
]

#: Something ``simulate`` applies: an event, or a callable choosing one from the mission.
Step = Event | Callable[[Mission], Event]

#: most events of one sequence, random or given to ``simulate`` (a typo must not hang)
MAX_EVENTS = 10**6
#: most new tasks a random sequence may bring on average, every event an arrival
#: (as one world's ``MAX_TASKS``)
MAX_EVENT_TASKS = MAX_TASKS
_MAX_ARRIVAL_RATE = 1e6  # largest mean of a random task arrival (tasks are built in memory)


def _check_seed(where: str, seed: Any) -> int:
    out = check_int(where, "seed", seed, minimum=0)
    assert out is not None
    return out


@dataclass(frozen=True)
class DoneByRandomAgent:
    """Choose, when applied, a random agent with a route; it finishes ``count`` tasks."""

    seed: int
    count: int = 1

    def __post_init__(self) -> None:
        _check_seed("DoneByRandomAgent", self.seed)
        check_int("DoneByRandomAgent", "count", self.count, minimum=1)

    def __call__(self, mission: Mission) -> TasksDone:
        """The :class:`TasksDone` of a seeded choice among agents with a route."""
        busy = [i for i, r in enumerate(mission.solution.routes) if len(r) >= self.count]
        rng = np.random.default_rng(self.seed)
        pick = busy[int(rng.integers(len(busy)))] if busy else 0
        return TasksDone(agent=int(mission.agent_ids[pick]), count=self.count)


@dataclass(frozen=True)
class FailRandomAgent:
    """Choose, when applied, a random agent (seeded) that fails."""

    seed: int

    def __post_init__(self) -> None:
        _check_seed("FailRandomAgent", self.seed)

    def __call__(self, mission: Mission) -> AgentFails:
        """The :class:`AgentFails` of a seeded choice among the current agents."""
        ids = mission.agent_ids
        return AgentFails(agent=int(ids[np.random.default_rng(self.seed).integers(ids.size)]))


def _new_tasks(problem: Problem, k: int, rng: np.random.Generator) -> TasksAppear:
    pts = np.vstack([problem.agents, problem.tasks])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return TasksAppear(tasks=_rows(rng.uniform(lo, hi, size=(k, 2))))


def _rows(points: np.ndarray) -> tuple[tuple[float, ...], ...]:
    """Points as tuples, so that generated events compare and hash by value."""
    return tuple(tuple(float(v) for v in row) for row in np.atleast_2d(points))


def standard_events(problem: Problem, seed: int = 0, share: float = 0.1) -> list[Step]:
    """The benchmark's five events: a task done, ``share`` new tasks, a failure, a join, again new.

    New tasks (``ceil(share * n_tasks)``, at least one) and the newcomer are
    uniform in the world's bounding box; the failing agent and the one
    finishing a task are drawn when applied (seeded).

    Parameters
    ----------
    problem : Problem
        The world at the start.
    seed : int
        Seed of the sequence, an integer ``>= 0``.
    share : float
        New tasks per arrival, as a share of the world's tasks, in ``(0, 1]``.

    Raises
    ------
    InvalidOptionError
        For an argument of the wrong type or out of range, naming it.
    """
    require_problem("standard_events", problem)
    seed = _check_seed("standard_events", seed)
    share = check_number("standard_events", "share", share, low=0.0, high=1.0, low_open=True)
    assert share is not None
    rng = np.random.default_rng([seed, 7])
    k = max(1, math.ceil(share * problem.n_tasks))
    pts = np.vstack([problem.agents, problem.tasks])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return [
        DoneByRandomAgent(seed=seed),
        _new_tasks(problem, k, rng),
        FailRandomAgent(seed=seed + 1),
        AgentJoins(start=_rows(rng.uniform(lo, hi))[0]),
        _new_tasks(problem, k, rng),
    ]


@dataclass(frozen=True)
class RandomEventsArgs:
    """The arguments of :func:`random_events`, checked and converted (``rate``: the mean used)."""

    seed: int
    n_events: int
    rate: float
    p_done: float
    p_fail: float
    p_join: float


def random_events_args(
    problem: Problem,
    *,
    seed: Any = 0,
    n_events: Any = 10,
    arrival_rate: Any = None,
    p_done: Any = 0.3,
    p_fail: Any = 0.1,
    p_join: Any = 0.1,
    where: str = "random_events",
) -> RandomEventsArgs:
    """The checks of :func:`random_events`, drawing nothing: its arguments, converted.

    Raises
    ------
    InvalidOptionError
        As :func:`random_events`, naming ``where`` and the argument.
    """
    w = where
    require_problem(w, problem)
    seed = _check_seed(w, seed)
    n = check_int(w, "n_events", n_events, minimum=0)
    assert n is not None
    if n > MAX_EVENTS:
        raise InvalidOptionError(f"{w}: n_events={n} is above the limit of {MAX_EVENTS:,} events")
    given_rate = check_number(
        w, "arrival_rate", arrival_rate, low=0.0, high=_MAX_ARRIVAL_RATE, allow_none=True
    )
    probs = {}
    for name, value in (("p_done", p_done), ("p_fail", p_fail), ("p_join", p_join)):
        prob = check_number(w, name, value, low=0.0, high=1.0)
        assert prob is not None
        probs[name] = prob
    rate = given_rate if given_rate is not None else max(1.0, 0.05 * problem.n_tasks)
    # every step may be an arrival, of max(1, Poisson(rate)) tasks, unless the others take all
    arrivals = probs["p_done"] + probs["p_fail"] + probs["p_join"] < 1.0
    bound = n * (rate + math.exp(-rate)) if arrivals else 0.0
    if bound > MAX_EVENT_TASKS:
        shown = (
            f"arrival_rate={rate:g}"
            if given_rate is not None
            else f"arrival_rate={rate:g} (the default, 5 % of the world's {problem.n_tasks} tasks)"
        )
        raise InvalidOptionError(
            f"{w}: n_events={n} with {shown} could bring about {bound:,.0f} new tasks on "
            f"average (every event an arrival), above the limit of {MAX_EVENT_TASKS:,} "
            "(MAX_EVENT_TASKS); lower n_events or arrival_rate"
        )
    return RandomEventsArgs(seed, n, rate, probs["p_done"], probs["p_fail"], probs["p_join"])


def random_events(
    problem: Problem,
    *,
    seed: int = 0,
    n_events: int = 10,
    arrival_rate: float | None = None,
    p_done: float = 0.3,
    p_fail: float = 0.1,
    p_join: float = 0.1,
) -> list[Step]:
    """A seeded random event sequence: Poisson task arrivals, failures, joins, tasks done.

    At each of ``n_events`` steps one event happens: a task done with
    probability ``p_done``, a failure ``p_fail``, a join ``p_join``, else new
    tasks, ``max(1, Poisson(arrival_rate))`` of them (``arrival_rate``
    defaults to 5 % of the tasks, at least 1). Failures keep at least one
    agent (one that would leave none is a join); an event the mission
    cannot take (e.g. capacity) is recorded by :func:`simulate` and skipped.

    Parameters
    ----------
    problem : Problem
        The world at the start.
    seed : int
        Seed of the sequence, an integer ``>= 0``.
    n_events : int
        Length of the sequence, ``0 <= n_events <= MAX_EVENTS`` (``10**6``).
    arrival_rate : float, optional
        Mean of the Poisson task arrivals, finite, in ``[0, 1e6]``.
    p_done, p_fail, p_join : float
        Probabilities of each kind of event, each in ``[0, 1]``.

    All numbers may be of any real type (``Fraction``, ``Decimal``, numpy
    scalars); the integers must be integers. Unless ``p_done + p_fail +
    p_join >= 1`` (no arrivals), the mean number of new tasks if every event
    were an arrival, ``n_events * (arrival_rate + exp(-arrival_rate))``,
    must not exceed :data:`MAX_EVENT_TASKS` (``10**6``, as one world's
    :data:`mrta_opt.worlds.MAX_TASKS`): every task is built in memory.

    Raises
    ------
    InvalidOptionError
        For an argument of the wrong type or out of range, or ``n_events``
        and ``arrival_rate`` that together would bring more than
        ``MAX_EVENT_TASKS`` tasks, naming them (before anything is drawn).
    """
    a = random_events_args(
        problem, seed=seed, n_events=n_events, arrival_rate=arrival_rate,
        p_done=p_done, p_fail=p_fail, p_join=p_join,
    )  # fmt: skip
    p_done, p_fail, p_join, rate = a.p_done, a.p_fail, a.p_join, a.rate
    rng = np.random.default_rng([a.seed, 11])
    pts = np.vstack([problem.agents, problem.tasks])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    out: list[Step] = []
    alive = problem.n_agents
    for _ in range(a.n_events):
        u = rng.random()
        if u < p_done:
            out.append(DoneByRandomAgent(seed=int(rng.integers(2**31)), count=1))
        elif u < p_done + p_fail and alive > 1:
            out.append(FailRandomAgent(seed=int(rng.integers(2**31))))
            alive -= 1
        elif u < p_done + p_fail + p_join:
            out.append(AgentJoins(start=_rows(rng.uniform(lo, hi))[0]))
            alive += 1
        else:
            k = max(1, int(rng.poisson(rate)))
            out.append(TasksAppear(tasks=_rows(rng.uniform(lo, hi, size=(k, 2)))))
    return out
