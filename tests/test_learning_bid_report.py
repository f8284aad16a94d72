"""Learned bidders on the bid report: observation ``phi-v5``, starting from a
``phi-v4`` model by widening its inputs, and a short run that trains."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import torch

from learning.config import ConfigError, TrainConfig
from learning.train import start_weights, train
from mrta_opt import worlds
from mrta_opt.bidders.neural import (
    NeuralBidder,
    build_net,
    features_of,
    load_bidder,
    save_model,
)
from mrta_opt.bidders.neural.observation import MESSAGE_FEATURES, observe
from mrta_opt.consensus import CbbaEngine


def _saved(tmp_path, arch="lstm", obs_version="phi-v4"):
    net = build_net(arch, len(features_of(obs_version)), hidden=8)
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(0.5 * torch.randn(p.shape, generator=gen))
    pt, _ = save_model(net, tmp_path / f"start-{arch}", obs_version=obs_version)
    return net, pt


def test_phi_v5_is_phi_v4_and_the_runner_up_columns():
    assert features_of("phi-v5") == features_of("phi-v4") + MESSAGE_FEATURES


def test_a_widened_start_bids_exactly_as_the_model_it_came_from(tmp_path):
    start, pt = _saved(tmp_path)
    cfg = TrainConfig(arch="lstm", net={"hidden": 8}, obs_version="phi-v5", init_from=str(pt))
    net = build_net("lstm", len(features_of("phi-v5")), **cfg.net)
    entry = start_weights(cfg, net)
    assert entry is not None and entry["widened_from"] == "phi-v4"
    old = NeuralBidder(start, obs_version="phi-v4")
    new = NeuralBidder(net, obs_version="phi-v5")
    assert (old.message, new.message) == ("standard", "bid_report")
    differs = 0
    for p in worlds.family_set("uniform", 5, n_worlds=4, seed=3, capacity="tight"):
        a = CbbaEngine(old).reset(p).run(100)
        b = CbbaEngine(new).reset(p).run(100)
        warped = CbbaEngine("warped").reset(p).run(100)
        assert a.routes == b.routes and a.iterations == b.iterations
        assert b.info["consensus_message_bytes"] > a.info["consensus_message_bytes"]
        differs += a.routes != warped.routes
    assert differs  # the start is not warped CBBA: equal routes say something
    # the new columns are read from the report: non-zero once a round has run
    engine = CbbaEngine(new).reset(p)
    engine.step()
    cols = [features_of("phi-v5").index(name) for name in MESSAGE_FEATURES]
    feats = observe(engine.observe(), version="phi-v5").features[:, :, cols]
    assert np.abs(feats).max() > 0


def test_a_start_whose_inputs_cannot_be_widened_is_refused(tmp_path):
    _, pt = _saved(tmp_path, arch="nam")
    cfg = TrainConfig(arch="nam", net={"hidden": 8}, obs_version="phi-v5", init_from=str(pt))
    net = build_net("nam", len(features_of("phi-v5")), **cfg.net)
    with pytest.raises(ConfigError, match="obs_version 'phi-v4'.*cannot be widened"):
        start_weights(cfg, net)


@pytest.fixture(scope="module")
def tight_set(solved_set):
    return solved_set("tight3", 3, 8, 91, "tight")


def test_a_short_phi_v5_run_trains_from_a_widened_start(tight_set, tmp_path):
    torch.set_num_threads(1)
    start, pt = _saved(tmp_path)
    cfg = TrainConfig(arch="lstm", net={"hidden": 8}, obs_version="phi-v5", init_from=str(pt),
                      datasets=[tight_set], data_dir=".", held_out=0.25, eval_worlds=4,
                      updates=2, worlds_per_update=2, rollouts_per_world=2, epochs=1,
                      minibatches=1, eval_every=1, checkpoint_every=1,
                      out_dir=str(tmp_path / "run"), seed=5, lr=1e-2)  # fmt: skip
    run = train(cfg, progress=False)
    with (run / "log.csv").open() as fh:
        log = list(csv.DictReader(fh))
    assert [int(r["update"]) for r in log] == [1, 2]
    assert all(np.isfinite(float(r["policy_loss"])) for r in log)
    assert load_bidder(str(run / "best.pt")).message == "bid_report"
    actor = torch.load(run / "checkpoint.pt", weights_only=True)["actor"]
    weights = {k.removeprefix("net."): v for k, v in actor.items()}
    moved = [k for k, v in start.state_dict().items()
             if weights[k].shape == v.shape and not torch.equal(weights[k], v)]  # fmt: skip
    assert moved, "the update changed no weight of the start"


def test_where_the_gate_is_closed_the_report_is_not_sent():
    """A gated phi-v5 bidder reads the report only where capacity binds: on loose worlds
    its messages are standard CBBA's (bytes and routes of warped CBBA), on tight ones
    they carry the report."""
    import mrta_opt
    from mrta_opt.consensus.bid_report import message_bytes

    net = build_net("lstm", len(features_of("phi-v5")), hidden=8, load_gate=[0.3, 0.5])
    gen = torch.Generator().manual_seed(5)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(0.5 * torch.randn(p.shape, generator=gen))
    bidder = NeuralBidder(net, obs_version="phi-v5")
    assert bidder.message == "bid_report"
    for capacity, message in (("loose", "standard"), ("tight", "bid_report")):
        p = worlds.random_problem(6, 14, seed=11, capacity=capacity)
        learned = mrta_opt.solve(p, "cbba", bidder=bidder, improve="none")
        warped = mrta_opt.solve(p, "cbba", bidder="warped", improve="none")
        assert learned.info["message"] == message
        per_message = message_bytes(6, 14, message)
        assert learned.info["consensus_message_bytes"] == learned.messages * per_message
        if capacity == "loose":
            assert learned.routes == warped.routes
            assert learned.info["consensus_message_bytes"] == (
                warped.info["consensus_message_bytes"]
            )
        else:
            assert learned.routes != warped.routes  # the network (and the report) is read
