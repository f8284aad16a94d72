"""Training for the allocation after Phase 3: the trade objectives, do-no-harm selection,
the stratified mixture and their config keys."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from learning.config import ConfigError, TrainConfig, load_config
from learning.data import labelled, mixture_counts, sample_mixture
from learning.env import VecCbbaEnv
from learning.evaluation import paired_deltas, paired_stats, pick_eval_worlds, selection_score
from learning.rewards import RewardWeights, measure, optimality
from learning.train import train
from mrta_opt import solve, worlds
from mrta_opt.bidders.neural import load_bidder
from mrta_opt.consensus import CbbaEngine


@pytest.fixture(scope="module")
def trade_worlds():
    """Tight 4-agent worlds, on which Phase 3 moves warped CBBA's allocation."""
    return [labelled(worlds.random_problem(4, 12, seed=k, capacity="tight")) for k in range(6)]


def _run_env(ws, objective):
    weights = RewardWeights()
    env = VecCbbaEnv(ws, lambda: CbbaEngine("warped", improve="trade"), weights,
                     max_rounds=30, objective=objective)  # fmt: skip
    env.reset()
    initial = list(env.measures)
    steps = []
    while env.active.size:
        steps += env.step(lambda reqs: [env.engines[k].bidder.bid(v) for k, v in reqs])
    return env, initial, steps, weights


def test_trade_terminal_term_is_the_gain_of_phase_3(trade_worlds):
    """The last step's trade term is eta after trade minus eta before it, exactly what
    ``solve(p, "cbba", improve="trade")`` reports for the same bids."""
    env, initial, steps, w = _run_env(trade_worlds, "trade")
    last = {o.world: o for o in steps if o.done}
    assert sorted(last) == list(range(len(trade_worlds)))
    gains = []
    for k, world in enumerate(trade_worlds):
        ref = solve(world.problem, "cbba", bidder="warped", improve="trade")
        before = optimality(ref.info["cost_before_improve"], world.optimum)
        after = optimality(ref.cost, world.optimum)
        o = last[k]
        assert o.measures.eta == pytest.approx(before, abs=1e-12)
        assert o.eta_trade == pytest.approx(after, abs=1e-12)
        assert o.trade_term == pytest.approx(after - before, abs=1e-12)
        gains.append(o.trade_term)
        # the episode's return: the distance terms telescope to eta after trade
        ep = [s for s in steps if s.world == k]
        final = measure(world.problem, env.engines[k].state, world.optimum, world.owner)
        expected = (w.distance * (after - initial[k].eta)
                    + w.coverage * (final.coverage - initial[k].coverage)
                    + w.agreement * (final.agreement - initial[k].agreement))  # fmt: skip
        assert sum(s.reward for s in ep) == pytest.approx(expected, abs=1e-12)
        assert all(s.trade_term == 0.0 for s in ep if not s.done)
    assert max(gains) > 1e-3  # Phase 3 does move these worlds: the checks above can fail
    assert min(gains) >= -1e-12  # and never makes an allocation worse


def test_trade_terminal_only_rewards_the_last_round(trade_worlds):
    env, initial, steps, _ = _run_env(trade_worlds, "trade-terminal")
    for o in steps:
        if o.done:
            assert o.reward == pytest.approx(o.eta_trade - initial[o.world].eta, abs=1e-12)
        else:
            assert o.reward == 0.0
    np.testing.assert_allclose(env.final_etas_trade(),
                               [o.eta_trade for o in sorted((o for o in steps if o.done),
                                                            key=lambda o: o.world)])  # fmt: skip


def test_trade_objective_needs_an_engine_with_phase_3(trade_worlds):
    env = VecCbbaEnv(trade_worlds, lambda: CbbaEngine("warped"), RewardWeights(),
                     objective="trade")  # fmt: skip
    with pytest.raises(ValueError, match="improve='trade'"):
        env.reset()
    with pytest.raises(ValueError, match="objective"):
        VecCbbaEnv(trade_worlds, lambda: CbbaEngine("warped"), RewardWeights(), objective="x")


