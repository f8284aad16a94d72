"""``learning.es``: a linear term over an LSTM bidder, fitted by evolution strategies."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import mrta_opt
from learning.es import (
    EsSettings,
    adam_ascent,
    antithetic_gradient,
    run_es,
    win_rate,
    with_linear_term,
)
from mrta_opt.bidders.neural import NeuralBidder, build_net, features_of, load_net
from mrta_opt.bidders.neural.nets import LOAD_FACTOR_COLUMN
from mrta_opt.errors import InvalidOptionError

N_F = len(features_of("phi-v4"))


def _trained_like_net(seed=0):
    """An LSTM with non-zero weights everywhere, the head's last layer included."""
    torch.manual_seed(seed)
    net = build_net("lstm", N_F, hidden=8, load_gate=[0.3, 0.5])
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.3)
    return net.eval()


def _inputs(seed=1):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(3, 7, N_F, generator=g)
    x[..., LOAD_FACTOR_COLUMN] = 0.9  # the gate fully open
    return x, torch.ones(3, 7, dtype=torch.bool)


def test_a_zero_linear_term_leaves_the_network_as_it_was():
    net = _trained_like_net()
    x, real = _inputs()
    wide = with_linear_term(net, np.zeros(N_F))
    state, wide_state = None, None
    with torch.no_grad():
        for _ in range(3):  # the recurrent state too, round after round
            g, state = net(x, real, state)
            g_wide, wide_state = wide(x, real, wide_state)
            torch.testing.assert_close(g_wide, g, rtol=0, atol=1e-6)
    assert wide.hidden == net.hidden + 2


def test_the_linear_term_adds_w_dot_x_inside_the_gate():
    net = _trained_like_net()
    x, real = _inputs()
    w = np.random.default_rng(0).normal(0.0, 0.1, N_F)
    with torch.no_grad():
        g, _ = net(x, real)
        g_wide, _ = with_linear_term(net, w)(x, real)
        expected = g + torch.as_tensor(x.numpy() @ w, dtype=torch.float32)
        torch.testing.assert_close(g_wide, expected, rtol=0, atol=1e-5)
        closed = x.clone()
        closed[..., LOAD_FACTOR_COLUMN] = 0.1  # a closed gate: no correction at all
        g_closed, _ = with_linear_term(net, w)(closed, real)
    assert torch.all(g_closed == 0)


def test_a_zero_linear_term_bids_the_same_routes():
    net = _trained_like_net()
    p = mrta_opt.worlds.random_problem(6, 16, seed=3, capacity="tight")
    nets = (net, with_linear_term(net, np.zeros(N_F)))
    bidders = [NeuralBidder(n, obs_version="phi-v4") for n in nets]
    routes = [mrta_opt.solve(p, "cbba", improve="none", bidder=b).routes for b in bidders]
    assert routes[0] == routes[1]
    warped = mrta_opt.solve(p, "cbba", bidder="warped", improve="none").routes
    assert routes[0] != warped  # the network changes the allocation, so the check can fail


def test_a_linear_term_needs_an_lstm_and_one_weight_per_feature():
    with pytest.raises(TypeError, match="lstm"):
        with_linear_term(build_net("nam", N_F), np.zeros(N_F))
    with pytest.raises(ValueError, match=f"{N_F} finite"):
        with_linear_term(_trained_like_net(), np.zeros(N_F - 1))
    with pytest.raises(ValueError, match="finite"):
        with_linear_term(_trained_like_net(), np.full(N_F, np.nan))


def test_win_rate_is_a_smooth_share_of_worlds_won():
    assert win_rate(np.array([90.0, 80.0]), np.array([90.0, 80.0]), 1.0) == 0.0
    assert win_rate(np.array([95.0, 70.0]), np.array([90.0, 80.0]), 1.0) == pytest.approx(
        (np.tanh(5.0) + np.tanh(-10.0)) / 2
    )


def test_the_antithetic_estimate_points_up_a_linear_fitness():
    rng = np.random.default_rng(0)
    slope = rng.normal(size=5)
    eps = rng.standard_normal((400, 5))
    sigma = 0.1
    grad = antithetic_gradient((sigma * eps) @ slope, -(sigma * eps) @ slope, eps, sigma)
    assert grad @ slope / (np.linalg.norm(grad) * np.linalg.norm(slope)) > 0.95


def test_adam_steps_climb_a_concave_fitness():
    """``w`` climbs ``-|w - top|^2`` from 0 with the gradient ``-2 (w - top)``."""
    top = np.array([0.3, -0.2, 0.1])
    w, m, v = np.zeros(3), np.zeros(3), np.zeros(3)
    for step in range(1, 201):
        w, m, v = adam_ascent(w, -2 * (w - top), m, v, step, 0.01)
    assert np.linalg.norm(w - top) < 0.05


@pytest.mark.parametrize(
    ("key", "value"),
    [("iterations", 0), ("pairs", 1.5), ("sigma", 0.0), ("lr", -1.0), ("temperature", np.nan),
     ("seed", -1), ("workers", True)],
)  # fmt: skip
def test_bad_settings_are_refused_naming_them(key, value):
    with pytest.raises(InvalidOptionError, match=key):
        EsSettings(**{key: value})


@pytest.fixture(scope="module")
def es_inputs(tmp_path_factory, solved_set):
    """A config over a small solved tight set, and an LSTM model that reads it."""
    from mrta_opt.bidders.neural import save_model

    root = tmp_path_factory.mktemp("es")
    data = solved_set("es-mini", 4, 8, seed=11, capacity="tight")
    config = root / "es.toml"
    config.write_text(f'arch = "lstm"\nobs_version = "phi-v4"\ndatasets = ["{data}"]\n'
                      'data_dir = "."\nheld_out = 0.25\n')  # fmt: skip
    model, _ = save_model(_trained_like_net(), root / "base.pt", obs_version="phi-v4")
    return config, model, root


