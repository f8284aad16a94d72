"""Training runs and the commands that fit trained models: bad input is named before any
write, a start's weightless gate is kept, and records say only what a run did."""

from __future__ import annotations

import io
import json
import shutil

import numpy as np
import pytest
import torch

from learning import distill, layout_gate
from learning import train as train_module
from learning.config import FIXED_ON_RESUME, ConfigError, TrainConfig
from learning.data import mixture_counts, sample_mixture
from learning.distill import DistillSettings, run_distill
from learning.layout_gate import GateSettings, run_layout_gate
from learning.train import start_weights, train
from mrta_opt.bidders.neural import build_net, features_of, load_net, save_model
from mrta_opt.bidders.neural.nets import TASK_CLUMPING_COLUMN
from mrta_opt.bidders.neural.store import _sha256
from mrta_opt.errors import InvalidOptionError, ModelFormatError

V4, V6 = len(features_of("phi-v4")), len(features_of("phi-v6"))
GATE = [100.0, 0.5]  # every world's task_clumping is below 100: the gate halves everywhere


@pytest.fixture(scope="module")
def tiny(solved_set):
    """Six tight 3-agent worlds with proven optima, as a dataset file."""
    return solved_set("tiny", 3, 6, 5, "tight")


@pytest.fixture(scope="module")
def tiny_b(solved_set):
    """Six other such worlds: a second set of a mixture."""
    return solved_set("tiny-b", 3, 6, 6, "tight")


def _config(data, out_dir, **kw):
    base = dict(arch="lstm", obs_version="phi-v4", net={"hidden": 8}, datasets=[data],
                data_dir=".", held_out=0.34, eval_worlds=2, updates=1, worlds_per_update=2,
                rollouts_per_world=2, epochs=1, minibatches=1, out_dir=str(out_dir))  # fmt: skip
    base.update(kw)
    return TrainConfig(**base)


def _toml(path, data, out_dir, **kw):
    """A config file of the tiny run (``kw``: other or more top-level keys, as TOML text)."""
    keys = {"arch": '"lstm"', "obs_version": '"phi-v4"', "datasets": json.dumps([str(data)]),
            "data_dir": '"."', "held_out": "0.34", "eval_worlds": "2", "updates": "1",
            "worlds_per_update": "2", "rollouts_per_world": "2", "epochs": "1",
            "minibatches": "1", "out_dir": json.dumps(str(out_dir)), **kw}  # fmt: skip
    path.write_text("".join(f"{k} = {v}\n" for k, v in keys.items()) + "[net]\nhidden = 8\n")
    return path


def _noisy(net, seed=0):
    torch.manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.3)
    return net.eval()


def _files(folder):
    return {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()}


@pytest.fixture(scope="module")
def trained(tiny, tmp_path_factory):
    """A finished one-update run (its folder)."""
    return train(_config(tiny, tmp_path_factory.mktemp("trained")), progress=False)


@pytest.fixture
def run_copy(trained, tmp_path):
    """A copy of the finished run, under ``tmp_path/runs``."""
    out = tmp_path / "runs" / trained.name
    shutil.copytree(trained, out)
    return out


@pytest.fixture(scope="module")
def gated_model(tmp_path_factory):
    """A saved phi-v6 LSTM with non-zero weights and a layout gate."""
    net = _noisy(build_net("lstm", V6, hidden=8, layout_gate=GATE))
    pt, _ = save_model(net, tmp_path_factory.mktemp("gated") / "gated.pt", obs_version="phi-v6")
    return pt


# -- a start's layout gate ------------------------------------------------------------------


def test_a_start_keeps_its_layout_gate_and_its_bids(gated_model):
    cfg = TrainConfig(arch="lstm", obs_version="phi-v6", net={"hidden": 8},
                      init_from=str(gated_model))  # fmt: skip
    net = build_net("lstm", V6, hidden=8)
    entry = start_weights(cfg, net)
    assert net.layout_gate == tuple(GATE) and net.config["layout_gate"] == GATE
    assert entry["layout_gate"] == GATE
    start, _ = load_net(gated_model)
    x = torch.rand(2, 5, V6)
    x[..., TASK_CLUMPING_COLUMN] = 0.8
    real = torch.ones(2, 5, dtype=torch.bool)
    with torch.no_grad():
        torch.testing.assert_close(net(x, real)[0], start(x, real)[0], rtol=0, atol=0)


def test_a_run_from_a_gated_model_trains_and_saves_under_its_gate(tiny, gated_model, tmp_path):
    cfg = _config(tiny, tmp_path, obs_version="phi-v6", init_from=str(gated_model))
    run = train(cfg, progress=False)
    best, doc = load_net(run / "best.pt")
    assert best.layout_gate == tuple(GATE)
    assert doc["training"]["init_from"]["layout_gate"] == GATE


