"""Studies: the tidy table, resume, executors, figures and the CLI."""

from __future__ import annotations

import io
import json

import matplotlib
import pandas as pd
import pytest

matplotlib.use("Agg")

from mrta_opt.errors import InvalidOptionError
from mrta_opt.studies import (
    COLUMNS,
    MethodEntry,
    StudyConfig,
    WorldSet,
    load_config,
    load_table,
    plot_eta_boxes,
    plot_eta_vs_loss,
    plot_rounds,
    plot_runtime,
    plot_training_curves,
    run_study,
)


def _config(out, **kw) -> StudyConfig:
    return StudyConfig(
        name="t",
        worlds=[WorldSet("validation", agents=[2, 3], worlds=2, capacity=["loose", "tight"])],
        methods=[
            MethodEntry("greedy"),
            MethodEntry("cbba", label="cbba", options={"seed": 3}, sweep={"drop_prob": [0.0, 0.3]}),
            MethodEntry("bruteforce"),
        ],
        out_dir=str(out),
        **kw,
    )


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    log = io.StringIO()
    table = run_study(_config(out), progress=False, command="pytest study", log=log)
    return out, table, log.getvalue()


def test_table_one_row_per_world_method_options(study):
    out, table, _ = study
    assert list(table.columns[: len(COLUMNS)]) == list(COLUMNS)
    assert len(table) == 8 * 4  # 8 worlds x (greedy, cbba x 2 drop_probs, bruteforce)
    assert not table.duplicated(["world", "method", "options"]).any()
    assert set(table["capacity_policy"]) == {"loose", "tight"}
    assert set(table["agents"]) == {2, 3}
    assert (table["reference_kind"] == "optimal").all()  # bruteforce proves every world
    assert (table["eta"] <= 100 + 1e-9).all()
    bf = table[table["method"] == "bruteforce"]
    assert bf["eta"].to_list() == pytest.approx([100.0] * len(bf))
    cb = table[table["method"] == "cbba"]
    assert cb["rounds"].notna().all() and cb["messages"].notna().all()
    assert sorted(cb["opt_drop_prob"].unique()) == [0.0, 0.3]
    # CSV and Parquet hold the same table
    csv = pd.read_csv(out / "results.csv")
    pq = pd.read_parquet(out / "results.parquet")
    assert len(csv) == len(pq) == len(table)
    assert csv["eta"].to_list() == pytest.approx(pq["eta"].to_list())
    assert load_table(out)["cost"].to_list() == pytest.approx(table["cost"].to_list())


def test_metadata_and_plain_progress_lines(study):
    out, _, log = study
    meta = json.loads((out / "study.json").read_text())
    assert meta["command"] == "pytest study" and meta["rows"] == 32
    assert {"mrta-opt", "numpy", "pandas", "python"} <= set(meta["versions"])
    assert meta["seeds"]["worlds[0]"] == {"2": 20261002, "3": 20261003}
    assert meta["seeds"]["cbba"] == 3
    assert meta["config"]["methods"][1]["sweep"] == {"drop_prob": [0.0, 0.3]}
    lines = [x for x in log.splitlines() if x.startswith("done ")]
    assert len(lines) == 4 * 4  # one per (block, variant)
    assert "validation-2-loose / cbba[drop_prob=0.3]" in log


def test_figures_written_and_usable(study, tmp_path):
    out, table, _ = study
    for name in (
        "eta-by-agents-loose.png",
        "eta-by-agents-tight.png",
        "rounds-by-agents.png",
        "runtime-scaling.png",
        "eta-vs-loss.png",
    ):
        assert (out / name).stat().st_size > 1000, name
    ax = plot_eta_boxes(table, capacity="tight")
    assert ax.get_xlabel() == "swarm size (agents)" and ax.get_legend() is not None
    assert plot_runtime(table).get_xscale() == "log"
    assert plot_rounds(table).get_ylabel().startswith("rounds")
    assert len(plot_eta_vs_loss(table).get_lines()) == 1  # one label swept
    run = tmp_path / "nam-s1"
    run.mkdir()
    (run / "log.csv").write_text("update,train_eta\n0,90.0\n1,91.5\n2,92.0\n")
    (run / "eval.csv").write_text("update,mean_eta\n0,90.5\n2,92.5\n")
    ax = plot_training_curves([run])
    assert len(ax.get_lines()) == 2


def test_resume_skips_finished_rows(tmp_path):
    cfg = _config(tmp_path)
    cfg.figures = False
    first = run_study(cfg, progress=False, log=io.StringIO())
    rows = (tmp_path / "rows.jsonl").read_text().splitlines()
    # an interruption: the last 5 rows never written, the one before cut in half
    (tmp_path / "rows.jsonl").write_text("\n".join(rows[:-6]) + "\n" + rows[-6][:40])
    log = io.StringIO()
    again = run_study(cfg, progress=False, log=log)
    meta = json.loads((tmp_path / "study.json").read_text())
    assert meta["rows_new"] == 6 and meta["rows_resumed"] == len(rows) - 6
    assert "resuming: 26 row(s) already done, 6 to run" in log.getvalue()
    assert again["cost"].to_list() == pytest.approx(first["cost"].to_list())
    # a changed world (another seed) is not served from the old rows
    cfg.worlds[0].seed = 5
    run_study(cfg, progress=False, log=io.StringIO())
    assert json.loads((tmp_path / "study.json").read_text())["rows_new"] == 32


