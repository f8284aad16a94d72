"""A portfolio of CBBA runs: the cost flood, the team's choice, its accounting and its options."""

from __future__ import annotations

import networkx as nx
import numpy as np
import pytest

import mrta_opt
from mrta_opt import InvalidOptionError, Status, worlds
from mrta_opt.consensus.graphs import communication_graph
from mrta_opt.consensus.portfolio import agree_on_cheapest
from mrta_opt.dynamic import Mission

CLASSIC = ("warped", "time_discounted", "path_time")


def _graph(spec, n: int):
    return communication_graph(spec, worlds.random_problem(n, 1, seed=0))


# -- the cost flood ------------------------------------------------------------------
def test_complete_graph_agrees_in_one_round_on_the_cheapest():
    g = _graph("complete", 4)
    costs = np.array([[3.0, 1.0, 2.0], [3.0, 1.0, 2.0], [3.0, 1.0, 2.5], [3.0, 1.0, 2.0]])
    a = agree_on_cheapest(g, costs)
    assert a.complete and a.rounds == 1
    assert a.messages == 12 and a.delivered == 12
    assert a.message_bytes == 12 * 1 * 3 * 8  # each sender knows its own row of 3 costs
    assert a.totals == pytest.approx((12.0, 4.0, 8.5))
    assert a.chosen == 1


def test_ties_go_to_the_first_run():
    g = _graph("complete", 3)
    costs = np.array([[1.0, 1.0], [2.0, 2.0], [0.5, 0.5]])
    assert agree_on_cheapest(g, costs).chosen == 0


@pytest.mark.parametrize("seed", range(4))
def test_without_loss_the_flood_takes_the_diameter(seed):
    g_nx = nx.connected_watts_strogatz_graph(9, 2, 0.4, seed=seed)
    g = _graph(g_nx, 9)
    a = agree_on_cheapest(g, np.ones((9, 2)))
    assert a.complete
    assert a.rounds == nx.diameter(g_nx)
    assert a.messages == a.rounds * 2 * g_nx.number_of_edges()


def test_one_agent_needs_no_messages():
    a = agree_on_cheapest(_graph("complete", 1), np.array([[2.0, 1.0]]))
    assert (a.rounds, a.messages, a.chosen, a.complete) == (0, 0, 1, True)


def test_message_loss_slows_the_flood_but_it_completes_and_repeats():
    g = _graph("ring", 8)
    costs = np.arange(16, dtype=float).reshape(8, 2)[:, ::-1].copy()
    lossy = [agree_on_cheapest(g, costs, drop_prob=0.5, rng=np.random.default_rng(3))
             for _ in range(2)]  # fmt: skip
    assert lossy[0] == lossy[1]
    assert lossy[0].complete and lossy[0].rounds > 4  # a ring of 8 has diameter 4
    assert lossy[0].delivered < lossy[0].messages
    assert lossy[0].chosen == 1


def test_a_flood_that_runs_out_of_rounds_keeps_the_first_run():
    g = _graph("line", 6)
    a = agree_on_cheapest(g, np.array([[2.0, 1.0]] * 6), max_rounds=2)
    assert not a.complete and a.rounds == 2 and a.chosen == 0


def test_the_flood_refuses_mismatched_costs_and_loss_without_an_rng():
    g = _graph("complete", 3)
    with pytest.raises(ValueError, match="3 agents"):
        agree_on_cheapest(g, np.ones((4, 2)))
    with pytest.raises(ValueError, match="n_agents, n_runs"):
        agree_on_cheapest(g, np.ones(3))
    with pytest.raises(ValueError, match="rng"):
        agree_on_cheapest(g, np.ones((3, 2)), drop_prob=0.2)


# -- the portfolio through solve -----------------------------------------------------
@pytest.mark.parametrize("improve", ["none", "trade"])
@pytest.mark.parametrize("seed", range(6))
def test_the_portfolio_keeps_the_cheapest_of_its_bidders_runs(seed, improve):
    p = worlds.random_problem(2 + seed % 5, 6 + 3 * seed, seed=seed, capacity="tight")
    alone = [mrta_opt.solve(p, "cbba", bidder=b, improve=improve) for b in CLASSIC]
    both = mrta_opt.solve(p, "cbba", bidder=CLASSIC[0], portfolio=CLASSIC[1:], improve=improve)
    best = min(s.cost for s in alone)
    assert both.cost == pytest.approx(best, rel=1e-12)
    assert both.cost <= alone[0].cost + 1e-9
    k = both.info["portfolio_choice"]
    assert both.routes == alone[k].routes
    assert both.info["portfolio"] == CLASSIC
    assert both.info["portfolio_costs"] == pytest.approx([s.cost for s in alone])
    assert both.iterations == max(s.iterations for s in alone) + both.info["agreement_rounds"]
    assert both.messages == sum(s.messages for s in alone) + both.info["agreement_messages"]
    runs = both.info["portfolio_runs"]
    assert [r["messages"] for r in runs] == [s.messages for s in alone]
    assert [r["consensus_message_bytes"] for r in runs] == [
        s.info["consensus_message_bytes"] for s in alone
    ]
    assert both.status == Status.FEASIBLE


