"""Scenario runner: apply a sequence of events under several policies, one row per event.

::

    events = standard_events(problem, seed=0)   # done, +10 % tasks, failure, join, +10 %
    table = simulate(problem, events, policies=("warm", "cold"), graph="ring", drop_prob=0.2)

``eta`` is the new problem's optimum over the policy's cost (``milp``,
cached per problem: policies that see the same problem share one solve);
``proven`` says whether that optimum was proven within the time limit. The
event generators (``standard_events``, ``random_events``) live in
:mod:`mrta_opt.dynamic.generators`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping, Sequence
from itertools import islice
from typing import TYPE_CHECKING, Any

from mrta_opt.algorithms import check_request
from mrta_opt.dynamic.events import (
    AgentFails,
    AgentJoins,
    Event,
    MissionEventError,
    TasksAppear,
    TasksDone,
)
from mrta_opt.dynamic.generators import (
    MAX_EVENT_TASKS,
    MAX_EVENTS,
    DoneByRandomAgent,
    FailRandomAgent,
    Step,
    random_events,
    standard_events,
)
from mrta_opt.dynamic.generators import random_events_args as random_events_args
from mrta_opt.dynamic.mission import POLICIES, Mission
from mrta_opt.dynamic.setup import options_mapping
from mrta_opt.errors import InvalidOptionError
from mrta_opt.problem import Problem, require_problem
from mrta_opt.registry import check_bool, check_int
from mrta_opt.solution import Status
from mrta_opt.solve import solve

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

SCENARIO_COLUMNS = (
    "world", "seed", "step", "event", "policy", "n_agents", "n_tasks", "cost", "optimum",
    "proven", "eta", "rounds", "messages", "wall_s", "status", "lost", "error",
)  # fmt: skip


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
