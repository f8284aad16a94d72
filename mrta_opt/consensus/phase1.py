"""Phase 1, bundle building, for every agent with room at once.

Each step, every agent that still has room and an outbidding task takes its
best one (highest priority among tasks whose bid beats the winning bid it
knows of), appends it to its bundle, inserts it in its path where it adds
the least distance, and records itself as the winner at its bid. Agents
whose bidder recomputes are asked again for the rows that just inserted.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mrta_opt.bidders.base import Bidder, Bids, as_bids, check_bids
from mrta_opt.bidders.view import LocalView
from mrta_opt.consensus.state import AgentState
from mrta_opt.consensus.table import outbids
from mrta_opt.problem import Problem

__all__ = ["build_bundles", "bundle_steps", "drive"]


def _ask(
    problem: Problem,
    state: AgentState,
    rows: NDArray[np.intp],
    round_: int,
    step: int,
    scale: float,
    who: object,
) -> Generator[LocalView, Bids | ArrayLike, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    """Yield the request's view, receive the bids; return ``(values, priority)``."""
    view = LocalView(problem, state, rows, round=round_, step=step, scale=scale, live=True)
    out = yield view
    # values are checked lazily in bundle_steps (rows whose top task fails to outbid)
    bids = as_bids(out, (rows.size, problem.n_tasks), bidder=who, check=False)
    return bids.values, bids.values if bids.priority is None else bids.priority


def _check(
    vals: NDArray[np.float64],
    prio: NDArray[np.float64],
    in_bundle: NDArray[np.bool_],
    who: object,
) -> None:
    check_bids(vals, in_bundle, who)
    if prio is not vals:
        check_bids(prio, in_bundle, who, name="priority")


def drive(
    steps: Generator[LocalView, Bids | ArrayLike, Any], answer: Callable[[LocalView], Any]
) -> Any:
    """Run a request coroutine to its end, answering each request with ``answer``."""
    try:
        request = next(steps)
        while True:
            request = steps.send(answer(request))
    except StopIteration as stop:
        return stop.value


def build_bundles(
    problem: Problem,
    state: AgentState,
    bidder: Bidder | None,
    *,
    round_: int,
    scale: float,
    eps: float,
    fixed: Bids | None = None,
) -> NDArray[np.intp]:
    """Run Phase 1 on ``state`` in place; return how many tasks each agent added.

    Parameters
    ----------
    bidder : Bidder or None
        Asked for bids (and again after each insertion if ``recompute``).
    fixed : Bids, optional
        Bids for every agent, shape ``(n_agents, n_tasks)``, used instead of
        the bidder for this round (never recomputed): externally supplied
        actions, e.g. from a training policy.
    """
    recompute = fixed is None and bidder is not None and bool(bidder.recompute)
    who = bidder if fixed is None else "bids given to CbbaEngine.step"
    steps = bundle_steps(
        problem, state, round_=round_, scale=scale, eps=eps, fixed=fixed, recompute=recompute,
        who=who,
    )  # fmt: skip
    answer = bidder.bid if bidder is not None else None
    return drive(steps, answer)[0]  # type: ignore[arg-type]


def bundle_steps(
    problem: Problem,
    state: AgentState,
    *,
    round_: int,
    scale: float,
    eps: float,
    fixed: Bids | None = None,
    recompute: bool = True,
    who: object = None,
    record_bids: bool = False,
) -> Generator[LocalView, Bids | ArrayLike, tuple[NDArray[np.intp], NDArray[np.intp]]]:
    """Phase 1 as a coroutine: yields each bid request's LocalView and receives its bids.

    The caller answers every request (a bidder's ``bid``, or a policy
    answering many worlds' requests in one batch). Without ``fixed`` the
    first request covers every agent with room; with ``recompute`` the
    agents that just inserted are asked again after each insertion. With
    ``record_bids`` each agent's bids from its latest request are kept in
    ``state.last_bids`` (0 for agents not asked this round), for a bid report.

    Returns
    -------
    added : ndarray of int, shape (n_agents,)
        Tasks each agent took.
    picks : ndarray of int, shape (n_agents, capacity)
        The tasks taken, in the order taken, padded with ``-1``.
    """
    n_a, n_t, cap = problem.n_agents, problem.n_tasks, problem.max_route_length
    added = np.zeros(n_a, dtype=np.intp)
    picks = np.full((n_a, cap), -1, dtype=np.intp)
    limit = problem.route_limits  # each agent's own capacity (per-agent after a mission event)
    rows = np.flatnonzero(state.length < limit)
    if record_bids:
        state.last_bids[:] = 0.0
    if rows.size == 0 or n_t == 0:
        return added, picks
    if fixed is not None:
        vals = fixed.values[rows]
        prio = vals if fixed.priority is None else fixed.priority[rows]
        recompute = False
        # fixed bids stay in the bundle once taken, where the lazy checks below never
        # look: check every row that bids, once, before any is used
        _check(vals, prio, state.in_bundle[rows], who)
    else:
        vals, prio = yield from _ask(problem, state, rows, round_, 0, scale, who)
    if record_bids:
        state.last_bids[rows] = vals
    step = 0
    while rows.size:
        # The highest-priority task outbids in most rows: test only that one
        # (argmax over all tasks equals the masked argmax when it outbids) and
        # build the full outbid mask only for the other rows.
        r = np.arange(rows.size)
        tasks = prio.argmax(axis=1)
        bid = vals[r, tasks]
        ok = outbids(bid, rows, state.y[rows, tasks], state.z[rows, tasks], eps)
        ok &= ~state.in_bundle[rows, tasks]
        if not ok.all():
            rest = np.flatnonzero(~ok)
            rr = rows[rest]
            # A NaN anywhere in a priority row is its argmax, so a NaN bid always
            # lands here as the row's top task: test only those (O(rows)).
            if np.isnan(bid[rest]).any() or np.isnan(prio[rest, tasks[rest]]).any():
                _check(vals[rest], prio[rest], state.in_bundle[rr], who)
            h = outbids(vals[rest], rr[:, None], state.y[rr], state.z[rr], eps)
            h &= ~state.in_bundle[rr]
            can = h.any(axis=1)
            if not can.all():
                # Agents that stop bidding this round: their whole rows must be
                # real numbers or +inf (-inf only on their own bundle).
                stop = rest[~can]
                _check(vals[stop], prio[stop], state.in_bundle[rows[stop]], who)
                if not can.any() and not ok.any():
                    break
                keep = ok.copy()
                keep[rest[can]] = True
                rest, h = rest[can], h[can]
            if rest.size:
                t2 = np.argmax(np.where(h, prio[rest], -np.inf), axis=1)
                bad = ~h[np.arange(rest.size), t2]  # every outbidding task had priority -inf or nan
                if bad.any():
                    t2[bad] = np.argmax(h[bad], axis=1)
                tasks[rest] = t2
            if not can.all():
                rows, vals, prio, tasks = rows[keep], vals[keep], prio[keep], tasks[keep]
                r = np.arange(rows.size)
            bid = vals[r, tasks]
        state.y[rows, tasks] = bid
        state.z[rows, tasks] = rows
        state.insert(problem, rows, tasks)
        picks[rows, added[rows]] = tasks
        added[rows] += 1
        step += 1
        room = state.length[rows] < limit[rows]
        if not room.all():
            rows, vals, prio = rows[room], vals[room], prio[room]
        if recompute and rows.size:
            vals, prio = yield from _ask(problem, state, rows, round_, step, scale, who)
            if record_bids:
                state.last_bids[rows] = vals
    return added, picks
