"""``mrta-opt train``: the plugin hook, its options and its one-line errors."""

from __future__ import annotations

import importlib.metadata
import subprocess
import sys
from pathlib import Path

import pytest

from mrta_opt import cli
from mrta_opt._cli_plugins import PLUGIN_GROUP

ROOT = Path(__file__).resolve().parents[1]
TRAIN = importlib.metadata.EntryPoint("train", "learning.cli:register", PLUGIN_GROUP)


def _entry_points(found):
    def entry_points(*, group):
        return [ep for ep in found if ep.group == group]

    return entry_points


def test_pyproject_registers_the_train_plugin():
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    assert doc["project"]["entry-points"][PLUGIN_GROUP] == {"train": TRAIN.value}
    assert "learning*" in doc["tool"]["setuptools"]["packages"]["find"]["include"]
    assert doc["tool"]["setuptools"]["package-data"]["learning"] == ["configs/*.toml"]
    assert TRAIN.load().__name__ == "register"


def test_train_without_the_plugin_says_how_to_install_it(monkeypatch, capsys):
    monkeypatch.setattr(importlib.metadata, "entry_points", _entry_points([]))
    assert cli.main(["train", "--config", "lstm"]) == 2
    err = capsys.readouterr().err
    assert "pip install" in err and "[train]" in err and len(err.strip().splitlines()) == 1


def test_train_has_the_options_of_python_m_learning_train(monkeypatch, capsys):
    monkeypatch.setattr(importlib.metadata, "entry_points", _entry_points([TRAIN]))
    with pytest.raises(SystemExit):
        cli.main(["train", "--help"])
    text = capsys.readouterr().out
    for option in ("--config", "--seed", "--updates", "--out-dir", "--data-dir",
                   "--time-budget", "--fresh", "--quiet"):  # fmt: skip
        assert option in text


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('arch = "nam"\nlr = -0.001\n', "lr=-0.001"),
        ('arch = "nam"\ngamma = 0.0\n', "gamma=0.0"),
        ('arch = "nam"\ntime_budget_s = nan\n', "time_budget_s=nan"),
        ('arch = "nam"\ndatasets = []\n', "datasets=[]"),
        ('arch = "nam"\nupdates = "4"\n', "updates='4'"),
        ('arch = "nam"\nlearning_rate = 1\n', "unknown config key(s) learning_rate"),
        ("arch = [\n", "not valid TOML"),
    ],
)
def test_train_config_errors_are_one_line_and_status_2(monkeypatch, capsys, tmp_path, body,
                                                       message):  # fmt: skip
    monkeypatch.setattr(importlib.metadata, "entry_points", _entry_points([TRAIN]))
    config = tmp_path / "bad.toml"
    config.write_text(body)
    assert cli.main(["train", "--config", str(config), "--out-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mrta-opt train: error: ") and message in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "nam-s1").exists()  # refused before training started


def test_train_refuses_overrides_that_break_the_config(monkeypatch, capsys):
    monkeypatch.setattr(importlib.metadata, "entry_points", _entry_points([TRAIN]))
    assert cli.main(["train", "--config", "nam", "--time-budget", "0"]) == 2
    assert "time_budget_s=0.0" in capsys.readouterr().err
    assert cli.main(["train", "--config", "no-such-config"]) == 2
    assert "shipped configs:" in capsys.readouterr().err


def test_python_m_learning_train_reports_config_errors_the_same_way(tmp_path):
    config = tmp_path / "bad.toml"
    config.write_text('arch = "nam"\nmax_grad_norm = 0\n')
    out = subprocess.run(
        [sys.executable, "-m", "learning.train", "--config", str(config)],
        capture_output=True, text=True, cwd=ROOT,
    )  # fmt: skip
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        f"python -m learning.train: error: {config}: config: option max_grad_norm=0 is "
        "invalid; accepted: a finite number > 0"
    ]


def test_a_broken_plugin_does_not_break_the_other_commands(monkeypatch, capsys):
    broken = importlib.metadata.EntryPoint("train", "no_such_module:register", PLUGIN_GROUP)
    monkeypatch.setattr(importlib.metadata, "entry_points", _entry_points([broken]))
    assert cli.main(["methods"]) == 0
    assert cli.main(["train"]) == 2
    assert "cannot load no_such_module:register" in capsys.readouterr().err