def test_a_student_distilled_from_a_gated_start_keeps_its_gate(tiny, gated_model, tmp_path):
    config = tmp_path / "student.toml"
    config.write_text(f'arch = "lstm"\nobs_version = "phi-v6"\ndatasets = ["{tiny}"]\n'
                      f'data_dir = "."\nheld_out = 0.34\ninit_from = "{gated_model}"\n'
                      "[net]\nhidden = 8\n")  # fmt: skip
    run = run_distill(config, str(gated_model), tmp_path / "run", DistillSettings(epochs=1))
    student, doc = load_net(run / "best.pt")
    assert student.layout_gate == tuple(GATE)
    assert doc["training"]["init_from"]["layout_gate"] == GATE


# -- what a resume may change ---------------------------------------------------------------


def test_a_resume_with_another_start_temperature_is_refused_before_writing(tiny, run_copy):
    before = _files(run_copy)
    cfg = _config(tiny, run_copy.parent, updates=2, tau=0.5)
    with pytest.raises(ConfigError, match=r"tau: 0\.05 -> 0\.5.*--fresh"):
        train(cfg, progress=False)
    assert _files(run_copy) == before
    assert "tau" in FIXED_ON_RESUME


@pytest.mark.parametrize("recorded", ["[1]", "null", '"x"', "3"])
def test_a_checkpoint_whose_config_is_not_an_object_is_named(tiny, run_copy, recorded):
    ckpt = run_copy / "checkpoint.pt"
    state = torch.load(ckpt, weights_only=True)
    state["config"] = recorded
    torch.save(state, ckpt)
    before = _files(run_copy)
    with pytest.raises(train_module.CheckpointError,
                       match=r"checkpoint.pt: cannot resume, its config is damaged \(.*not an "
                             r"object of config keys\); use --fresh"):  # fmt: skip
        train(_config(tiny, run_copy.parent, updates=2), progress=False)
    assert _files(run_copy) == before


def test_a_resume_whose_weights_do_not_fit_writes_nothing(tiny, run_copy):
    ckpt = run_copy / "checkpoint.pt"
    state = torch.load(ckpt, weights_only=True)
    state["actor"] = {k: v[..., :1] if v.dim() else v for k, v in state["actor"].items()}
    torch.save(state, ckpt)
    before = _files(run_copy)
    with pytest.raises(train_module.CheckpointError, match="weights do not fit"):
        train(_config(tiny, run_copy.parent, updates=2), progress=False)  # an allowed change
    assert _files(run_copy) == before


# -- a fresh start checks its inputs first ----------------------------------------------------