def _eval_row(mean_eta, groups):
    row = {"mean_eta": mean_eta, "mean_eta_trade": mean_eta + 5}
    for suffix in ("", "_trade"):
        deltas = {g: d for g, d in groups.items()}
        worst = min(deltas, key=deltas.get)
        row[f"worst_delta{suffix}"] = deltas[worst]
        row[f"worst_group{suffix}"] = worst
        row[f"mean_delta{suffix}"] = float(np.mean(list(deltas.values())))
    return row


def test_worst_group_selection_picks_the_checkpoint_with_the_best_worst_group():
    """Checkpoint 2 has the best mean but harms 10-loose; 3 harms nowhere and gains on
    tight; 4 ties 3 on the worst group with a lower mean."""
    table = {
        0: _eval_row(90.0, {"5-loose": 0.0, "10-loose": 0.0, "10-tight": 0.0}),
        1: _eval_row(90.5, {"5-loose": 0.2, "10-loose": -0.5, "10-tight": 1.0}),
        2: _eval_row(91.5, {"5-loose": 0.1, "10-loose": -1.2, "10-tight": 4.0}),
        3: _eval_row(91.0, {"5-loose": 0.0, "10-loose": 0.1, "10-tight": 2.0}),
        4: _eval_row(90.8, {"5-loose": 0.0, "10-loose": 0.3, "10-tight": 0.5}),
    }

    def best(selection, select_on):
        return max(table, key=lambda u: selection_score(table[u], selection, select_on))

    assert best("mean", "bids") == 2 and best("mean", "trade") == 2
    assert best("worst_group", "bids") == 3 and best("worst_group", "trade") == 3
    with pytest.raises(ValueError, match="selection"):
        selection_score(table[0], "median", "bids")


def test_paired_deltas_group_medians_and_the_worst_group():
    learned = np.array([90.0, 92.0, 95.0, 80.0, 81.0, 79.0])
    warped = np.array([90.0, 91.0, 96.0, 78.0, 78.0, 80.0])
    row = paired_deltas(learned, warped, ["5-loose"] * 3 + ["5-tight"] * 3, "_trade")
    assert row["delta_trade/5-loose"] == 0.0 and row["delta_trade/5-tight"] == 2.0
    assert row["worst_group_trade"] == "5-loose" and row["worst_delta_trade"] == 0.0
    assert row["mean_delta_trade"] == pytest.approx(learned.mean() - warped.mean())
    same = paired_stats(warped, warped)
    assert same == {"median": 0.0, "p10": 0.0, "within_1pct": 1.0, "p_worse": 1.0}
    worse = paired_stats(warped - np.arange(1, 7), warped)
    assert worse["p_worse"] < 0.05 and worse["within_1pct"] < 1.0


def test_eval_worlds_are_shared_equally_among_groups():
    loose = [labelled(worlds.random_problem(3, 6, seed=k)) for k in range(8)]
    tight = [labelled(worlds.random_problem(3, 6, seed=k, capacity="tight")) for k in range(3)]
    held = loose + tight
    picked = pick_eval_worlds(held, 6)
    assert len(picked) == 6
    assert sum(w.problem.capacity_binding for w in picked) == 3  # all three tight ones
    assert pick_eval_worlds(held, 6) == picked  # seeded
    assert len(pick_eval_worlds(held, 100)) == len(held)