def test_process_pool_gives_the_same_table(tmp_path, study):
    _, table, _ = study
    cfg = _config(tmp_path, workers=2)
    cfg.figures = False
    pooled = run_study(cfg, progress=False, log=io.StringIO())
    assert pooled["world"].to_list() == table["world"].to_list()
    assert pooled["cost"].to_list() == pytest.approx(table["cost"].to_list())


def test_config_from_toml_and_errors(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(
        'name = "x"\nout_dir = "o"\n[[worlds]]\nsource = "random"\nagents = [2]\ntasks = [4]\n'
        'worlds = 2\ncapacity = ["none", 2]\n[[methods]]\nmethod = "greedy"\n'
    )
    cfg = load_config(path)
    assert cfg.worlds[0].capacity == [None, 2] and cfg.methods[0].label == "greedy"
    cfg.out_dir = str(tmp_path / "o")
    table = run_study(cfg, progress=False, log=io.StringIO())
    assert set(table["block"]) == {"random-2x4-none", "random-2x4-2"}
    with pytest.raises(InvalidOptionError, match="does not take option"):
        bad = MethodEntry("greedy", options={"bogus": 1})
        run_study(StudyConfig(methods=[bad], out_dir=str(tmp_path)))
    with pytest.raises(InvalidOptionError, match="unknown method"):
        run_study(StudyConfig(methods=[MethodEntry("nope")], out_dir=str(tmp_path)))
    with pytest.raises(InvalidOptionError, match="unknown study setting"):
        StudyConfig.from_dict({"wrlds": []})


# -- command line ---------------------------------------------------------------------
def test_cli_study_from_flags_writes_one_folder(tmp_path, capsys):
    from mrta_opt.cli import main

    out = tmp_path / "s"
    argv = ["study", "--methods", "greedy,cbba,bruteforce", "--agents", "2,3", "--worlds", "2",
            "--capacity", "loose", "-O", "cbba.drop_prob=[0,0.2]", "-O", "cbba.seed=1",
            "-o", str(out)]  # fmt: skip
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert text.count("done validation-") == 2 * 4  # not a terminal: a line per block
    assert "median eta" in text
    table = load_table(out)
    assert len(table) == 4 * 4 and (out / "eta-vs-loss.png").exists()
    meta = json.loads((out / "study.json").read_text())
    assert meta["command"].startswith("mrta-opt study --methods greedy,cbba,bruteforce")
    assert main(argv) == 0  # again: everything resumed
    assert "16 row(s) already done, 0 to run" in capsys.readouterr().out
    assert main(["study", "--methods", "greedy", "-O", "cbba.seed=1", "-o", str(out)]) == 2
    cfg = tmp_path / "s.toml"
    cfg.write_text('[[worlds]]\nagents = [2]\nworlds = 1\n[[methods]]\nmethod = "greedy"\n')
    assert main(["study", str(cfg), "-o", str(tmp_path / "t"), "--no-figures"]) == 0
    assert not list((tmp_path / "t").glob("*.png"))


def test_cli_compare_explains_percent_flags_partial_rows_records_command(tmp_path, capsys):
    from mrta_opt import save, worlds
    from mrta_opt.cli import main
    from mrta_opt.datasets import Dataset
    from mrta_opt.io import load

    problems = [worlds.random_problem(2, 5, seed=1), worlds.random_problem(2, 12, seed=2)]
    save(Dataset("two", problems), tmp_path / "two.json")
    res = tmp_path / "res.json"
    argv = ["compare", str(tmp_path / "two.json"), "--methods", "greedy,bruteforce", "-q",
            "-o", str(res)]  # fmt: skip
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert '"% of optimal" = 100 D*/D_hat' in out
    assert "proven optimum on 1 of 2 worlds" in out  # bruteforce skips the 12-task world
    assert "bruteforce *" in out and "covers fewer worlds" in out
    meta = load(res).metadata
    assert meta["command"] == "mrta-opt " + " ".join(argv)
    assert meta["methods"] == ["greedy", "bruteforce"] and meta["options"] == {}
    assert main(["compare", "--methods", "greedy", "-O", "milp.time_limit=1"]) == 2
    assert "not in this run" in capsys.readouterr().err


def test_cli_version_and_defaults_in_help(capsys):
    from mrta_opt import __version__
    from mrta_opt.cli import main

    with pytest.raises(SystemExit):
        main(["--version"])
    assert capsys.readouterr().out.strip() == f"mrta-opt {__version__}"
    with pytest.raises(SystemExit):
        main(["generate", "--help"])
    assert "(default: 50.0)" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["export", "--help"])
    assert "(default: flow)" in capsys.readouterr().out
