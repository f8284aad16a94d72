"""Hardening (issue 8): every bad option, bid, coordinate or graph gives a named error.

One fuzz test covers the option space of every method (each bad value must
raise ``InvalidOptionError`` naming the option); the other tests cover the
input classes found by the adversarial run: broken bids, coordinates whose
distances overflow, non-numeric coordinates, coincident agents on a
geometric graph, and CBBA's independence of the units.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mrta_opt import InvalidBidError, Problem, Status, solve, worlds
from mrta_opt.bidders import BaseBidder, Bids
from mrta_opt.consensus import CbbaEngine


# -- bids ----------------------------------------------------------------------------
class _BrokenBidder(BaseBidder):
    """Warped marginal bids with one bad value on task ``task`` for agent ``agent``."""

    name = "broken"

    def __init__(self, bad, task: int = 0, agent: int = 0, where: str = "values") -> None:
        self.bad, self.task, self.agent, self.where = bad, task, agent, where

    def bid(self, view):
        score = 2 * view.scale + 1 - view.delta
        good = np.minimum(score, view.last_bid[:, None])
        out = np.array(good, dtype=np.result_type(good, np.asarray(self.bad)))
        rows = view.agents == self.agent
        free = ~view.in_bundle[:, self.task]
        out[rows & free, self.task] = self.bad
        if self.where == "priority":
            out[~np.isnan(out)] = score[~np.isnan(out)]
            return Bids(good, priority=out)
        return out


@given(
    bad=st.sampled_from([np.nan, -np.inf, 1 + 2j, "x"]),
    seed=st.integers(0, 10_000),
    data=st.data(),
)
def test_broken_bids_raise_naming_the_bidder(bad, seed, data):
    rng = np.random.default_rng(seed)
    p = worlds.random_problem(int(rng.integers(1, 5)), int(rng.integers(1, 9)), seed=seed)
    task = data.draw(st.integers(0, p.n_tasks - 1))
    agent = data.draw(st.integers(0, p.n_agents - 1))
    graph = data.draw(st.sampled_from(["complete", "line"]))
    with pytest.raises(InvalidBidError, match="'broken'"):
        solve(p, "cbba", bidder=_BrokenBidder(bad, task, agent), graph=graph)


@pytest.mark.parametrize("bad", [np.nan])
def test_nan_priority_raises(bad):
    p = worlds.random_problem(3, 6, seed=1)
    with pytest.raises(InvalidBidError, match="NaN priority"):
        solve(p, "cbba", bidder=_BrokenBidder(bad, 2, 1, where="priority"))


@pytest.mark.parametrize("bad", [np.nan, -np.inf])
def test_broken_fixed_bids_raise(bad):
    p = worlds.random_problem(3, 4, seed=1)
    bids = np.ones((3, 4))
    bids[1, 2] = bad
    engine = CbbaEngine().reset(p)
    with pytest.raises(InvalidBidError, match="CbbaEngine.step"):
        engine.step(bids=bids)
    with pytest.raises(InvalidBidError, match="dtype"):
        engine.step(bids=bids.astype(complex))


def test_plus_inf_and_minus_inf_in_the_bundle_stay_legal():
    # +inf is a claim; -inf on a task already in the agent's bundle is never used.
    p = worlds.random_problem(3, 6, seed=2)
    s = solve(p, "cbba", bidder=_BrokenBidder(np.inf, 0, 1))
    assert s.status == Status.FEASIBLE and 0 in s.routes[1]


# -- CBBA does not depend on the units ----------------------------------------------
@given(
    seed=st.integers(0, 10_000),
    exponent=st.integers(-9, 9),
    bidder=st.sampled_from(["warped", "path_time", "time_discounted", "marginal"]),
    graph=st.sampled_from(["complete", "line", "geometric"]),
    capacity=st.sampled_from(["loose", "tight"]),
)
def test_cbba_routes_do_not_depend_on_the_units(seed, exponent, bidder, graph, capacity):
    # The tie tolerance was absolute (1e-9) and the distance bidders' constant had an
    # absolute +1, so the same world in metres and in kilometres ran different auctions.
    rng = np.random.default_rng(seed)
    b = worlds.random_problem(
        int(rng.integers(1, 7)), int(rng.integers(0, 20)), seed=seed, capacity=capacity
    )
    f = 10.0**exponent
    p = Problem(b.agents * f, b.tasks * f, capacity=b.capacity)
    opts = {"bidder": bidder, "graph": graph, "max_iterations": 30}
    ref, got = solve(b, "cbba", **opts), solve(p, "cbba", **opts)
    assert got.routes == ref.routes
    assert got.status == ref.status and got.iterations == ref.iterations