def test_a_portfolio_on_a_lossy_ring_repeats_with_its_seed():
    p = worlds.random_problem(6, 18, seed=4, capacity="tight")
    opts = dict(graph="ring", drop_prob=0.3, seed=5, portfolio="time_discounted")
    a, b = (mrta_opt.solve(p, "cbba", **opts) for _ in range(2))
    assert a.routes == b.routes and a.messages == b.messages and a.iterations == b.iterations
    assert a.info["agreement_complete"] and a.info["agreement_rounds"] >= 3  # ring of 6
    assert a.cost <= mrta_opt.solve(p, "cbba", graph="ring", drop_prob=0.3, seed=5).cost + 1e-9


def test_an_empty_portfolio_is_the_bidder_alone():
    p = worlds.random_problem(4, 12, seed=1, capacity="tight")
    a = mrta_opt.solve(p, "cbba", portfolio=[])
    b = mrta_opt.solve(p, "cbba")
    assert a.routes == b.routes and a.messages == b.messages and "portfolio" not in a.info


def test_the_learned_bidder_in_a_portfolio_with_warped():
    pytest.importorskip("torch")
    p = worlds.random_problem(5, 16, seed=2, capacity="tight")
    both = mrta_opt.solve(p, "cbba", bidder="learned", portfolio="warped", improve="none")
    alone = [mrta_opt.solve(p, "cbba", bidder=b, improve="none") for b in ("learned", "warped")]
    assert both.cost == pytest.approx(min(s.cost for s in alone), rel=1e-12)


@pytest.mark.parametrize(
    ("value", "match"),
    [
        (3, "portfolio=3"),
        ([1, "warped"], "portfolio="),
        ({"warped"}, "portfolio="),
        (["no-such-bidder"], "unknown bidder 'no-such-bidder'"),
    ],
)
def test_bad_portfolios_are_refused_by_name(value, match):
    p = worlds.random_problem(3, 6, seed=0)
    with pytest.raises(InvalidOptionError, match=match):
        mrta_opt.solve(p, "cbba", portfolio=value)


def test_missions_do_not_take_a_portfolio():
    p = worlds.random_problem(3, 6, seed=0)
    with pytest.raises(InvalidOptionError, match="portfolio"):
        Mission(p, portfolio="time_discounted")


# -- costs carried by consensus messages -----------------------------------------------
def test_costs_final_a_diameter_before_the_last_broadcast_need_no_flood():
    g = _graph("line", 5)  # diameter 4
    costs = np.array([[2.0, 1.0]] * 5)
    carried = agree_on_cheapest(g, costs, final_after=[3, 2], broadcast_rounds=7)
    assert (carried.carried, carried.rounds, carried.messages) == (2, 0, 0)
    assert carried.complete and carried.chosen == 1
    # run 0 final too late to cross the line before the broadcasts end: its costs are flooded
    short = agree_on_cheapest(g, costs, final_after=[4, 2], broadcast_rounds=7)
    assert (short.carried, short.rounds, short.chosen) == (1, 4, 1)
    assert short.totals == carried.totals


def test_carried_tables_cost_bytes_with_a_version_per_cost():
    g = _graph("complete", 3)
    a = agree_on_cheapest(g, np.ones((3, 1)), final_after=[0], broadcast_rounds=2)
    # round 1: each of 6 messages carries its sender's own cost; round 2: all three
    assert a.carried == 1 and a.rounds == 0
    assert a.message_bytes == (6 * 1 + 6 * 3) * (8 + 4)


def test_nothing_is_carried_on_lossy_links():
    g = _graph("ring", 6)
    a = agree_on_cheapest(g, np.ones((6, 2)), drop_prob=0.2, rng=np.random.default_rng(0),
                          final_after=[0, 0], broadcast_rounds=50)  # fmt: skip
    assert a.carried == 0 and a.rounds >= 3


@pytest.mark.parametrize("final_after", [[0], [0, -1], "01", [0, 1.5]])
def test_bad_final_rounds_are_refused(final_after):
    with pytest.raises(InvalidOptionError, match="final_after"):
        agree_on_cheapest(_graph("complete", 3), np.ones((3, 2)), final_after=final_after)


@pytest.mark.parametrize("graph", ["complete", "line", "ring", "star"])
@pytest.mark.parametrize("seed", range(3))
def test_a_portfolio_with_bids_alone_agrees_within_its_runs_rounds(graph, seed):
    p = worlds.random_problem(6, 20, seed=seed, capacity="tight")
    both = mrta_opt.solve(p, "cbba", bidder="warped", portfolio="path_time", improve="none",
                          graph=graph)  # fmt: skip
    runs = both.info["portfolio_runs"]
    assert both.info["agreement_carried"] == 2 and both.info["agreement_rounds"] == 0
    assert both.iterations == max(r["iterations"] for r in runs)
    assert both.messages == sum(r["messages"] for r in runs)
    costs = both.info["portfolio_costs"]
    assert both.info["portfolio_choice"] == int(np.argmin(costs))
    assert both.cost == pytest.approx(min(costs))


def test_a_portfolio_with_trade_floods_after_its_runs():
    p = worlds.random_problem(6, 20, seed=1, capacity="tight")
    both = mrta_opt.solve(p, "cbba", bidder="warped", portfolio="path_time", graph="line")
    assert both.info["agreement_carried"] == 0 and both.info["agreement_rounds"] == 5
    assert both.iterations == (max(r["iterations"] for r in both.info["portfolio_runs"])
                               + both.info["agreement_rounds"])  # fmt: skip
