"""The bid report: the runner-up each agent hears, its cost in bytes, and that it
changes no consensus rule."""

from __future__ import annotations

import numpy as np
import pytest

from mrta_opt import Problem
from mrta_opt.bidders import Bids, LocalView, WarpedBidder
from mrta_opt.consensus import CbbaEngine
from mrta_opt.consensus.bid_report import message_bytes
from mrta_opt.errors import InvalidOptionError
from mrta_opt.worlds import family_set


class ReportingWarped(WarpedBidder):
    """Warped CBBA that asks for the bid report."""

    name = "warped-report"
    message = "bid_report"


class FixedBids:
    """Bids that never change: ``table[agent, task]`` (the same every request)."""

    name = "fixed"
    recompute = True
    message = "bid_report"

    def __init__(self, table: np.ndarray) -> None:
        self.table = table

    def reset(self, n_agents: int, n_tasks: int) -> None:
        pass

    def bid(self, view: LocalView) -> Bids:
        out = self.table[view.agents].copy()
        out[view.in_bundle] = -np.inf
        return Bids(out)


def _world(n_agents: int = 3, n_tasks: int = 4, capacity: int = 5, seed: int = 0) -> Problem:
    rng = np.random.default_rng(seed)
    return Problem(rng.random((n_agents, 2)), rng.random((n_tasks, 2)), capacity=capacity)


def _expected_runner_up(table: np.ndarray, heard: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Brute force: every agent takes every task in round 1 (capacity above the task
    count), so it reports its bid on each; ``z`` is each agent's belief at the end of
    the round (release may have reset some to none)."""
    n_a, n_t = table.shape
    out = np.zeros((n_a, n_t))
    for i in range(n_a):
        for j in range(n_t):
            bids = [table[k, j] for k in range(n_a) if heard[i, k] and k not in (i, z[i, j])]
            out[i, j] = max(bids, default=0.0)
    return out


TABLE = np.array([[5.0, 1.0, 2.0, 7.0], [4.0, 3.0, 6.0, 1.0], [1.0, 2.5, 5.5, 6.5]])


def test_runner_up_on_a_complete_graph_is_the_best_other_bid() -> None:
    engine = CbbaEngine(FixedBids(TABLE))
    engine.reset(_world())
    engine.step()
    z = engine.state.z
    assert (z[0] == TABLE.argmax(axis=0)).all()  # agent 0 keeps what it was told
    expected = _expected_runner_up(TABLE, ~np.eye(3, dtype=bool), z)
    np.testing.assert_array_equal(engine.state.runner_up, expected)
    # task 0: agent 0 wins (5.0); agent 0 heard 4.0 from agent 1, agent 2 heard 4.0 too
    assert engine.state.runner_up[0, 0] == 4.0 and engine.state.runner_up[2, 0] == 4.0
    np.testing.assert_array_equal(engine.observe().runner_up, engine.state.runner_up)


def test_runner_up_is_heard_from_neighbours_only() -> None:
    engine = CbbaEngine(FixedBids(TABLE), graph="line")  # 0 - 1 - 2
    engine.reset(_world())
    engine.step()
    heard = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], dtype=bool)
    expected = _expected_runner_up(TABLE, heard, engine.state.z)
    np.testing.assert_array_equal(engine.state.runner_up, expected)
    # agent 0 never hears agent 2's 6.5 on task 3 (not relayed); it holds task 3 itself
    assert engine.state.runner_up[0, 3] == 1.0


def test_full_agents_report_no_bid_on_tasks_they_cannot_take() -> None:
    # capacity 1: each agent takes its top task and is full, so it reports only that claim
    table = np.array([[5.0, 4.0, 1.0], [4.5, 1.0, 3.0], [1.0, 0.5, 2.0]])
    engine = CbbaEngine(FixedBids(table))
    engine.reset(_world(n_agents=3, n_tasks=3, capacity=1))
    engine.step()
    # agent 0 claims task 0 (5.0) and agent 1 also bid on task 0 (4.5) in round 1; agent
    # 2 bid 2.0 on task 2. Agent 2 believes agent 0 wins task 0; the runner-up is 1's 4.5.
    assert engine.state.runner_up[2, 0] == 4.5
    # nobody reported a bid on task 1 except as a claim: 0 is "none heard"
    assert (engine.state.runner_up[:, 1] == 0.0).all()


@pytest.mark.parametrize("graph, drop", [("complete", 0.0), ("ring", 0.3)])
def test_the_report_changes_no_consensus_rule(graph: str, drop: float) -> None:
    for p in family_set("uniform", 6, n_worlds=5, seed=11, capacity="tight"):
        plain = CbbaEngine("warped", graph=graph, drop_prob=drop, seed=4).reset(p).run(100)
        reported = CbbaEngine(ReportingWarped(), graph=graph, drop_prob=drop, seed=4)
        result = reported.reset(p).run(100)
        assert result.routes == plain.routes
        assert result.iterations == plain.iterations
        assert result.messages == plain.messages
        assert plain.info["message"] == "standard"
        assert result.info["message"] == "bid_report"
        n_a, n_t = p.n_agents, p.n_tasks
        assert plain.info["consensus_message_bytes"] == plain.messages * message_bytes(n_a, n_t)
        assert result.info["consensus_message_bytes"] == result.messages * (
            message_bytes(n_a, n_t) + 8 * n_t
        )
        assert (reported.state.runner_up >= 0).all()
        assert reported.state.runner_up.max() > 0


def test_without_the_report_nothing_is_heard() -> None:
    engine = CbbaEngine("warped")
    engine.reset(_world(n_agents=4, n_tasks=8, capacity=2))
    engine.run(100)
    assert (engine.observe().runner_up == 0).all()


def test_an_unknown_message_is_refused() -> None:
    class Odd(WarpedBidder):
        name = "odd"
        message = "gossip"

    with pytest.raises(InvalidOptionError, match="gossip"):
        CbbaEngine(Odd())


def test_a_message_chosen_per_world_is_checked_on_reset() -> None:
    class PerWorld(WarpedBidder):
        name = "per-world"

        def message_for(self, problem):
            return "bid_report" if problem.n_tasks > 6 else "gossip"

    engine = CbbaEngine(PerWorld())
    engine.reset(_world(n_agents=3, n_tasks=8, capacity=3))
    assert engine.message == "bid_report"
    engine.run(100)
    assert engine.result().info["message"] == "bid_report"
    with pytest.raises(InvalidOptionError, match="gossip"):
        engine.reset(_world(n_agents=3, n_tasks=5, capacity=2))
