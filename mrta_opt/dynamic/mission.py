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
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mrta_opt.algorithms import check_request, get_method
from mrta_opt.consensus.engine import CbbaEngine
from mrta_opt.consensus.graphs import communication_graph
from mrta_opt.consensus.state import AgentState
from mrta_opt.dynamic.events import (
    DisconnectedTeamError,
    Event,
    Transition,
    World,
    agent_order,
    short_repr,
    transition,
)
from mrta_opt.errors import CommunicationGraphError, InvalidGraphError, InvalidOptionError
from mrta_opt.problem import Problem, require_problem
from mrta_opt.registry import check_choice, check_int
from mrta_opt.routing import insertion_costs
from mrta_opt.solution import Solution, Status
from mrta_opt.solve import solve

__all__ = ["POLICIES", "Mission", "MissionSetup", "Replan", "mission_setup", "warm_state"]

POLICIES: tuple[str, ...] = ("warm", "partial_reset", "cold", "milp")
_ENGINE_OPTIONS = (
    "bidder", "graph", "drop_prob", "seed", "tie_eps", "patience", "comm_range",
    "release_reset", "bidder_options", "improve", "improve_rounds",
)  # fmt: skip
_MAX_ITERATIONS = 100  # the CBBA round cap by default (as ``solve``)


def options_mapping(where: str, name: str, value: Any) -> dict[str, Any]:
    """``value`` (a mapping of option names to values, or ``None``) as a new dict.

    Raises
    ------
    InvalidOptionError
        Naming ``where`` and ``name``, for anything but ``None`` or a
        mapping whose keys are all strings.
    """
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        shown = repr(value)
        shown = shown if len(shown) <= 60 else shown[:45] + "..." + shown[-12:]
        raise InvalidOptionError(
            f"{where}: {name} must be a mapping of option names to values (e.g. "
            f"{{'time_limit': 30}}) or None, got {type(value).__name__} {shown}"
        )
    bad = [k for k in value if not isinstance(k, str)]
    if bad:
        raise InvalidOptionError(f"{where}: {name} keys must be option names (str), got {bad[0]!r}")
    return dict(value)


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


def _may_disconnect(spec: Any, comm_range: float | None) -> bool:
    """Whether graph ``spec`` can be disconnected on some agents.

    An explicit graph (kept per agent as they fail and join) and
    ``"geometric"`` with a fixed ``comm_range`` can; the named rules
    (``"complete"``, ``"line"``, ``"ring"``, ``"star"``, ``"geometric"``
    at its connecting radius) cannot.
    """
    if spec is None or not isinstance(spec, str):
        return spec is not None
    return spec == "geometric" and comm_range is not None


def _graph_label(spec: Any, comm_range: float | None) -> str:
    if isinstance(spec, str):
        return f"graph={spec!r} with comm_range={comm_range:g}"
    return "the mission's explicit communication graph"


@dataclass(frozen=True)
class MissionSetup:
    """A mission's checked arguments, before its first allocation (see :func:`mission_setup`).

    Attributes
    ----------
    replan, method : str
        The policy and the method of the first allocation.
    max_iterations : int
        The consensus round cap of each CBBA run.
    milp_options : dict
        The ``milp_options`` given.
    options : dict
        The method's options given.
    milp_solve_options : dict
        The options of every ``"milp"`` solve (``milp_options``, and the
        method's options with ``method="milp"``).
    engine : CbbaEngine or None
        The engine (``method="cbba"``), built from the options.
    adjacency : ndarray of bool or None
        An explicit communication graph as an adjacency matrix (else ``None``).
    """

    replan: str
    method: str
    max_iterations: int
    milp_options: dict[str, Any]
    options: dict[str, Any]
    milp_solve_options: dict[str, Any]
    engine: CbbaEngine | None
    adjacency: np.ndarray | None