@pytest.mark.parametrize("bad", [
    {"datasets": '["no-such-folder/typo.json"]'}, {"init_from": '"no-such-model.pt"'},
])  # fmt: skip
def test_fresh_with_a_bad_input_deletes_and_writes_nothing(tiny, run_copy, tmp_path, capsys, bad):
    before = _files(run_copy)
    config = _toml(tmp_path / "typo.toml", tiny, run_copy.parent, **bad)
    assert train_module.main(["--config", str(config), "-q", "--fresh"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and ("typo.json" in err or "no-such-model" in err)
    assert _files(run_copy) == before


def test_a_fresh_start_removes_the_old_runs_checkpoint_with_its_logs(tiny, run_copy, monkeypatch):
    def killed(*args, **kwargs):
        raise KeyboardInterrupt  # a kill before the fresh run's first checkpoint

    monkeypatch.setattr(train_module, "_loop", killed)
    with pytest.raises(KeyboardInterrupt):
        train(_config(tiny, run_copy.parent), resume=False, progress=False)
    left = {p.name for p in run_copy.iterdir()}
    assert not left & {"checkpoint.pt", "log.csv", "eval.csv", "resumes.jsonl"}


# -- counts and seeds -----------------------------------------------------------------------


@pytest.mark.parametrize("key, value", [
    ("updates", 10**15), ("rollouts_per_world", 10**12), ("rollouts_per_world", 10**9),
    ("epochs", 10**12), ("workers", 10**9), ("update_threads", 10**9), ("max_rounds", 10**12),
    ("minibatches", 10**9), ("eval_worlds", 10**12), ("worlds_per_update", 10**12),
    ("seed", 2**64), ("seed", 340282366920938463463374607431768211456),
])  # fmt: skip
def test_a_huge_count_or_seed_is_refused_by_name(key, value):
    with pytest.raises(ConfigError, match=rf"option {key}={value} is invalid.*<= \d+"):
        TrainConfig(**{key: value})


@pytest.mark.parametrize("key, value", [
    ("epochs", 10**12), ("threads", 10**6), ("batch_worlds", 10**12), ("seed", 2**64),
])  # fmt: skip
def test_a_huge_distillation_count_or_seed_is_refused_by_name(key, value):
    with pytest.raises(InvalidOptionError, match=rf"option {key}={value} is invalid.*<= \d+"):
        DistillSettings(**{key: value})


def test_a_huge_seed_on_the_command_line_is_one_line_and_makes_no_folder(tiny, tmp_path, capsys):
    config = _toml(tmp_path / "c.toml", tiny, tmp_path / "runs")
    seed = "340282366920938463463374607431768211456"
    assert train_module.main(["--config", str(config), "-q", "--seed", seed]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"option seed={seed} is invalid" in err
    assert not (tmp_path / "runs").exists()


# -- the datasets of a mixture ---------------------------------------------------------------


def test_a_dataset_named_twice_is_refused(tiny, tmp_path):
    with pytest.raises(ConfigError, match="datasets names .*tiny.json' twice"):
        TrainConfig(datasets=[tiny, tiny], dataset_weights=[1, 3])
    with pytest.raises(ConfigError, match="datasets names .* the same file"):
        TrainConfig(datasets=[tiny, tiny.replace("/tiny.json", "/./tiny.json")])
    other = tmp_path / "tiny.json"
    shutil.copy(tiny, other)
    with pytest.raises(ConfigError, match="both the set 'tiny'"):
        TrainConfig(datasets=[tiny, str(other)])
    with pytest.raises(ConfigError, match="both the set 'paper-training'"):
        TrainConfig(datasets=["paper-training", str(tmp_path / "paper-training.json")])


def test_a_dataset_named_twice_on_the_command_line_makes_no_folder(tiny, tmp_path, capsys):
    config = _toml(tmp_path / "c.toml", tiny, tmp_path / "runs", datasets=json.dumps([tiny] * 2),
                   dataset_weights="[1, 3]")  # fmt: skip
    assert train_module.main(["--config", str(config), "-q"]) == 2
    assert "twice" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_weights_near_the_float_maximum_keep_their_ratios():
    assert mixture_counts([1e308, 1e308, 1.0], [10, 10, 10], 9) == [4, 4, 1]
    assert mixture_counts([1.0, 1.0, 1e-308], [10, 10, 10], 9) == [4, 4, 1]
    cfg = TrainConfig(datasets=["a.json", "b.json", "c.json"], dataset_weights=[1e308, 1e308, 1])
    picks = sample_mixture([10, 10, 10], cfg.dataset_weights, 9, np.random.default_rng(0))
    assert np.bincount(picks // 10, minlength=3).tolist() == [4, 4, 1]


# -- the keys a distillation or a layout gate reads -------------------------------------------


@pytest.fixture(scope="module")
def v4_model(tmp_path_factory):
    net = _noisy(build_net("lstm", V4, hidden=8))
    pt, _ = save_model(net, tmp_path_factory.mktemp("v4") / "m.pt", obs_version="phi-v4")
    return pt


def _fit_config(path, sets, obs_version, extra):
    """A config of the fits, ``extra`` (``key = value``) replacing or adding one key."""
    keys = {"arch": '"lstm"', "obs_version": json.dumps(obs_version),
            "datasets": json.dumps(list(sets)), "data_dir": '"."', "held_out": "0.34"}
    key, value = extra.split(" = ")
    keys[key] = value
    path.write_text("".join(f"{k} = {v}\n" for k, v in keys.items()) + "[net]\nhidden = 8\n")
    return path


@pytest.mark.parametrize("extra, key", [
    ("seed = 7", "seed"), ("dataset_weights = [0, 1]", "dataset_weights"),
    ("max_rounds = 3", "max_rounds"), ('objective = "margin"', "objective"),
])  # fmt: skip
def test_distillation_refuses_a_key_it_would_not_follow(tiny, tiny_b, v4_model, tmp_path, extra,
                                                        key):  # fmt: skip
    config = _fit_config(tmp_path / "c.toml", (tiny, tiny_b), "phi-v4", extra)
    with pytest.raises(ConfigError, match=rf"learning.distill: the config sets {key}, which"):
        run_distill(config, str(v4_model), tmp_path / "run", DistillSettings(epochs=1))
    assert not (tmp_path / "run").exists()


def test_distillation_records_only_the_keys_it_read(tiny, v4_model, tmp_path):
    config = tmp_path / "c.toml"
    config.write_text(f'arch = "lstm"\nobs_version = "phi-v4"\ndatasets = ["{tiny}"]\n'
                      'data_dir = "."\nheld_out = 0.34\nseed = 7\nlr = 1e-4\nupdates = 40\n'
                      "dataset_weights = [2]\n[net]\nhidden = 8\n")  # fmt: skip
    run = run_distill(config, str(v4_model), tmp_path / "run",
                      DistillSettings(epochs=1, seed=7))  # fmt: skip
    record = load_net(run / "best.pt")[1]["training"]
    assert set(record["config"]) == {"arch", "net", "obs_version", "residual", "warp",
                                     "init_from", "datasets", "held_out", "data_dir",
                                     "eval_worlds"}  # fmt: skip
    assert set(record["config"]) == {*distill.READS, "eval_worlds"}
    assert record["config_not_read"] == ["dataset_weights", "lr", "seed", "updates"]
    assert record["seed"] == 7 and record["max_rounds"] == distill.EPISODE_ROUNDS


@pytest.mark.parametrize("extra, match", [
    ('arch = "nam"', r"arch 'nam' \(the model's: 'lstm'\)"),
    ("residual = false", r"residual False \(the model's: True\)"),
    ('init_from = "lstm-team"', "the config sets init_from, which"),
    ("seed = 7", "the config sets seed, which"),
    ("dataset_weights = [0, 1]", "the config sets dataset_weights, which"),
])  # fmt: skip
def test_the_layout_gate_refuses_keys_that_are_not_the_models(tiny, tiny_b, v4_model, tmp_path,
                                                              extra, match):  # fmt: skip
    config = _fit_config(tmp_path / "c.toml", (tiny, tiny_b), "phi-v6", extra)
    with pytest.raises(ConfigError, match=match):
        run_layout_gate(config, str(v4_model), tmp_path / "run",
                        GateSettings(thresholds=(0.9,), factors=(0.5,)))  # fmt: skip
    assert not (tmp_path / "run").exists()


def test_the_layout_gate_refuses_other_sizes_and_records_only_what_it_read(
    tiny, v4_model, tmp_path
):  # fmt: skip
    config = tmp_path / "c.toml"
    body = (f'arch = "lstm"\nobs_version = "phi-v6"\ndatasets = ["{tiny}"]\ndata_dir = "."\n'
            'held_out = 0.34\nlr = 1e-4\nout_dir = "elsewhere"\n[net]\nhidden = ')  # fmt: skip
    config.write_text(body + "4\n")
    settings = GateSettings(thresholds=(0.9,), factors=(0.5,))
    with pytest.raises(ConfigError, match=r"net.hidden 4 \(the model's: 8\)"):
        run_layout_gate(config, str(v4_model), tmp_path / "run", settings)
    config.write_text(body + "8\n")
    run = run_layout_gate(config, str(v4_model), tmp_path / "run", settings)
    record = load_net(run / "best.pt")[1]["training"]
    assert set(record["config"]) == {"obs_version", "datasets", "held_out", "data_dir",
                                     "eval_worlds"}  # fmt: skip
    assert set(record["config"]) == {*layout_gate.READS, "eval_worlds"}
    assert record["config_not_read"] == ["arch", "lr", "net", "out_dir"]


# -- the tensors of a weight file -------------------------------------------------------------


@pytest.mark.parametrize("kind, match", [
    ("sparse", "is a sparse_coo tensor, not a dense one"),
    ("meta", "is a tensor on device 'meta', not on the CPU"),
    ("complex", "is of type complex64, not real floating point"),
    ("integer", "is of type int64, not real floating point"),
])  # fmt: skip
def test_a_weight_that_is_not_a_dense_real_cpu_tensor_is_named(tmp_path, kind, match):
    net = build_net("lstm", V4, hidden=4)
    pt, js = save_model(net, tmp_path / "m.pt", obs_version="phi-v4")
    state = net.state_dict()
    key = "head.0.weight"
    state[key] = {"sparse": lambda t: t.to_sparse(),
                  "meta": lambda t: torch.empty_like(t, device="meta"),
                  "complex": lambda t: t.to(torch.complex64) + 1j,
                  "integer": lambda t: t.to(torch.int64)}[kind](state[key])  # fmt: skip
    buf = io.BytesIO()
    torch.save(state, buf)
    pt.write_bytes(buf.getvalue())
    doc = json.loads(js.read_text())
    doc["weights_sha256"] = _sha256(buf.getvalue())
    js.write_text(json.dumps(doc))
    with pytest.raises(ModelFormatError, match=rf"weight '{key}' {match}"):
        load_net(pt)
