"""Studies and the CLI: resume by content, outputs through the atomic writer, and
every predictable failure refused by name with exit status 2."""

from __future__ import annotations

import io
import json
import os
import shutil
import stat
from contextlib import contextmanager
from pathlib import Path

import matplotlib
import networkx as nx
import pytest

matplotlib.use("Agg")

from mrta_opt.cli import main
from mrta_opt.errors import DataFormatError, InvalidOptionError, PathError
from mrta_opt.studies import (
    MethodEntry,
    StudyConfig,
    WorldSet,
    load_config,
    load_table,
    plot_training_curves,
    run_study,
)

MODELS = Path(__file__).resolve().parents[1] / "mrta_opt" / "models"


def _small(out, methods, **kw) -> StudyConfig:
    ws = WorldSet("random", agents=[3], tasks=[4], worlds=2, capacity=["loose"])
    return StudyConfig(worlds=[ws], methods=methods, out_dir=str(out), figures=False, **kw)


def _rows_new(out) -> int:
    return json.loads((Path(out) / "study.json").read_text())["rows_new"]


@contextmanager
def _fifo(path: Path):
    """A FIFO at ``path`` with a reader open, so a writer that wrongly uses it never blocks."""
    os.mkfifo(path)
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        yield path
    finally:
        os.close(fd)


def _is_fifo(path: Path) -> bool:
    return stat.S_ISFIFO(os.lstat(path).st_mode)


# -- resume by content ----------------------------------------------------------------
def test_resume_keys_a_graph_by_its_edges(tmp_path):
    cfg = _small(tmp_path, [MethodEntry("cbba", options={"graph": nx.path_graph(3)})])
    run_study(cfg, progress=False, log=io.StringIO())
    run_study(cfg, progress=False, log=io.StringIO())
    assert _rows_new(tmp_path) == 0  # the same graph: resumed
    # same size (3 nodes, 2 edges), other edges: its rows are solved again
    cfg.methods[0].options["graph"] = nx.star_graph(2)
    run_study(cfg, progress=False, log=io.StringIO())
    assert _rows_new(tmp_path) == 2


def test_resume_keys_a_model_file_by_its_bytes(tmp_path):
    pytest.importorskip("torch")
    model = tmp_path / "m.pt"
    for src, dst in (("lstm.pt", model), ("lstm.json", model.with_suffix(".json"))):
        shutil.copyfile(MODELS / src, dst)
    cfg = _small(tmp_path / "s", [MethodEntry("cbba", options={"bidder": str(model)})])
    run_study(cfg, progress=False, log=io.StringIO())
    run_study(cfg, progress=False, log=io.StringIO())
    assert _rows_new(tmp_path / "s") == 0
    for src, dst in (("nam.pt", model), ("nam.json", model.with_suffix(".json"))):
        shutil.copyfile(MODELS / src, dst)  # another model at the same path
    run_study(cfg, progress=False, log=io.StringIO())
    assert _rows_new(tmp_path / "s") == 2


def test_corrupt_journal_lines_are_named_and_recomputed(tmp_path):
    cfg = _small(tmp_path, [MethodEntry("greedy"), MethodEntry("bruteforce")])
    first = run_study(cfg, progress=False, log=io.StringIO())
    journal = tmp_path / "rows.jsonl"
    lines = journal.read_text().splitlines()
    lines[1] = "5"  # valid JSON, not a row
    lines[2] = '{"_key": "x"}'  # a row missing its fields
    journal.write_text("\n".join(lines) + "\n")
    log = io.StringIO()
    again = run_study(cfg, progress=False, log=log)
    text = log.getvalue()
    assert f"{journal}: line 2: not a study row" in text and "line 3" in text
    assert _rows_new(tmp_path) == 2
    assert again["cost"].to_list() == pytest.approx(first["cost"].to_list())
    assert len(journal.read_text().splitlines()) == 4  # the bad lines are gone
    log = io.StringIO()
    run_study(cfg, progress=False, log=log)
    assert "line" not in log.getvalue() and _rows_new(tmp_path) == 0


@pytest.mark.parametrize("field, value", [
    ("stored_optimum", "abc"), ("variant", [1, 2]), ("rounds", "x"), ("agents", "two"),
    ("capacity_policy", "x/../../escaped"), ("capacity_policy", 3), ("cost", -5.0),
    ("cost", None), ("status", "done"),
])  # fmt: skip
def test_a_journal_row_of_the_wrong_kinds_is_recomputed(tmp_path, field, value):
    cfg = _small(tmp_path, [MethodEntry("greedy")])
    first = run_study(cfg, progress=False, log=io.StringIO())
    journal = tmp_path / "rows.jsonl"
    rows = [json.loads(line) for line in journal.read_text().splitlines()]
    rows[0][field] = value
    journal.write_text("".join(json.dumps(r) + "\n" for r in rows))
    log = io.StringIO()
    again = run_study(cfg, progress=False, log=log)
    assert "line 1: not a study row" in log.getvalue()
    assert _rows_new(tmp_path) == 1
    assert again["cost"].to_list() == pytest.approx(first["cost"].to_list())


