"""The step-wise CBBA engine: one object for ``solve``, learned bidders and training.

::

    engine = CbbaEngine(bidder="warped", graph="complete")
    engine.reset(problem)
    while not engine.converged and engine.round < 100:
        result = engine.step()            # or engine.step(bids=policy(engine.observe()))
    result = engine.result()              # routes, status, iterations, messages, info

``run`` wraps that loop. A round is Phase 1 (every agent builds its
bundle from its own view) then Phase 2 (one synchronous message exchange
over the communication graph, then release of outbid tasks).

With ``improve="route"`` or ``"trade"`` a run goes on with Phase 3
(:mod:`mrta_opt.consensus.trading`) once consensus has converged (or has
been ended by ``run``'s cap or :meth:`CbbaEngine.start_improvement`): agents
re-order their routes and trade tasks with their neighbours, one round per
``step()``, until a local optimum or ``improve_rounds``. A Phase-3 round makes
no bid requests and returns a :class:`TradeStepResult` (a consensus round a
:class:`StepResult`); ``engine.done`` tells when the whole run is over::

    engine = CbbaEngine(improve="trade")
    engine.reset(problem)
    while not engine.done and engine.round < 200:
        engine.step()
"""

from __future__ import annotations

from collections.abc import Generator
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mrta_opt.bidders import (
    Bidder,
    Bids,
    LocalView,
    as_bids,
    bid_scale,
    make_bidder,
    run_bidder,
)
from mrta_opt.consensus.allocation import bundle_owners, final_routes
from mrta_opt.consensus.bid_report import MESSAGES, bid_report, hear_runner_up, message_bytes
from mrta_opt.consensus.graphs import (
    CommGraph,
    GraphSpec,
    check_graph_options,
    communication_graph,
)
from mrta_opt.consensus.options import check_patience, check_round_cap, check_tie_eps
from mrta_opt.consensus.phase1 import bundle_steps, drive
from mrta_opt.consensus.phase2 import exchange, exchange_complete, release_outbid
from mrta_opt.consensus.results import CbbaResult, StepResult, TradeStepResult
from mrta_opt.consensus.state import AgentState, check_warm_state
from mrta_opt.consensus.table import DEFAULT_EPS
from mrta_opt.consensus.trading import IMPROVE_MODES, Improver, check_improve_options
from mrta_opt.consensus.trading.options import (
    check_improve_messages,
    check_improve_rounds,
)
from mrta_opt.errors import InvalidOptionError
from mrta_opt.problem import Problem, require_problem
from mrta_opt.registry import check_choice, check_int, check_number
from mrta_opt.solution import Status

__all__ = ["CbbaEngine"]


