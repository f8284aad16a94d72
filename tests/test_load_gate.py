"""The load gate: a learned correction that is exactly 0 where capacity does not bind."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import mrta_opt
from learning.config import ConfigError, TrainConfig
from mrta_opt import worlds
from mrta_opt.bidders.neural import (
    ARCHITECTURES,
    FEATURES,
    N_FEATURES,
    NeuralBidder,
    build_net,
    load_net,
    save_model,
)
from mrta_opt.bidders.neural.nets import LOAD_FACTOR_COLUMN, load_gate_factor

ARCHS = sorted(ARCHITECTURES)
GATE = (0.3, 0.5)


def _randomised(arch: str, seed: int, **sizes) -> torch.nn.Module:
    net = build_net(arch, N_FEATURES, **sizes)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=gen))
    return net


def _twins(arch: str, seed: int) -> tuple[torch.nn.Module, torch.nn.Module]:
    """The same random weights, with and without the gate."""
    gated = _randomised(arch, seed, load_gate=list(GATE))
    plain = build_net(arch, N_FEATURES)
    plain.load_state_dict(gated.state_dict())
    return gated, plain


def test_the_gate_reads_the_load_factor_column():
    assert FEATURES[LOAD_FACTOR_COLUMN] == "load_factor"


def test_gate_factor_is_0_below_lo_1_above_hi_and_linear_between():
    lf = torch.tensor([0.0, 0.3, 0.35, 0.4, 0.45, 0.5, 0.8, 1.0])
    expected = torch.tensor([0.0, 0.0, 0.25, 0.5, 0.75, 1.0, 1.0, 1.0])
    torch.testing.assert_close(load_gate_factor(lf, GATE), expected)


@pytest.mark.parametrize("arch", ARCHS)
def test_a_gated_bidder_is_warped_cbba_where_capacity_does_not_bind(arch):
    """Loose worlds of 4-12 agents (load factor 1/N_u <= 0.25): every route and round
    is warped CBBA's, bids alone and after trade, whatever the weights."""
    bidder = NeuralBidder(_randomise_checked(arch, seed=3))
    for k in range(8):
        n_a = (4, 6, 9, 12)[k % 4]
        p = worlds.random_problem(n_a, 3 * n_a, seed=200 + k, capacity="loose")
        for improve in ("none", "trade"):
            learned = mrta_opt.solve(p, "cbba", bidder=bidder, improve=improve)
            warped = mrta_opt.solve(p, "cbba", bidder="warped", improve=improve)
            assert learned.routes == warped.routes
            assert learned.iterations == warped.iterations


def _randomise_checked(arch: str, seed: int) -> torch.nn.Module:
    """A gated random network whose ungated twin's correction is far from 0 at a loose
    load factor (so the test above would fail if the gate did nothing)."""
    gated, plain = _twins(arch, seed)
    x = torch.rand(4, 12, N_FEATURES, generator=torch.Generator().manual_seed(seed))
    x[..., LOAD_FACTOR_COLUMN] = 0.2
    real = torch.ones(4, 12, dtype=torch.bool)
    with torch.no_grad():
        assert plain(x, real)[0].abs().min() > 1e-3
        assert (gated(x, real)[0] == 0).all()
    return gated


@pytest.mark.parametrize("arch", ARCHS)
def test_a_gated_bidder_bids_its_full_correction_where_capacity_binds(arch):
    """Tight worlds (load factor >= 0.5): the gate is 1, the bids are the ungated net's."""
    gated, plain = _twins(arch, seed=3)
    for k in range(6):
        n_a = (3, 5, 8)[k % 3]
        p = worlds.random_problem(n_a, 3 * n_a, seed=300 + k, capacity="tight")
        a = mrta_opt.solve(p, "cbba", bidder=NeuralBidder(gated), improve="none")
        b = mrta_opt.solve(p, "cbba", bidder=NeuralBidder(plain), improve="none")
        assert a.routes == b.routes and a.iterations == b.iterations


def test_the_gate_is_saved_with_the_model(tmp_path):
    net = _randomised("lstm", 5, hidden=16, load_gate=[0.25, 0.75])
    pt, _ = save_model(net, tmp_path / "gated")
    loaded, record = load_net(pt)
    assert loaded.load_gate == (0.25, 0.75)
    assert record["net_config"]["load_gate"] == [0.25, 0.75]


@pytest.mark.parametrize("gate", [[0.5, 0.3], [0.3], [0.3, 0.3], [-0.1, 0.5], [0.2, 1.5],
                                  ["a", 0.5], [True, 0.5], 0.3, "0.3,0.5"])  # fmt: skip
def test_a_bad_gate_is_refused_naming_it(gate):
    with pytest.raises(ValueError, match="load_gate"):
        build_net("nam", N_FEATURES, load_gate=gate)
    with pytest.raises(ConfigError, match="load_gate"):
        TrainConfig(arch="nam", net={"hidden": 8, "load_gate": gate})


@pytest.mark.parametrize("n_tasks", [8, 9, 10, 14])
def test_skipping_a_closed_gate_changes_nothing(n_tasks, monkeypatch):
    """3 agents of capacity 10: load factors 0.267, 0.3 (= lo), 0.333, 0.467. The bidder
    skips the network where the gate is closed; forcing it to run gives the same routes."""
    from mrta_opt import Problem

    gated = _randomise_checked("lstm", seed=4)
    rng = np.random.default_rng(n_tasks)
    p = Problem(rng.uniform(0, 10, (3, 2)), rng.uniform(0, 10, (n_tasks, 2)), capacity=10)
    skipped = mrta_opt.solve(p, "cbba", bidder=NeuralBidder(gated), improve="none")
    monkeypatch.setattr(NeuralBidder, "_gate_closed", lambda self, view: False)
    forced = mrta_opt.solve(p, "cbba", bidder=NeuralBidder(gated), improve="none")
    assert skipped.routes == forced.routes and skipped.iterations == forced.iterations
