"""``solve(problem, "cbba", ...)``: decentralised CBBA on the consensus engine."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from mrta_opt.bidders import DEFAULT_BIDDER, Bidder
from mrta_opt.consensus.engine import CbbaEngine
from mrta_opt.consensus.graphs import GraphSpec
from mrta_opt.consensus.portfolio import run_portfolio
from mrta_opt.consensus.table import DEFAULT_EPS
from mrta_opt.errors import InvalidOptionError
from mrta_opt.problem import Problem
from mrta_opt.registry import MethodResult, register_method

__all__ = ["DEFAULT_IMPROVE", "MAX_PORTFOLIO", "solve_cbba"]

DEFAULT_IMPROVE = "trade"  # solve-level only; CbbaEngine keeps "none" (see the README)

#: most further bidders a portfolio may list: each is a whole CBBA run (and Phase 3), run
#: one after another, so a list beyond it is hours of work on a large world
MAX_PORTFOLIO = 100


@register_method("cbba")
def solve_cbba(
    problem: Problem,
    *,
    bidder: str | Bidder = DEFAULT_BIDDER,
    graph: GraphSpec = "complete",
    max_iterations: int = 100,
    drop_prob: float = 0.0,
    seed: int | None = None,
    comm_range: float | None = None,
    patience: int | None = None,
    tie_eps: float = DEFAULT_EPS,
    release_reset: str = "own",
    bidder_options: dict[str, Any] | None = None,
    improve: str = DEFAULT_IMPROVE,
    improve_rounds: int | None = None,
    improve_messages: int | None = None,
    improve_options: dict[str, Any] | None = None,
    portfolio: str | Bidder | Sequence[str | Bidder] | None = None,
) -> MethodResult:
    """Decentralised CBBA auction-consensus (bid-warped marginal distance by default).

    Parameters
    ----------
    problem : Problem
        The instance.
    bidder : str or Bidder
        ``"warped"`` (default), ``"marginal"``, ``"time_discounted"``,
        ``"path_time"``, or a :class:`~mrta_opt.bidders.Bidder` object.
    graph : str, networkx.Graph or adjacency matrix
        ``"complete"`` (default), ``"line"``, ``"ring"``, ``"star"``,
        ``"geometric"``, or a connected graph on the agents.
    max_iterations : int
        Round cap; a capped run returns status ``not_converged`` with a
        valid allocation (see :mod:`mrta_opt.consensus.allocation`).
    drop_prob : float
        Probability that a message is lost (independently per message and round).
    seed : int, optional
        Seed of the message losses.
    comm_range : float, optional
        Radius of the ``"geometric"`` graph (default: the smallest that connects).
    patience : int, optional
        Quiet rounds that declare convergence (default: the graph diameter).
    tie_eps : float
        Bid tie tolerance, in ``[0, 1)``; ties go to the lower agent index.
    release_reset : {"own", "all"}
        Which released tasks an outbid agent forgets (see :class:`CbbaEngine`).
    bidder_options : dict, optional
        Options of a bidder given by name (e.g. ``{"half_life": 0.5}``).
    improve : {"trade", "search", "route", "none"}
        Phase 3 after consensus (:mod:`mrta_opt.consensus.trading`):
        ``"trade"`` (default, :data:`DEFAULT_IMPROVE`), re-ordering plus
        trades between neighbours of ``graph`` (relocation of 1-3 tasks,
        swap, SWAP*, cross-exchange, 2-opt*; cycles among three agents and
        ejection chains) until none improves; ``"search"``, the same, then
        ruin-and-recreate on each agent's neighbourhood until no agent finds
        a shorter one (slower, closer to the optimum); ``"route"``, each
        agent re-orders its own route (no messages); ``"none"``, plain CBBA
        (the routes, rounds and messages of consensus alone, as
        :class:`~mrta_opt.consensus.CbbaEngine` gives by default). Phase-3
        rounds and messages are counted in ``iterations`` and ``messages``
        (``info`` splits them).
    improve_rounds : int, optional
        Round cap of Phase 3 (default 100,
        :data:`~mrta_opt.consensus.trading.options.DEFAULT_IMPROVE_ROUNDS`); refused with
        ``improve="none"``, which runs no Phase 3.
    improve_messages : int, optional
        Phase-3 message budget, split evenly among the agents; once spent,
        Phase 3 stops (``info["improve_status"] == "message_cap"``).
    improve_options : dict, optional
        ``chains`` (trade cycles and chains among three agents; default
        True), ``attempts`` and ``patience`` (the neighbourhood search of
        ``improve="search"``).
    portfolio : str, Bidder, or list or tuple of them, optional
        Further bidders the team also runs (:mod:`mrta_opt.consensus.portfolio`;
        each listed once, at most :data:`MAX_PORTFOLIO`):
        each runs the same consensus and Phase 3 on the same graph, the
        agents flood their route costs to agree on the cheapest of the
        allocations, and ``bidder``'s wins ties, so the result is never
        costlier than ``bidder`` alone. ``bidder_options`` apply to
        ``bidder`` only; the other options, ``improve_messages`` included,
        apply to each run. Rounds count the longest run plus the agreement,
        messages every run plus the agreement; ``info["portfolio_costs"]``
        and ``info["portfolio_choice"]`` say which run was kept.

    Returns
    -------
    MethodResult
        Routes, status ``feasible`` (converged) or ``not_converged``,
        ``iterations`` (rounds run) and ``messages`` (messages sent).
    """
    shared: dict[str, Any] = dict(
        drop_prob=drop_prob,
        seed=seed,
        tie_eps=tie_eps,
        patience=patience,
        comm_range=comm_range,
        release_reset=release_reset,
        improve=improve,
        improve_rounds=improve_rounds,
        improve_messages=improve_messages,
        improve_options=improve_options,
    )
    engine = CbbaEngine(bidder, graph, bidder_options=bidder_options, **shared)
    others = _portfolio_bidders(portfolio)
    if others:
        engines = [engine, *(CbbaEngine(b, graph, **shared) for b in others)]
        result = run_portfolio(engines, problem, max_iterations)
    else:
        result = engine.reset(problem).run(max_iterations)
    return MethodResult(
        routes=result.routes,
        status=result.status,
        iterations=result.iterations,
        messages=result.messages,
        info=result.info,
    )


def _portfolio_bidders(portfolio: Any) -> list[str | Bidder]:
    """The further bidders of ``portfolio``: a name, a Bidder, or a list or tuple of them."""
    if portfolio is None:
        return []
    if isinstance(portfolio, (str, Bidder)):
        return [portfolio]
    if isinstance(portfolio, (list, tuple)) and all(
        isinstance(b, (str, Bidder)) for b in portfolio
    ):
        if len(portfolio) > MAX_PORTFOLIO:
            raise InvalidOptionError(
                f"cbba: option portfolio lists {len(portfolio)} bidders; at most "
                f"{MAX_PORTFOLIO} are accepted (each is a whole run)"
            )
        seen: list[str | Bidder] = []
        for b in portfolio:
            if any(b is o or (isinstance(b, str) and b == o) for o in seen):
                raise InvalidOptionError(
                    f"cbba: option portfolio lists bidder {getattr(b, 'name', b)!r} twice; "
                    "the same bidder runs the same auction, so list each bidder once"
                )
            seen.append(b)
        return list(portfolio)
    shown = repr(portfolio)
    if len(shown) > 60:
        shown = shown[:45] + "..." + shown[-12:]
    raise InvalidOptionError(
        f"cbba: option portfolio={shown} is invalid; accepted: None, a bidder name, a "
        "Bidder, or a list or tuple of them"
    )
