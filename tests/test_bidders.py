"""Bidders: DMG where claimed, warping, local views, registry, torch and batched bidders."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import mrta_opt
from mrta_opt import InvalidOptionError, Problem, worlds
from mrta_opt.bidders import (
    BaseBidder,
    Bids,
    LocalView,
    PathTimeBidder,
    TimeDiscountedBidder,
    as_bids,
    available_bidders,
    bid_views,
    make_bidder,
)
from mrta_opt.consensus import AgentState, CbbaEngine


def _view(p: Problem, paths: list[list[int]]) -> LocalView:
    s = AgentState.empty(p)
    for a, path in enumerate(paths):
        for t in path:
            s.insert(p, np.array([a]), np.array([t]))
    return LocalView(p, s, np.arange(p.n_agents))


@given(seed=st.integers(0, 5000), n_tasks=st.integers(2, 12), data=st.data())
def test_path_time_is_dmg(seed, n_tasks, data):
    rng = np.random.default_rng(seed)
    p = Problem(rng.uniform(0, 20, (1, 2)), rng.uniform(0, 20, (n_tasks, 2)))
    order = data.draw(st.permutations(range(n_tasks)))
    k = data.draw(st.integers(0, n_tasks - 1))
    bidder = PathTimeBidder()
    s = AgentState.empty(p)
    for t in order[:k]:
        before = bidder.bid(LocalView(p, s, np.array([0]))).values[0]
        s.insert(p, np.array([0]), np.array([t]))
        after = bidder.bid(LocalView(p, s, np.array([0]))).values[0]
        free = ~s.in_bundle[0]
        assert (after[free] <= before[free] + 1e-9).all()


def test_time_discounted_insertion_score_is_not_dmg():
    # Start at the origin, one task at (10, 0); j at (5, 3). Adding k at (5, 3.1)
    # right before the far task shrinks j's detour and so raises j's bid.
    p = Problem([[0.0, 0.0]], [[10.0, 0.0], [5.0, 3.0], [5.0, 3.1]])
    raw = TimeDiscountedBidder(half_life=0.5, warp=False)
    without_k = raw.bid(_view(p, [[0]])).values[0, 1]
    with_k = raw.bid(_view(p, [[0, 2]])).values[0, 1]
    assert with_k > without_k
    warped = TimeDiscountedBidder(half_life=0.5)
    view = _view(p, [[0, 2]])
    assert warped.bid(view).values[0, 1] <= view.last_bid[0]


def test_marginal_and_warped_bids():
    p = worlds.random_problem(2, 8, seed=3)
    view = _view(p, [[1, 4], []])
    c = 2 * p.diagonal + 1
    marg = make_bidder("marginal").bid(view).values
    np.testing.assert_allclose(marg, c - view.delta)
    warped = make_bidder("warped").bid(view)
    np.testing.assert_allclose(warped.priority, c - view.delta)
    assert (warped.values[0] <= view.last_bid[0]).all()
    np.testing.assert_allclose(warped.values[1], c - view.delta[1])  # empty bundle: no cap


def test_warped_bids_never_rise_along_a_bundle():
    for p in worlds.validation_set(10, 3):
        engine = CbbaEngine("warped").reset(p)
        engine.run(100)
        s = engine.state
        for i in range(p.n_agents):
            bids = s.y[i, s.bundle[i, : s.length[i]]]
            assert (np.diff(bids) <= 1e-12).all()


def test_local_view_holds_only_the_agents_own_rows():
    p = worlds.random_problem(4, 6, seed=1)
    engine = CbbaEngine().reset(p)
    engine.step()
    view = engine.observe([2, 0])
    s = engine.state
    np.testing.assert_array_equal(view.position, p.agents[[2, 0]])
    np.testing.assert_array_equal(view.y, s.y[[2, 0]])
    np.testing.assert_array_equal(view.bundle, s.bundle[[2, 0]])
    np.testing.assert_array_equal(view.dist_to_tasks, p.agent_task_dist[[2, 0]])
    assert view.timestamps.shape == (2, 4)
    np.testing.assert_allclose(
        view.route_length, [p.route_cost(a, engine.paths()[a]) for a in (2, 0)]
    )
    times = view.arrival_times()
    for r, a in enumerate((2, 0)):
        n = s.length[a]
        if n:
            assert times[r, n - 1] == pytest.approx(view.route_length[r])


def test_registry_and_errors():
    from mrta_opt.bidders import shipped_models

    # the classic bidders, then the shipped learned ones ("lstm" is a real name)
    assert available_bidders() == (
        "warped", "marginal", "time_discounted", "path_time", *shipped_models()
    )  # fmt: skip
    assert make_bidder().name == "warped"
    with pytest.raises(InvalidOptionError, match="available bidders"):
        make_bidder("no-such-bidder")
    with pytest.raises(InvalidOptionError, match="bidder must be"):
        make_bidder(42)  # type: ignore[arg-type]
    with pytest.raises(InvalidOptionError, match="only apply"):
        make_bidder(PathTimeBidder(), reward=3.0)
    with pytest.raises(ValueError, match="shape"):
        as_bids(np.ones((2, 3)), (2, 4))


class CountingBidder(BaseBidder):
    """Bids once per round (like the paper's Algorithm 1), counting calls and rows."""

    name = "counting"
    recompute = False

    def __init__(self) -> None:
        self.calls: list[int] = []

    def bid(self, view: LocalView) -> Bids:
        self.calls.append(view.n_agents)
        return Bids(2 * view.scale + 1 - view.dist_to_tasks)


def test_non_recomputing_bidder_is_asked_once_per_round_for_all_agents():
    p = worlds.validation_set(5, 1)[0]
    bidder = CountingBidder()
    s = mrta_opt.solve(p, "cbba", bidder=bidder, improve="none")
    assert len(bidder.calls) == s.iterations
    assert bidder.calls[0] == p.n_agents
    # A distance-only bid is static, so every task goes to its nearest agent.
    nearest = np.argmin(p.agent_task_dist, axis=0)
    np.testing.assert_array_equal(s.assignment, nearest)


def test_bid_many_batches_worlds():
    class Batched(CountingBidder):
        def bid_many(self, views):
            self.calls.append(-len(views))
            return [self.bid(v) for v in views]

    views = [CbbaEngine().reset(worlds.random_problem(3, 5, seed=k)).observe() for k in range(3)]
    b = Batched()
    out = bid_views(b, views)
    assert b.calls[0] == -3 and len(out) == 3 and out[0].values.shape == (3, 5)


def test_torch_module_bidder():
    torch = pytest.importorskip("torch")
    torch.manual_seed(0)

    class TorchBidder(torch.nn.Module):
        name = "torch"
        recompute = True

        def __init__(self) -> None:
            super().__init__()
            self.net = torch.nn.Linear(2, 1)

        def reset(self, n_agents: int, n_tasks: int) -> None:
            pass

        def bid(self, view: LocalView):
            feats = np.stack([view.delta, view.dist_to_tasks], axis=-1) / view.scale
            x = torch.as_tensor(np.nan_to_num(feats, posinf=1e3), dtype=torch.float32)
            with torch.no_grad():
                return torch.nn.functional.softplus(self.net(x)[..., 0])

    p = worlds.validation_set(5, 1)[0]
    s = mrta_opt.solve(p, "cbba", bidder=TorchBidder(), max_iterations=50)
    s.verify(p)
