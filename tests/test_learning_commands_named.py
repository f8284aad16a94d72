"""The learning commands refuse what would make their outputs say something untrue:
``learning.ship`` (extra fields, names taken), ``learning.choose`` (extra sets),
``learning.curves`` (labels and tables) and ``learning.es`` (gates, starts, counts)."""

from __future__ import annotations

import hashlib
import json
import shlex
import shutil

import numpy as np
import pytest
import torch

import mrta_opt
from mrta_opt import worlds
from mrta_opt.bidders import shipped as shipped_module
from mrta_opt.bidders.neural import NeuralBidder, build_net, features_of, save_model
from mrta_opt.dataset_builder import build_dataset
from mrta_opt.errors import InvalidOptionError

N_F = len(features_of("phi-v4"))


def _net(seed: int = 0, n_features: int = N_F, hidden: int = 8, **gates):
    """An LSTM with non-zero weights everywhere (an untrained one outputs 0)."""
    torch.manual_seed(seed)
    net = build_net("lstm", n_features, hidden=hidden, **gates)
    with torch.no_grad():
        for p in net.parameters():
            p.normal_(0.0, 0.3)
    return net.eval()


# --------------------------------------------------------------------------- learning.ship


@pytest.fixture
def ship_folder(tmp_path, monkeypatch):
    """A models folder of its own holding ``lstm`` with the ``learned`` alias on it, a run
    folder to ship, and ship's measurements replaced by quick stand-ins."""
    import learning.ship as ship

    folder = tmp_path / "models"
    folder.mkdir()
    source = shipped_module._folder()
    for suffix in (".pt", ".json"):
        shutil.copyfile(str(source / f"lstm{suffix}"), folder / f"lstm{suffix}")
    sha = hashlib.sha256((folder / "lstm.pt").read_bytes()).hexdigest()
    (folder / "aliases.json").write_text(
        json.dumps({"learned": {"model": "lstm", "weights_sha256": sha}})
    )
    monkeypatch.setattr(ship, "MODELS", folder)
    monkeypatch.setattr(shipped_module, "_folder", lambda: folder)
    monkeypatch.setattr(ship, "check_rows", lambda bidder, optima=None: [])
    monkeypatch.setattr(ship, "_validation_sets", lambda datasets, n: {"paper-validation-5": 0})
    monkeypatch.setattr(ship, "_evaluation", lambda *args: ([], {}))
    run = tmp_path / "run"
    run.mkdir()
    record = {"training": {"config": {"datasets": []}}, "held_out_eval": {"mean_eta": 90.0}}
    save_model(_net(), run / "best.pt", obs_version="phi-v4", record=record)
    return folder, run


def _ship(run, name, *options):
    from learning.ship import main

    return main([str(run), name, "--datasets", str(run), *options])


