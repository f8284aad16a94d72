"""Study worlds and their settings: distinct world ids, resume keys of the whole world,
every setting read or refused by name, counts within the limit, and configs that
are too deep refused as data errors."""

from __future__ import annotations

import hashlib
import io
import json
import re
import shutil
from pathlib import Path

import matplotlib
import numpy as np
import pytest

matplotlib.use("Agg")

from mrta_opt import save, worlds
from mrta_opt._toml import loads_toml
from mrta_opt.cli import main
from mrta_opt.datasets import Dataset
from mrta_opt.errors import DataFormatError, InvalidOptionError, MrtaError
from mrta_opt.problem import Problem
from mrta_opt.studies import MethodEntry, StudyConfig, WorldSet, load_config, run_study
from mrta_opt.studies.config import check_study
from mrta_opt.studies.run import fingerprint
from mrta_opt.studies.worlds import generate_worlds, study_blocks, study_worlds


def _run(cfg: StudyConfig):
    return run_study(cfg, progress=False, log=io.StringIO())


def _rows_new(out: Path) -> int:
    return json.loads((out / "study.json").read_text())["rows_new"]


def _random(seed, worlds=2) -> WorldSet:
    return WorldSet("random", agents=[2], tasks=[4], worlds=worlds, seed=seed)


def _dataset(path: Path, seeds) -> Path:
    save(Dataset(path.stem, [worlds.random_problem(2, 3, seed=s) for s in seeds]), path)
    return path


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    return err


# -- world ids ------------------------------------------------------------------------
def test_two_seeds_of_one_distribution_get_their_own_ids(tmp_path):
    cfg = StudyConfig(worlds=[_random(0), _random(100)], methods=[MethodEntry("greedy")],
                      out_dir=str(tmp_path), figures=False)  # fmt: skip
    table = _run(cfg)
    assert list(table["world"]) == [
        "random-2x4-loose-seed0/0", "random-2x4-loose-seed0/1",
        "random-2x4-loose-seed100/0", "random-2x4-loose-seed100/1",
    ]  # fmt: skip
    assert list(table["eta"]) == pytest.approx([100.0] * 4)  # one method: its own reference
    assert table["world"].is_unique


def test_ids_without_a_collision_are_unchanged():
    cfg = StudyConfig(worlds=[WorldSet("validation", agents=[2, 3], worlds=1),
                              _random(7, worlds=1)])  # fmt: skip
    names = [b.name for b in study_blocks(cfg)]
    assert names == ["validation-2-loose", "validation-3-loose", "random-2x4-loose"]


def test_files_of_one_name_in_two_folders_get_their_folders_in_the_id(tmp_path):
    for folder, seeds in (("a", [1, 2]), ("b", [3, 4])):
        (tmp_path / folder).mkdir()
        _dataset(tmp_path / folder / "set.json", seeds)
    paths = [str(tmp_path / "a" / "set.json"), str(tmp_path / "b" / "set.json")]
    cfg = StudyConfig(worlds=[WorldSet("files", paths=paths)], methods=[MethodEntry("greedy")],
                      out_dir=str(tmp_path / "out"), figures=False)  # fmt: skip
    table = _run(cfg)
    assert list(table["world"]) == ["a-set/0", "a-set/1", "b-set/0", "b-set/1"]
    assert list(table["eta"]) == pytest.approx([100.0] * 4)


def test_a_file_named_like_a_generated_block_gets_an_id_of_its_own(tmp_path):
    path = _dataset(tmp_path / "random-2x4-loose.json", [50])
    cfg = StudyConfig(worlds=[_random(0, worlds=1), WorldSet("files", paths=[str(path)])])
    ids = [w.wid for w in study_worlds(cfg)]
    assert ids == ["random-2x4-loose-seed0/0", f"{tmp_path.name}-random-2x4-loose/0"]