def test_mixture_covers_every_set_in_proportion():
    assert mixture_counts([1, 1, 1, 1], [90, 90, 72, 72], 12) == [3, 3, 3, 3]
    assert mixture_counts([1, 3], [100, 100], 8) == [2, 6]
    assert mixture_counts([1, 1], [3, 100], 12) == [3, 9]  # a small set gives what it has
    assert mixture_counts([1, 0, 1], [5, 5, 5], 4) == [2, 0, 2]
    assert mixture_counts([1, 1, 1], [10, 10, 10], 2) == [1, 1, 0]
    rng = np.random.default_rng(0)
    idx = sample_mixture([10, 20, 5], [1, 1, 1], 9, rng)
    assert len(set(idx.tolist())) == 9
    assert np.histogram(idx, bins=[0, 10, 30, 35])[0].tolist() == [3, 3, 3]


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("objective", "bids"), ("objective", 1), ("select_on", "both"), ("selection", "median"),
        ("dataset_weights", [1.0]), ("dataset_weights", [0, 0]), ("dataset_weights", [1, -1]),
        ("dataset_weights", [1, float("nan")]), ("dataset_weights", "1,1"),
        ("dataset_weights", [1, "a"]), ("workers", 0), ("workers", 1.5), ("workers", "2"),
    ],
)  # fmt: skip
def test_bad_new_config_values_are_refused_naming_the_key(key, value):
    with pytest.raises(ConfigError, match=key):
        TrainConfig(**{key: value})


def test_new_config_keys_load_and_default_to_todays_behaviour(tmp_path):
    cfg = TrainConfig()
    assert (cfg.objective, cfg.select_on, cfg.selection) == ("consensus", "bids", "mean")
    assert cfg.dataset_weights is None and cfg.workers == 1
    mix = load_config("lstm-trade-mix")
    assert mix.objective == "trade" and mix.selection == "worst_group"
    assert len(mix.dataset_weights) == len(mix.datasets)
    bad = tmp_path / "bad.toml"
    bad.write_text('datasets = ["a", "b"]\ndataset_weights = [1, 2, 3]\n')
    with pytest.raises(ConfigError, match="bad.toml: config: option dataset_weights"):
        load_config(bad)


@pytest.fixture(scope="module")
def two_groups(solved_set):
    """A tight and a loose set of small worlds with proven optima, as dataset files."""
    return [solved_set(cap, 3, 8, 77, cap) for cap in ("tight", "loose")]


def _config(sets, out_dir, **kw):
    base = dict(arch="nam", net={"hidden": 8}, datasets=sets, data_dir=".", held_out=0.25,
                eval_worlds=4, updates=2, worlds_per_update=2, rollouts_per_world=2, epochs=1,
                minibatches=1, eval_every=1, checkpoint_every=1, out_dir=str(out_dir), seed=5,
                objective="trade", select_on="trade", selection="worst_group",
                dataset_weights=[1, 1])  # fmt: skip
    base.update(kw)
    return TrainConfig(**base)


def test_trade_run_logs_both_figures_per_group_and_refuses_another_selection(two_groups,
                                                                            tmp_path):  # fmt: skip
    torch.set_num_threads(1)
    run = train(_config(two_groups, tmp_path), progress=False)
    with (run / "eval.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["update"]) for r in rows] == [0, 1, 2]
    for col in ("mean_eta", "mean_eta_trade", "delta/3-loose", "delta/3-tight",
                "delta_trade/3-loose", "delta_trade/3-tight", "worst_delta_trade"):  # fmt: skip
        assert col in rows[0]
    # the untrained start is warped CBBA: every paired difference is exactly 0
    assert float(rows[0]["delta_trade/3-tight"]) == 0.0 and float(rows[0]["score"]) == 0.0
    assert float(rows[0]["mean_eta_trade"]) >= float(rows[0]["mean_eta"])
    with (run / "log.csv").open() as fh:
        log = list(csv.DictReader(fh))
    assert all(r["train_eta_trade"] and float(r["r_trade"]) >= 0 for r in log)
    record = load_bidder(run / "best.pt").metadata["training"]
    assert record["selection"]["rule"] == "worst_group" and record["selection"]["on"] == "trade"
    with pytest.raises(ConfigError, match="selection.*--fresh"):
        train(_config(two_groups, tmp_path, updates=3, selection="mean"), progress=False)
    json.loads((run / "config.json").read_text())  # untouched by the refused resume


def test_a_log_with_older_columns_is_rewritten_with_the_new_ones(tmp_path):
    """A run resumed after an upgrade: its eval.csv gains the new columns, rows kept."""
    from learning.run_files import append_csv, read_csv

    path = tmp_path / "eval.csv"
    path.write_text("update,mean_eta\r\n0,92.5\r\n")
    append_csv(path, ("update", "mean_eta", "mean_eta_trade"), {"update": 10, "mean_eta": 93.0,
                                                               "mean_eta_trade": 99.0})  # fmt: skip
    rows = read_csv(path)
    assert [r["update"] for r in rows] == ["0", "10"]
    assert rows[0]["mean_eta_trade"] == "" and rows[1]["mean_eta_trade"] == "99.0"


def _saved_start(tmp_path, **sizes):
    """A saved NAM with random weights (so its bids differ from warped CBBA's)."""
    from mrta_opt.bidders.neural import N_FEATURES, build_net, save_model

    net = build_net("nam", N_FEATURES, hidden=8, **sizes)
    gen = torch.Generator().manual_seed(2)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=gen))
    pt, _ = save_model(net, tmp_path / "start", obs_version="phi-v3")
    return net, pt


