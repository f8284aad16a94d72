"""The update's log-probabilities do not depend on which other worlds share a minibatch:
worlds of several sizes, re-run together, give what each world gives alone."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from learning.data import labelled
from learning.policy import Actor, Critic
from learning.ppo import choice_batch, choice_log_probs, collect
from learning.rewards import RewardWeights
from mrta_opt import worlds
from mrta_opt.bidders.neural import N_FEATURES, NeuralBidder, build_net
from mrta_opt.consensus import CbbaEngine


@pytest.fixture(scope="module")
def mixed_worlds():
    sizes = [(3, 7), (5, 13), (3, 9), (4, 11)]
    return [labelled(worlds.random_problem(a, t, seed=k, capacity="tight"))
            for k, (a, t) in enumerate(sizes)]  # fmt: skip


@pytest.mark.parametrize("arch", ["lstm", "nam", "set_transformer"])
def test_worlds_of_several_sizes_score_as_each_alone(mixed_worlds, arch):
    torch.set_num_threads(1)
    torch.manual_seed(3)
    net = build_net(arch, N_FEATURES)
    with torch.no_grad():  # a network whose output is not 0, so the bids depend on it
        for p in net.parameters():
            p.normal_(0.0, 0.3)
    actor = Actor(net, tau=0.3, learn_tau=False)
    rollout = collect(actor, Critic(), mixed_worlds, lambda: CbbaEngine(NeuralBidder(net)),
                      RewardWeights(), max_rounds=30, gamma=1.0, lam=0.95,
                      rng=np.random.default_rng(0))  # fmt: skip
    batch = choice_batch(rollout)
    episodes = np.unique(rollout.step_world)
    assert len({mixed_worlds[k].problem.n_tasks for k in episodes}) > 1
    rows, logp, _, _ = choice_log_probs(actor, rollout.decisions, batch, episodes)
    alone = np.full(len(batch.choice), np.nan)
    for k in episodes:
        r, lp, _, _ = choice_log_probs(actor, rollout.decisions, batch, np.array([k]))
        alone[r] = lp.detach().numpy()
    together = np.full(len(batch.choice), np.nan)
    together[rows] = logp.detach().numpy()
    assert not np.isnan(together).any()
    np.testing.assert_allclose(together, alone, rtol=0, atol=1e-5)
    # and they are the log-probabilities the choices were sampled with
    np.testing.assert_allclose(together, batch.logp_old, rtol=0, atol=1e-4)
