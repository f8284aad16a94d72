"""Dynamic missions: tasks appear and get done, agents fail and join; warm re-allocation.

::

    from mrta_opt.dynamic import Mission, TasksAppear, TasksDone, AgentFails, AgentJoins

    m = Mission(problem, method="cbba", replan="warm", graph="ring")  # first allocation
    r = m.apply(TasksDone(agent=2, count=1))     # agent 2 did its first task, stands there
    r = m.apply(TasksAppear(tasks=[[3.0, 4.0]]))
    r = m.apply(AgentFails(agent=5))             # its unfinished tasks are re-allocated
    r = m.apply(AgentJoins(start=[1.0, 2.0]))
    r.solution.routes, r.iterations, r.messages, r.info

Re-allocation drives the one :class:`~mrta_opt.consensus.CbbaEngine`,
warm-started from the surviving bundles (``CbbaEngine.reset(problem,
warm=state)``); see :mod:`mrta_opt.dynamic.mission` for the policies and
:mod:`mrta_opt.dynamic.scenario` for the scenario runner
(:mod:`mrta_opt.dynamic.generators` for its event sequences,
:mod:`mrta_opt.dynamic.setup` for a mission's option checks).
"""

from mrta_opt.dynamic.events import (
    AgentFails,
    AgentJoins,
    DisconnectedTeamError,
    Event,
    InfeasibleMissionError,
    InvalidEventError,
    MissionEventError,
    TasksAppear,
    TasksDone,
    UnknownAgentError,
    World,
)
from mrta_opt.dynamic.generators import (
    MAX_EVENT_TASKS,
    MAX_EVENTS,
    DoneByRandomAgent,
    FailRandomAgent,
    random_events,
    standard_events,
)
from mrta_opt.dynamic.mission import POLICIES, Mission, Replan, warm_state
from mrta_opt.dynamic.scenario import SCENARIO_COLUMNS, simulate

__all__ = [
    "MAX_EVENTS",
    "MAX_EVENT_TASKS",
    "POLICIES",
    "SCENARIO_COLUMNS",
    "AgentFails",
    "AgentJoins",
    "DisconnectedTeamError",
    "DoneByRandomAgent",
    "Event",
    "FailRandomAgent",
    "InfeasibleMissionError",
    "InvalidEventError",
    "Mission",
    "MissionEventError",
    "Replan",
    "TasksAppear",
    "TasksDone",
    "UnknownAgentError",
    "World",
    "random_events",
    "simulate",
    "standard_events",
    "warm_state",
]