def test_a_run_starts_from_a_saved_model_and_records_it(tmp_path):
    from learning.train import start_weights
    from mrta_opt.bidders.neural import N_FEATURES, build_net, model_record

    start, pt = _saved_start(tmp_path)
    cfg = TrainConfig(arch="nam", net={"hidden": 8, "load_gate": [0.4, 0.6]},
                      obs_version="phi-v3", init_from=str(pt))  # fmt: skip
    net = build_net("nam", N_FEATURES, **cfg.net)
    entry = start_weights(cfg, net)
    assert entry == {"model": str(pt), "weights_sha256": model_record(pt)["weights_sha256"]}
    for key, value in start.state_dict().items():
        torch.testing.assert_close(net.state_dict()[key], value, rtol=0, atol=0)


@pytest.mark.parametrize("change, named", [
    ({"arch": "lstm", "net": {"hidden": 8}}, "arch"),
    ({"net": {"hidden": 16}}, "net"),
    ({"obs_version": "phi-v4"}, "obs_version"),
    ({"residual": False}, "residual"),
])  # fmt: skip
def test_a_start_that_does_not_fit_the_config_is_refused_naming_what(tmp_path, change, named):
    from learning.train import start_weights
    from mrta_opt.bidders.neural import build_net, features_of

    _, pt = _saved_start(tmp_path)
    base = dict(arch="nam", net={"hidden": 8}, obs_version="phi-v3", init_from=str(pt))
    cfg = TrainConfig(**{**base, **change})
    net = build_net(cfg.arch, len(features_of(cfg.obs_version)), **cfg.net)
    with pytest.raises(ConfigError, match=f"does not fit this config: {named}"):
        start_weights(cfg, net)


@pytest.mark.parametrize("value", ["", 3, ["lstm"]])
def test_init_from_of_the_wrong_type_is_refused(value):
    with pytest.raises(ConfigError, match="init_from"):
        TrainConfig(init_from=value)


def test_a_gated_run_from_a_start_is_warped_cbba_on_loose_worlds(two_groups, tmp_path):
    """3-agent worlds: loose load factor 1/3 (gate [0.4, 0.6] closed), tight 8/12 (open).
    The start's random correction never shows on loose worlds, at any evaluation."""
    torch.set_num_threads(1)
    _, pt = _saved_start(tmp_path, load_gate=[0.4, 0.6])
    run = train(_config(two_groups, tmp_path / "run", obs_version="phi-v3", init_from=str(pt),
                        net={"hidden": 8, "load_gate": [0.4, 0.6]}), progress=False)  # fmt: skip
    with (run / "eval.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    for row in rows:
        assert float(row["delta/3-loose"]) == 0.0 and float(row["delta_trade/3-loose"]) == 0.0
    record = load_bidder(run / "best.pt").metadata
    assert record["training"]["init_from"]["model"] == str(pt)
    assert record["net_config"]["load_gate"] == [0.4, 0.6]
