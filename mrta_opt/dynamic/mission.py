"""A mission: one allocation kept up to date through events, on the one CBBA engine.

::

    m = Mission(problem, replan="warm", graph="ring", drop_prob=0.2, seed=1)
    r = m.apply(TasksAppear(tasks=[[3.0, 4.0]]))
    r.solution.routes, r.iterations, r.messages, r.info

Re-allocation policies (``replan``):

``"warm"`` (default)
    :class:`~mrta_opt.consensus.CbbaEngine` is reset *from the surviving
    bundles*: every agent keeps what it holds, with the winning bid and the
    timestamps of the last run (shifted so that the new rounds are news);
    new tasks and a failed agent's tasks are free; a newcomer knows nothing.
    Consensus then runs as usual (held tasks stay valid until someone
    outbids them), then Phase 3 (trading) from the new allocation.
``"partial_reset"``
    As ``warm``, but each agent first releases its bundle from the first
    *affected* task on (CBBA-PR): the first bundle position ``k`` where a
    freed task, or a task the newcomer could reach, would add less distance
    than ``bundle[k]`` added to the path of ``bundle[:k]``. A
    :class:`TasksDone` affects no bundle (the rest of the route is still
    the plan).
``"cold"``
    The engine from empty bundles on the new problem: what
    ``solve(m.problem, "cbba", **options)`` returns.
``"milp"``
    The exact MILP on the new problem (the reference for eta); no rounds or
    messages.

Every round and message of a re-allocation is counted (both phases). The
event itself is assumed known to the agents it concerns (a failure is
detected by the survivors, a newcomer announces itself) and is not counted
as a message.

The checks of a mission's options (:func:`~mrta_opt.dynamic.setup.mission_setup`)
and of each event's communication graph live in :mod:`mrta_opt.dynamic.setup`.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mrta_opt.consensus.state import AgentState
from mrta_opt.dynamic.events import Event, Transition, World, agent_order, transition
from mrta_opt.dynamic.setup import POLICIES, MissionSetup, check_connected, mission_setup
from mrta_opt.problem import Problem
from mrta_opt.routing import insertion_costs
from mrta_opt.solution import Solution, Status
from mrta_opt.solve import solve

__all__ = ["POLICIES", "Mission", "MissionSetup", "Replan", "mission_setup", "warm_state"]


@dataclass(frozen=True)
class Replan:
    """What one event's re-allocation gave.

    Attributes
    ----------
    event : Event or None
        The event (``None`` for the first allocation).
    solution : Solution
        Verified against the new ``Mission.problem``.
    iterations, messages : int
        Rounds and messages of the re-allocation (consensus and Phase 3).
    wall_s : float
        Wall time of the re-allocation.
    policy : str
        The policy used.
    info : dict
        The engine's accounting (``consensus_rounds``, ``trades``, ...) plus
        ``freed`` (tasks no agent held), ``released`` (tasks agents let go
        before consensus: ``partial_reset``) and ``kept`` (tasks held when
        consensus started).
    """

    event: Event | None
    solution: Solution
    iterations: int
    messages: int
    wall_s: float
    policy: str
    info: dict[str, Any] = field(default_factory=dict)


def warm_state(
    problem: Problem,
    world: World,
    release: dict[int, int] | None = None,
    newcomer: int | None = None,
) -> AgentState:
    """The CBBA state the engine starts from after an event (see ``CbbaEngine.reset``).

    Agent ``i`` holds its route of ``world`` (bundle order: highest winning
    bid first) and every agent believes the current allocation, each task
    with its winning bid (``world.bids``); timestamps are ``world.clock``.
    ``release[i] = k``: agent ``i`` lets go of its bundle from position
    ``k`` on (its own view forgets those tasks). ``newcomer``: this agent
    knows no allocation yet.
    """
    st = AgentState.empty(problem)
    n_a = problem.n_agents
    owner = np.full(problem.n_tasks, -1, dtype=np.intp)
    for a, r in enumerate(world.routes):
        owner[list(r)] = a
    held = owner >= 0
    st.y[:, held] = world.bids[held]
    st.z[:, held] = owner[held]
    st.s[:] = world.clock
    for a in range(n_a):
        order = agent_order(world, a)
        k = len(order) if release is None else release.get(a, len(order))
        for t in order[k:]:
            st.y[a, t], st.z[a, t] = 0.0, -1
        order = order[:k]
        st.bundle[a, : len(order)] = order
        path = [t for t in world.routes[a] if t in set(order)]
        st.path[a, : len(path)] = path
        st.length[a] = len(path)
        st.in_bundle[a, order] = True
    if newcomer is not None:
        st.y[newcomer], st.z[newcomer] = 0.0, -1
    st.truncate(problem, np.arange(n_a), st.length.copy())  # derived arrays from the paths
    return st


def affected_positions(problem: Problem, world: World, step: Transition) -> dict[int, int]:
    """Per agent, the first bundle position the event affects (CBBA-PR; module docstring)."""
    freed = np.array(step.freed, dtype=np.intp)
    out: dict[int, int] = {}
    for a in range(problem.n_agents):
        order = agent_order(world, a)
        for k, task in enumerate(order):
            prefix = set(order[:k])
            path = [t for t in world.routes[a] if t in prefix]
            delta, _ = insertion_costs(problem, [path], [a])
            own = delta[0, task]
            rival = delta[0, freed].min() if freed.size else np.inf
            if step.newcomer is not None and step.newcomer != a:
                rival = min(rival, float(problem.agent_task_dist[step.newcomer, task]))
            if rival < own:
                out[a] = k
                break
    return out


class Mission:
    """An allocation that follows the mission's events (see the module docstring).

    Parameters
    ----------
    problem : Problem
        The world at the start.
    method : str
        ``"cbba"`` (default), the method of the first allocation, as
        ``solve`` runs it. Another registered method (e.g. ``"greedy"``) is
        allowed with ``replan="cold"`` or ``"milp"`` only.
    replan : {"warm", "partial_reset", "cold", "milp"}
        How each event re-allocates.
    max_iterations : int, optional
        Consensus round cap of each CBBA run (as ``solve``; default 100).
        ``method="cbba"`` only: another method has no rounds to cap.
    milp_options : mapping, optional
        Options of the ``"milp"`` re-solves (e.g. ``{"time_limit": 30}``):
        only with ``replan="milp"`` or ``method="milp"``, where nothing
        else would read them.
    **options
        The method's options (for ``cbba``: ``bidder``, ``graph``,
        ``drop_prob``, ``seed``, ..., ``improve`` default ``"trade"``).
        With ``method="milp"``, they and ``milp_options`` together are the
        options of every MILP solve (an option given in both is refused).

    Raises
    ------
    InvalidOptionError
        For an option the mission would not use, or that the method
        refuses, naming it (checked before the first allocation, by
        :func:`mission_setup`).
    CommunicationGraphError
        For a communication graph that is disconnected on the first agents.
    UnknownMethodError
        For a method that is not registered.

    Attributes
    ----------
    problem : Problem
        The current problem (tasks done removed, starts moved, per-agent
        ``capacities`` once an agent has done tasks).
    task_ids, agent_ids : ndarray of int
        Stable identifiers of the current tasks / agents: the original
        indices, then consecutive new ones for tasks that appear and agents
        that join. Events name agents by these identifiers.
    solution : Solution
        The current allocation.
    history : list of Replan
        The first allocation and one entry per applied event.
    """

    def __init__(
        self,
        problem: Problem,
        method: str = "cbba",
        replan: str = "warm",
        *,
        max_iterations: int | None = None,
        milp_options: Mapping[str, Any] | None = None,
        **options: Any,
    ) -> None:
        setup = mission_setup(
            problem, method, replan,
            max_iterations=max_iterations, milp_options=milp_options, options=options,
        )  # fmt: skip
        self.replan = setup.replan
        self.method = setup.method
        self.max_iterations = setup.max_iterations
        self.milp_options = setup.milp_options
        self.options = setup.options
        self._milp_opts = setup.milp_solve_options
        self._engine = setup.engine
        adjacency = setup.adjacency
        n_a, n_t = problem.n_agents, problem.n_tasks
        self._world = World(
            problem=problem,
            task_ids=np.arange(n_t, dtype=np.intp),
            agent_ids=np.arange(n_a, dtype=np.intp),
            routes=((),) * n_a,
            bids=np.zeros(n_t),
            clock=np.zeros((n_a, n_a)),
            adjacency=adjacency,
            next_task_id=n_t,
            next_agent_id=n_a,
        )
        first, self._world = self._allocate(Transition(self._world), self.method, cold=True)
        self.history: list[Replan] = [first]

    @staticmethod
    def check(
        problem: Problem,
        method: str = "cbba",
        replan: str = "warm",
        *,
        max_iterations: int | None = None,
        milp_options: Mapping[str, Any] | None = None,
        **options: Any,
    ) -> MissionSetup:
        """Every check the constructor makes of these arguments, allocating nothing.

        Parameters
        ----------
        problem, method, replan, max_iterations, milp_options, **options
            As the constructor's.

        Returns
        -------
        MissionSetup
            The checked arguments (see :func:`mission_setup`).

        Raises
        ------
        InvalidOptionError, CommunicationGraphError, UnknownMethodError
            As the constructor.
        """
        return mission_setup(
            problem, method, replan,
            max_iterations=max_iterations, milp_options=milp_options, options=options,
        )  # fmt: skip

    # -- state ---------------------------------------------------------------
    @property
    def problem(self) -> Problem:
        """The current problem."""
        return self._world.problem

    @property
    def task_ids(self) -> np.ndarray:
        """Stable identifier of each current task."""
        return self._world.task_ids.copy()

    @property
    def agent_ids(self) -> np.ndarray:
        """Stable identifier of each current agent."""
        return self._world.agent_ids.copy()

    @property
    def world(self) -> World:
        """The whole state between events (problem, ids, routes, bids, timestamps)."""
        return self._world

    @property
    def solution(self) -> Solution:
        """The current verified allocation."""
        return self.history[-1].solution

    # -- events ----------------------------------------------------------------
    def apply(self, event: Event) -> Replan:
        """Apply ``event`` and re-allocate by the mission's policy.

        Raises
        ------
        MissionEventError
            (:class:`~mrta_opt.dynamic.UnknownAgentError`,
            :class:`~mrta_opt.dynamic.InvalidEventError`,
            :class:`~mrta_opt.dynamic.InfeasibleMissionError`,
            :class:`~mrta_opt.dynamic.DisconnectedTeamError`) for an event
            that cannot happen; the mission's state is then unchanged. An
            event that leaves a consensus policy (``warm``,
            ``partial_reset``, ``cold``) with a disconnected communication
            graph (an explicit graph whose cut vertex fails, ``"geometric"``
            with a fixed ``comm_range`` that an agent leaves) raises
            :class:`~mrta_opt.dynamic.DisconnectedTeamError`; the
            centralised ``"milp"`` policy reads no graph and takes it.
        """
        step = transition(self._world, event)
        if self._engine is not None and self.replan != "milp":
            check_connected(self._engine, step.world, event)
        if self.replan == "milp":
            method, cold = "milp", True
        else:
            method, cold = self.method, self.replan == "cold"
        result, world = self._allocate(step, method, cold=cold, event=event)
        self._world = world  # commit only once the new allocation is verified
        self.history.append(result)
        return result

    def _allocate(
        self, step: Transition, method: str, *, cold: bool, event: Event | None = None
    ) -> tuple[Replan, World]:
        world, problem = step.world, step.world.problem
        t0 = time.perf_counter()
        info: dict[str, Any] = {"freed": len(step.freed), "released": 0, "kept": 0}
        if problem.n_tasks == 0:
            routes, status, iters, msgs = ((),) * problem.n_agents, Status.OPTIMAL, 0, 0
            bids, clock = world.bids, world.clock
        elif method == "cbba":
            engine = self._engine
            assert engine is not None
            if world.adjacency is not None:
                engine.graph_spec = world.adjacency
            warm = None
            if not cold:
                release = None
                if self.replan == "partial_reset":
                    release = affected_positions(problem, world, step)
                warm = warm_state(problem, world, release, step.newcomer)
                info["kept"] = int(warm.length.sum())
                info["released"] = sum(len(r) for r in world.routes) - info["kept"]
            res = engine.reset(problem, warm=warm).run(self.max_iterations)
            routes, status, iters, msgs = res.routes, res.status, res.iterations, res.messages
            info.update(res.info)
            bids = np.maximum(engine.state.y.max(axis=0), 0.0)
            clock = engine.state.s - float(engine.round)
        else:
            opts = self._milp_opts if method == "milp" else self.options
            sol = solve(problem, method, **opts)
            routes, status, iters, msgs = sol.routes, sol.status, sol.iterations, sol.messages
            info.update(sol.info, bound=sol.bound)
            bids, clock = np.zeros(problem.n_tasks), np.zeros_like(world.clock)
        wall = time.perf_counter() - t0
        policy = "initial" if event is None else self.replan
        solution = Solution.from_routes(
            problem,
            routes,
            status,
            method=method if method != "cbba" else f"cbba:{policy}",
            iterations=iters,
            messages=msgs,
            runtime_s=wall,
            info=dict(info),
        )
        solution.verify(problem)
        new_world = World(
            problem=problem,
            task_ids=world.task_ids,
            agent_ids=world.agent_ids,
            routes=solution.routes,
            bids=bids,
            clock=clock,
            adjacency=world.adjacency,
            next_task_id=world.next_task_id,
            next_agent_id=world.next_agent_id,
            failed=world.failed,
        )
        replan = Replan(event, solution, int(iters or 0), int(msgs or 0), wall, policy, info)
        return replan, new_world
