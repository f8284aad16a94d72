"""The incremental insertion kernel equals a full recomputation, bit for bit."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from mrta_opt import Problem
from mrta_opt.consensus import AgentState
from mrta_opt.routing import (
    insertion_cost_table,
    insertion_costs,
    insertion_costs_split,
    insertion_update,
    path_array,
)


@given(
    seed=st.integers(0, 10_000),
    n_agents=st.integers(1, 4),
    n_tasks=st.integers(1, 14),
    grid=st.booleans(),
)
def test_incremental_insertion_matches_full_kernel(seed, n_agents, n_tasks, grid):
    rng = np.random.default_rng(seed)
    agents, tasks = rng.uniform(0, 10, (n_agents, 2)), rng.uniform(0, 10, (n_tasks, 2))
    if grid:  # many exactly equal distances and position ties
        agents, tasks = np.round(agents / 5) * 5, np.round(tasks / 5) * 5
    p = Problem(agents, tasks)
    paths: list[list[int]] = [[] for _ in range(n_agents)]
    everyone = np.arange(n_agents)
    inner, inner_pos, delta, pos = insertion_costs_split(p, path_array(paths, n_tasks), everyone)
    free = list(rng.permutation(n_tasks))
    while free:
        rows = np.unique(rng.integers(0, n_agents, size=min(n_agents, len(free))))
        tasks_now = np.array([free.pop() for _ in rows])
        at = []
        for r, t in zip(rows, tasks_now):
            # Mostly the cheapest position, sometimes anywhere.
            q = int(pos[r, t]) if rng.random() < 0.7 else int(rng.integers(0, len(paths[r]) + 1))
            paths[r].insert(q, int(t))
            at.append(q)
        arr = path_array(paths, n_tasks)
        on_path = np.zeros((n_agents, n_tasks), dtype=bool)
        for a, path in enumerate(paths):
            on_path[a, path] = True
        iv, ip, d, q = insertion_update(
            p, inner[rows], inner_pos[rows], arr[rows], rows, tasks_now, np.array(at), on_path[rows]
        )
        inner[rows], inner_pos[rows], delta[rows], pos[rows] = iv, ip, d, q
        full_d, full_q = insertion_costs(p, arr)
        np.testing.assert_array_equal(delta, full_d)
        free_tasks = np.isfinite(full_d)
        np.testing.assert_array_equal(pos[free_tasks], full_q[free_tasks])
        full_iv, full_ip, _, _ = insertion_costs_split(p, arr, everyone)
        inside = free_tasks & np.isfinite(full_iv)
        np.testing.assert_array_equal(inner[free_tasks], full_iv[free_tasks])
        np.testing.assert_array_equal(inner_pos[inside], full_ip[inside])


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