class CbbaEngine:
    """Consensus-Based Bundle Algorithm over agent-local state arrays.

    Parameters
    ----------
    bidder : str or Bidder
        A name from :func:`mrta_opt.bidders.available_bidders` (default
        ``"warped"``) or any :class:`~mrta_opt.bidders.Bidder`. A bidder
        whose ``message`` is ``"bid_report"`` makes every consensus message
        carry the bid report (:mod:`mrta_opt.consensus.bid_report`); one
        that defines ``message_for(problem)`` chooses the message world by
        world. The result's ``info`` gives the ``message`` and the bytes
        sent in consensus (``consensus_message_bytes``).
    graph : str, networkx.Graph, array or None
        Communication graph (see :func:`communication_graph`); default complete.
    drop_prob : float
        Probability that each directed message is lost in a round.
    seed : int, optional
        Seed of the message-loss draws.
    tie_eps : float
        Bids within ``tie_eps * bid_scale(bidder, problem.diagonal)`` of each other
        tie; ties go to the lower agent index. At least 0 and below
        :data:`~mrta_opt.consensus.options.MAX_TIE_EPS` (a whole bid scale).
        For the distance bidders (``warped``, ``marginal``, ``path_time``)
        this is relative to the mission scale, so results do not depend on
        the units; for other bidders it is absolute unless they define
        ``bid_scale``.
    patience : int, optional
        Quiet rounds needed to declare convergence; default the graph's
        diameter (at least 1), the rounds news needs to cross the network.
        At most :data:`~mrta_opt.consensus.options.MAX_ROUNDS`, and refused by
        :meth:`run` above its ``max_iterations``.
    comm_range : float, optional
        Radius of the ``"geometric"`` graph.
    release_reset : {"own", "all"}
        Which released bundle tasks an outbid agent resets in its own view:
        those it still believes it wins (default, as the reference MATLAB
        CBBA) or all after the first outbid one (the paper's equations); see
        :func:`~mrta_opt.consensus.phase2.release_outbid`.
    bidder_options : dict, optional
        Constructor options of a bidder given by name.
    improve : {"none", "route", "trade", "search"}
        Phase 3 after consensus (:mod:`mrta_opt.consensus.trading`): nothing
        (default: the consensus routes, exactly), each agent re-orders its own
        route, re-orders and trades tasks with its neighbours (in pairs and
        in groups), or also searches its neighbourhood by ruin-and-recreate.
    improve_rounds : int, optional
        Round cap of Phase 3 (default ``None``:
        :data:`~mrta_opt.consensus.trading.options.DEFAULT_IMPROVE_ROUNDS`,
        100); refused with ``improve="none"``, which runs no Phase 3.
    improve_messages : int, optional
        Phase-3 message budget (see :class:`~mrta_opt.consensus.trading.Improver`);
        refused with ``improve="none"`` or ``"route"``, which send no message.
    improve_options : dict, optional
        ``chains`` (bool, default True), ``chain_tasks``, ``attempts`` and
        ``patience`` (the neighbourhood search of ``"search"``); a key the
        ``improve`` mode ignores is refused, see
        :func:`~mrta_opt.consensus.trading.check_improve_options`.
    """

    def __init__(
        self,
        bidder: str | Bidder | None = None,
        graph: GraphSpec = None,
        *,
        drop_prob: float = 0.0,
        seed: int | None = None,
        tie_eps: float = DEFAULT_EPS,
        patience: int | None = None,
        comm_range: float | None = None,
        release_reset: str = "own",
        bidder_options: dict[str, Any] | None = None,
        improve: str = "none",
        improve_rounds: int | None = None,
        improve_messages: int | None = None,
        improve_options: dict[str, Any] | None = None,
    ) -> None:
        w = "cbba"
        improve = check_choice(w, "improve", improve, IMPROVE_MODES)
        rounds = check_improve_rounds(improve_rounds, improve)
        self.improve_messages = check_improve_messages(improve_messages, improve)
        self.improve_options = check_improve_options(improve_options, improve)
        drop_prob = check_number(w, "drop_prob", drop_prob, low=0.0, high=1.0, high_open=True)
        tie_eps = check_tie_eps(tie_eps)
        patience = check_patience(patience)
        seed = check_int(w, "seed", seed, minimum=0, allow_none=True)
        if comm_range is not None:
            comm_range = check_number(w, "comm_range", comm_range, low=0.0)
        release_reset = check_choice(w, "release_reset", release_reset, ("own", "all"))
        check_graph_options(graph, comm_range)
        if bidder_options is not None and not (
            isinstance(bidder_options, dict) and all(isinstance(k, str) for k in bidder_options)
        ):
            raise InvalidOptionError(
                f"cbba: option bidder_options={bidder_options!r} is invalid; accepted: None "
                "or a dict of the named bidder's constructor options"
            )
        self._bidder: Bidder = make_bidder(bidder, **(bidder_options or {}))
        message = getattr(self._bidder, "message", "standard")
        #: the consensus message: ``"standard"`` or ``"bid_report"`` (the bidder's
        #: ``message``; after ``reset``, its ``message_for`` the world, if it has one)
        self.message: str = _checked_message(self._bidder, message)
        #: the bidder of the current run: after ``reset``, the per-run copy (see run_bidder)
        self.bidder: Bidder = self._bidder
        self.graph_spec = graph
        self.drop_prob = float(drop_prob)
        self.seed = seed
        self.tie_eps = float(tie_eps)
        self.comm_range = comm_range
        self.release_reset = release_reset
        self._patience_opt = patience
        self.improve = improve
        #: the Phase-3 round cap (100 unless given)
        self.improve_rounds = rounds
        self._problem: Problem | None = None
        self._improver: Improver | None = None

    # -- lifecycle --------------------------------------------------------
    def reset(self, problem: Problem, warm: AgentState | None = None) -> CbbaEngine:
        """Start over on ``problem`` (empty bundles, round 0); returns ``self``.

        ``warm``: start consensus from this state instead of empty bundles (a
        warm start, e.g. the surviving bundles of a mission after an event,
        see :mod:`mrta_opt.dynamic`). It must be shaped for ``problem``
        (``n_agents`` rows, ``n_tasks`` columns, ``max_route_length`` bundle
        slots) and is copied; its timestamps must not exceed 0, so that
        every round of this run (1, 2, ...) is news (a later one is refused,
        see :func:`~mrta_opt.consensus.state.check_warm_state`). Rounds and
        messages are counted from 0 as in any run.

        The tie tolerance used on this world is ``eps = tie_eps *
        bid_scale(bidder, scale)``: relative to the mission scale for the
        distance bidders, so the same world in other units runs the same
        auction (see :func:`~mrta_opt.bidders.bid_scale`). The run bids with
        :func:`~mrta_opt.bidders.run_bidder` of the bidder given (its own copy
        for a bidder with memory), so one bidder object can serve many engines.
        """
        self._problem = require_problem("CbbaEngine.reset", problem)
        self.graph: CommGraph = communication_graph(
            self.graph_spec, problem, comm_range=self.comm_range
        )
        self.patience = self._patience_opt or max(1, self.graph.diameter)
        self.state = AgentState.empty(problem) if warm is None else check_warm_state(problem, warm)
        self.scale = problem.diagonal
        # a run bids with its own copy of the bidder (its memory), so one bidder serves many runs
        self.bidder = run_bidder(self._bidder, problem.n_agents, problem.n_tasks)
        message_for = getattr(self._bidder, "message_for", None)
        if callable(message_for):
            self.message = _checked_message(self._bidder, message_for(problem))
        self.eps = self.tie_eps * bid_scale(self.bidder, self.scale)
        self.round = 0
        self.messages = 0
        self.bytes_sent = 0
        self.delivered = 0
        self.quiet_rounds = 0
        self.converged = False
        self.history: list[StepResult | TradeStepResult] = []
        self._rng = np.random.default_rng(self.seed)
        self._improver = None
        self._consensus_info: dict[str, Any] = {}
        self.consensus_rounds = 0
        self.consensus_messages = 0
        self._fast = self.graph.is_complete and self.drop_prob == 0.0
        return self

    @property
    def problem(self) -> Problem:
        """The world being solved."""
        if self._problem is None:
            raise RuntimeError("call reset(problem) first")
        return self._problem

    # -- observation -------------------------------------------------------
    def observe(self, agents: ArrayLike | None = None) -> LocalView:
        """The local view of ``agents`` (default all) as a bidder would get it now."""
        p = self.problem
        rows = np.arange(p.n_agents) if agents is None else np.asarray(agents).reshape(-1)
        if rows.size == 0:
            rows = rows.astype(np.intp)  # no agents: an empty view
        if np.ndim(agents) > 1 or rows.dtype.kind not in "iu" or not (
            rows.size == 0 or (0 <= rows.min() and rows.max() < p.n_agents)
        ):
            raise InvalidOptionError(f"observe: agents must be indices in 0..{p.n_agents - 1}, "
                                     f"got {agents!r}")  # fmt: skip
        return LocalView(p, self.state, rows, round=self.round + 1, step=0, scale=self.scale)

    def agreed(self) -> bool:
        """All agents hold identical winning bids and winners."""
        s = self._state()
        y, z = s.y, s.z
        return bool((y == y[:1]).all() and (z == z[:1]).all())

    def assignment(self) -> NDArray[np.intp]:
        """Lowest agent holding each task in its bundle (``-1``: none)."""
        return bundle_owners(self._state())[0]

    def paths(self) -> tuple[tuple[int, ...], ...]:
        """Every agent's current path (may conflict before convergence)."""
        s = self._state()
        return tuple(tuple(int(t) for t in s.path[i, : s.length[i]]) for i in range(s.length.size))

    def _state(self) -> AgentState:
        """The agents' state, once ``reset`` has made one."""
        _ = self.problem  # raises before reset
        return self.state

    # -- phase 3 -----------------------------------------------------------------
    @property
    def improving(self) -> bool:
        """Phase 3 has started: ``step()`` runs trading rounds."""
        return self._improver is not None

    @property
    def improver(self) -> Improver | None:
        """The Phase-3 state (routes, caches, trades), once started."""
        return self._improver

    @property
    def done(self) -> bool:
        """The run is over: consensus converged and Phase 3 (if any) at its end.

        Phase 3 ends at a local optimum or after ``improve_rounds`` rounds.
        Without ``improve`` this is ``converged``.
        """
        if self.improve == "none":
            return self.converged
        imp = self._improver
        return imp is not None and (imp.quiet or imp.rounds >= self.improve_rounds)

    def start_improvement(self) -> None:
        """End consensus now and start Phase 3 on its valid allocation.

        Called by ``run`` after consensus converged or was capped, and by
        ``step`` after convergence; call it yourself to cap consensus when
        driving ``step``. Does nothing when Phase 3 has started or
        ``improve="none"``.
        """
        if self._improver is not None or self.improve == "none":
            return
        routes, info = final_routes(self.problem, self.state)
        self._consensus_info = info
        self.consensus_rounds = self.round
        self.consensus_messages = self.messages
        self._improver = Improver(
            self.problem, self.graph, routes, self.improve, self._rng, self.drop_prob, self.scale,
            messages=self.improve_messages, seed=self.seed, **self.improve_options,
        )  # fmt: skip

    def _improve_step(self) -> TradeStepResult:
        imp = self._improver
        assert imp is not None
        before = [list(r) for r in imp.routes]
        cost_before = imp.cost()
        rep = imp.round()
        self.round += 1
        self.messages += rep.messages
        self.delivered += rep.delivered
        if imp.quiet:
            status = imp.status
        elif imp.rounds >= self.improve_rounds:
            status = "round_cap"
        else:
            status = "trading"
        cost = imp.cost()
        result = TradeStepResult(
            round=self.round,
            improve_round=imp.rounds,
            trades=tuple(rep.trades),
            messages=rep.messages,
            delivered=rep.delivered,
            routes=tuple(tuple(r) for r in imp.routes),
            changed=np.array([old != new for old, new in zip(before, imp.routes)], dtype=bool),
            cost=cost,
            cost_change=cost - cost_before,
            status=status,
        )
        self.history.append(result)
        return result

    # -- one round -----------------------------------------------------------
    def step(self, bids: Bids | ArrayLike | None = None) -> StepResult | TradeStepResult:
        """Run one round: Phase 1 for every agent, then Phase 2; or a Phase-3 round.

        Once consensus has converged (or :meth:`start_improvement` was
        called) with ``improve`` set, a step is one round of Phase 3 instead
        (no bid requests; ``bids`` given to it are refused).

        Parameters
        ----------
        bids : Bids or array, shape (n_agents, n_tasks), optional
            Bids to use this round instead of the engine's bidder (e.g. a
            policy's actions, computed from :meth:`observe`); they are not
            recomputed after insertions.

        Returns
        -------
        StepResult or TradeStepResult
            A consensus round's :class:`StepResult` (picks, conflicts,
            agreement, convergence), or a Phase-3 round's
            :class:`TradeStepResult` (trades, messages, routes, cost change,
            status); ``result.phase`` is ``"consensus"`` or ``"improve"``.
        """
        return drive(self._round(bids, self.bidder), self.bidder.bid)

    def step_requests(
        self, bids: Bids | ArrayLike | None = None
    ) -> Generator[LocalView, Bids | ArrayLike, StepResult | TradeStepResult]:
        """One round as a coroutine: yields every bid request, receives its bids.

        ``step()`` answers the requests with the engine's bidder; a caller
        can answer them itself, e.g. :func:`~mrta_opt.consensus.step_many`
        answers the requests of many engines in one batch. Each request is
        the :class:`~mrta_opt.bidders.LocalView` a bidder would get, and the
        answer anything a bidder may return. The generator's return value
        (``StopIteration.value``) is the round's :class:`StepResult`. A
        Phase-3 round yields no request: the coroutine returns its
        :class:`TradeStepResult` at once.
        """
        return self._round(bids, "the answer to a CbbaEngine.step_requests request")

    def _round(
        self, bids: Bids | ArrayLike | None, who: object
    ) -> Generator[LocalView, Bids | ArrayLike, StepResult | TradeStepResult]:
        """One round as a coroutine; ``who`` answers its requests (named when they are bad)."""
        if self.improve != "none" and (self.converged or self._improver is not None):
            if bids is not None:
                raise InvalidOptionError(
                    "CbbaEngine.step: bids are given in a Phase-3 round, which takes none "
                    "(consensus has ended; call step() without bids)"
                )
            self.start_improvement()
            return self._improve_step()
        p, s = self.problem, self.state
        n_a, n_t = p.n_agents, p.n_tasks
        fixed = None
        if bids is not None:
            fixed = as_bids(bids, (n_a, n_t), bidder="bids given to CbbaEngine.step", check=False)
        y0, z0, b0 = s.y.copy(), s.z.copy(), s.bundle.copy()
        self.round += 1
        added, picks = yield from bundle_steps(
            p, s, round_=self.round, scale=self.scale, eps=self.eps, fixed=fixed,
            recompute=fixed is None and bool(self.bidder.recompute),
            who=who if fixed is None else "bids given to CbbaEngine.step",
            record_bids=self.message == "bid_report",
        )  # fmt: skip
        report = bid_report(p, s) if self.message == "bid_report" else None
        sent = self.graph.n_directed_edges
        if self._fast:
            delivered = sent
            mask = self.graph.adjacency
            exchange_complete(s, float(self.round), self.eps)
        else:
            mask = self.graph.adjacency.copy()
            if self.drop_prob > 0:
                mask &= self._rng.random(mask.shape) >= self.drop_prob
            delivered = int(mask.sum())
            exchange(s, self.graph.neighbours, mask, float(self.round), self.eps)
        released = release_outbid(p, s, self.release_reset)
        if report is not None:
            hear_runner_up(s, report, mask)
        self.bytes_sent += sent * message_bytes(n_a, n_t, self.message)
        changed = (s.y != y0).any(axis=1) | (s.z != z0).any(axis=1) | (s.bundle != b0).any(axis=1)
        self.messages += sent
        self.delivered += delivered
        self.quiet_rounds = 0 if changed.any() else self.quiet_rounds + 1
        agreed = self.agreed()
        self.converged = self.quiet_rounds >= self.patience and agreed
        owner, count = bundle_owners(s)
        result = StepResult(
            round=self.round,
            changed=changed,
            added=added,
            released=released,
            picks=picks,
            messages=sent,
            delivered=delivered,
            assignment=owner,
            n_conflicts=int((count > 1).sum()),
            agreed=agreed,
            converged=self.converged,
        )
        self.history.append(result)
        return result

    # -- to convergence ---------------------------------------------------------
    def run(self, max_iterations: int = 100) -> CbbaResult:
        """Step until converged or ``max_iterations`` rounds; return valid routes.

        A capped run has status ``not_converged`` and routes made valid as
        described in :mod:`mrta_opt.consensus.allocation`. ``max_iterations``
        is at most :data:`~mrta_opt.consensus.options.MAX_ROUNDS` and, before
        convergence, not below an explicit ``patience``. With ``improve``
        set, Phase 3 then runs on those routes until a local optimum or
        ``improve_rounds`` more rounds.
        """
        ended = self._problem is None or self.converged  # (refused below) or none awaited
        check_round_cap(max_iterations, None if ended else self._patience_opt)
        if self._problem is None:
            raise RuntimeError("call reset(problem) first")
        while not self.converged and self.round < max_iterations and self._improver is None:
            self.step()
        if self.improve != "none":
            self.start_improvement()
            imp = self._improver
            assert imp is not None
            while not imp.quiet and imp.rounds < self.improve_rounds:
                self.step()
        return self.result()

    def result(self) -> CbbaResult:
        """Valid routes from the current state, with status and accounting.

        After Phase 3 has started, the routes are its current (decided)
        allocation; ``info`` adds ``improve_status`` (``"local_optimum"`` or
        ``"round_cap"``: stopped before a quiet round), ``improve_rounds``,
        ``improve_messages``, ``trades``, ``consensus_rounds``,
        ``consensus_messages`` and ``cost_before_improve``. ``iterations``
        and ``messages`` count both phases. The status is ``feasible`` only
        when consensus converged and Phase 3 (if any) reached its local
        optimum, else ``not_converged``.
        """
        imp = self._improver
        if imp is None:
            routes, info = final_routes(self.problem, self.state)
        else:
            routes = tuple(tuple(r) for r in imp.routes)
            info = dict(self._consensus_info)
            info.update(
                imp.info(),
                consensus_rounds=self.consensus_rounds,
                consensus_messages=self.consensus_messages,
            )
        info.update(
            bidder=self.bidder.name,
            message=self.message,
            consensus_message_bytes=self.bytes_sent,
            graph=self.graph.name,
            diameter=self.graph.diameter,
            patience=self.patience,
            delivered=self.delivered,
            converged=self.converged,
            rounds_to_agreement=self._last_change_round(),
            improve=self.improve,
        )
        ok = self.converged and (imp is None or imp.status == "local_optimum")
        if self.improve != "none" and imp is None:
            ok = False  # consensus only so far: Phase 3 has not run
        status = Status.FEASIBLE if ok else Status.NOT_CONVERGED
        return CbbaResult(routes, status, self.round, self.messages, info)

    def _last_change_round(self) -> int:
        for r in reversed(self.history):
            if r.phase == "consensus" and r.changed.any():
                return r.round
        return 0


def _checked_message(bidder: Bidder, message: Any) -> str:
    """``message`` if it names a known consensus message, else a clear error."""
    if message not in MESSAGES:
        raise InvalidOptionError(
            f"cbba: bidder {getattr(bidder, 'name', bidder)!r} asks for message "
            f"{message!r}; known: {', '.join(MESSAGES)}"
        )
    return str(message)
