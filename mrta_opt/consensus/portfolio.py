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

On lossless links the costs also ride on the consensus messages: each
carries the sender's table of the costs it holds, each tagged with the
round of its route, the latest winning. A run with bids alone is final
after the last round in which anything changed, and the quiet rounds that
confirm its convergence (the graph's diameter of them, by default) carry
its final costs across the whole graph, so it needs no round of flood. A
run with Phase 3 is final only when it ends, and Phase 3 sends no
broadcast, so its costs go in the flood's own rounds after every run has
ended, as do all costs on lossy links, where an agent could not tell a
stale cost it was carried from the final one.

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
_VERSION_BYTES = 4  # the round of the route a carried cost is of (the latest wins)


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
        Bytes sent: each message carries the sender's table of known costs
        (8 bytes a cost), the tables carried by consensus messages included.
    complete : bool
        Every agent learned every agent's costs within the round cap; if
        not, ``chosen`` is 0 (the first run's allocation).
    carried : int
        Runs whose costs the consensus messages carried to every agent, so
        that the flood's own rounds had no need to (they add bytes to those
        messages, no message).
    """

    totals: tuple[float, ...]
    chosen: int
    rounds: int
    messages: int
    delivered: int
    message_bytes: int
    complete: bool
    carried: int = 0


def agree_on_cheapest(
    graph: CommGraph,
    route_costs: NDArray[np.float64],
    *,
    drop_prob: float = 0.0,
    rng: np.random.Generator | None = None,
    max_rounds: int = AGREEMENT_ROUND_CAP,
    final_after: Sequence[int] | None = None,
    broadcast_rounds: int = 0,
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
    final_after : sequence of int, optional
        One per run: the round after which its allocation is final (its
        costs known to their agents). ``None``: nothing is carried.
    broadcast_rounds : int
        The last round in which consensus messages go to every neighbour
        (the runs' rounds are shared, so any run's broadcast carries every
        run's table). On lossless links, every consensus message carries
        the sender's table of costs it holds, each with its version, and a
        run whose last ``broadcast_rounds - final_after[k]`` rounds of
        broadcasts span the graph's diameter needs no flood: every agent
        holds its final costs. The other runs' costs are flooded as
        without it. On lossy links nothing is carried (an agent could not
        tell a stale cost from the final one).

    Returns
    -------
    CostAgreement
        The totals, the run chosen (lowest total, ties to the lower index)
        and the flood's accounting (``rounds`` and ``messages`` count its
        own rounds, after the runs).

    Raises
    ------
    InvalidOptionError
        For a ``graph`` that is not a :class:`CommGraph`, ``drop_prob``
        outside ``[0, 1)``, ``max_rounds`` below 1, ``final_after`` that is
        not one round ``>= 0`` per run, or ``broadcast_rounds`` below 0.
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
    broadcast_rounds = check_int(w, "broadcast_rounds", broadcast_rounds, minimum=0)
    final = _final_rounds(w, final_after, n_runs)
    if drop_prob > 0 and rng is None:
        raise ValueError(f"{w}: a drop_prob > 0 needs an rng")
    carried = np.zeros(n_runs, dtype=bool)
    carried_bytes = 0
    if final_after is not None and drop_prob == 0:
        # a run's costs have crossed the graph once the diameter's rounds of broadcasts
        # followed its last change; on lossy links a stale cost could not be told apart
        carried = broadcast_rounds - final >= graph.diameter
        carried_bytes = _carried_bytes(graph, n_runs, broadcast_rounds)
    flooded = int(n_runs - carried.sum())  # runs whose costs need the flood's own rounds
    known = np.eye(n_agents, dtype=bool)  # known[i, j]: agent i holds agent j's costs
    if not flooded:
        known[:] = True
    rounds = messages = delivered = 0
    message_bytes = carried_bytes
    while not known.all() and rounds < max_rounds:
        rounds += 1
        heard = graph.adjacency.copy()  # heard[i, j]: j's message reaches i this round
        if drop_prob > 0:
            assert rng is not None
            heard &= rng.random(heard.shape) >= drop_prob
        sent = graph.n_directed_edges
        rows_sent = int((graph.adjacency * known.sum(axis=1)[None, :]).sum())
        message_bytes += rows_sent * flooded * _COST_BYTES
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
    return CostAgreement(
        totals, chosen, rounds, messages, delivered, message_bytes, complete, int(carried.sum())
    )


def _carried_bytes(graph: CommGraph, n_runs: int, broadcast_rounds: int) -> int:
    """Bytes the cost tables add to ``broadcast_rounds`` rounds of consensus messages.

    Every message carries the sender's table of every run's costs it holds,
    each with its version (the round of that route), so that the latest
    wins: in round ``r`` the costs of the agents within ``r - 1`` links.
    """
    degree = graph.adjacency.sum(axis=0).astype(np.int64)  # messages each agent sends
    reach = np.eye(graph.n_agents, dtype=bool)
    adjacency = graph.adjacency.astype(np.int64)
    total = 0
    for r in range(broadcast_rounds):
        held = reach.sum(axis=1)
        total += int(degree @ held)
        if held.min() == graph.n_agents:  # every table is whole: the same from here on
            total += int(degree @ held) * (broadcast_rounds - r - 1)
            break
        reach = reach | ((adjacency @ reach.astype(np.int64)) > 0)
    return total * n_runs * (_COST_BYTES + _VERSION_BYTES)


def _final_rounds(where: str, final_after: Sequence[int] | None, n_runs: int) -> NDArray[np.int64]:
    """``final_after`` checked: one round >= 0 per run (``None``: after every broadcast)."""
    if final_after is None:
        return np.full(n_runs, np.iinfo(np.int64).max, dtype=np.int64)
    if isinstance(final_after, (str, bytes)) or not isinstance(final_after, Sequence):
        raise InvalidOptionError(
            f"{where}: final_after must be a sequence of one round per run, got "
            f"{type(final_after).__name__}"
        )
    if len(final_after) != n_runs:
        raise InvalidOptionError(
            f"{where}: final_after holds {len(final_after)} rounds for {n_runs} runs"
        )
    return np.array(
        [check_int(where, f"final_after[{k}]", v, minimum=0) for k, v in enumerate(final_after)],
        dtype=np.int64,
    )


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
        ``agreement_message_bytes`` (the cost tables carried by consensus
        messages included), ``agreement_complete`` and
        ``agreement_carried`` (runs whose costs needed no flood).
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
        # with Phase 3 to come, no consensus allocation is final: nothing is carried
        final_after=(None if engines[0].improve != "none"
                     else [_final_after(e, r) for e, r in zip(engines, results)]),
        broadcast_rounds=max(_broadcast_rounds(e, r) for e, r in zip(engines, results)),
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
        agreement_carried=agreement.carried,
    )
    return CbbaResult(
        routes=chosen.routes,
        status=Status.FEASIBLE if ok else Status.NOT_CONVERGED,
        iterations=max(r.iterations for r in results) + agreement.rounds,
        messages=sum(r.messages for r in results) + agreement.messages,
        info=info,
    )


def _final_after(engine: CbbaEngine, result: CbbaResult) -> int:
    """The round after which a run with bids alone is final: its last change if it
    converged, else its end (a capped run's routes are completed then)."""
    if result.status == Status.FEASIBLE:
        return int(result.info["rounds_to_agreement"])
    return int(result.iterations)


def _broadcast_rounds(engine: CbbaEngine, result: CbbaResult) -> int:
    """The rounds in which a run sends consensus messages to every neighbour."""
    if engine.improve == "none":
        return int(result.iterations)
    return int(result.info["consensus_rounds"])
