"""Seeded worlds and the paper's distributions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mrta_opt import InvalidProblemError, worlds


def test_random_problem_is_seeded_and_inside_the_square():
    a = worlds.random_problem(4, 10, side=30, seed=5)
    b = worlds.random_problem(4, 10, side=30, seed=5)
    c = worlds.random_problem(4, 10, side=30, seed=6)
    assert a == b and a != c
    assert a.agents.min() >= 0 and a.tasks.max() <= 30
    assert a.capacity is None


@pytest.mark.parametrize("policy, expected", [("loose", 11), ("tight", 4), (5, 5), (None, None)])
def test_capacity_policies(policy, expected):
    p = worlds.random_problem(4, 11, seed=0, capacity=policy)
    assert p.capacity == expected


def test_bad_inputs():
    with pytest.raises(InvalidProblemError, match="capacity policy"):
        worlds.random_problem(2, 3, capacity="medium")  # type: ignore[arg-type]
    with pytest.raises(InvalidProblemError, match="side"):
        worlds.random_problem(2, 3, side=-1)
    with pytest.raises(InvalidProblemError, match="n_agents"):
        worlds.random_problem(0, 3)


def test_training_set_distribution():
    ts = worlds.training_set(200)
    assert len(ts) == 200
    assert {p.n_agents for p in ts} == {5}
    n_tasks = [p.n_tasks for p in ts]
    assert min(n_tasks) == 10 and max(n_tasks) == 20
    extent = [max(p.agents.max(), p.tasks.max()) for p in ts]
    assert max(extent) <= 55 and np.median(extent) > 25
    assert all(p.capacity == p.n_tasks for p in ts)  # loose by default


@pytest.mark.parametrize("n_agents", worlds.PAPER_VALIDATION_AGENTS)
def test_validation_sets(n_agents):
    vs = worlds.validation_set(n_agents, 60)
    assert all(p.n_agents == n_agents for p in vs)
    assert all(2 * n_agents <= p.n_tasks <= 4 * n_agents for p in vs)
    tight = worlds.validation_set(n_agents, 5, capacity="tight")
    assert all(p.capacity == math.ceil(p.n_tasks / n_agents) + 1 for p in tight)


def test_sets_are_prefix_stable_and_independent():
    assert worlds.validation_set(10, 5) == worlds.validation_set(10, 20)[:5]
    assert worlds.training_set(3) == worlds.training_set(10)[:3]
    assert worlds.validation_set(5, 3)[0] != worlds.training_set(3)[0]
    assert worlds.validation_set(5, 3, seed=1) != worlds.validation_set(5, 3)


@pytest.mark.parametrize("family", worlds.WORLD_FAMILIES)
def test_family_sets_are_seeded_prefix_stable_and_sized_as_validation(family):
    a = worlds.family_set(family, 5, n_worlds=6, capacity="tight")
    b = worlds.family_set(family, 5, n_worlds=3, capacity="tight")
    for p, q in zip(a, b):
        assert np.array_equal(p.tasks, q.tasks) and np.array_equal(p.agents, q.agents)
    for p in a:
        assert 10 <= p.n_tasks <= 20 and p.n_agents == 5
        assert p.capacity == -(-p.n_tasks // 5) + 1
        assert (p.tasks >= 0).all() and (p.agents >= 0).all()


def test_families_differ_in_layout():
    rect = np.vstack([p.tasks for p in worlds.family_set("rectangular", 10, 20)])
    width, height = rect.max(axis=0) - rect.min(axis=0)
    assert 3.0 < width / height < 5.0  # a 4:1 workspace
    uni = worlds.family_set("uniform", 10, 20)
    clu = worlds.family_set("clustered", 10, 20)

    def nearest(ps):  # mean nearest-task distance over the diagonal
        out = []
        for p in ps:
            d = p.task_task_dist + np.diag(np.full(p.n_tasks, np.inf))
            box = np.ptp(np.vstack([p.agents, p.tasks]), axis=0)
            out.append(d.min(axis=1).mean() / np.linalg.norm(box))
        return np.mean(out)

    assert nearest(clu) < 0.6 * nearest(uni)  # clustered tasks sit closer together
    depot = worlds.family_set("depot", 10, 20)

    def start_spread(ps):  # mean distance of a start to its nearest other start, over the side
        out = []
        for p in ps:
            d = np.linalg.norm(p.agents[:, None] - p.agents[None], axis=-1)
            out.append((d + np.diag(np.full(p.n_agents, np.inf))).min(axis=1).mean()
                       / np.ptp(p.tasks, axis=0).max())  # fmt: skip
        return np.mean(out)

    assert start_spread(depot) < 0.3 * start_spread(uni)  # the starts crowd around bases
    assert 0.6 * nearest(uni) < nearest(depot) < 1.5 * nearest(uni)  # the tasks are uniform
    assert not np.array_equal(uni[0].tasks, worlds.validation_set(10, 1)[0].tasks)


@pytest.mark.parametrize(
    "args, match",
    [(("spiral", 5), "unknown world family"), (("uniform", 0), "n_agents"),
     (("uniform", 2, -1), "n_worlds"), (("uniform", 2.5), "n_agents")],
)  # fmt: skip
def test_family_set_refuses_bad_arguments(args, match):
    with pytest.raises(InvalidProblemError, match=match):
        worlds.family_set(*args)
