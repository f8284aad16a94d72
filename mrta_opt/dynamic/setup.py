"""The checks and setup of a mission's options, and its communication graph's connectivity.

::

    setup = mission_setup(problem, "cbba", "warm", options={"graph": "ring"})
    setup.engine, setup.adjacency, setup.milp_solve_options

:func:`mission_setup` is every check :class:`~mrta_opt.dynamic.Mission`
makes of its arguments (``Mission.check`` returns it), before anything is
allocated; :func:`check_connected` is the check of each event's next world
behind :class:`~mrta_opt.dynamic.DisconnectedTeamError`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mrta_opt.algorithms import check_request, get_method
from mrta_opt.consensus.engine import CbbaEngine
from mrta_opt.consensus.graphs import communication_graph
from mrta_opt.dynamic.events import DisconnectedTeamError, Event, World, short_repr
from mrta_opt.errors import CommunicationGraphError, InvalidGraphError, InvalidOptionError
from mrta_opt.problem import Problem, require_problem
from mrta_opt.registry import check_choice, check_int

__all__ = [
    "POLICIES",
    "MissionSetup",
    "check_connected",
    "mission_setup",
    "options_mapping",
]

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
    """Every check :class:`~mrta_opt.dynamic.Mission` makes of its arguments, allocating nothing.

    Parameters
    ----------
    problem, method, replan, max_iterations, milp_options
        As :class:`~mrta_opt.dynamic.Mission`.
    options : mapping, optional
        The method's options (``Mission``'s ``**options``).

    Returns
    -------
    MissionSetup
        The checked arguments, the CBBA engine and an explicit graph's adjacency.

    Raises
    ------
    InvalidOptionError
        As :class:`~mrta_opt.dynamic.Mission`: an option the mission would
        not use, or that the method refuses, naming it; a communication
        graph that is malformed (:class:`~mrta_opt.errors.InvalidGraphError`).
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


def check_connected(engine: CbbaEngine, world: World, event: Event) -> None:
    """:class:`DisconnectedTeamError` if ``world``'s agents could not reach consensus.

    ``engine`` is the mission's (its graph rule and ``comm_range``);
    ``world`` the one ``event`` leads to. A graph that cannot be
    disconnected (a named rule at its connecting radius) is not built.
    """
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
