"""A bidder as a :func:`mrta_opt.heuristics.sequential_greedy` score: CBBA's oracle.

Under a diminishing-marginal-gain bidder, CBBA converges to the allocation
sequential greedy makes with the same scores (Choi, Brunet and How, 2009); the
tests check the engine against it through :func:`as_greedy_score`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrta_opt.bidders.base import Bidder, as_bids
from mrta_opt.bidders.view import LocalView
from mrta_opt.consensus.state import AgentState, route_lengths
from mrta_opt.problem import Problem
from mrta_opt.routing import insertion_values, path_edges

__all__ = ["as_greedy_score"]


def as_greedy_score(
    bidder: Bidder,
) -> Callable[[Problem, int, tuple[int, ...], NDArray[np.float64]], NDArray[np.float64]]:
    """Wrap a bidder as a :func:`mrta_opt.heuristics.sequential_greedy` score.

    The greedy oracle then places the same bids as the bidder would in CBBA
    for an agent whose bundle is its path and who knows of no other winner
    (``y = 0``, ``z = -1``). That is exact for bidders whose bids depend only
    on the agent's own path (the DMG bidders ``path_time`` and
    ``time_discounted``); it ignores ``priority``.
    """
    # The last problem and its scale. Compared by identity with the object held
    # here: an ``id()`` key could be reused by a later problem after the first is freed.
    cache: list[Any] = [None, 0.0]

    def score(
        problem: Problem, agent: int, path: tuple[int, ...], delta: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        if cache[0] is not problem:
            cache[:] = [problem, problem.diagonal]
        state = _single_agent_state(problem, agent, path, delta)
        view = LocalView(problem, state, np.array([agent]), rows=np.array([0]), scale=cache[1])
        bids = as_bids(
            bidder.bid(view), (1, problem.n_tasks), bidder=bidder, in_bundle=state.in_bundle
        )
        return bids.values[0]

    return score


def _single_agent_state(
    problem: Problem, agent: int, path: tuple[int, ...], delta: NDArray[np.float64]
) -> AgentState:
    """A one-row :class:`AgentState`: ``agent`` with ``path`` as bundle, no known winners."""
    n_t, cap = problem.n_tasks, problem.max_route_length
    arr = np.full((1, max(cap, len(path))), -1, dtype=np.intp)
    arr[0, : len(path)] = path
    in_bundle = np.zeros((1, n_t), dtype=bool)
    in_bundle[0, list(path)] = True
    agents = np.array([agent])
    inner, append = insertion_values(problem, arr[:, : len(path)], agents)
    return AgentState(
        y=np.zeros((1, n_t)),
        z=np.full((1, n_t), -1, dtype=np.intp),
        s=np.zeros((1, problem.n_agents)),
        bundle=arr.copy(),
        path=arr,
        length=np.array([len(path)], dtype=np.intp),
        in_bundle=in_bundle,
        delta=np.asarray(delta, dtype=np.float64)[None, :].copy(),
        inner=inner,
        append=append,
        blocked=np.where(in_bundle, np.inf, 0.0),
        edges=path_edges(problem, arr, agents),
        route_len=route_lengths(problem, arr[:, : len(path)], agents),
        last_bids=np.zeros((1, n_t)),
        runner_up=np.zeros((1, n_t)),
    )