def test_a_resumed_row_takes_the_current_stored_optimum_and_variant(tmp_path):
    from mrta_opt import Dataset, save, solve, worlds

    problems = [worlds.random_problem(3, 6, seed=k, capacity="tight") for k in range(2)]
    data = tmp_path / "ds.json"
    save(Dataset(name="ds", problems=problems), data)
    cfg = StudyConfig(worlds=[WorldSet("files", paths=[str(data)])],
                      methods=[MethodEntry("cbba", sweep={"drop_prob": [0.0]})],
                      out_dir=str(tmp_path / "out"), figures=False)  # fmt: skip
    first = run_study(cfg, progress=False, log=io.StringIO())
    assert set(first["variant"]) == {"cbba[drop_prob=0.0]"}
    optimum = [solve(p, "milp").cost for p in problems]  # solved since the first run
    save(Dataset(name="ds", problems=problems, optimal_costs=optimum), data)
    cfg.methods = [MethodEntry("cbba", options={"drop_prob": 0.0})]
    again = run_study(cfg, progress=False, log=io.StringIO())
    assert _rows_new(tmp_path / "out") == 0  # the same solves, served from the journal
    assert again["optimum"].to_list() == pytest.approx(optimum)
    expected = [100 * o / c for o, c in zip(optimum, first["cost"])]
    assert again["eta"].to_list() == pytest.approx(expected)
    assert set(again["variant"]) == {"cbba"}


def test_a_world_file_dataset_that_names_a_path_as_its_capacity_is_refused(tmp_path):
    from mrta_opt import Dataset, save, worlds

    data = tmp_path / "ds.json"
    save(Dataset(name="ds", problems=[worlds.random_problem(3, 5, seed=0)],
                 metadata={"capacity": "x/../../escaped"}), data)  # fmt: skip
    cfg = StudyConfig(worlds=[WorldSet("files", paths=[str(data)])],
                      methods=[MethodEntry("greedy")], out_dir=str(tmp_path / "out"))  # fmt: skip
    with pytest.raises(DataFormatError, match="is not a capacity policy"):
        run_study(cfg, progress=False, log=io.StringIO())
    assert not list(tmp_path.glob("**/escaped*"))


def test_a_study_never_writes_through_a_link_to_a_world_file_it_reads(tmp_path):
    from mrta_opt import Dataset, save, worlds

    data = tmp_path / "ds.json"
    save(Dataset(name="ds", problems=[worlds.random_problem(3, 5, seed=0)]), data)
    before = data.read_bytes()
    for name in ("study.json", "rows.jsonl"):
        out = tmp_path / f"out-{name}"
        out.mkdir()
        (out / name).symlink_to(data)
        cfg = StudyConfig(worlds=[WorldSet("files", paths=[str(data)])],
                          methods=[MethodEntry("greedy")], out_dir=str(out),
                          figures=False)  # fmt: skip
        with pytest.raises(PathError, match="is the input file"):
            run_study(cfg, progress=False, log=io.StringIO())
        assert data.read_bytes() == before


def test_an_output_folder_with_a_nul_is_named(tmp_path):
    cfg = _small("a\0b", [MethodEntry("greedy")])
    with pytest.raises(PathError, match="NUL"):
        run_study(cfg, progress=False, log=io.StringIO())


def test_a_cut_last_line_does_not_swallow_the_next_row(tmp_path):
    cfg = _small(tmp_path, [MethodEntry("greedy"), MethodEntry("bruteforce")])
    run_study(cfg, progress=False, log=io.StringIO())
    journal = tmp_path / "rows.jsonl"
    lines = journal.read_text().splitlines()
    journal.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:30])  # killed mid-line
    run_study(cfg, progress=False, log=io.StringIO())
    assert _rows_new(tmp_path) == 1
    run_study(cfg, progress=False, log=io.StringIO())  # the recomputed row was kept
    assert _rows_new(tmp_path) == 0


