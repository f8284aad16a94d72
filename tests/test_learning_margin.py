"""The ``"margin"`` objective: one reward per episode, on the allocation consensus
returns, against warped CBBA's on the same world."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest
import torch

from learning.config import TrainConfig
from learning.data import TrainingWorld, labelled, load_worlds, with_warped_eta
from learning.env import VecCbbaEnv
from learning.policy import Actor
from learning.rewards import MARGIN_SCALE, RewardWeights, margin_reward, optimality
from learning.rollout import play
from learning.train import train
from mrta_opt import solve, worlds
from mrta_opt.bidders.neural import N_FEATURES, NeuralBidder, build_net, load_bidder
from mrta_opt.consensus import CbbaEngine
from mrta_opt.dataset_builder import build_dataset


@pytest.fixture(scope="module")
def margin_worlds():
    ws = [labelled(worlds.random_problem(4, 12, seed=k, capacity="tight")) for k in range(6)]
    return with_warped_eta(ws)


def test_warped_eta_is_what_solve_returns_for_warped_cbba(margin_worlds):
    for w in margin_worlds:
        ref = solve(w.problem, "cbba", bidder="warped", improve="none")
        assert w.warped_eta == optimality(ref.cost, w.optimum)
    assert min(w.warped_eta for w in margin_worlds) < 1.0  # room to beat warped


def test_margin_reward_saturates_and_is_zero_at_warped():
    assert margin_reward(0.9, 0.9) == 0.0
    assert margin_reward(0.9 + MARGIN_SCALE, 0.9) == pytest.approx(math.tanh(1.0))
    assert margin_reward(0.5, 0.9) == pytest.approx(-1.0, abs=1e-9)
    assert margin_reward(0.92, 0.9) == -margin_reward(0.88, 0.9)


def _run(ws, bidder):
    env = VecCbbaEnv(ws, lambda: CbbaEngine(bidder), RewardWeights(), max_rounds=30,
                     objective="margin")  # fmt: skip
    env.reset()
    steps = []
    while env.active.size:
        steps += env.step(lambda reqs: [env.engines[k].bidder.bid(v) for k, v in reqs])
    return env, steps


def test_warped_cbba_earns_exactly_nothing(margin_worlds):
    _, steps = _run(margin_worlds, "warped")
    assert {o.world for o in steps if o.done} == set(range(len(margin_worlds)))
    assert all(o.reward == 0.0 for o in steps)


def test_only_the_last_round_is_paid_against_warped(margin_worlds):
    env, steps = _run(margin_worlds, "time_discounted")
    finals = env.final_etas()
    paid = []
    for o in steps:
        if o.done:
            w = margin_worlds[o.world]
            assert o.reward == margin_reward(finals[o.world], w.warped_eta)
            paid.append(o.reward)
        else:
            assert o.reward == 0.0
    assert min(paid) < -0.1  # another bidder does differ from warped here: the checks can fail


def test_worlds_without_warped_eta_are_refused(margin_worlds):
    bare = [TrainingWorld(w.problem, w.optimum, w.owner, w.source) for w in margin_worlds]
    with pytest.raises(ValueError, match="with_warped_eta"):
        VecCbbaEnv(bare, lambda: CbbaEngine("warped"), RewardWeights(), objective="margin")


def test_a_sampled_episode_returns_its_margin_over_warped(margin_worlds):
    """Played by a sampling actor, each episode's rewards sum to the margin reward of the
    allocation it ended with, and consensus alone ran (no Phase 3)."""
    torch.manual_seed(0)
    net = build_net("nam", N_FEATURES)
    actor = Actor(net, tau=0.5, learn_tau=False)
    ws = [w for w in margin_worlds for _ in range(3)]
    ep = play(actor, ws, lambda: CbbaEngine(NeuralBidder(net)), RewardWeights(), max_rounds=30,
              rng=np.random.default_rng(3), objective="margin")  # fmt: skip
    returns = np.bincount(ep.step_world, weights=ep.rewards, minlength=len(ws))
    expected = [margin_reward(e, w.warped_eta) for e, w in zip(ep.final_eta, ws)]
    np.testing.assert_allclose(returns, expected, rtol=0, atol=1e-12)
    assert np.isnan(ep.final_eta_trade).all() and not ep.trade_terms.any()
    assert np.ptp(returns) > 0  # sampling moved some episodes off warped's allocation


def test_a_margin_run_trains_and_keeps_the_untrained_start_at_zero(tmp_path):
    torch.set_num_threads(1)
    problems = worlds.validation_set(3, 8, seed=41, capacity="tight")
    build_dataset("margin", problems, cache_dir=tmp_path, workers=1, progress=False)
    data = str(tmp_path / "margin.json")
    cfg = TrainConfig(arch="nam", net={"hidden": 8}, datasets=[data], data_dir=".",
                      held_out=0.25, eval_worlds=2, updates=2, worlds_per_update=3,
                      rollouts_per_world=2, epochs=1, minibatches=1, eval_every=1,
                      checkpoint_every=1, out_dir=str(tmp_path / "runs"), seed=2,
                      objective="margin", selection="worst_group")  # fmt: skip
    run = train(cfg, progress=False)
    with (run / "log.csv").open() as fh:
        log = list(csv.DictReader(fh))
    assert len(log) == 2
    assert all(-1.0 < float(r["reward"]) < 1.0 and not r["train_eta_trade"] for r in log)
    with (run / "eval.csv").open() as fh:
        first = next(csv.DictReader(fh))
    assert float(first["score"]) == 0.0  # the untrained start bids exactly warped
    record = load_bidder(run / "best.pt").metadata["training"]
    assert record["config"]["objective"] == "margin"
    assert len(load_worlds(data, ".")) == 8
