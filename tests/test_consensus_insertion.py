"""The incremental insertion kernel equals a full recomputation, bit for bit."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from mrta_opt import Problem
from mrta_opt.bidders import LocalView
from mrta_opt.consensus import AgentState
from mrta_opt.routing import (
    insertion_cost_table,
    insertion_costs,
    insertion_values,
    path_array,
    path_edges,
)


@given(
    seed=st.integers(0, 10_000),
    n_agents=st.integers(1, 5),
    n_tasks=st.integers(1, 24),
    grid=st.booleans(),
)
def test_incremental_kernel_matches_full_recomputation(seed, n_agents, n_tasks, grid):
    """AgentState.insert / truncate keep the value-only kernel bit-exact."""
    rng = np.random.default_rng(seed)
    agents, tasks = rng.uniform(0, 10, (n_agents, 2)), rng.uniform(0, 10, (n_tasks, 2))
    if grid:  # many exactly equal distances and position ties
        agents, tasks = np.round(agents / 5) * 5, np.round(tasks / 5) * 5
    p = Problem(agents, tasks)
    s = AgentState.empty(p)
    everyone = np.arange(n_agents)
    for _ in range(3 * n_tasks):
        room = np.flatnonzero(s.length < p.max_route_length)
        if room.size == 0:
            break
        rows = np.unique(rng.choice(room, size=int(rng.integers(1, room.size + 1))))
        chosen = np.array([int(rng.choice(np.flatnonzero(~s.in_bundle[r]))) for r in rows])
        s.insert(p, rows, chosen)
        if rng.random() < 0.15:
            cut = np.unique(rng.choice(everyone, size=int(rng.integers(1, n_agents + 1))))
            s.truncate(p, cut, np.array([int(rng.integers(0, s.length[r] + 1)) for r in cut]))
        arr = s.path[:, : int(s.length.max())]
        full_delta, full_pos = insertion_costs(p, arr)
        np.testing.assert_array_equal(s.delta, full_delta)
        free = np.isfinite(full_delta)
        pos = LocalView(p, s, everyone).insert_position
        np.testing.assert_array_equal(pos[free], full_pos[free])
        inner, append = insertion_values(p, arr, everyone)
        np.testing.assert_array_equal(s.inner, inner)
        np.testing.assert_array_equal(s.append, append)
        np.testing.assert_array_equal(s.edges, path_edges(p, s.path, everyone))
        np.testing.assert_array_equal(s.blocked == np.inf, s.in_bundle)
        for r in everyone:
            route = tuple(int(t) for t in s.path[r, : s.length[r]])
            assert sorted(route) == sorted(s.bundle[r, : s.length[r]].tolist())
            assert (s.path[r, s.length[r] :] == -1).all()
            assert np.isclose(s.route_len[r], p.route_cost(int(r), route))


def test_cost_table_minimum_is_the_kernel():
    rng = np.random.default_rng(3)
    p = Problem(rng.uniform(0, 10, (3, 2)), rng.uniform(0, 10, (9, 2)))
    paths = [[0, 4, 2], [], [7]]
    table = insertion_cost_table(p, path_array(paths), [0, 1, 2])
    delta, pos = insertion_costs(p, paths)
    assert table.shape == (3, 4, 9)
    assert np.isinf(table[1, 1:]).all() and np.isinf(table[2, 2:]).all()
    free = np.isfinite(delta)
    np.testing.assert_array_equal(table.min(axis=1)[free], delta[free])
    np.testing.assert_array_equal(table.argmin(axis=1)[free], pos[free])
    # Appending task 5 to agent 0's path costs the last leg.
    assert table[0, 3, 5] == p.task_task_dist[2, 5]


def test_state_insert_and_truncate_keep_paths_and_costs_consistent():
    rng = np.random.default_rng(5)
    p = Problem(rng.uniform(0, 10, (2, 2)), rng.uniform(0, 10, (8, 2)))
    s = AgentState.empty(p)
    for t in (3, 1, 6, 0, 5):
        s.insert(p, np.array([0]), np.array([t]))
    route = tuple(int(t) for t in s.path[0, : s.length[0]])
    assert sorted(route) == [0, 1, 3, 5, 6]
    assert s.bundle[0, :5].tolist() == [3, 1, 6, 0, 5]
    assert np.isclose(s.route_len[0], p.route_cost(0, route))
    s.truncate(p, np.array([0]), np.array([2]))
    kept = tuple(t for t in route if t in (3, 1))
    assert tuple(s.path[0, :2]) == kept and s.path[0, 2] == -1
    assert np.isclose(s.route_len[0], p.route_cost(0, kept))
    d, _ = insertion_costs(p, [list(kept)], [0])
    np.testing.assert_array_equal(s.delta[0], d[0])
    assert s.in_bundle[0].sum() == 2
