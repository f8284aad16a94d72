"""Every shipped learned bidder loads safely, solves, and reproduces its recorded check row."""

from __future__ import annotations

import hashlib
import json

import pytest
import torch

import mrta_opt
from learning.ship import check_worlds
from mrta_opt.bidders import available_bidders, shipped_models
from mrta_opt.bidders.neural import OBS_VERSIONS, model_record
from mrta_opt.bidders.shipped import model_aliases

# each model once (an alias such as "learned" names one of them; tested in test_compare_variants)
SHIPPED = {n: p for n, p in shipped_models().items() if n not in model_aliases()}


def test_models_are_shipped():
    assert SHIPPED, "mrta_opt/models/ holds no trained bidder"
    assert set(SHIPPED) <= set(available_bidders())


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_model_loads_and_solves(name):
    path = SHIPPED[name]
    torch.load(path, weights_only=True)  # a plain state dict, no pickled code
    record = model_record(path)
    assert record["obs_version"] in OBS_VERSIONS
    for key in ("training", "evaluation", "check"):
        assert key in record, key
    p = mrta_opt.worlds.random_problem(8, 30, seed=5, capacity="tight")
    s = mrta_opt.solve(p, "cbba", bidder=name, improve="none")
    s.verify(p)
    assert s.info["bidder"] == name


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_model_reproduces_its_check_row(name):
    rows = json.loads(SHIPPED[name].with_suffix(".json").read_text())["check"]["rows"]
    problems = check_worlds()
    assert len(rows) == len(problems) == 20
    for p, row in zip(problems, rows):
        s = mrta_opt.solve(p, "cbba", bidder=name, improve="none")  # rows are plain CBBA
        assert s.cost == pytest.approx(row["cost"], rel=1e-9, abs=0)
        assert s.percent_optimality(row["optimum"]) == pytest.approx(row["eta"], abs=1e-9)
        assert s.iterations == row["iterations"]


def test_cli_methods_lists_the_shipped_bidders(capsys):
    from mrta_opt.cli import main

    assert main(["methods"]) == 0
    out = capsys.readouterr().out
    for name in SHIPPED:
        assert name in out.split("learned:")[1]


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_every_shipped_record_holds_its_weights_checksum(name):
    doc = json.loads(SHIPPED[name].with_suffix(".json").read_text())
    assert doc["weights_sha256"] == hashlib.sha256(SHIPPED[name].read_bytes()).hexdigest()


def _strings(value):
    if isinstance(value, str):
        yield value
    elif isinstance(value, dict):
        for k, v in value.items():
            yield k
            yield from _strings(v)
    elif isinstance(value, list):
        for v in value:
            yield from _strings(v)


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_records_name_data_sets_not_machine_paths(name):
    doc = json.loads(SHIPPED[name].with_suffix(".json").read_text())
    paths = [s for s in _strings(doc) if s.startswith(("/", "~")) or ":\\" in s]
    assert paths == []
    config = doc["training"]["config"]
    assert "data_dir" not in config and "out_dir" not in config
    sets = doc["training"]["datasets"]
    assert sorted(sets) == sorted(config["datasets"])
    for entry in (*sets.values(), *doc["evaluation"]["datasets"].values()):
        assert entry["worlds"] > 0 and len(entry["sha256"]) == 64


def test_training_set_hashes_are_those_of_their_worlds():
    from learning.data import TRAINING_SETS
    from learning.ship import worlds_sha256

    doc = json.loads(SHIPPED["nam"].with_suffix(".json").read_text())
    entry = doc["training"]["datasets"]["train-10"]
    assert worlds_sha256(TRAINING_SETS["train-10"]()) == entry["sha256"]
    probs = TRAINING_SETS["train-10"]()[:3]
    assert worlds_sha256(probs) != worlds_sha256(probs[::-1])  # order is part of the content


def test_the_models_folder_and_its_aliases_are_read_again_when_they_change(tmp_path, monkeypatch):
    """Listings are memoised on the folder's and aliases.json's file identity."""
    import os
    import shutil

    from mrta_opt import files
    from mrta_opt.bidders import shipped as shipped_module

    monkeypatch.setattr(files, "SETTLE_NS", -1)  # trust identities at once
    folder = tmp_path / "models"
    shutil.copytree(shipped_module._folder(), folder)
    monkeypatch.setattr(shipped_module, "_folder", lambda: folder)
    def touched(path):  # a distinct mtime, even where timestamps are coarse
        touched.t -= 10**9
        os.utime(path, ns=(touched.t, touched.t))

    touched.t = folder.stat().st_mtime_ns
    aliases = folder / "aliases.json"
    aliases.write_text(json.dumps({"learned": {"model": "lstm"}}))
    assert shipped_module.model_aliases()["learned"]["model"] == "lstm"
    aliases.write_text(json.dumps({"learned": {"model": "nam"}}))
    touched(aliases)
    assert shipped_module.model_aliases()["learned"]["model"] == "nam"
    shutil.copyfile(folder / "nam.pt", folder / "nam-copy.pt")
    shutil.copyfile(folder / "nam.json", folder / "nam-copy.json")
    touched(folder)
    assert "nam-copy" in shipped_module.shipped_models()
    (folder / "nam-copy.pt").unlink()
    touched(folder)
    assert "nam-copy" not in shipped_module.shipped_models()


@pytest.mark.parametrize("content", [None, "{not json", "[1, 2]"], ids=["missing", "bad", "list"])
def test_ship_refuses_bad_extra_fields_before_writing_anything(tmp_path, capsys, content):
    from learning.ship import MODELS, main

    extra = tmp_path / "extra.json"
    if content is not None:
        extra.write_text(content)
    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path / "run"), "never-shipped", "--extra", str(extra)])
    assert exc.value.code == 2
    assert "extra" in capsys.readouterr().err
    assert not (MODELS / "never-shipped.pt").exists()
    assert not (MODELS / "never-shipped.json").exists()
