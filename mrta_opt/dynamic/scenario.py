"""Scenario runner: apply a sequence of events under several policies, one row per event.

::

    events = standard_events(problem, seed=0)   # done, +10 % tasks, failure, join, +10 %
    table = simulate(problem, events, policies=("warm", "cold"), graph="ring", drop_prob=0.2)

``eta`` is the new problem's optimum over the policy's cost (``milp``,
cached per problem: policies that see the same problem share one solve);
``proven`` says whether that optimum was proven within the time limit.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from itertools import islice
from typing import TYPE_CHECKING, Any

import numpy as np

from mrta_opt.algorithms import check_request
from mrta_opt.dynamic.events import (
    AgentFails,
    AgentJoins,
    Event,
    MissionEventError,
    TasksAppear,
    TasksDone,
)
from mrta_opt.dynamic.mission import POLICIES, Mission, options_mapping
from mrta_opt.errors import InvalidOptionError
from mrta_opt.problem import Problem, require_problem
from mrta_opt.registry import check_bool, check_int, check_number
from mrta_opt.solution import Status
from mrta_opt.solve import solve
from mrta_opt.worlds import MAX_TASKS

if TYPE_CHECKING:
    import pandas as pd

__all__ = [
    "MAX_EVENTS",
    "MAX_EVENT_TASKS",
    "SCENARIO_COLUMNS",
    "DoneByRandomAgent",
    "FailRandomAgent",
    "random_events",
    "simulate",
    "standard_events",
]

#: Something ``simulate`` applies: an event, or a callable choosing one from the mission.
Step = Event | Callable[[Mission], Event]

SCENARIO_COLUMNS = (
    "world", "seed", "step", "event", "policy", "n_agents", "n_tasks", "cost", "optimum",
    "proven", "eta", "rounds", "messages", "wall_s", "status", "lost", "error",
)  # fmt: skip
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


def _label(event: Event) -> str:
    return type(event).__name__


_EVENT_TYPES = (TasksDone, TasksAppear, AgentFails, AgentJoins)


def _check_events(events: Any) -> list[Step]:
    """``events`` as a list (read once, so that every policy runs them all), each checked."""
    scalar = isinstance(events, (str, bytes, Mapping, *_EVENT_TYPES))
    if scalar or not isinstance(events, Iterable):
        what = "one event" if isinstance(events, _EVENT_TYPES) else type(events).__name__
        raise InvalidOptionError(
            "simulate: events must be a sequence (or iterable) of events or callables "
            f"mission -> event, e.g. [TasksAppear(...), FailRandomAgent(seed=0)]; got {what}"
        )
    steps = list(islice(events, MAX_EVENTS + 1))
    if len(steps) > MAX_EVENTS:
        raise InvalidOptionError(
            f"simulate: events holds more than the limit of {MAX_EVENTS:,} events"
        )
    for i, step in enumerate(steps):
        if not (isinstance(step, _EVENT_TYPES) or callable(step)):
            raise InvalidOptionError(
                f"simulate: events[{i}] is {type(step).__name__} {step!r:.60}; each event is "
                "a TasksDone, TasksAppear, AgentFails or AgentJoins, or a callable "
                "mission -> event (e.g. DoneByRandomAgent)"
            )
    return steps


def check_simulate(
    problem: Problem,
    *,
    policies: Any = ("warm", "cold"),
    reference: Any = True,
    milp_options: Any = None,
    seed: Any = None,
    options: Mapping[str, Any] | None = None,
    where: str = "simulate",
) -> tuple[tuple[str, ...], dict[str, Any]]:
    """Every check :func:`simulate` makes of its arguments but ``events``, solving nothing.

    Parameters
    ----------
    problem, policies, reference, milp_options, seed
        As :func:`simulate`.
    options : mapping, optional
        :func:`simulate`'s ``**options``.
    where : str
        The caller, for the messages.

    Returns
    -------
    tuple of (tuple of str, dict)
        The policies, and the options of the reference and ``"milp"`` solves.

    Raises
    ------
    InvalidOptionError
        As :func:`simulate`.
    """
    w = where
    require_problem(w, problem)
    if isinstance(policies, str):
        raise InvalidOptionError(
            f"{w}: policies must be a sequence of policy names, e.g. ({policies!r},), "
            f"got the string {policies!r}"
        )
    try:
        names = tuple(islice(policies, len(POLICIES) + 1))  # more must repeat one
    except TypeError:
        raise InvalidOptionError(
            f"{w}: policies must be a sequence of policy names, got {policies!r:.60}"
        ) from None
    if not names:
        raise InvalidOptionError(
            f"{w}: policies is empty; give at least one of {', '.join(map(repr, POLICIES))}"
        )
    unknown = [n for n in names if not isinstance(n, str) or n not in POLICIES]
    if unknown:
        raise InvalidOptionError(
            f"{w}: unknown policies {', '.join(repr(n) for n in unknown)}; accepted: "
            f"{', '.join(map(repr, POLICIES))}"
        )
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InvalidOptionError(
            f"{w}: policies holds {', '.join(map(repr, twice))} more than once; give each once"
        )
    check_bool(w, "reference", reference)
    check_int(w, "seed", seed, minimum=0, allow_none=True)
    opts = dict(options or {})
    if "replan" in opts:
        raise InvalidOptionError(
            f"{w}: option replan is set by each of policies={names!r}; drop it"
        )
    given = options_mapping(w, "milp_options", milp_options)
    if given and not reference and "milp" not in names:
        raise InvalidOptionError(
            f"{w}: milp_options ({', '.join(sorted(given))}) are read only by the "
            "reference solves (reference=True) or the 'milp' policy; neither is asked for"
        )
    mopts = {"time_limit": 60.0, **given}
    if reference or "milp" in names:
        check_request("milp", mopts, f"{w} (milp_options)")
    for policy in names:  # every mission's own checks, before any is started
        Mission.check(problem, **_mission_kwargs(policy, mopts, seed, opts))
    return names, mopts


def _mission_kwargs(
    policy: str, mopts: dict[str, Any], seed: int | None, options: dict[str, Any]
) -> dict[str, Any]:
    mission_milp = mopts if policy == "milp" else None  # read by that policy only
    return {"replan": policy, "milp_options": mission_milp, "seed": seed, **options}


def simulate(
    problem: Problem,
    events: Iterable[Step],
    *,
    policies: Sequence[str] = ("warm", "cold"),
    reference: bool = True,
    milp_options: Mapping[str, Any] | None = None,
    world: Any = 0,
    seed: int | None = None,
    **options: Any,
) -> pd.DataFrame:
    """Run ``events`` on one mission per policy; a tidy table, one row per event and policy.

    Parameters
    ----------
    problem : Problem
        The world at the start (every policy starts from the same first CBBA allocation).
    events : iterable of Event or callable
        Events, or callables ``mission -> Event`` (e.g. :class:`DoneByRandomAgent`);
        at most :data:`MAX_EVENTS`. An iterator (a generator) is read once,
        up front, and every policy runs all of its events.
    policies : sequence of str
        Re-allocation policies (:data:`~mrta_opt.dynamic.POLICIES`), at
        least one, each once.
    reference : bool
        Solve each new problem exactly (``milp``) for ``optimum`` and ``eta``.
    milp_options : mapping, optional
        Options of those solves and of the ``"milp"`` policy's (default
        ``{"time_limit": 60}``); checked up front, and refused when neither
        reads them.
    world, seed
        Labels copied to every row (``seed``, an integer ``>= 0`` or
        ``None``, is also CBBA's message-loss seed).
    **options
        CBBA options (``bidder``, ``graph``, ``drop_prob``, ...); each
        policy's :class:`~mrta_opt.dynamic.Mission` checks them up front.

    Returns
    -------
    pandas.DataFrame
        Columns :data:`SCENARIO_COLUMNS`. ``lost`` counts tasks missing or
        duplicated in the allocation (0 by construction: it is verified);
        ``error`` names an event the mission refused (its row has no cost),
        e.g. a :class:`~mrta_opt.dynamic.DisconnectedTeamError` for a
        failure that cuts an explicit graph apart.

    Raises
    ------
    InvalidOptionError
        For an argument or option of the wrong type or out of range, an
        unknown or repeated policy, an entry of ``events`` that is neither
        an event nor a callable, or an option nothing would read, naming it
        (before anything is solved).
    CommunicationGraphError
        For a communication graph that is disconnected on ``problem``'s
        agents (before anything is solved).
    """
    policies, mopts = check_simulate(
        problem, policies=policies, reference=reference, milp_options=milp_options,
        seed=seed, options=options,
    )  # fmt: skip
    steps = _check_events(events)
    cache: dict[Problem, tuple[float, bool]] = {}

    def optimum(p: Problem) -> tuple[float, bool]:
        if p not in cache:
            sol = solve(p, "milp", **mopts)
            cache[p] = (sol.cost, sol.status == Status.OPTIMAL)
        return cache[p]

    rows: list[dict[str, Any]] = []
    for policy in policies:
        mission = Mission(problem, **_mission_kwargs(policy, mopts, seed, options))
        for i, step in enumerate(steps, start=1):
            event = step(mission) if callable(step) else step
            row: dict[str, Any] = {
                "world": world, "seed": seed, "step": i, "event": _label(event),
                "policy": policy, "error": None,
            }  # fmt: skip
            t0 = time.perf_counter()
            try:
                r = mission.apply(event)
            except MissionEventError as exc:
                row.update(error=f"{type(exc).__name__}: {exc}", wall_s=time.perf_counter() - t0)
                rows.append(row)
                continue
            p, sol = mission.problem, r.solution
            seen = [t for route in sol.routes for t in route]
            lost = (p.n_tasks - len(set(seen))) + (len(seen) - len(set(seen)))
            opt, proven = optimum(p) if reference else (math.nan, False)
            eta = 1.0 if sol.cost <= 0 else min(opt, sol.cost) / sol.cost
            row.update(
                n_agents=p.n_agents,
                n_tasks=p.n_tasks,
                cost=sol.cost,
                optimum=opt,
                proven=proven,
                eta=eta if reference else math.nan,
                rounds=r.iterations,
                messages=r.messages,
                wall_s=r.wall_s,
                status=sol.status.value,
                lost=lost,
            )
            rows.append(row)
    import pandas as pd  # the table needs the studies extra, the mission does not

    return pd.DataFrame(rows, columns=list(SCENARIO_COLUMNS))
