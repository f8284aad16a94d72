"""The layout gate: a trained correction scaled on worlds of clumped tasks, and its fit."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest
import torch

import mrta_opt
from learning.config import ConfigError, TrainConfig, load_config
from learning.data import TrainingWorld
from learning.layout_gate import GateSettings, _widened, clumping_of, gate_table, main
from mrta_opt.bidders.neural import NeuralBidder, build_net, features_of, load_net, save_model
from mrta_opt.bidders.neural.nets import TASK_CLUMPING_COLUMN
from mrta_opt.errors import InvalidOptionError

V6 = len(features_of("phi-v6"))


def _noisy(net):
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.3)
    return net.eval()


def test_the_gate_reads_the_clumping_column_of_phi_v6():
    assert features_of("phi-v6").index("task_clumping") == TASK_CLUMPING_COLUMN
    torch.manual_seed(0)
    plain = _noisy(build_net("set_transformer", V6, hidden=8, heads=2, blocks=1))
    gated = build_net("set_transformer", V6, hidden=8, heads=2, blocks=1,
                      layout_gate=[0.9, 0.25]).eval()  # fmt: skip
    gated.load_state_dict(plain.state_dict())
    x = torch.rand(4, 6, V6)
    x[:2, :, TASK_CLUMPING_COLUMN] = 0.5  # clumped worlds
    x[2:, :, TASK_CLUMPING_COLUMN] = 1.1
    real = torch.ones(4, 6, dtype=torch.bool)
    with torch.no_grad():
        g, _ = plain(x, real)
        h, _ = gated(x, real)
    assert torch.equal(h[2:], g[2:]) and torch.allclose(h[:2], 0.25 * g[:2])
    assert g[:2].abs().max() > 0  # the scaled rows say something


@pytest.mark.parametrize(
    ("gate", "n_features", "match"),
    [([0.0, 0.5], V6, "threshold > 0"), ([0.9, 1.5], V6, "factor in"),
     ([0.9], V6, "threshold, factor"), ([0.9, True], V6, "threshold, factor"),
     ([0.9, 0.5], 26, "reads 26 features")],
)  # fmt: skip
def test_a_bad_layout_gate_is_refused_naming_it(gate, n_features, match):
    with pytest.raises(ValueError, match=match):
        build_net("lstm", n_features, hidden=4, layout_gate=gate)


def test_a_gated_model_round_trips_and_a_training_config_may_not_name_one(tmp_path):
    net = _noisy(build_net("lstm", V6, hidden=4, layout_gate=[0.8, 0.5]))
    pt, _ = save_model(net, tmp_path / "gated.pt", obs_version="phi-v6")
    again, doc = load_net(pt)
    assert again.layout_gate == (0.8, 0.5) and doc["net_config"]["layout_gate"] == [0.8, 0.5]
    bad = tmp_path / "bad.toml"
    bad.write_text('arch = "lstm"\nobs_version = "phi-v6"\n[net]\nlayout_gate = [0.8, 0.5]\n')
    with pytest.raises(ConfigError, match="layout_gate is fitted"):
        load_config(bad)


def _worlds(sources):
    out = []
    for k, (source, family) in enumerate(sources):
        (p,) = mrta_opt.worlds.family_set(family, 6, 1, seed=40 + k, capacity="tight")
        out.append(TrainingWorld(p, float("nan"), None, source, family=family))
    return out


def test_the_table_keeps_the_pair_that_lifts_the_worst_sets_and_gates_least():
    worlds = _worlds([("u", "uniform")] * 4 + [("c", "clustered")] * 4)
    clumping = np.array([1.2, 1.3, 1.1, 1.25, 0.5, 0.6, 0.9, 0.95], dtype=np.float32)
    base = np.full(8, 90.0)
    etas = {0.0: base.copy(), 1.0: base + np.r_[[2.0] * 4, [-3.0] * 4],
            0.5: base + np.r_[[1.0] * 4, [1.0] * 4]}  # fmt: skip
    settings = GateSettings(thresholds=(0.8, 1.0, 1.15), factors=(0.5,))
    rows, pair = gate_table(etas, clumping, worlds, settings)
    # 0.8 gates half the clustered worlds (median -1); 1.0 gates all of them and no uniform
    # world; 1.15 does as well on the medians but gates a uniform world too
    assert pair == (1.0, 0.5)
    kept = {r["set"]: r for r in rows if (r["threshold"], r["factor"]) == (1.0, 0.5)}
    assert kept["c"]["gated"] == 4 and kept["u"]["gated"] == 0
    assert kept["c"]["median_delta"] == 1.0 and kept["u"]["median_delta"] == 2.0
    # a gate that helps nowhere is not kept
    etas[0.5] = etas[1.0] - 0.5
    assert gate_table(etas, clumping, worlds, settings)[1] is None


def test_a_gated_model_bids_as_the_halved_model_on_clumped_worlds_only():
    torch.manual_seed(3)
    net = _noisy(build_net("lstm", len(features_of("phi-v4")), hidden=8))
    halved = copy.deepcopy(net)
    with torch.no_grad():  # the head's last layer halved: exactly half the output
        halved.head[-1].weight.mul_(0.5)
        halved.head[-1].bias.mul_(0.5)
    doc = {"residual": True, "warp": True, "obs_version": "phi-v4"}
    cfg = TrainConfig(arch="lstm", obs_version="phi-v6", net={"hidden": 8})
    worlds = _worlds([("u", "uniform"), ("c", "clustered"), ("u", "uniform"),
                      ("c", "clustered")])  # fmt: skip
    clumping = clumping_of(worlds, "phi-v6")
    threshold = float(np.sort(clumping)[1]) + 1e-4  # the two most clumped are gated
    gated = NeuralBidder(_widened(net, doc, cfg, (threshold, 0.5)), obs_version="phi-v6")
    differs = 0
    for world, c in zip(worlds, clumping):
        mine = mrta_opt.solve(world.problem, "cbba", improve="none", bidder=gated)
        full = mrta_opt.solve(world.problem, "cbba", improve="none",
                              bidder=NeuralBidder(net, obs_version="phi-v4"))  # fmt: skip
        half = mrta_opt.solve(world.problem, "cbba", improve="none",
                              bidder=NeuralBidder(halved, obs_version="phi-v4"))  # fmt: skip
        assert mine.routes == (half if c < threshold else full).routes
        differs += half.routes != full.routes
    assert differs  # the halving changes some allocation, so equal routes say something


def test_the_command_fits_writes_and_refuses_bad_input(tmp_path, solved_set, capsys):
    data = solved_set("gate-mini", 4, 6, seed=5, capacity="tight")
    config = tmp_path / "gate.toml"
    config.write_text(f'arch = "lstm"\nobs_version = "phi-v6"\ndatasets = ["{data}"]\n'
                      'data_dir = "."\nheld_out = 0.25\n[net]\nhidden = 8\n')  # fmt: skip
    torch.manual_seed(1)
    model, _ = save_model(_noisy(build_net("lstm", len(features_of("phi-v4")), hidden=8)),
                          tmp_path / "m.pt", obs_version="phi-v4")  # fmt: skip
    args = ["--config", str(config), "--model", str(model), "--out-dir", str(tmp_path / "run")]
    assert main([*args, "--thresholds", "0.9,100", "--factors", "0,0.5"]) == 0
    assert "model written to" in capsys.readouterr().out
    net, doc = load_net(tmp_path / "run" / "best.pt")
    record = doc["training"]
    assert doc["obs_version"] == "phi-v6" and record["widened_from"] == "phi-v4"
    assert record["worlds"]["train"] == 4
    assert (net.layout_gate is None) == (record["layout_gate"] is None)
    rows = (tmp_path / "run" / "gate.csv").read_text().splitlines()
    assert len(rows) == 1 + 1 + 2 * 2  # the header, no gate, two thresholds x two factors
    assert json.loads((tmp_path / "run" / "best.json").read_text())["training"]["kept"]
    assert main([*args[:5], str(tmp_path / "run2"), "--factors", "1.5"]) == 2
    assert "factors" in capsys.readouterr().err
    v4 = tmp_path / "v4.toml"
    v4.write_text(config.read_text().replace('"phi-v6"', '"phi-v4"'))
    assert main(["--config", str(v4), *args[2:5], str(tmp_path / "run3")]) == 2
    assert "no task_clumping" in capsys.readouterr().err
    with pytest.raises(InvalidOptionError, match="repeat"):
        GateSettings(thresholds=(0.9, 0.9))