def test_corrupt_parquet_is_named_by_load_table_and_rebuilt_on_resume(tmp_path):
    cfg = _small(tmp_path, [MethodEntry("greedy")])
    run_study(cfg, progress=False, log=io.StringIO())
    (tmp_path / "results.parquet").write_bytes(b"not parquet")
    with pytest.raises(DataFormatError, match="results.parquet: not a readable study table"):
        load_table(tmp_path)
    run_study(cfg, progress=False, log=io.StringIO())
    assert len(load_table(tmp_path)) == 2
    with pytest.raises(FileNotFoundError, match="no results"):
        load_table(tmp_path / "nothing")


# -- outputs through the atomic writer --------------------------------------------------
@pytest.mark.parametrize(
    "name", ["results.csv", "results.parquet", "study.json", "rows.jsonl", "runtime-scaling.png"]
)
def test_a_fifo_at_a_study_output_is_refused_and_left(tmp_path, name):
    cfg = _small(tmp_path, [MethodEntry("greedy")])
    cfg.figures = True
    with _fifo(tmp_path / name) as fifo:
        with pytest.raises(PathError, match=f"{name}: is a FIFO"):
            run_study(cfg, progress=False, log=io.StringIO())
        assert _is_fifo(fifo)
    assert not (tmp_path / "results.csv").exists() or name == "results.csv"


def _solved_file(tmp_path) -> Path:
    world = tmp_path / "w.json"
    assert main(["generate", "--agents", "2", "--tasks", "3", "-o", str(world)]) == 0
    solved = tmp_path / "s.json"
    assert main(["solve", str(world), "--method", "greedy", "-o", str(solved)]) == 0
    return solved


def test_cli_outputs_refuse_a_fifo_by_name(tmp_path, capsys):
    solved = _solved_file(tmp_path)
    world = tmp_path / "w.json"
    cases = {
        "plot.png": ["plot", str(solved), "-o"],
        "gen.json": ["generate", "--agents", "2", "--tasks", "3", "-o"],
        "sol.json": ["solve", str(world), "--method", "greedy", "-o"],
        "cmp.json": ["compare", str(world), "--methods", "greedy", "-q", "-o"],
    }
    capsys.readouterr()
    for name, argv in cases.items():
        with _fifo(tmp_path / name) as fifo:
            assert main([*argv, str(fifo)]) == 2, name
            assert f"{fifo}: is a FIFO" in capsys.readouterr().err
            assert _is_fifo(fifo)


