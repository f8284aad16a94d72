"""Neural bidders: observation locality, padding, the residual start, convergence, files."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

import mrta_opt
from mrta_opt import worlds
from mrta_opt.bidders import make_bidder
from mrta_opt.bidders.neural import (
    ARCHITECTURES,
    FEATURES,
    N_FEATURES,
    NeuralBidder,
    build_net,
    load_bidder,
    observe,
    observe_many,
    run_net,
    save_model,
)
from mrta_opt.consensus import CbbaEngine, step_many
from mrta_opt.errors import ModelFormatError
from mrta_opt.problem import Problem

ARCHS = sorted(ARCHITECTURES)


def _randomise(net: torch.nn.Module, seed: int, std: float = 0.3) -> torch.nn.Module:
    """Random weights everywhere, the zero-initialised last layers included."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * std)
    return net


def _mid_run_engine(seed: int, n_agents: int = 4, n_tasks: int = 12, rounds: int = 1):
    p = worlds.random_problem(n_agents, n_tasks, seed=seed, capacity="tight")
    engine = CbbaEngine("warped").reset(p)
    for _ in range(rounds):
        engine.step()
    return engine


def test_observation_shape_and_names():
    engine = _mid_run_engine(0)
    obs = observe(engine.observe())
    assert obs.features.shape == (4, 12, N_FEATURES) == (4, 12, len(FEATURES))
    assert obs.features.dtype == np.float32
    assert np.isfinite(obs.features).all()
    # tasks in the bundle are closed: no bid
    assert (obs.open == ~engine.state.in_bundle).all()


def test_neighbour_features_break_distance_ties_by_index():
    # a 3 x 3 grid: the centre task (4) has four neighbours at distance 1; the nearest three,
    # ties to the lower index, are 1, 3 and 5; agent 0 believes it holds 1 and 5 and that
    # agent 1 holds 7, which tells that set from every other three of the four
    grid = [[float(x), float(y)] for y in range(3) for x in range(3)]
    p = Problem(agents=[[10, 10], [20, 20]], tasks=grid, capacity=5)
    engine = CbbaEngine("warped").reset(p)
    engine.state.z[0, [1, 5]] = 0
    engine.state.z[0, 7] = 1
    obs = observe(engine.observe([0]))
    col = FEATURES.index
    assert obs.features[0, 4, col("neighbours_mine")] == pytest.approx(2 / 3)
    assert obs.features[0, 4, col("neighbours_free")] == pytest.approx(1 / 3)
    np.testing.assert_allclose(obs.features[0, :, col("nearest_task")], 1.0 / obs.scale,
                               rtol=1e-6)  # fmt: skip


@pytest.mark.parametrize("seed", range(5))
def test_observation_is_local(seed):
    """Another agent's private bundle and path do not change my observation."""
    engine = _mid_run_engine(seed)
    before = observe(engine.observe([0])).features.copy()
    s = engine.state
    for other in range(1, s.length.size):
        s.bundle[other] = np.roll(s.bundle[other], 1)
        s.path[other] = -1
        s.length[other] = 0
        s.in_bundle[other] = ~s.in_bundle[other]
        s.delta[other] = 0.0
        s.route_len[other] = 123.0
    after = observe(engine.observe([0])).features
    np.testing.assert_array_equal(before, after)
    # while my own y row does change it
    s.y[0] = s.y[0] + 1.0
    assert not np.array_equal(before, observe(engine.observe([0])).features)


@pytest.mark.parametrize("arch", ARCHS)
@pytest.mark.parametrize("n_tasks", [0, 1, 80])
def test_padding_never_changes_real_bids(arch, n_tasks):
    net = _randomise(build_net(arch, N_FEATURES), seed=1).eval()
    p = worlds.random_problem(3, n_tasks, seed=2, capacity=None)
    small = worlds.random_problem(2, 3, seed=3)
    views = [CbbaEngine().reset(p).observe(), CbbaEngine().reset(small).observe()]
    alone = [observe(v) for v in views]
    _, feats, real, open_ = observe_many(views)
    assert feats.shape[1] == max(n_tasks, 3)
    with torch.inference_mode():
        g_all, _ = run_net(net, feats, real, net.initial_state(5, feats.shape[1]))
        for k, (view, obs) in enumerate(zip(views, alone)):
            rows = slice(0, 3) if k == 0 else slice(3, 5)
            if view.n_tasks == 0:
                continue
            g, _ = run_net(net, obs.features, obs.real,
                           net.initial_state(view.n_agents, view.n_tasks))  # fmt: skip
            np.testing.assert_allclose(g_all[rows, : view.n_tasks], g, rtol=1e-5, atol=1e-5)
    assert not open_[3:, 3:].any() and not real[3:, 3:].any()


@pytest.mark.parametrize("arch", ARCHS)
def test_tasks_in_the_bundle_get_no_bid(arch):
    net = _randomise(build_net(arch, N_FEATURES), seed=4)
    engine = _mid_run_engine(5)
    bidder = NeuralBidder(net)
    bidder.reset(4, 12)
    bids = bidder.bid(engine.observe())
    held = engine.state.in_bundle
    assert np.isneginf(bids.values[held]).all() and np.isneginf(bids.priority[held]).all()
    assert np.isfinite(bids.values[~held]).all()