def mission_setup(
    problem: Problem,
    method: str = "cbba",
    replan: str = "warm",
    *,
    max_iterations: int | None = None,
    milp_options: Mapping[str, Any] | None = None,
    options: Mapping[str, Any] | None = None,
) -> MissionSetup:
    """Every check :class:`Mission` makes of its arguments, without allocating anything.

    Parameters
    ----------
    problem, method, replan, max_iterations, milp_options
        As :class:`Mission`.
    options : mapping, optional
        The method's options (``Mission``'s ``**options``).

    Returns
    -------
    MissionSetup
        The checked arguments, the CBBA engine and an explicit graph's adjacency.

    Raises
    ------
    InvalidOptionError
        As :class:`Mission`: an option the mission would not use, or that
        the method refuses, naming it; a communication graph that is
        malformed (:class:`~mrta_opt.errors.InvalidGraphError`).
    CommunicationGraphError
        For a communication graph that is disconnected on ``problem``'s agents.
    UnknownMethodError
        For a method that is not registered.
    """
    require_problem("Mission", problem)
    replan = check_choice("Mission", "replan", replan, POLICIES)
    if not isinstance(method, str):
        raise InvalidOptionError(
            f"Mission: method must be a method name (str), got {type(method).__name__}"
        )
    if method != "cbba":
        get_method(method)  # UnknownMethodError listing the methods
    if method != "cbba" and replan in ("warm", "partial_reset"):
        raise InvalidOptionError(
            f"Mission: replan={replan!r} warm-starts CBBA; with method={method!r} use "
            "replan='cold' or 'milp'"
        )
    if method != "cbba" and max_iterations is not None:
        raise InvalidOptionError(
            f"Mission: max_iterations caps CBBA's consensus rounds; method={method!r} "
            "does not use it"
        )
    rounds = check_int(
        "Mission", "max_iterations",
        _MAX_ITERATIONS if max_iterations is None else max_iterations, minimum=1,
    )  # fmt: skip
    assert rounds is not None
    given_milp = options_mapping("Mission", "milp_options", milp_options)
    opts = dict(options_mapping("Mission", "options", options))
    if given_milp and "milp" not in (method, replan):
        raise InvalidOptionError(
            f"Mission: milp_options ({', '.join(sorted(given_milp))}) are read only "
            f"with replan='milp' or method='milp', not with replan={replan!r}, "
            f"method={method!r}"
        )
    # the options of every "milp" solve (with method="milp", the method's options too)
    milp_solve = dict(given_milp)
    if method == "milp":
        both = sorted(set(given_milp) & set(opts))
        if both:
            raise InvalidOptionError(
                f"Mission: option(s) {', '.join(both)} given both in milp_options and as "
                "options of method 'milp'; give each once"
            )
        milp_solve.update(opts)
    if "milp" in (method, replan):
        label = "milp_options" if method != "milp" else "options of method 'milp'"
        check_request("milp", milp_solve, f"Mission ({label})")
    if method not in ("cbba", "milp"):
        check_request(method, opts, "Mission (options)")
    adjacency = None
    engine: CbbaEngine | None = None
    if method == "cbba":
        unknown = sorted(set(opts) - set(_ENGINE_OPTIONS))
        if unknown:
            raise InvalidOptionError(
                f"Mission: method 'cbba' does not take option(s) {', '.join(unknown)}; its "
                f"options are: {', '.join(sorted(_ENGINE_OPTIONS))}, max_iterations"
            )
        engine_opts = {"improve": "trade", "graph": "complete", **opts}
        engine = CbbaEngine(**engine_opts)
        spec = engine_opts["graph"]
        if _may_disconnect(spec, engine.comm_range):  # the others are connected by construction
            graph = communication_graph(spec, problem, comm_range=engine.comm_range)
            if not isinstance(spec, str):  # explicit: kept per agent
                adjacency = graph.adjacency.copy()
    return MissionSetup(
        replan=replan,
        method=method,
        max_iterations=rounds,
        milp_options=given_milp,
        options=opts,
        milp_solve_options=milp_solve,
        engine=engine,
        adjacency=adjacency,
    )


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
            self._check_connected(step.world, event)
        if self.replan == "milp":
            method, cold = "milp", True
        else:
            method, cold = self.method, self.replan == "cold"
        result, world = self._allocate(step, method, cold=cold, event=event)
        self._world = world  # commit only once the new allocation is verified
        self.history.append(result)
        return result

    def _check_connected(self, world: World, event: Event) -> None:
        """:class:`DisconnectedTeamError` if ``world``'s agents could not reach consensus."""
        engine = self._engine
        assert engine is not None
        spec = engine.graph_spec if world.adjacency is None else world.adjacency
        if not _may_disconnect(spec, engine.comm_range):
            return
        try:
            communication_graph(spec, world.problem, comm_range=engine.comm_range)
        except InvalidGraphError:
            raise
        except CommunicationGraphError as exc:
            ids = world.agent_ids.tolist()
            shown = str(ids) if len(ids) <= 20 else f"{ids[:20]} ... ({len(ids)} agents)"
            raise DisconnectedTeamError(
                f"{short_repr(event)} disconnects {_graph_label(spec, engine.comm_range)}: "
                f"{exc} (components by position among the agents left, {shown}); the "
                "event is refused and the mission keeps its state"
            ) from None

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