def test_an_es_run_writes_shippable_models_and_starts_where_another_stopped(es_inputs):
    config, model, root = es_inputs
    settings = EsSettings(iterations=2, pairs=2, per_set=3, sigma=0.05, lr=0.05, workers=1,
                          save_every=1)  # fmt: skip
    run = run_es(config, str(model), root / "a", settings)
    logged = [json.loads(line) for line in (run / "weights.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in logged] == [1, 2]
    assert np.linalg.norm(logged[-1]["w"]) > 0  # the step moved w
    net, doc = load_net(run / "iter-2" / "best.pt")
    base, _ = load_net(model)
    expected = with_linear_term(base, np.array(logged[-1]["w"])).state_dict()
    for key, value in net.state_dict().items():
        torch.testing.assert_close(value, expected[key], rtol=0, atol=0)
    assert doc["training"]["method"] == "es" and doc["training"]["iteration"] == 2
    assert doc["training"]["data"] and doc["training"]["config"]["datasets"]
    assert len((run / "log.csv").read_text().splitlines()) == 3
    # a second run from the first one's last weights, and no run over a used folder
    again = run_es(config, str(model), root / "b", EsSettings(iterations=1, pairs=2, per_set=3,
                   lr=0.0, workers=1), start=f"{run}:2")  # fmt: skip
    first = json.loads((again / "weights.jsonl").read_text().splitlines()[0])
    np.testing.assert_allclose(first["w"], logged[-1]["w"], rtol=0, atol=0)  # lr 0: w stays
    with pytest.raises(ValueError, match="not an empty folder"):
        run_es(config, str(model), run, settings)
    with pytest.raises(ValueError, match="no iteration 9"):
        run_es(config, str(model), root / "c", settings, start=f"{run}:9")


def test_the_command_reports_bad_input_in_one_line(es_inputs, capsys):
    from learning.es import main

    config, model, root = es_inputs
    args = ["--config", str(config), "--init", str(model), "--out-dir", str(root / "cli")]
    assert main([*args, "--iterations", "0"]) == 2
    assert "error: learning.es: option iterations=0" in capsys.readouterr().err
    assert main([*args, "--start", "nowhere:3"]) == 2
    assert "weights.jsonl" in capsys.readouterr().err
    assert main([*args[:3], "nam", *args[4:]]) == 2  # a shipped model of another architecture
    assert "needs an lstm model" in capsys.readouterr().err


def test_a_partner_makes_the_fitness_the_portfolio_s(es_inputs):
    """With warped CBBA as the partner, each world's pair delta is ``max(delta, 0)``."""
    import csv

    config, model, root = es_inputs
    settings = EsSettings(iterations=2, pairs=2, per_set=3, sigma=0.05, lr=0.05, workers=1)
    run = run_es(config, str(model), root / "pair", settings, partner="warped")
    with open(run / "log.csv", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 2
    for row in rows:
        median, pair_median = float(row["median_delta"]), float(row["pair_median_delta"])
        assert pair_median == pytest.approx(max(median, 0.0), abs=1e-9)
        assert float(row["pair_mean_delta"]) >= max(float(row["mean_delta"]), 0.0) - 1e-9
    # the candidate loses some world to warped CBBA, which the partner then keeps
    assert any(float(r["pair_mean_delta"]) > float(r["mean_delta"]) for r in rows)
    _, doc = load_net(run / "iter-2" / "best.pt")
    assert doc["training"]["partner"] == {"bidder": "warped"}
    alone = run_es(config, str(model), root / "alone", settings)
    with open(alone / "log.csv", encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            assert row["pair_median_delta"] == row["median_delta"]
    with pytest.raises(InvalidOptionError, match="unknown bidder 'nobody'"):
        run_es(config, str(model), root / "nobody", settings, partner="nobody")


def test_with_trade_the_fitness_reads_the_allocation_after_phase_3(es_inputs):
    """``improve="trade"``: the logged deltas are those of ``solve(p, "cbba")`` (trade by
    default) against warped CBBA with trade, not those of the bids alone."""
    import csv

    from learning.config import load_config
    from learning.data import load_worlds, split
    from learning.rewards import optimality

    config, model, root = es_inputs
    cfg = load_config(config)
    (name,) = cfg.datasets
    train, _ = split({name: load_worlds(name, cfg.data_dir)}, cfg.held_out)

    def deltas(improve):
        out = []
        for world in train:
            etas = [100.0 * optimality(mrta_opt.solve(world.problem, "cbba", bidder=b,
                                                      improve=improve).cost, world.optimum)
                    for b in (str(model), "warped")]  # fmt: skip
            out.append(etas[0] - etas[1])
        return np.array(out)

    settings = dict(iterations=1, pairs=1, per_set=len(train), lr=0.0, workers=1)
    logged = {}
    for improve in ("none", "trade"):
        run = run_es(config, str(model), root / f"improve-{improve}",
                     EsSettings(**settings, improve=improve))  # fmt: skip
        with open(run / "log.csv", encoding="utf-8") as fh:
            (row,) = csv.DictReader(fh)
        logged[improve] = float(row["mean_delta"]), float(row["median_delta"])
        expected = deltas(improve)
        assert logged[improve] == pytest.approx((expected.mean(), np.median(expected)), abs=1e-9)
        _, doc = load_net(run / "iter-1" / "best.pt")
        assert doc["training"]["es"]["improve"] == improve
    assert logged["none"] != logged["trade"]  # the two objectives read different allocations
    with pytest.raises(InvalidOptionError, match="improve='search'"):
        EsSettings(improve="search")