@pytest.mark.parametrize("arch", ARCHS)
def test_untrained_residual_bidder_is_warped_cbba(arch):
    torch.manual_seed(0)
    bidder = NeuralBidder(build_net(arch, N_FEATURES))
    for k in range(50 if arch == "nam" else 12):
        n_a = (3, 5, 8)[k % 3]
        p = worlds.random_problem(n_a, 3 * n_a, seed=100 + k,
                                  capacity="tight" if k % 2 else "loose")  # fmt: skip
        learned = mrta_opt.solve(p, "cbba", bidder=bidder, improve="none")
        warped = mrta_opt.solve(p, "cbba", bidder="warped", improve="none")
        assert learned.routes == warped.routes
        assert learned.iterations == warped.iterations


@pytest.mark.parametrize("arch", ARCHS)
def test_random_networks_converge_with_warping(arch):
    """200 seeded worlds of 5-20 agents, loose and tight, random weights: all converge."""
    bidder = NeuralBidder(_randomise(build_net(arch, N_FEATURES), seed=7))
    for k in range(200):
        n_a = (5, 10, 15, 20)[k % 4]
        n_t = 2 * n_a + k % 3
        p = worlds.random_problem(n_a, n_t, seed=k, capacity="tight" if k % 2 else "loose")
        s = mrta_opt.solve(p, "cbba", bidder=bidder, max_iterations=100, improve="none")
        assert s.status == "feasible", (arch, k, s.iterations)


def test_lockstep_rounds_equal_single_engine_rounds():
    problems = [worlds.random_problem(4, 10 + k, seed=k, capacity="tight") for k in range(6)]
    solo = [CbbaEngine("warped").reset(p) for p in problems]
    many = [CbbaEngine("warped").reset(p) for p in problems]
    calls = []

    def answer(requests):
        calls.append(len(requests))
        return [many[k].bidder.bid(v) for k, v in requests]

    for _ in range(3):
        a = [e.step() for e in solo]
        b = step_many(many, answer)
        for ra, rb in zip(a, b):
            np.testing.assert_array_equal(ra.picks, rb.picks)
            np.testing.assert_array_equal(ra.assignment, rb.assignment)
    for e1, e2 in zip(solo, many):
        np.testing.assert_array_equal(e1.state.y, e2.state.y)
    assert max(calls) == len(problems)  # requests of every world batched into one call


def test_step_reports_the_picks_in_order():
    p = worlds.random_problem(3, 9, seed=1, capacity="tight")
    engine = CbbaEngine().reset(p)
    res = engine.step()
    for i in range(3):
        taken = res.picks[i][res.picks[i] >= 0]
        assert len(taken) == res.added[i]


@pytest.mark.parametrize("arch", ARCHS)
def test_save_load_same_bids(tmp_path, arch):
    net = _randomise(build_net(arch, N_FEATURES), seed=11)
    pt, js = save_model(net, tmp_path / arch, record={"note": "test"})
    assert pt.suffix == ".pt" and js.suffix == ".json"
    # the weights are a plain state dict: loadable with weights_only=True
    torch.load(pt, weights_only=True)
    loaded = load_bidder(pt)
    assert loaded.metadata["note"] == "test"
    p = worlds.random_problem(5, 15, seed=3, capacity="tight")
    a = mrta_opt.solve(p, "cbba", bidder=NeuralBidder(net))
    b = mrta_opt.solve(p, "cbba", bidder=str(pt))
    assert a.routes == b.routes and a.iterations == b.iterations
    c = mrta_opt.solve(p, "cbba", bidder=str(pt), bidder_options={"warp": False})
    c.verify(p)


def test_wrong_architecture_or_observation_version_is_refused(tmp_path):
    net = build_net("lstm", N_FEATURES)
    pt, js = save_model(net, tmp_path / "m")
    doc = json.loads(js.read_text())
    doc["arch"] = "nam"
    js.write_text(json.dumps(doc))
    with pytest.raises(ModelFormatError, match="do not fit architecture 'nam'"):
        load_bidder(pt)
    doc["arch"] = "transformer-xl"
    js.write_text(json.dumps(doc))
    with pytest.raises(ModelFormatError, match="unknown architecture"):
        load_bidder(pt)
    doc["arch"], doc["obs_version"] = "lstm", "phi-v0"
    js.write_text(json.dumps(doc))
    with pytest.raises(ModelFormatError, match="observation version 'phi-v0'"):
        load_bidder(pt)
    js.write_text("{not json")
    with pytest.raises(ModelFormatError, match="corrupt model record"):
        load_bidder(pt)
    with pytest.raises(ModelFormatError, match="no model record"):
        load_bidder(tmp_path / "missing.pt")
    with pytest.raises(mrta_opt.InvalidOptionError, match="warp"):
        make_bidder(str(pt), warp="yes")


def test_runtime_does_not_import_torch_or_learning():
    code = (
        "import sys, mrta_opt; from mrta_opt import worlds; "
        "p = worlds.random_problem(3, 6, seed=0); "
        "[mrta_opt.solve(p, m) for m in ('greedy', 'cbba', 'milp', 'bruteforce')]; "
        "print('torch' in sys.modules, 'learning' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