def test_plot_prints_the_file_it_wrote(tmp_path, capsys):
    solved = _solved_file(tmp_path)
    folder = tmp_path / "figs"
    folder.mkdir()
    capsys.readouterr()
    assert main(["plot", str(solved), "-o", str(folder)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {folder}.png"
    assert Path(f"{folder}.png").stat().st_size > 1000 and folder.is_dir()
    assert main(["plot", str(solved), "-o", str(tmp_path / "r.svg"), "--dpi", "10"]) == 0
    assert (tmp_path / "r.svg").read_text().lstrip().startswith("<?xml")


# -- named errors, exit status 2 --------------------------------------------------------
def _study(tmp_path, *argv):
    return ["study", "-o", str(tmp_path / "out"), "--worlds", "1", "--agents", "2", *argv]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--agents", "x"], "--agents 'x': 'x' is not an integer"),
        (["--agents", "2,0"], "is not an integer >= 1"),
        (["--agents", ""], "--agents '': names no swarm size"),
        (["--agents", " , "], "names no swarm size"),
        (["--agents", "5,,10"], "--agents '5,,10': has an empty entry"),
        (["--agents", "5,"], "has an empty entry"),
        (["--methods", ""], "names no method"),
        (["--methods", ",,"], "names no method"),
        (["--methods", "greedy,,cbba"], "has an empty entry"),
        (["--capacity", ""], "--capacity '': names no policy"),
        (["--capacity", "loose,"], "has an empty entry"),
        (["--capacity", "roomy"], "capacity policy must be"),
        (["--seed", "-1"], "seed must be an integer >= 0"),
        (["--methods", "cbba", "-O", "cbba.graph="], "graph: an empty name"),
        (["--methods", "cbba", "-O", "cbba.comm_range=5"], "does not read it"),
        (["--methods", "cbba", "-O", 'cbba.graph="ring"', "-O", "cbba.comm_range=5"], "ring"),
        (["--methods", "greedy,greedy"], "twice"),
    ],
)
def test_study_flags_are_refused_by_name(argv, message, tmp_path, capsys):
    assert main(_study(tmp_path, *argv)) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "text, message",
    [
        ("worlds = 1.5\n", "worlds must be a list of tables"),
        ("[[worlds]]\nworlds = 1.5\n", "worlds must be an integer >= 1, got 1.5"),
        ("[[worlds]]\nsource = 'random'\nagents = [2, 3, 4]\ntasks = [4, 5]\n", "tasks has 2"),
        ("[[worlds]]\nagents = []\n", "agents = [] names nothing"),
        ("[[worlds]]\ncapacity = []\n", "capacity = [] names nothing"),
        ("[[worlds]]\nagents = ['five']\n", "agents[0] must be an integer"),
        ("[[worlds]]\nwrlds = 2\n", "worlds[0]: unknown setting"),
        ("methods = []\n", "methods = [] names nothing"),
        ("worlds = []\n", "worlds = [] names nothing"),
        ("workers = 0\n", "workers must be an integer >= 1"),
        ("workers = true\n", "workers must be an integer >= 1"),
        ('figures = "no"\n', "figures must be true or false"),
        ('out_dir = ""\n', "out_dir must name a folder"),
        ("[[methods]]\nmethod = 'cbba'\noptions = {graph = ''}\n", "graph: an empty name"),
        ("[[methods]]\nmethod = 'cbba'\nsweep = {graph = ['', 'line']}\n", "empty name"),
        ("[[methods]]\nmethod = 'cbba'\noptions = {comm_range = 3.0}\n", "comm_range=3.0"),
        ("[[methods]]\nlabel = 'x'\n", "methods[0]"),
        ("training_runs = ['nowhere']\n", "not a folder"),
        ("name = [\n", "not valid TOML"),
    ],
)
def test_study_configs_are_refused_by_name(text, message, tmp_path, capsys):
    cfg = tmp_path / "s.toml"
    cfg.write_text(text)
    assert main(["study", str(cfg), "-o", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1


def test_study_config_that_is_a_folder_or_a_list(tmp_path, capsys):
    assert main(["study", str(tmp_path), "-o", str(tmp_path / "o")]) == 2
    assert "is a folder, not a regular file" in capsys.readouterr().err
    listed = tmp_path / "s.json"
    listed.write_text("[1, 2]")
    assert main(["study", str(listed), "-o", str(tmp_path / "o")]) == 2
    assert "a study config is a table of settings, got list" in capsys.readouterr().err
    with pytest.raises(InvalidOptionError, match="s.json"):
        load_config(listed)


def test_study_output_that_is_empty_or_a_file(tmp_path, capsys):
    assert main(["study", "--methods", "greedy", "--agents", "2", "--worlds", "1", "-o", ""]) == 2
    assert "empty" in capsys.readouterr().err
    afile = tmp_path / "f"
    afile.write_text("x")
    assert main(["study", "--methods", "greedy", "--agents", "2", "-o", str(afile)]) == 2
    assert f"{afile}: is a file; a study writes into a folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--dpi", "0"], "--dpi must be an integer from 10 to 1200, got 0"),
        (["--dpi", "-5"], "got -5"),
        (["--dpi", "100000"], "got 100000"),
        (["-o", "x.xyz"], "unknown image suffix '.xyz'"),
        (["-o", ""], "empty"),
    ],
)
def test_plot_flags_are_refused_by_name(extra, message, tmp_path, capsys, monkeypatch):
    solved = _solved_file(tmp_path)
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    assert main(["plot", str(solved), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not list(tmp_path.glob("*.xyz")) and not (tmp_path / "s.png").exists()


def test_an_empty_output_name_is_refused_not_ignored(tmp_path, capsys):
    world = tmp_path / "w.json"
    main(["generate", "--agents", "2", "--tasks", "3", "-o", str(world)])
    capsys.readouterr()
    for argv in (
        ["solve", str(world), "--method", "greedy", "-o", ""],
        ["compare", str(world), "--methods", "greedy", "-q", "-o", ""],
        ["generate", "--agents", "2", "--tasks", "3", "-o", ""],
    ):
        assert main(argv) == 2, argv
        assert "output path is empty" in capsys.readouterr().err


def test_training_curves_name_a_bad_line(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "log.csv").write_text("update,train_eta\n0,90\nx,91\n")
    with pytest.raises(DataFormatError, match="log.csv: line 3"):
        plot_training_curves([run])
    with pytest.raises(DataFormatError, match="neither log.csv nor eval.csv"):
        plot_training_curves([tmp_path])


def test_world_set_checks_in_python():
    with pytest.raises(InvalidOptionError, match="worlds must be an integer"):
        WorldSet(worlds=1.5)
    with pytest.raises(InvalidOptionError, match="tasks has 2 entries for 3"):
        WorldSet("random", agents=[2, 3, 4], tasks=[4, 5])
    with pytest.raises(InvalidOptionError, match="figures must be true or false"):
        StudyConfig(figures="no")
    assert WorldSet("random", agents=[2, 3], tasks=[4]).tasks == [4]
