"""Problem validation, immutability and cached distances."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import mrta_opt
from mrta_opt import InvalidProblemError, Problem
from mrta_opt.problem import MIN_EXTENT

coords = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


def points(min_size: int = 0, max_size: int = 6):
    return st.lists(st.tuples(coords, coords), min_size=min_size, max_size=max_size)


@given(points(1), points(0))
def test_valid_points_build_and_distances_match(agents, tasks):
    pts = np.array([*agents, *tasks])
    extent = float(np.max(pts.max(axis=0) - pts.min(axis=0)))
    if 0 < extent < MIN_EXTENT:  # distances would round to 0: refused (see the coordinates test)
        with pytest.raises(InvalidProblemError, match="distances would round to 0"):
            Problem(agents, tasks)
        return
    p = Problem(agents, tasks)
    assert p.agent_task_dist.shape == (len(agents), len(tasks))
    for a, (ax, ay) in enumerate(agents):
        for t, (tx, ty) in enumerate(tasks):
            assert math.isclose(
                p.agent_task_dist[a, t], math.hypot(ax - tx, ay - ty), rel_tol=1e-9, abs_tol=1e-6
            )


@given(
    points(1), points(1), st.sampled_from([math.nan, math.inf, -math.inf]), st.booleans(), st.data()
)
def test_non_finite_coordinates_are_rejected(agents, tasks, bad, in_agents, data):
    target = agents if in_agents else tasks
    row = data.draw(st.integers(0, len(target) - 1))
    target[row] = (bad, target[row][1])
    with pytest.raises(InvalidProblemError, match="finite"):
        Problem(agents, tasks)


@pytest.mark.parametrize(
    "agents, tasks, message",
    [
        ([[0, 0, 0]], [[1, 1]], "agents must have shape"),
        ([[0, 0]], [[1, 1, 1]], "tasks must have shape"),
        ([0, 0], [[1, 1]], "agents must have shape"),
        ([], [[1, 1]], "agents"),
        ([["a", "b"]], [[1, 1]], "numbers"),
        ([[0, 0]], [[[1, 1]]], "tasks must have shape"),
    ],
)
def test_wrong_shapes_are_rejected(agents, tasks, message):
    with pytest.raises(InvalidProblemError, match=message):
        Problem(agents, tasks)


@given(
    st.one_of(
        st.integers(max_value=0),
        st.floats(allow_nan=True).filter(
            lambda x: not (math.isfinite(x) and x.is_integer() and x >= 1)
        ),
        st.just("3"),
        st.just(True),
    )
)
def test_bad_capacity_is_rejected(capacity):
    with pytest.raises(InvalidProblemError, match="capacity"):
        Problem([[0, 0]], [[1, 1]], capacity)


@given(st.integers(1, 5), st.integers(1, 5), st.integers(0, 30))
def test_infeasible_capacity_is_named(n_agents, capacity, n_tasks):
    agents = np.zeros((n_agents, 2))
    tasks = np.ones((n_tasks, 2))
    if n_agents * capacity >= n_tasks:
        assert Problem(agents, tasks, capacity).max_route_length == min(capacity, n_tasks)
    else:
        with pytest.raises(InvalidProblemError, match="infeasible"):
            Problem(agents, tasks, capacity)


def test_zero_tasks_is_valid_with_cost_zero():
    p = Problem([[0, 0], [1, 1]], [], capacity=None)
    assert p.n_tasks == 0
    s = mrta_opt.solve(p, "greedy")
    assert s.cost == 0.0 and s.routes == ((), ())


def test_problem_is_immutable_and_arrays_read_only():
    p = Problem([[0, 0]], [[3, 4]], 1)
    with pytest.raises(AttributeError):
        p.capacity = 2  # type: ignore[misc]
    with pytest.raises(ValueError):
        p.tasks[0, 0] = 7.0
    with pytest.raises(ValueError):
        p.agent_task_dist[0, 0] = 7.0
    assert p.agent_task_dist is p.agent_task_dist  # cached


def test_input_arrays_are_copied():
    tasks = np.array([[1.0, 1.0]])
    p = Problem([[0, 0]], tasks)
    tasks[0, 0] = 100.0
    assert p.tasks[0, 0] == 1.0


def test_equality_hash_pickle_and_route_cost():
    p = Problem([[0, 0]], [[3, 4], [3, 0]], 2)
    q = pickle.loads(pickle.dumps(p))
    assert p == q and hash(p) == hash(q)
    assert p != Problem([[0, 0]], [[3, 4], [3, 0]], None)
    assert p.route_cost(0, (0, 1)) == pytest.approx(5.0 + 4.0)
    assert p.total_cost([[1, 0]]) == pytest.approx(3.0 + 4.0)
    assert p.route_cost(0, ()) == 0.0