@pytest.mark.parametrize(
    "sets, message",
    [
        ([_random(0), _random(None)], "seeds 0-1 would be in the study twice"),
        ([_random(0), _random(1)], "the worlds of seed 1 would be in the study twice"),
        ([WorldSet(agents=[2], worlds=1), WorldSet(agents=[2, 3], worlds=2)],
         "worlds[0] and worlds[1] generate validation-2-loose worlds from seed 20261002"),
        ([WorldSet("training", worlds=1, seed=4), WorldSet("training", worlds=1, seed=4)],
         "from seed 4: the same worlds twice"),
        ([WorldSet(agents=[2, 2], worlds=1)], "worlds[0] makes block 'validation-2-loose' twice"),
        ([WorldSet(agents=[2], capacity=[None, "none"], worlds=1)], "twice"),
    ],
)
def test_the_same_generated_worlds_twice_are_refused_by_name(sets, message):
    with pytest.raises(InvalidOptionError) as info:
        study_worlds(StudyConfig(worlds=sets))
    assert message in str(info.value)


def test_the_same_file_twice_is_refused_by_name(tmp_path):
    path = _dataset(tmp_path / "set.json", [1])
    (tmp_path / "sub").mkdir()
    again = str(tmp_path / "sub" / ".." / "set.json")
    one, other = WorldSet("files", paths=[str(path)]), WorldSet("files", paths=[again])
    for sets in ([WorldSet("files", paths=[str(path), again])], [one, other]):
        with pytest.raises(InvalidOptionError, match="name the same file"):
            study_worlds(StudyConfig(worlds=sets))


def test_files_still_of_one_name_are_refused_by_name(tmp_path):
    a = _dataset(tmp_path / "set.json", [1])
    b = tmp_path / "set.JSON"
    shutil.copyfile(a, b)
    with pytest.raises(InvalidOptionError, match="both make block 'set'"):
        study_worlds(StudyConfig(worlds=[WorldSet("files", paths=[str(a), str(b)])]))


# -- resume keys ----------------------------------------------------------------------
def _old_fingerprint(p: Problem) -> str:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(p.agents, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(p.tasks, dtype=np.float64).tobytes())
    h.update(str(p.capacity).encode())
    return h.hexdigest()[:16]


def test_the_world_key_holds_per_agent_capacities():
    agents, tasks = [[0, 0], [10, 10]], [[1, 1], [2, 2], [9, 9], [11, 11]]
    a = Problem(agents, tasks, capacity=3, capacities=[3, 1])
    b = Problem(agents, tasks, capacity=3, capacities=[1, 3])
    plain = Problem(agents, tasks, capacity=3)
    assert len({fingerprint(a), fingerprint(b), fingerprint(plain)}) == 3
    assert fingerprint(plain) == _old_fingerprint(plain)  # earlier journals stay valid


def test_a_resumed_study_does_not_serve_a_world_of_other_capacities(tmp_path):
    agents, tasks = [[0, 0], [10, 10]], [[1, 1], [2, 2], [9, 9], [11, 11]]
    world = tmp_path / "w.json"
    save(Problem(agents, tasks, capacity=3, capacities=[3, 1]), world)
    cfg = StudyConfig(worlds=[WorldSet("files", paths=[str(world)])],
                      methods=[MethodEntry("greedy")], out_dir=str(tmp_path / "s"),
                      figures=False)  # fmt: skip
    first = _run(cfg)
    save(Problem(agents, tasks, capacity=3, capacities=[1, 3]), world)
    second = _run(cfg)
    assert _rows_new(tmp_path / "s") == 1
    assert first["cost"].iloc[0] != pytest.approx(second["cost"].iloc[0])


