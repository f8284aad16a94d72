"""Turning agent states into a valid allocation, converged or not.

At convergence every task sits in exactly one bundle and the paths are the
routes. A run stopped by ``max_iterations`` (or one whose bidder left tasks
unbid) is made valid deterministically:

1. A task in several bundles goes to the claimant with the highest own
   bid ``y[i, j]`` (ties to the lower agent index); the others drop it from
   their paths, which keep their order.
2. Tasks in no bundle are added by sequential cheapest insertion: each
   step inserts the (agent with room, task) pair of least added distance
   (ties: lower agent, then lower task).

Capacity holds throughout: bundles never exceed it and step 2 only uses
agents with room.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from mrta_opt.consensus.state import AgentState
from mrta_opt.problem import Problem
from mrta_opt.routing import insertion_costs, path_array

__all__ = ["bundle_owners", "final_routes"]


def bundle_owners(state: AgentState) -> tuple[np.ndarray, np.ndarray]:
    """Per task: lowest agent whose bundle holds it (``-1``: none), and how many do."""
    count = state.in_bundle.sum(axis=0)
    owner = np.where(count > 0, np.argmax(state.in_bundle, axis=0), -1)
    return owner, count


def final_routes(
    problem: Problem, state: AgentState
) -> tuple[tuple[tuple[int, ...], ...], dict[str, Any]]:
    """Valid routes from ``state`` (see the module docstring) and what was repaired."""
    n_a, n_t = problem.n_agents, problem.n_tasks
    held = state.in_bundle
    bid = np.where(held, state.y, -np.inf)
    best = bid.max(axis=0, initial=-np.inf)
    keeper = np.argmax(held & (bid == best), axis=0)  # lowest agent among the top bids
    keep = np.zeros_like(held)
    claimed = held.any(axis=0)
    keep[keeper[claimed], np.flatnonzero(claimed)] = True
    conflicts = int((held.sum(axis=0) > 1).sum())
    paths = [[int(t) for t in state.path[i, : state.length[i]] if keep[i, t]] for i in range(n_a)]
    missing = np.flatnonzero(~claimed)
    if missing.size:
        _complete_greedily(problem, paths, missing)
    info = {"conflicts_resolved": conflicts, "tasks_completed": int(missing.size)}
    assert sum(len(p) for p in paths) == n_t
    return tuple(tuple(p) for p in paths), info


def _complete_greedily(problem: Problem, paths: list[list[int]], missing: np.ndarray) -> None:
    limit = problem.route_limits
    arr = path_array(paths, problem.max_route_length)
    agents = np.arange(problem.n_agents)
    width = max((len(p) for p in paths), default=0)
    delta, pos = insertion_costs(problem, arr[:, :width], agents)
    todo = np.zeros(problem.n_tasks, dtype=bool)
    todo[missing] = True
    for _ in range(missing.size):
        room = np.array([len(p) < limit[a] for a, p in enumerate(paths)])
        cost = np.where(room[:, None] & todo[None, :], delta, np.inf)
        a, t = divmod(int(np.argmin(cost)), problem.n_tasks)
        paths[a].insert(int(pos[a, t]), t)
        todo[t] = False
        arr[a, : len(paths[a])] = paths[a]
        width = max(width, len(paths[a]))
        d, p = insertion_costs(problem, arr[[a], :width], agents[[a]])
        delta[a], pos[a] = d[0], p[0]
