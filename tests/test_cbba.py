"""CBBA end to end: greedy equivalence, convergence, caps, graphs, message loss, step API."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

import mrta_opt
from mrta_opt import InvalidOptionError, Problem, Status, worlds
from mrta_opt.bidders import make_bidder
from mrta_opt.consensus import CbbaEngine, as_greedy_score
from mrta_opt.errors import CommunicationGraphError
from mrta_opt.heuristics import sequential_greedy


def _world(seed: int, capacity: str = "loose") -> Problem:
    rng = np.random.default_rng(seed)
    n_a, n_t = int(rng.integers(2, 9)), int(rng.integers(1, 25))
    return worlds.random_problem(n_a, n_t, seed=seed, capacity=capacity)


def _graph(name: str, n: int, seed: int):
    if name == "random":
        return nx.connected_watts_strogatz_graph(n, 2, 0.3, seed=seed) if n >= 3 else "complete"
    return name


def _assert_consistent(engine: CbbaEngine) -> None:
    """Converged state: every agent agrees, each task sits in exactly one bundle."""
    s = engine.state
    assert engine.converged and engine.agreed()
    held = s.in_bundle.sum(axis=0)
    assert (held == 1).all()
    owner = np.argmax(s.in_bundle, axis=0)
    np.testing.assert_array_equal(s.z, np.broadcast_to(owner, s.z.shape))


# -- greedy equivalence under a DMG bidder -----------------------------------------
@pytest.mark.parametrize("graph", ["complete", "line", "ring", "random"])
@pytest.mark.parametrize("capacity", ["loose", "tight"])
def test_dmg_cbba_reproduces_sequential_greedy(graph, capacity):
    # ``path_time`` is DMG, and the greedy oracle is driven by the same bidder object.
    # CBBA's SGA-equivalence argument has a gap: an agent can skip a task whose
    # winning bid it knows is stale (placed by an agent that will release it) and
    # fill its bundle meanwhile; measured on 400 such worlds per setting, 98-99%
    # match exactly. Every run must converge to a consistent allocation.
    bidder = make_bidder("path_time")
    score = as_greedy_score(bidder)
    same = 0
    n_worlds = 100
    for seed in range(n_worlds):
        p = _world(seed, capacity)
        engine = CbbaEngine(bidder, _graph(graph, p.n_agents, seed)).reset(p)
        result = engine.run(max_iterations=2000)
        assert result.status is Status.FEASIBLE
        _assert_consistent(engine)
        same += result.routes == sequential_greedy(p, score)
    assert same >= 0.95 * n_worlds


def test_dmg_cbba_equals_greedy_within_the_dmg_convergence_bound():
    bidder = make_bidder("path_time")
    for seed in range(20):
        p = _world(seed)
        r = CbbaEngine(bidder, "line").reset(p).run(max_iterations=5000)
        diameter = p.n_agents - 1
        n_min = min(p.n_tasks, p.n_agents * p.max_route_length)
        assert r.iterations <= n_min * diameter + diameter + 1


# -- convergence and validity ----------------------------------------------------
@pytest.mark.parametrize("bidder", ["warped", "path_time", "time_discounted"])
@pytest.mark.parametrize("graph", ["complete", "line", "geometric"])
def test_converged_allocation_is_conflict_free_and_complete(bidder, graph):
    for p in worlds.validation_set(5, 6):
        engine = CbbaEngine(bidder, graph).reset(p)
        result = engine.run(max_iterations=500)
        assert result.status is Status.FEASIBLE
        _assert_consistent(engine)
        assert result.routes == engine.paths()
        assert result.info["tasks_completed"] == 0 and result.info["conflicts_resolved"] == 0
        mrta_opt.Solution.from_routes(p, result.routes).verify(p)


def test_solve_reports_rounds_and_messages():
    p = worlds.validation_set(10, 1)[0]
    s = mrta_opt.solve(p, "cbba", improve="none")
    s.verify(p)
    assert s.status is Status.FEASIBLE and s.method == "cbba"
    assert s.messages == s.iterations * p.n_agents * (p.n_agents - 1)
    assert s.info["bidder"] == "warped" and s.info["graph"] == "complete"
    assert s.info["rounds_to_agreement"] == s.iterations - 1  # one quiet round confirms


def test_convergence_waits_for_the_diameter():
    p = worlds.validation_set(5, 1)[0]
    line = CbbaEngine("warped", "line").reset(p)
    line.run(500)
    assert line.patience == 4
    assert line.round - line.result().info["rounds_to_agreement"] == 4
    quiet = [h.changed.any() for h in line.history[-4:]]
    assert not any(quiet)


def test_marginal_oscillation_is_capped_and_warped_converges():
    problems = worlds.validation_set(5, 6)
    capped = 0
    for p in problems:
        m = mrta_opt.solve(p, "cbba", bidder="marginal", max_iterations=30, improve="none")
        m.verify(p)  # valid even when capped
        if m.status is Status.NOT_CONVERGED:
            capped += 1
            assert m.iterations == 30
        w = mrta_opt.solve(p, "cbba", bidder="warped", max_iterations=30, improve="none")
        assert w.status is Status.FEASIBLE and w.iterations < 30
    assert capped >= 3


def test_not_converged_allocation_is_deterministic_and_valid():
    p = worlds.validation_set(5, 2)[1]
    a = mrta_opt.solve(p, "cbba", bidder="marginal", max_iterations=7)
    b = mrta_opt.solve(p, "cbba", bidder="marginal", max_iterations=7)
    assert a.status is Status.NOT_CONVERGED
    assert a.routes == b.routes
    assert a.info["converged"] is False


def test_capped_state_with_conflicts_is_repaired():
    p = worlds.random_problem(4, 12, seed=3, capacity="tight")
    engine = CbbaEngine("warped").reset(p)
    engine.step()  # round 1 only: not converged
    result = engine.result()
    assert result.status is Status.NOT_CONVERGED
    mrta_opt.Solution.from_routes(p, result.routes).verify(p)


# -- edge cases -------------------------------------------------------------------
def test_one_agent_takes_everything_in_greedy_order():
    p = worlds.random_problem(1, 9, seed=2)
    s = mrta_opt.solve(p, "cbba", improve="none")
    assert s.status is Status.FEASIBLE and s.messages == 0
    assert s.routes == mrta_opt.solve(p, "greedy").routes


def test_more_agents_than_tasks():
    p = worlds.random_problem(8, 3, seed=4)
    for graph in ("complete", "line", "star"):
        s = mrta_opt.solve(p, "cbba", graph=graph)
        assert s.status is Status.FEASIBLE
        assert sum(len(r) for r in s.routes) == 3


def test_capacity_one():
    p = worlds.random_problem(6, 6, seed=5, capacity=1)
    for bidder in ("warped", "path_time", "marginal"):
        s = mrta_opt.solve(p, "cbba", bidder=bidder, graph="ring")
        assert all(len(r) == 1 for r in s.routes)


def test_zero_tasks():
    p = Problem([[0, 0], [1, 1]], np.zeros((0, 2)))
    s = mrta_opt.solve(p, "cbba", improve="none")
    assert s.routes == ((), ()) and s.status is Status.FEASIBLE and s.iterations == 1


def test_disconnected_graph_is_rejected():
    p = worlds.random_problem(4, 5, seed=1)
    g = nx.Graph([(0, 1), (2, 3)])
    with pytest.raises(CommunicationGraphError, match="disconnected"):
        mrta_opt.solve(p, "cbba", graph=g)
    with pytest.raises(CommunicationGraphError, match="disconnected"):
        mrta_opt.solve(p, "cbba", graph="geometric", comm_range=1e-6)
    with pytest.raises(CommunicationGraphError, match="nodes"):
        mrta_opt.solve(p, "cbba", graph=nx.path_graph(3))
    with pytest.raises(CommunicationGraphError, match="unknown graph"):
        mrta_opt.solve(p, "cbba", graph="hypercube")


def test_adjacency_matrix_graph():
    p = worlds.random_problem(3, 6, seed=1)
    adj = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]])
    a = mrta_opt.solve(p, "cbba", graph=adj)
    b = mrta_opt.solve(p, "cbba", graph="line")
    assert a.routes == b.routes and a.iterations == b.iterations


@pytest.mark.parametrize("graph", ["complete", "line", "geometric"])
def test_message_loss_still_converges(graph):
    for seed, p in enumerate(worlds.validation_set(5, 4)):
        engine = CbbaEngine("warped", graph, drop_prob=0.3, seed=seed).reset(p)
        result = engine.run(max_iterations=500)
        assert result.status is Status.FEASIBLE
        _assert_consistent(engine)
        assert result.info["delivered"] < result.messages


def test_message_loss_is_seeded():
    p = worlds.validation_set(10, 1)[0]
    a = mrta_opt.solve(p, "cbba", drop_prob=0.5, seed=7)
    b = mrta_opt.solve(p, "cbba", drop_prob=0.5, seed=7)
    c = mrta_opt.solve(p, "cbba", drop_prob=0.5, seed=8)
    assert (a.routes, a.iterations, a.info["delivered"]) == (
        b.routes,
        b.iterations,
        b.info["delivered"],
    )
    assert a.info["delivered"] != c.info["delivered"]


# -- options -------------------------------------------------------------------------
def test_bad_options_are_rejected():
    p = worlds.random_problem(2, 3, seed=0)
    with pytest.raises(InvalidOptionError, match="available bidders: warped, marginal"):
        mrta_opt.solve(p, "cbba", bidder="nope")
    with pytest.raises(InvalidOptionError, match="drop_prob"):
        mrta_opt.solve(p, "cbba", drop_prob=1.0)
    with pytest.raises(InvalidOptionError, match="max_iterations"):
        mrta_opt.solve(p, "cbba", max_iterations=0)
    with pytest.raises(InvalidOptionError, match="bad options for bidder"):
        mrta_opt.solve(p, "cbba", bidder="warped", bidder_options={"colour": 1})
    with pytest.raises(InvalidOptionError, match="release_reset"):
        mrta_opt.solve(p, "cbba", release_reset="some")
    with pytest.raises(InvalidOptionError, match="does not take"):
        mrta_opt.solve(p, "cbba", bidders="warped")


def test_bidder_options_reach_the_bidder():
    p = worlds.validation_set(5, 1)[0]
    short = CbbaEngine("time_discounted", bidder_options={"half_life": 0.2}).reset(p)
    long = CbbaEngine("time_discounted", bidder_options={"half_life": 5.0}).reset(p)
    assert short.bidder.half_life == 0.2
    short.run(100)
    long.run(100)
    assert short.state.y.max() < long.state.y.max()  # faster discounting, lower bids


# -- step-wise API -------------------------------------------------------------------
def test_step_api_reports_progress_and_matches_run():
    p = worlds.validation_set(10, 1)[0]
    engine = CbbaEngine().reset(p)
    first = engine.step()
    assert first.round == 1 and first.added.sum() > 0 and first.changed.all()
    assert first.messages == first.delivered == p.n_agents * (p.n_agents - 1)
    while not engine.converged:
        last = engine.step()
    assert last.converged and last.agreed and last.n_conflicts == 0
    assert (last.assignment >= 0).all() and not last.changed.any()
    assert engine.result().routes == mrta_opt.solve(p, "cbba", improve="none").routes
    # reset reuses the engine from scratch
    engine.reset(p)
    assert engine.round == 0 and engine.state.length.sum() == 0


def test_external_bids_drive_the_engine():
    # One agent per task bid: agent a bids 10 on task a and 1 elsewhere.
    p = worlds.random_problem(3, 3, seed=1)
    bids = np.ones((3, 3)) + 9 * np.eye(3)
    engine = CbbaEngine().reset(p)
    view = engine.observe()
    assert view.n_agents == 3 and view.round == 1
    while not engine.converged:
        engine.step(bids=bids)
    assert engine.paths() == ((0,), (1,), (2,))
    np.testing.assert_array_equal(engine.state.y[0], [10.0, 10.0, 10.0])


def test_external_bids_shape_is_checked():
    p = worlds.random_problem(3, 4, seed=1)
    engine = CbbaEngine().reset(p)
    with pytest.raises(ValueError, match="shape"):
        engine.step(bids=np.ones((3, 3)))


# -- scores that outlive their problem -------------------------------------------
def test_greedy_score_does_not_reuse_a_freed_problems_scale():
    # The score used to cache the mission scale under id(problem); CPython reuses
    # the id of a freed problem, so a later world got the earlier world's scale.
    score = as_greedy_score(make_bidder("path_time"))
    for s in range(20):
        p = Problem(np.zeros((1, 2)), [[1.0 + s, 1.0]])
        expected = (p.max_route_length + 1) * p.diagonal + 1 - p.agent_task_dist[0, 0]
        assert score(p, 0, (), p.agent_task_dist[0].copy())[0] == pytest.approx(expected)
        del p


class _InfiniteBidder:
    """Marginal bids, but every agent bids +inf on task 0 until it holds it."""

    name, recompute = "inf", True

    def reset(self, n_agents, n_tasks):
        pass

    def bid(self, view):
        v = 2 * view.scale + 1 - view.delta
        v[:, 0] = np.where(view.in_bundle[:, 0], -np.inf, np.inf)
        return v


@pytest.mark.parametrize("graph", ["complete", "line"])
def test_infinite_bids_tie_to_the_lower_agent_and_converge(graph):
    # A +inf claim used to be dropped by the complete-graph closed form (and equal
    # infinities never tied in the table), so such runs never converged.
    p = worlds.random_problem(3, 6, seed=1)
    engine = CbbaEngine(_InfiniteBidder(), graph)
    result = engine.reset(p).run(30)
    assert result.status == Status.FEASIBLE
    _assert_consistent(engine)
    assert engine.assignment()[0] == 0
