"""Observation ``phi-v4`` (and its predecessor ``phi-v2``): the local observation plus
features from the team's start positions."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import mrta_opt
from mrta_opt import worlds
from mrta_opt.bidders.neural import (
    FEATURES,
    TEAM_OBS_VERSION,
    NeuralBidder,
    build_net,
    features_of,
    load_bidder,
    observe,
    save_model,
)
from mrta_opt.bidders.neural.observation import TEAM_FEATURES
from mrta_opt.consensus import CbbaEngine
from mrta_opt.errors import ModelFormatError
from mrta_opt.problem import Problem

V2 = features_of(TEAM_OBS_VERSION)


def _column(obs, name: str) -> np.ndarray:
    return obs.features[:, :, V2.index(name)]


def test_team_features_by_hand():
    # agents at x = 0, 4, 10; tasks at x = 1 and x = 9 (all on a line)
    p = Problem(agents=[[0, 0], [4, 0], [10, 0]], tasks=[[1, 0], [9, 0]], capacity=2)
    engine = CbbaEngine("warped").reset(p)
    engine.state.z[0] = [2, -1]  # agent 0 believes agent 2 holds task 0
    obs = observe(engine.observe([0, 1]), version=TEAM_OBS_VERSION)
    s = obs.scale
    # start distances: task 0 -> 1, 3, 9; task 1 -> 9, 5, 1
    np.testing.assert_allclose(_column(obs, "start_rank"), [[0.0, 1.0], [0.5, 0.5]])
    np.testing.assert_allclose(_column(obs, "start_regret"), np.array([[2, -8], [-2, -4]]) / s,
                               rtol=1e-6)  # fmt: skip
    np.testing.assert_allclose(_column(obs, "winner_start_gap"), np.array([[8, 0], [0, 0]]) / s,
                               rtol=1e-6)  # fmt: skip


@pytest.mark.parametrize("seed", range(3))
def test_phi_v2_is_phi_v1_plus_team_columns(seed):
    p = worlds.random_problem(5, 14, seed=seed, capacity="tight")
    engine = CbbaEngine("warped").reset(p)
    engine.step()
    v1 = observe(engine.observe())
    v2 = observe(engine.observe(), version=TEAM_OBS_VERSION)
    assert V2 == FEATURES + TEAM_FEATURES
    assert v2.features.shape == (5, 14, len(V2))
    np.testing.assert_array_equal(v2.features[:, :, : len(FEATURES)], v1.features)
    assert np.isfinite(v2.features).all()


def test_team_observation_reads_no_private_state_of_others():
    p = worlds.random_problem(4, 12, seed=7, capacity="tight")
    engine = CbbaEngine("warped").reset(p)
    engine.step()
    before = observe(engine.observe([0]), version=TEAM_OBS_VERSION).features.copy()
    s = engine.state
    for other in range(1, 4):
        s.path[other] = -1
        s.length[other] = 0
        s.in_bundle[other] = ~s.in_bundle[other]
        s.route_len[other] = 99.0
    after = observe(engine.observe([0]), version=TEAM_OBS_VERSION).features
    np.testing.assert_array_equal(before, after)


def test_untrained_team_bidder_is_warped_cbba():
    torch.manual_seed(0)
    bidder = NeuralBidder(build_net("lstm", len(V2)), obs_version=TEAM_OBS_VERSION)
    for k in range(8):
        p = worlds.random_problem(3 + k, 12 + 2 * k, seed=300 + k,
                                  capacity="tight" if k % 2 else "loose")  # fmt: skip
        learned = mrta_opt.solve(p, "cbba", bidder=bidder, improve="none")
        warped = mrta_opt.solve(p, "cbba", bidder="warped", improve="none")
        assert learned.routes == warped.routes and learned.iterations == warped.iterations


def test_team_model_round_trip_and_mismatches(tmp_path):
    gen = torch.Generator().manual_seed(3)
    net = build_net("nam", len(V2))
    with torch.no_grad():
        for q in net.parameters():
            q.copy_(torch.randn(q.shape, generator=gen) * 0.3)
    p = worlds.random_problem(6, 20, seed=9, capacity="tight")
    direct = mrta_opt.solve(p, "cbba", bidder=NeuralBidder(net, obs_version=TEAM_OBS_VERSION))
    pt, js = save_model(net, tmp_path / "team", obs_version=TEAM_OBS_VERSION)
    doc = json.loads(js.read_text())
    assert doc["obs_version"] == TEAM_OBS_VERSION and doc["features"] == list(V2)
    loaded = load_bidder(pt)
    assert loaded.obs_version == TEAM_OBS_VERSION
    assert mrta_opt.solve(p, "cbba", bidder=str(pt)).routes == direct.routes

    with pytest.raises(ValueError, match="observation 'phi-v3' has 21"):
        NeuralBidder(net)  # 24-feature network, phi-v3 observation
    doc["obs_version"] = "phi-v3"
    js.write_text(json.dumps(doc))
    with pytest.raises(ModelFormatError, match="24 features, phi-v3 has 21"):
        load_bidder(pt)
    doc["obs_version"] = "phi-v9"
    js.write_text(json.dumps(doc))
    with pytest.raises(ModelFormatError, match="observation version 'phi-v9'"):
        load_bidder(pt)


def test_unknown_observation_version_is_named():
    engine = CbbaEngine("warped").reset(worlds.random_problem(2, 4, seed=1))
    with pytest.raises(ValueError, match="unknown observation version 'phi-v0'.*phi-v3, phi-v4"):
        observe(engine.observe(), version="phi-v0")
    from learning.config import TrainConfig

    with pytest.raises(ValueError, match="obs_version='team' is invalid; accepted: one of 'phi-v1'"):
        TrainConfig(obs_version="team")