def _listing(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.mark.parametrize("key", ["residual", "warp", "obs_version", "weights_sha256",
                                 "net_config", "check", "training", "evaluation",
                                 "held_out_eval"])  # fmt: skip
def test_ship_refuses_an_extra_field_the_record_writes_itself(ship_folder, tmp_path, capsys,
                                                              key):  # fmt: skip
    folder, run = ship_folder
    extra = tmp_path / "extra.json"
    extra.write_text(json.dumps({key: False, "chosen_by": {"chosen": "x"}}))
    before = _listing(folder)
    with pytest.raises(SystemExit) as exc:
        _ship(run, "lstm-new", "--extra", str(extra))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert repr(key) in err and "only add new ones" in err
    assert _listing(folder) == before


def test_ship_keeps_extra_fields_that_only_add(ship_folder, tmp_path):
    folder, run = ship_folder
    extra = tmp_path / "extra.json"
    extra.write_text(json.dumps({"chosen_by": {"chosen": "x"}}))
    assert _ship(run, "lstm-new", "--extra", str(extra)) == 0
    doc = json.loads((folder / "lstm-new.json").read_text())
    assert doc["chosen_by"] == {"chosen": "x"} and doc["obs_version"] == "phi-v4"
    assert doc["weights_sha256"] == hashlib.sha256((run / "best.pt").read_bytes()).hexdigest()


def test_ship_refuses_a_shipped_name_unless_told_to_replace_it(ship_folder, capsys):
    folder, run = ship_folder
    assert _ship(run, "lstm-mine") == 0
    first = _listing(folder)
    save_model(_net(seed=5), run / "best.pt", obs_version="phi-v4",
               record={"training": {"config": {"datasets": []}}})  # fmt: skip
    with pytest.raises(SystemExit) as exc:
        _ship(run, "lstm-mine")
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "lstm-mine: already shipped" in err and "--replace" in err
    assert _listing(folder) == first
    assert _ship(run, "lstm-mine", "--replace") == 0
    assert (folder / "lstm-mine.pt").read_bytes() == (run / "best.pt").read_bytes()


@pytest.mark.parametrize("name", ["learned", "lstm"])
@pytest.mark.parametrize("replace", [False, True])
def test_ship_never_takes_an_alias_or_the_model_it_names(ship_folder, capsys, name, replace):
    """``learned`` is an alias of ``lstm``: shipping as either would change what
    ``bidder="learned"`` serves (a shadowed alias) or refuse it (a stale one)."""
    from mrta_opt.bidders.neural import load_bidder

    folder, run = ship_folder
    before = _listing(folder)
    with pytest.raises(SystemExit) as exc:
        _ship(run, name, *(["--replace"] if replace else []))
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert ("an alias of lstm" if name == "learned" else "the model of alias learned") in err
    assert _listing(folder) == before
    p = worlds.random_problem(4, 10, seed=2, capacity="tight")
    assert load_bidder("learned").metadata["weights_sha256"] == json.loads(
        (folder / "aliases.json").read_text())["learned"]["weights_sha256"]  # fmt: skip
    assert mrta_opt.solve(p, "cbba", bidder="learned").routes == mrta_opt.solve(
        p, "cbba", bidder="lstm").routes  # fmt: skip


def test_ship_refuses_the_name_an_alias_names_before_it_is_shipped(ship_folder, capsys):
    folder, run = ship_folder
    (folder / "aliases.json").write_text(json.dumps({"best": {"model": "lstm-future"}}))
    with pytest.raises(SystemExit):
        _ship(run, "lstm-future")
    assert "the model of alias best" in capsys.readouterr().err
    assert not (folder / "lstm-future.pt").exists()


# ------------------------------------------------------------------------- learning.choose


@pytest.fixture(scope="module")
def choose_split(tmp_path_factory):
    """A config over two tiny solved sets (absolute paths), a further set, and a
    ``select-5-tight`` solved into the data folder."""
    folder = tmp_path_factory.mktemp("choose-named")
    for name, cap, seed in (("tight", "tight", 41), ("loose", "loose", 41), ("more", "tight", 42),
                            ("select-5-tight", "tight", 43)):  # fmt: skip
        build_dataset(name, worlds.validation_set(3, 4, seed=seed, capacity=cap),
                      cache_dir=folder, workers=1, progress=False)  # fmt: skip
    config = folder / "cfg.toml"
    config.write_text(
        f'arch = "nam"\ndatasets = ["{folder / "tight.json"}", "{folder / "loose.json"}"]\n'
        f'data_dir = "{folder}"\nheld_out = 0.5\n'
    )
    (folder / "sub").mkdir()
    return folder, config


def _choose(args):
    from learning.choose import main

    return main(args)


def test_choose_refuses_a_training_set_given_as_another_path_of_its_file(choose_split, capsys,
                                                                         monkeypatch):  # fmt: skip
    folder, config = choose_split
    monkeypatch.chdir(folder / "sub")
    with pytest.raises(SystemExit) as exc:
        _choose(["--config", str(config), "--extra", "../tight.json", "path_time"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--extra ../tight.json: a training set of the config" in err
    assert str(folder / "tight.json") in err


@pytest.mark.parametrize("pair", ["same path", "two paths", "name and file"])
def test_choose_refuses_a_set_given_twice(choose_split, capsys, monkeypatch, pair):
    folder, config = choose_split
    monkeypatch.chdir(folder / "sub")
    extras = {"same path": ["../more.json", "../more.json"],
              "two paths": ["../more.json", str(folder / "more.json")],
              "name and file": ["select-5-tight", "../select-5-tight.json"]}[pair]  # fmt: skip
    args = ["--config", str(config), "--data-dir", str(folder)]
    with pytest.raises(SystemExit) as exc:
        _choose([*args, "--extra", extras[0], "--extra", extras[1], "path_time"])
    assert exc.value.code == 2
    assert f"--extra {extras[1]}: given twice" in capsys.readouterr().err


def test_choose_refuses_a_copy_of_a_set_by_its_worlds(choose_split, tmp_path, capsys):
    folder, config = choose_split
    copy = tmp_path / "copied.json"
    shutil.copyfile(folder / "more.json", copy)
    with pytest.raises(SystemExit):
        _choose(["--config", str(config), "--extra", str(folder / "more.json"),
                 "--extra", str(copy), "path_time"])  # fmt: skip
    assert f"--extra {copy}: its world 0 is also in extra set" in capsys.readouterr().err
    trained = tmp_path / "trained.json"
    shutil.copyfile(folder / "loose.json", trained)  # the training part as well as the held-out
    with pytest.raises(SystemExit):
        _choose(["--config", str(config), "--extra", str(trained), "path_time"])
    assert f"is also in training set {folder / 'loose.json'}" in capsys.readouterr().err


def test_choose_records_its_command_shell_quoted(choose_split, capsys):
    folder, config = choose_split
    record = folder / "my rec.json"
    args = ["--config", str(config), "--extra", str(folder / "more.json"), "--record",
            str(record), "path_time"]  # fmt: skip
    _choose(args)
    command = json.loads(record.read_text())["chosen_by"]["command"]
    assert shlex.split(command) == ["python", "-m", "learning.choose", *args]
    assert f"command: {command}" in capsys.readouterr().out


# ------------------------------------------------------------------------- learning.curves


def _es_run(root, name, improve, *, record="run.json"):
    """An ES run folder with a log and, where asked, the record learning.es writes."""
    run = root / name
    run.mkdir(parents=True)
    rows = ["iteration,fitness,mean_delta,median_delta,pair_mean_delta,pair_median_delta"]
    rows += [f"{k},0.1,{k},{k},{k},{k}" for k in range(1, 4)]
    (run / "log.csv").write_text("\n".join(rows) + "\n")
    doc = {"training": {"method": "es", "es": {} if improve is None else {"improve": improve}}}
    if record == "run.json":
        (run / "run.json").write_text(json.dumps(doc))
    elif record == "snapshot":
        (run / "iter-3").mkdir()
        (run / "iter-3" / "best.json").write_text(json.dumps(doc))
    return run


def _ylabel(monkeypatch):
    from matplotlib.axes import Axes

    labels = []
    original = Axes.set_ylabel
    monkeypatch.setattr(Axes, "set_ylabel",
                        lambda self, text, *a, **k: labels.append(text) or original(self, text))
    return labels


@pytest.mark.parametrize("record", ["run.json", "snapshot"])
@pytest.mark.parametrize("column", ["median_delta", "mean_delta", "pair_median_delta",
                                    "pair_mean_delta"])  # fmt: skip
def test_es_curves_say_which_allocation_their_runs_were_fitted_for(tmp_path, monkeypatch,
                                                                   record, column):  # fmt: skip
    from learning.curves import main

    for seed in (0, 1):
        _es_run(tmp_path / "trade", f"es-s{seed}", "trade", record=record)
        _es_run(tmp_path / "none", f"es-s{seed}", None if seed else "none", record=record)
    labels = _ylabel(monkeypatch)
    for mode in ("trade", "none"):
        assert main([str(tmp_path / mode), "-o", str(tmp_path / f"{mode}.png"),
                     "--column", column]) == 0  # fmt: skip
    assert "bids + trade" in labels[0] and "bids alone" not in labels[0]
    assert "bids alone" in labels[1] and "trade" not in labels[1]


def test_es_curves_refuse_runs_of_different_improve_modes(tmp_path, capsys):
    from learning.curves import main

    _es_run(tmp_path / "runs", "es-s0", "none")
    _es_run(tmp_path / "runs", "es-s1", "trade")
    _es_run(tmp_path / "runs", "other-s0", "none", record=None)
    out = tmp_path / "f.png"
    assert main([str(tmp_path / "runs"), "-o", str(out), "--column", "median_delta"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "different allocations" in err
    for part in ("bids alone: es-s0", "bids + trade: es-s1", "no record: other-s0"):
        assert part in err
    assert not out.exists()


def test_es_curves_without_records_name_neither_allocation(tmp_path, monkeypatch, capsys):
    from learning.curves import main

    _es_run(tmp_path / "runs", "es-s0", "none", record=None)
    labels = _ylabel(monkeypatch)
    assert main([str(tmp_path / "runs"), "-o", str(tmp_path / "f.png"),
                 "--column", "median_delta"]) == 0  # fmt: skip
    assert labels == ["median Δ eta vs warped (points)"]
    assert "the axis names neither" in capsys.readouterr().err


@pytest.mark.parametrize("case", ["not utf-8", "huge cell", "nan", "inf", "-inf"])
def test_curves_name_an_unreadable_or_non_finite_table(tmp_path, capsys, case):
    from learning.curves import main

    run = _es_run(tmp_path / "runs", "es-s0", "none")
    log = run / "log.csv"
    header = "iteration,median_delta\n"
    if case == "not utf-8":
        log.write_bytes(header.encode() + b"1,0.5\n2,\xff\xfe\n")
    elif case == "huge cell":
        log.write_text(header + "1,0.5\n2," + "9" * 200_000 + "\n")
    else:
        log.write_text(header + f"1,0.5\n2,{case}\n")
    out = tmp_path / "f.png"
    assert main([str(tmp_path / "runs"), "-o", str(out), "--column", "median_delta"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and str(log) in err
    assert {"not utf-8": "not UTF-8", "huge cell": "line 3", "nan": "line 3: median_delta 'nan'",
            "inf": "not a finite number", "-inf": "'-inf'"}[case] in err  # fmt: skip
    assert not out.exists()


# ----------------------------------------------------------------------------- learning.es


def test_a_zero_linear_term_keeps_the_layout_gate_and_its_costs():
    """On clustered worlds the layout gate scales the correction; with ``w = 0`` the wider
    network bids exactly as the gated init model."""
    from learning.es import with_linear_term

    n_f = len(features_of("phi-v6"))
    net = _net(n_features=n_f, load_gate=[0.3, 0.5], layout_gate=[10.0, 0.5])
    wide = with_linear_term(net, np.zeros(n_f))
    assert wide.config["layout_gate"] == [10.0, 0.5] and wide.config["load_gate"] == [0.3, 0.5]
    problems = worlds.family_set("clustered", 10, 3, seed=7, capacity="tight")

    def costs(n):
        bidder = NeuralBidder(n, obs_version="phi-v6")
        return [mrta_opt.solve(p, "cbba", bidder=bidder, improve="none").cost for p in problems]

    ungated = build_net("lstm", n_f, hidden=8, load_gate=[0.3, 0.5])
    ungated.load_state_dict(net.state_dict())
    assert costs(wide) == costs(net)
    assert costs(net) != costs(ungated.eval())  # the gate changes these worlds' allocations


@pytest.fixture(scope="module")
def es_setup(tmp_path_factory, solved_set):
    """A config over a small solved set, two LSTM models that read it, and one earlier
    run over the first model (bids alone)."""
    from learning.es import run_es

    root = tmp_path_factory.mktemp("es-named")
    data = solved_set("es-named", 4, 8, seed=11, capacity="tight")
    config = root / "es.toml"
    config.write_text(f'arch = "lstm"\nobs_version = "phi-v4"\nnet = {{hidden = 8}}\n'
                      f'datasets = ["{data}"]\ndata_dir = "."\nheld_out = 0.25\n')  # fmt: skip
    first, _ = save_model(_net(0), root / "first.pt", obs_version="phi-v4")
    other, _ = save_model(_net(1), root / "other.pt", obs_version="phi-v4")
    earlier = run_es(config, str(first), root / "earlier", _tiny())
    return config, first, other, earlier, root


def _tiny(**changes):
    from learning.es import EsSettings

    return EsSettings(**{"iterations": 1, "pairs": 1, "per_set": 2, "lr": 0.05, "workers": 1,
                         **changes})  # fmt: skip


def test_a_start_from_a_run_over_another_model_is_refused(es_setup):
    from learning.es import run_es

    config, _, other, earlier, root = es_setup
    with pytest.raises(ValueError, match="fitted over init model .*first.pt.* not over this"):
        run_es(config, str(other), root / "wrong-init", _tiny(), start=f"{earlier}:1")
    assert not (root / "wrong-init").exists()


def test_a_start_from_a_run_of_another_improve_mode_is_refused_unless_meant(es_setup):
    from learning.es import run_es

    config, first, _, earlier, root = es_setup
    with pytest.raises(ValueError, match="fitted with --improve none, this run fits --improve "
                                         "trade; pass --start-other-improve"):  # fmt: skip
        run_es(config, str(first), root / "wrong-mode", _tiny(improve="trade"),
               start=f"{earlier}:1")  # fmt: skip
    assert not (root / "wrong-mode").exists()
    run = run_es(config, str(first), root / "meant", _tiny(improve="trade", lr=0.0),
                 start=f"{earlier}:1", start_other_improve=True)  # fmt: skip
    record = json.loads((run / "run.json").read_text())["training"]
    assert record["start"] == {"run": "earlier", "iteration": 1, "improve": "none"}
    assert record["es"]["improve"] == "trade"
    with pytest.raises(ValueError, match="needs a start"):
        run_es(config, str(first), root / "no-start", _tiny(), start_other_improve=True)


def test_a_start_is_checked_on_its_snapshot_when_it_has_no_run_record(es_setup, tmp_path):
    from learning.es import run_es

    config, first, other, earlier, _ = es_setup
    old = tmp_path / "old"
    shutil.copytree(earlier, old)
    (old / "run.json").unlink()  # as runs made before the run record
    run = run_es(config, str(first), tmp_path / "ok", _tiny(), start=f"{old}:1")
    assert json.loads((run / "run.json").read_text())["training"]["start"]["improve"] == "none"
    with pytest.raises(ValueError, match="not over this --init"):
        run_es(config, str(other), tmp_path / "no", _tiny(), start=f"{old}:1")
    shutil.rmtree(old / "iter-1")
    with pytest.raises(ValueError, match="no run.json nor iter-K/best.json"):
        run_es(config, str(first), tmp_path / "none", _tiny(), start=f"{old}:1")


def test_the_record_holds_only_the_config_keys_es_reads(es_setup, tmp_path):
    """The config says phi-v4 and hidden 8; the model is phi-v6 with hidden 10."""
    from learning.es import run_es
    from mrta_opt.bidders.neural import load_net

    config, *_ = es_setup
    model, _ = save_model(_net(2, n_features=len(features_of("phi-v6")), hidden=10),
                          tmp_path / "wide.pt", obs_version="phi-v6")  # fmt: skip
    run = run_es(config, str(model), tmp_path / "run", _tiny())
    _, doc = load_net(run / "iter-1" / "best.pt")
    assert sorted(doc["training"]["config"]) == ["data_dir", "datasets", "held_out"]
    assert doc["obs_version"] == "phi-v6" and doc["net_config"]["hidden"] == 12
    assert doc["training"]["init_from"]["weights_sha256"] == hashlib.sha256(
        model.read_bytes()).hexdigest()  # fmt: skip


@pytest.mark.parametrize(("key", "value"), [
    ("iterations", 10**15), ("pairs", 10**12), ("per_set", 10**13), ("workers", 10**6),
    ("save_every", 10**15), ("seed", 2**64),
])  # fmt: skip
def test_huge_counts_are_refused_naming_them(key, value):
    from learning.es import EsSettings

    with pytest.raises(InvalidOptionError, match=f"option {key}=.*<= "):
        EsSettings(**{key: value})


def test_the_command_refuses_huge_pairs_before_making_the_run_folder(es_setup, capsys):
    from learning.es import main

    config, first, _, _, root = es_setup
    out = root / "huge"
    assert main(["--config", str(config), "--init", str(first), "--out-dir", str(out),
                 "--pairs", "1000000000000"]) == 2  # fmt: skip
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "option pairs=1000000000000" in err
    assert not out.exists()
