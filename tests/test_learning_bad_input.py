"""The training commands' inputs: a bad one is named in one line, before any work or write."""

from __future__ import annotations

import json

import numpy as np
import pytest

from learning.data import load_worlds, split
from learning.es import _start_weights
from learning.run_files import new_run_folder, trim_csv
from mrta_opt import worlds
from mrta_opt.dataset_builder import build_dataset
from mrta_opt.errors import DataFormatError, PathError


@pytest.fixture(scope="module")
def one_world_set(tmp_path_factory):
    folder = tmp_path_factory.mktemp("one")
    build_dataset("one", worlds.validation_set(3, 1, seed=3, capacity="tight"),
                  cache_dir=folder, workers=1, progress=False)  # fmt: skip
    return folder / "one.json"


def test_a_data_folder_that_is_a_file_is_refused_before_any_set_is_solved(tmp_path):
    data_dir = tmp_path / "data"
    data_dir.write_text("not a folder")
    with pytest.raises(PathError, match="is not a folder"):
        load_worlds("train-10-tight", data_dir)
    assert data_dir.read_text() == "not a folder"


def test_a_set_too_small_to_split_is_named(one_world_set):
    sets = {"one": load_worlds(str(one_world_set), ".")}
    with pytest.raises(DataFormatError, match="1 proven worlds, and held_out=0.5 leaves none to "
                                              "train on"):  # fmt: skip
        split(sets, 0.5)


def test_a_set_without_a_proven_world_is_named(tmp_path, one_world_set):
    doc = json.loads(one_world_set.read_text())
    doc["optimal_costs"] = [None]
    unproven = tmp_path / "unproven.json"
    unproven.write_text(json.dumps(doc))
    with pytest.raises(DataFormatError, match="none of its 1 worlds has a proven optimum"):
        load_worlds(str(unproven), ".")


def test_a_run_folder_under_a_file_is_refused_before_the_run(tmp_path):
    (tmp_path / "afile").write_text("kept")
    with pytest.raises(ValueError, match="is not a folder, so no run folder can be made in it"):
        new_run_folder(tmp_path / "afile" / "sub" / "run")
    assert new_run_folder(tmp_path / "new" / "run") == tmp_path / "new" / "run"


def test_a_log_row_that_is_not_an_update_is_named_on_resume(tmp_path):
    log = tmp_path / "log.csv"
    log.write_text("update,x\n1,0.5\nabc,1\n")
    with pytest.raises(DataFormatError, match=r"log.csv, line 3: the update 'abc'"):
        trim_csv(log, ("update", "x"), 1)


@pytest.mark.parametrize("row, words", [
    ("[1, 2]", "line 2: not a row"), ("{bad", "line 2: not a row"),
    ('{"w": [0, 0]}', "line 2: not a row"), ('{"iteration": 2, "w": "abc"}', "line 2: not a row"),
    ('{"iteration": 2, "w": [NaN, 0]}', "w must be 2 finite numbers"),
    ('{"iteration": 2, "w": [0, 0, 0]}', "w must be 2 finite numbers"),
])  # fmt: skip
def test_a_damaged_es_weights_row_is_named_with_its_line(tmp_path, row, words):
    (tmp_path / "weights.jsonl").write_text('{"iteration": 1, "w": [0.5, 0.5]}\n' + row + "\n")
    with pytest.raises(ValueError, match=words):
        _start_weights(f"{tmp_path}:2", 2)
    w, _ = _start_weights(f"{tmp_path}:1", 2)
    np.testing.assert_array_equal(w, [0.5, 0.5])


@pytest.mark.parametrize("args, words", [
    (["NAME/../x"], "give a plain name"), ([""], "give a plain name"), ([".hidden"], "plain name"),
    (["ok", "--worlds", "0"], "--worlds must be at least 1"),
    (["ok", "--workers", "-1"], "--workers must be at least 1"),
])  # fmt: skip
def test_ship_refuses_a_bad_name_or_count_before_reading_anything(tmp_path, capsys, args, words):
    from learning.ship import MODELS, main

    before = sorted(p.name for p in MODELS.iterdir())
    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path / "missing-run"), *args])
    assert exc.value.code == 2
    assert words in capsys.readouterr().err
    assert sorted(p.name for p in MODELS.iterdir()) == before


def test_ship_refuses_a_run_folder_that_is_not_one(tmp_path, capsys):
    from learning.ship import main

    with pytest.raises(SystemExit) as exc:
        main([str(tmp_path / "nowhere"), "never-shipped"])
    assert "not a run folder" in capsys.readouterr().err
    for record in ("[1]", '{"training": {"config": ["x"]}}'):
        (tmp_path / "best.json").write_text(record)
        with pytest.raises(SystemExit) as exc:
            main([str(tmp_path), "never-shipped"])
        assert exc.value.code == 2
        assert "not a run record" in capsys.readouterr().err
