"""A portfolio of CBBA runs: the team runs several bidders and keeps its cheapest allocation.

Each bidder of the portfolio runs the same :class:`~mrta_opt.consensus.CbbaEngine`
(consensus, then Phase 3 if asked) on the same world and graph; the runs
are independent, so in the field they share the same rounds and only their
messages add up. Each agent then knows its own route cost under every run's
allocation, but not the team's. The agents agree on the cheapest
allocation by flooding those costs over the communication graph
(:func:`agree_on_cheapest`): every round each agent sends what it knows to
its neighbours, until every agent holds every agent's costs. Each then sums
the same numbers in the same order and takes the same allocation: the
cheapest in team cost, ties to the earlier run (the first bidder).

Since the first run's allocation is always a candidate, a portfolio is never
costlier than its first bidder alone on any world. What it costs: the
other runs' messages (and their compute: here the runs go one after
another), and the agreement's own rounds (the graph's diameter without
loss) and messages.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mrta_opt.consensus.engine import CbbaEngine
from mrta_opt.consensus.graphs import CommGraph
from mrta_opt.consensus.results import CbbaResult
from mrta_opt.errors import InvalidOptionError, InvalidSolutionError
from mrta_opt.problem import Problem
from mrta_opt.registry import check_int, check_number
from mrta_opt.solution import Status

__all__ = ["AGREEMENT_ROUND_CAP", "CostAgreement", "agree_on_cheapest", "run_portfolio"]

#: rounds after which the cost flood gives up (only heavy message loss needs more
#: than the graph's diameter); the team then keeps the first run's allocation
AGREEMENT_ROUND_CAP = 100

_COST_BYTES = 8  # one float64 route cost per (agent, run)


@dataclass(frozen=True)
class CostAgreement:
    """How the team agreed on one allocation of a portfolio.

    Attributes
    ----------
    totals : tuple of float
        The team cost of each run's allocation, as every agent sums it.
    chosen : int
        The run whose allocation the team keeps.
    rounds, messages, delivered : int
        Rounds of the cost flood, messages sent (lost ones too) and received.
    message_bytes : int
        Bytes sent: each message carries the sender's table of known costs.
    complete : bool
        Every agent learned every agent's costs within the round cap; if
        not, ``chosen`` is 0 (the first run's allocation).
    """

    totals: tuple[float, ...]
    chosen: int
    rounds: int
    messages: int
    delivered: int
    message_bytes: int
    complete: bool


def agree_on_cheapest(
    graph: CommGraph,
    route_costs: NDArray[np.float64],
    *,
    drop_prob: float = 0.0,
    rng: np.random.Generator | None = None,
    max_rounds: int = AGREEMENT_ROUND_CAP,
) -> CostAgreement:
    """Flood each agent's route costs until all agree on the cheapest allocation.

    Parameters
    ----------
    graph : CommGraph
        Who hears whom (symmetric).
    route_costs : ndarray, shape (n_agents, n_runs)
        ``route_costs[i, k]``: agent ``i``'s route length under run ``k``'s
        allocation, which only agent ``i`` knows at the start.
    drop_prob : float
        Probability that each directed message of a round is lost.
    rng : numpy.random.Generator, optional
        The draws of the losses (needed when ``drop_prob > 0``).
    max_rounds : int
        Rounds after which the flood stops (see :data:`AGREEMENT_ROUND_CAP`).

    Returns
    -------
    CostAgreement
        The totals, the run chosen (lowest total, ties to the lower index)
        and the flood's accounting.

    Raises
    ------
    InvalidOptionError
        For a ``graph`` that is not a :class:`CommGraph`, ``drop_prob``
        outside ``[0, 1)`` or ``max_rounds`` below 1.
    InvalidSolutionError
        For ``route_costs`` that are not real numbers of that shape, or hold
        one that is not finite (an infinite total would win the comparison).
    ValueError
        For a ``drop_prob > 0`` without an ``rng``.
    """
    w = "agree_on_cheapest"
    if not isinstance(graph, CommGraph):
        raise InvalidOptionError(f"{w}: graph must be a CommGraph, got {type(graph).__name__}")
    drop_prob = check_number(w, "drop_prob", drop_prob, low=0.0, high=1.0, high_open=True)
    max_rounds = check_int(w, "max_rounds", max_rounds, minimum=1)
    try:
        costs = np.asarray(route_costs, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidSolutionError(
            f"{w}: route_costs must be a real (n_agents, n_runs) array, got "
            f"{type(route_costs).__name__}"
        ) from None
    if costs.ndim != 2 or costs.shape[1] < 1 or costs.shape[0] != graph.n_agents:
        raise InvalidSolutionError(
            f"{w}: route_costs must be (n_agents, n_runs) = ({graph.n_agents}, n_runs >= 1) for "
            f"a graph of {graph.n_agents} agents, got shape {costs.shape}"
        )
    if not np.isfinite(costs).all():
        i, k = np.argwhere(~np.isfinite(costs))[0].tolist()
        raise InvalidSolutionError(
            f"{w}: route_costs[{i}, {k}] is {costs[i, k].item()!r}; every route cost must be "
            "a finite number"
        )
    n_agents, n_runs = costs.shape
    if drop_prob > 0 and rng is None:
        raise ValueError(f"{w}: a drop_prob > 0 needs an rng")
    known = np.eye(n_agents, dtype=bool)  # known[i, j]: agent i holds agent j's costs
    rounds = messages = delivered = 0
    message_bytes = 0
    while not known.all() and rounds < max_rounds:
        rounds += 1
        heard = graph.adjacency.copy()  # heard[i, j]: j's message reaches i this round
        if drop_prob > 0:
            assert rng is not None
            heard &= rng.random(heard.shape) >= drop_prob
        sent = graph.n_directed_edges
        rows_sent = int((graph.adjacency * known.sum(axis=1)[None, :]).sum())
        message_bytes += rows_sent * n_runs * _COST_BYTES
        messages += sent
        delivered += int(heard.sum())
        known = known | ((heard.astype(np.int64) @ known.astype(np.int64)) > 0)
    complete = bool(known.all())
    # every agent sums the same numbers in agent order, so all reach the same totals
    totals = tuple(float(sum(costs[i, k] for i in range(n_agents))) for k in range(n_runs))
    chosen = 0
    if complete:
        for k in range(1, n_runs):
            if totals[k] < totals[chosen] - 1e-9 * max(1.0, abs(totals[chosen])):
                chosen = k
    return CostAgreement(totals, chosen, rounds, messages, delivered, message_bytes, complete)


def run_portfolio(
    engines: Sequence[CbbaEngine],
    problem: Problem,
    max_iterations: int,
) -> CbbaResult:
    """Run every engine on ``problem`` and return the allocation the team agrees on.

    Parameters
    ----------
    engines : sequence of CbbaEngine
        One per bidder, the first the primary (it wins ties); they should
        share the graph, message loss and Phase-3 settings. The cost flood
        draws its losses (if any) from the first engine's ``seed``.
    problem : Problem
        The world.
    max_iterations : int
        Consensus round cap of each run.

    Returns
    -------
    CbbaResult
        The chosen run's routes. ``iterations`` is the longest run's rounds
        plus the flood's (the runs share rounds); ``messages`` is every run's
        messages plus the flood's. The status is ``feasible`` only when
        every run is and the flood completed. ``info`` is the chosen run's,
        with ``portfolio`` (the bidders), ``portfolio_costs`` (team cost of
        each run), ``portfolio_choice`` (index of the run kept),
        ``portfolio_runs`` (each run's rounds, messages, consensus bytes and
        status) and the
        flood's ``agreement_rounds``, ``agreement_messages``,
        ``agreement_message_bytes`` and ``agreement_complete``.
    """
    if not engines or not all(isinstance(e, CbbaEngine) for e in engines):
        raise InvalidOptionError(
            f"run_portfolio: engines must be a non-empty sequence of CbbaEngine, got {engines!r}"
        )
    results = [engine.reset(problem).run(max_iterations) for engine in engines]
    costs = np.array(
        [[problem.route_cost(i, r.routes[i]) for r in results] for i in range(problem.n_agents)],
        dtype=np.float64,
    )
    graph = engines[0].graph
    seed = engines[0].seed
    rng_seed = None if seed is None else [seed, len(engines)]
    drop_prob = engines[0].drop_prob
    agreement = agree_on_cheapest(
        graph, costs, drop_prob=drop_prob,
        rng=np.random.default_rng(rng_seed) if drop_prob > 0 else None,
    )  # fmt: skip
    chosen = results[agreement.chosen]
    ok = agreement.complete and all(r.status == Status.FEASIBLE for r in results)
    info = dict(chosen.info)
    info.update(
        portfolio=tuple(e.bidder.name for e in engines),
        portfolio_costs=agreement.totals,
        portfolio_choice=agreement.chosen,
        portfolio_runs=tuple(
            {
                "bidder": e.bidder.name,
                "iterations": r.iterations,
                "messages": r.messages,
                "consensus_message_bytes": r.info.get("consensus_message_bytes"),
                "status": str(r.status),
            }
            for e, r in zip(engines, results)
        ),
        agreement_rounds=agreement.rounds,
        agreement_messages=agreement.messages,
        agreement_message_bytes=agreement.message_bytes,
        agreement_complete=agreement.complete,
    )
    return CbbaResult(
        routes=chosen.routes,
        status=Status.FEASIBLE if ok else Status.NOT_CONVERGED,
        iterations=max(r.iterations for r in results) + agreement.rounds,
        messages=sum(r.messages for r in results) + agreement.messages,
        info=info,
    )