def test_a_resumed_row_is_served_only_to_a_world_of_its_sizes(tmp_path):
    # the same coordinates in the same order, split otherwise between agents and tasks
    pts = [[0, 0], [1, 1], [2, 2], [3, 3], [4, 4]]
    world = tmp_path / "w.json"
    save(Problem(pts[:2], pts[2:]), world)
    cfg = StudyConfig(worlds=[WorldSet("files", paths=[str(world)])],
                      methods=[MethodEntry("greedy")], out_dir=str(tmp_path / "s"),
                      figures=False)  # fmt: skip
    _run(cfg)
    save(Problem(pts[:3], pts[3:]), world)
    table = _run(cfg)
    assert _rows_new(tmp_path / "s") == 1
    assert list(table["agents"]) == [3] and list(table["tasks"]) == [2]


# -- each source reads its settings, refuses the others ------------------------------------
def test_a_file_source_uses_every_world_of_each_file(tmp_path):
    path = _dataset(tmp_path / "eight.json", range(8))
    assert len(study_worlds(StudyConfig(worlds=[WorldSet("files", paths=[str(path)])]))) == 8
    some = StudyConfig(worlds=[WorldSet("files", paths=[str(path)], worlds=3)])
    assert [w.wid for w in study_worlds(some)] == ["eight/0", "eight/1", "eight/2"]
    more = StudyConfig(worlds=[WorldSet("files", paths=[str(path)], worlds=9)])
    with pytest.raises(InvalidOptionError, match="holds 8 world.s., fewer than worlds = 9"):
        study_worlds(more)


@pytest.mark.parametrize(
    "source, setting, value",
    [
        ("files", "capacity", ["tight"]),
        ("files", "agents", [9]),
        ("files", "seed", 3),
        ("files", "tasks", [4]),
        ("training", "agents", [9]),
        ("training", "tasks", [4]),
        ("training", "paths", ["x.json"]),
        ("validation", "tasks", [40]),
        ("validation", "paths", ["x.json"]),
        ("random", "paths", ["x.json"]),
    ],
)
def test_a_setting_the_source_does_not_read_is_refused_by_name(source, setting, value, tmp_path,
                                                               capsys):  # fmt: skip
    kw = {"paths": ["x.json"]} if source == "files" else {}
    kw |= {"agents": [2], "tasks": [3]} if source == "random" else {}
    kw[setting] = value
    with pytest.raises(InvalidOptionError, match=f"'{source}' does not read {setting}"):
        WorldSet(source, **kw)
    toml = "".join(f"{k} = {json.dumps(v)}\n" for k, v in kw.items())
    cfg = tmp_path / "s.toml"
    cfg.write_text(f'[[worlds]]\nsource = "{source}"\n{toml}')
    assert main(["study", str(cfg), "-o", str(tmp_path / "out"), "-q"]) == 2
    assert f"does not read {setting}" in _one_line_error(capsys)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "ws",
    [
        WorldSet("files", paths=["x.json"]),
        WorldSet("training", worlds=2),
        WorldSet("validation", agents=[3]),
        WorldSet("random", agents=[2], tasks=[3], seed=1),
    ],
)
def test_a_recorded_config_reads_back(ws):
    cfg = StudyConfig(worlds=[ws])
    assert StudyConfig.from_dict(cfg.to_dict()) == cfg


def test_the_defaults_of_each_source():
    assert WorldSet().agents == [5] and WorldSet().worlds == 5
    assert WorldSet().capacity == ["loose"] and WorldSet().tasks is None
    assert WorldSet("files", paths=["x.json"]).worlds is None
    with pytest.raises(InvalidOptionError, match="'random' needs tasks"):
        WorldSet("random", agents=[2])
    with pytest.raises(InvalidOptionError, match="'files' needs paths"):
        WorldSet("files")


def test_study_paper_training_refuses_agents(tmp_path, capsys):
    argv = ["study", "--paper", "training", "--agents", "3", "--worlds", "1", "-o",
            str(tmp_path / "o"), "-q"]  # fmt: skip
    assert main(argv) == 2
    assert "--agents: --paper training has 5 agents" in _one_line_error(capsys)


# -- study flags with a config; -O given twice or unused --------------------------------------
@pytest.mark.parametrize(
    "flags, named",
    [
        (["--methods", "cbba"], "--methods"),
        (["--agents", "7"], "--agents"),
        (["--worlds", "3"], "--worlds"),
        (["--paper", "training"], "--paper"),
        (["--capacity", "tight"], "--capacity"),
        (["--seed", "4"], "--seed"),
        (["-O", "greedy.x=1"], "-O"),
        (["--methods", "cbba", "--agents", "7", "--worlds", "3", "-O", "cbba.drop_prob=0.3"],
         "--methods, --agents, --worlds, -O: not read with a config file"),
    ],
)
def test_study_flags_that_a_config_does_not_read_are_refused(flags, named, tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[[worlds]]\nagents = [2]\nworlds = 1\n")
    assert main(["study", str(cfg), "-o", str(tmp_path / "o"), "-q", *flags]) == 2
    err = _one_line_error(capsys)
    assert named in err and "not read with a config file" in err
    assert not (tmp_path / "o").exists()


def test_study_with_a_config_takes_the_output_flags(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[[worlds]]\nagents = [2]\nworlds = 1\n")
    assert main(["study", str(cfg), "-o", str(tmp_path / "o"), "-q", "-j", "1",
                 "--no-figures"]) == 0  # fmt: skip
    assert (tmp_path / "o" / "results.csv").exists() and not list((tmp_path / "o").glob("*.png"))


@pytest.mark.parametrize("command", ["study", "compare"])
def test_an_option_given_twice_is_refused(command, tmp_path, capsys):
    argv = [command, "--methods", "milp", "-O", "milp.time_limit=5", "-O", "milp.time_limit=7",
            "-q", "-o", str(tmp_path / "o")]  # fmt: skip
    assert main(argv) == 2
    assert "-O milp.time_limit is given twice (5 and 7)" in _one_line_error(capsys)


def test_an_option_every_row_sets_itself_is_refused(capsys):
    argv = ["compare", "--methods", "cbba[drop_prob=0.1]", "-O", "cbba.drop_prob=0.3", "-q"]
    assert main(argv) == 2
    assert "-O cbba.drop_prob is not used" in _one_line_error(capsys)


# -- counts ---------------------------------------------------------------------------
@pytest.fixture
def no_generation(monkeypatch):
    """Building a world fails the test: a refusal must come before any world is built."""

    def refuse(*args, **kwargs):
        raise AssertionError("a world was built")

    monkeypatch.setattr(worlds, "random_problem", refuse)
    monkeypatch.setattr(worlds, "paper_world", refuse)


def test_generate_worlds_refuses_a_count_above_the_limit(no_generation):
    with pytest.raises(InvalidOptionError, match="n_worlds=1000000000000 is above the limit"):
        generate_worlds("random", 10**12, agents=2, tasks=3)


def test_a_world_set_above_the_limit_is_refused(no_generation):
    with pytest.raises(InvalidOptionError, match="above the limit of 10,000,000"):
        WorldSet("random", agents=[2], tasks=[3], worlds=10**12)
    many = WorldSet("random", agents=[2, 3], tasks=[3], worlds=worlds.MAX_WORLDS)
    with pytest.raises(InvalidOptionError, match="generates 20,000,000 worlds in all"):
        study_worlds(StudyConfig(worlds=[many]))


def test_generate_refuses_a_count_above_the_limit(tmp_path, capsys, no_generation):
    out = tmp_path / "w.json"
    argv = ["generate", "--agents", "2", "--tasks", "3", "--worlds", str(10**12), "-o", str(out)]
    assert main(argv) == 2
    assert "--worlds 1000000000000 is above the limit of 10,000,000" in _one_line_error(capsys)
    assert not out.exists()


@pytest.mark.parametrize(
    "flags, named",
    [
        (["--paper", "training", "--agents", "3"], "--agents: not read by --paper training"),
        (["--paper", "validation", "--agents", "3", "--tasks", "9"], "--tasks: not read"),
        (["--paper", "training", "--side", "20"], "--side: not read"),
    ],
)
def test_generate_refuses_flags_the_paper_sets_do_not_read(flags, named, tmp_path, capsys):
    assert main(["generate", *flags, "-o", str(tmp_path / "w.json")]) == 2
    assert named in _one_line_error(capsys)


def test_generate_worlds_refuses_sizes_the_source_does_not_read():
    with pytest.raises(InvalidOptionError, match="training worlds do not read agents"):
        generate_worlds("training", 1, agents=7)
    with pytest.raises(InvalidOptionError, match="validation worlds do not read tasks, side"):
        generate_worlds("validation", 1, agents=2, tasks=4, side=10.0)


# -- method variants ------------------------------------------------------------------
def test_an_option_also_swept_is_refused():
    with pytest.raises(InvalidOptionError, match="'drop_prob' is both an option"):
        MethodEntry("cbba", options={"drop_prob": 0.5}, sweep={"drop_prob": [0.0, 0.1]})


@pytest.mark.parametrize("values", [[0.1, 0.1], [0.1, "0.1"], [0.0, 0.1, 0.0]])
def test_a_sweep_value_given_twice_is_refused(values):
    with pytest.raises(InvalidOptionError, match="sweep 'drop_prob' lists"):
        MethodEntry("cbba", sweep={"drop_prob": values})


def test_variant_names_repeated_across_the_study_are_refused(tmp_path):
    methods = [MethodEntry("cbba", label="c[drop_prob=0.1]"),
               MethodEntry("cbba", label="c", sweep={"drop_prob": [0.1, 0.2]})]  # fmt: skip
    cfg = StudyConfig(methods=methods, out_dir=str(tmp_path / "o"))
    with pytest.raises(InvalidOptionError, match="both make a variant named 'c.drop_prob=0.1.'"):
        check_study(cfg)
    assert not (tmp_path / "o").exists()


# -- nesting --------------------------------------------------------------------------
@pytest.mark.parametrize(
    "name, text",
    [
        ("big.toml", "x = " + "[" * 100_000),
        ("big2.toml", "x = " + "{a = " * 100_000),
        ("big.json", "[" * 100_000),
        ("deep.json", '{"name": ' + "[" * 100 + "]" * 100 + "}"),
        ("deep.toml", "name = " + "[" * 100 + "]" * 100 + "\n"),
        ("digits.json", '{"workers": ' + "1" * 5000 + "}"),
    ],
)
def test_a_config_nested_too_deeply_is_a_data_error(name, text, tmp_path, capsys):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(DataFormatError, match=name):
        load_config(path)
    assert main(["study", str(path), "-o", str(tmp_path / "out")]) == 2
    err = _one_line_error(capsys)
    assert name in err and ("nested" in err or "not valid JSON" in err)


def test_loads_toml_refuses_deep_nesting_as_a_data_error():
    with pytest.raises(DataFormatError, match="nested too deeply"):
        loads_toml("x = " + "[" * 100_000, "deep.toml")
    assert isinstance(DataFormatError("x"), MrtaError)


# -- the README's config --------------------------------------------------------------
def test_the_readme_study_config_is_read_as_written(tmp_path):
    readme = Path(__file__).resolve().parents[1] / "README.md"
    blocks = re.findall(r"```toml\n(.*?)```", readme.read_text(encoding="utf-8"), flags=re.S)
    studies = [b for b in blocks if "[[worlds]]" in b]
    assert studies
    for k, text in enumerate(studies):
        path = tmp_path / f"s{k}.toml"
        path.write_text(text)
        cfg = load_config(path)
        check_study(cfg)
        sources = {ws.source for ws in cfg.worlds}
        assert sources and all(ws.worlds is None for ws in cfg.worlds if ws.source == "files")
