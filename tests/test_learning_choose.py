"""learning.choose: the rule that picks among trained bidders on the held-out split,
and the command on a tiny split."""

from __future__ import annotations

import pytest

from learning.choose import FAMILY_TOLERANCE, Candidate, choose, main
from mrta_opt import worlds
from mrta_opt.dataset_builder import build_dataset


def _stats(median: float, p_worse: float = 1.0, mean: float = 0.0) -> dict[str, float]:
    return {"median": median, "p10": 0.0, "within_1pct": 1.0, "p_worse": p_worse,
            "mean": mean, "n": 30.0}  # fmt: skip


def _candidate(name, bids, trade, mean_trade=0.0, mean_bids=0.0):
    groups = {g: {"bids": b, "trade": t} for g, b, t in zip(("5-tight", "10-tight"), bids, trade)}
    return Candidate(name, groups, mean_bids, mean_trade)


def test_the_rule_wants_no_harm_then_the_worst_size_on_bids_then_the_gain_after_trade():
    harmful = _candidate("harms", [_stats(3.0), _stats(2.0)], [_stats(0.0), _stats(-0.1)], 1.0)
    significant = _candidate("p", [_stats(3.0), _stats(2.0, p_worse=0.01)],
                             [_stats(0.0), _stats(0.0)], 1.0)  # fmt: skip
    small = _candidate("small", [_stats(0.5), _stats(0.4)], [_stats(0.0), _stats(0.0)], 0.9)
    steady = _candidate("steady", [_stats(0.6), _stats(0.4)], [_stats(0.0), _stats(0.0)], 0.1)
    better = _candidate("better", [_stats(0.5), _stats(0.5)], [_stats(0.0), _stats(0.0)], 0.3)
    assert not harmful.eligible and not significant.eligible
    assert harmful.failing == ["10-tight (trade)"] and significant.failing == ["10-tight (bids)"]
    assert small.eligible and small.worst_bids == 0.4
    assert choose([harmful, significant, small, steady, better]) is better
    assert choose([harmful, significant, small, steady]) is small  # equal worst size: trade
    assert choose([harmful, significant]) is None


def test_ranked_after_trade_the_worst_size_after_trade_decides_with_the_same_eligibility():
    bids_first = _candidate("bids", [_stats(2.0), _stats(1.5)], [_stats(0.0), _stats(0.1)], 0.2)
    trade_first = _candidate("trade", [_stats(0.5), _stats(0.4)], [_stats(0.3), _stats(0.2)],
                             0.1)  # fmt: skip
    harms = _candidate("harms", [_stats(1.0), _stats(-0.1)], [_stats(1.0), _stats(1.0)], 1.0)
    assert trade_first.worst_trade == 0.2 and bids_first.worst_trade == 0.0
    assert choose([bids_first, trade_first, harms]) is bids_first
    assert choose([bids_first, trade_first, harms], "trade") is trade_first
    tied = _candidate("tied", [_stats(0.1), _stats(0.1)], [_stats(0.3), _stats(0.2)], 0.5)
    assert choose([trade_first, tied], "trade") is tied  # equal worst size: the mean after trade
    with pytest.raises(ValueError, match="rank must be one of bids, trade"):
        choose([bids_first], "mean")


def test_a_layout_family_guards_the_choice_within_its_tolerance_and_does_not_rank():
    def with_family(name, family_bids, family_trade=None, worst=0.5):
        family_trade = family_trade or _stats(0.0)
        c = _candidate(name, [_stats(worst), _stats(worst + 1.0)], [_stats(0.0), _stats(0.0)])
        groups = {**c.groups, "10-tight-clustered": {"bids": family_bids, "trade": family_trade}}
        return Candidate(name, groups, c.mean_bids, c.mean_trade)

    # within the tolerance, even with a significant loss: eligible, and the family does not rank
    slight = with_family("slight", _stats(-FAMILY_TOLERANCE, p_worse=0.001), worst=0.6)
    assert slight.eligible and slight.worst_bids == 0.6
    far = with_family("far", _stats(-FAMILY_TOLERANCE - 0.01))
    assert not far.eligible and far.failing == ["10-tight-clustered (bids)"]
    after_trade = with_family("far-after-trade", _stats(0.0), _stats(-0.6))
    assert after_trade.failing == ["10-tight-clustered (trade)"]
    ahead = with_family("ahead", _stats(3.0), worst=0.5)
    assert choose([slight, ahead]) is slight  # the uniform groups' worst median decides
    # a uniform group still needs no harm at all
    assert not _candidate("uniform", [_stats(-0.1), _stats(1.0)], [_stats(0.0)] * 2).eligible


def test_the_layout_sets_are_their_layouts_on_seeds_of_their_own():
    from learning.data import SELECTION_SETS, SET_FAMILIES, TRAINING_SETS, TrainingWorld
    from learning.evaluation import is_family_group, world_group

    assert set(SET_FAMILIES.values()) == {"clustered", "rectangular"}
    assert {n for n in SET_FAMILIES if n not in SELECTION_SETS} == {
        "train-clustered-10-tight", "train-clustered-20-tight"}  # fmt: skip
    firsts = []
    for name, family in SET_FAMILIES.items():
        n_agents = int(name.split("-")[2])
        first = TRAINING_SETS[name]()[0]
        reference = worlds.family_set(family, n_agents, 1, capacity="tight")[0]  # benchmarks'
        assert first.n_agents == n_agents and first.capacity_binding
        assert first.tasks.shape != reference.tasks.shape or (first.tasks != reference.tasks).any()
        assert all(first.tasks.shape != f.tasks.shape or (first.tasks != f.tasks).any()
                   for f in firsts)  # training and selection worlds differ  # fmt: skip
        firsts.append(first)
        labelled = TrainingWorld(first, 1.0, None, name, family=family)
        assert world_group(labelled) == f"{n_agents}-tight-{family}"
        assert is_family_group(world_group(labelled))
    assert not is_family_group(world_group(TrainingWorld(first, 1.0, None, "x")))


@pytest.fixture(scope="module")
def tiny_split(tmp_path_factory):
    folder = tmp_path_factory.mktemp("choose")
    for name, cap, seed in (("tight", "tight", 41), ("loose", "loose", 41),
                            ("more", "tight", 42)):  # fmt: skip
        build_dataset(name, worlds.validation_set(3, 6, seed=seed, capacity=cap),
                      cache_dir=folder, workers=1, progress=False)  # fmt: skip
    config = folder / "cfg.toml"
    config.write_text(
        f'arch = "nam"\ndatasets = ["{folder / "tight.json"}", "{folder / "loose.json"}"]\n'
        f'data_dir = "{folder}"\nheld_out = 0.5\n'
    )
    return folder, config


def test_an_untrained_model_is_warped_on_every_held_out_world(tiny_split, capsys):
    from mrta_opt.bidders.neural import N_FEATURES, build_net, save_model

    folder, config = tiny_split
    model = folder / "untrained.pt"
    save_model(build_net("nam", N_FEATURES), model)
    assert main(["--config", str(config), str(model)]) == 0
    out = capsys.readouterr().out
    assert "held-out worlds: 6" in out
    rows = [r for r in out.splitlines() if r.startswith(f"| {model} | 3-")]
    assert len(rows) == 2  # 3-loose and 3-tight
    for r in rows:
        cells = [c.strip() for c in r.strip("|").split("|")]
        assert cells[2] == "3" and cells[3] == "+0.00" and cells[7] == "+0.00"
        assert cells[5] == "0 / 0"  # never better nor worse than warped: every world a tie
    assert out.rstrip().endswith(f"chosen: {model}")
    more = str(folder / "more.json")
    assert main(["--config", str(config), "--extra", more, str(model)]) == 0
    out = capsys.readouterr().out
    assert f"held-out worlds: 6 (the last 0.5 of {folder / 'tight.json'}" in out
    assert f"and all 6 of {more}" in out
    tight = [r for r in out.splitlines() if r.startswith(f"| {model} | 3-tight")]
    assert [c.strip() for c in tight[0].strip("|").split("|")][2] == "9"  # 3 held out + 6
    # a named family set, solved into the data folder, is grouped by its layout
    build_dataset("select-clustered-10-tight",
                  worlds.family_set("clustered", 3, 4, seed=43, capacity="tight"),
                  cache_dir=folder, workers=1, progress=False)  # fmt: skip
    assert main(["--config", str(config), "--extra", "select-clustered-10-tight",
                 str(model)]) == 0  # fmt: skip
    out = capsys.readouterr().out
    rows = {[c.strip() for c in r.strip("|").split("|")][1]: r for r in out.splitlines()
            if r.startswith(f"| {model} | 3-")}  # fmt: skip
    assert set(rows) == {"3-loose", "3-tight", "3-tight-clustered"}
    assert [c.strip() for c in rows["3-tight"].strip("|").split("|")][2] == "3"
    assert [c.strip() for c in rows["3-tight-clustered"].strip("|").split("|")][2] == "4"


def test_bad_arguments_are_named(tiny_split, capsys):
    folder, config = tiny_split
    with pytest.raises(SystemExit):
        main(["--config", str(folder / "missing.toml"), "lstm"])
    assert "missing.toml" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--config", str(config), "--workers", "0", "lstm"])
    assert "--workers must be at least 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--config", str(config), "no-such-model"])
    assert "candidate no-such-model: unknown bidder" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["--config", str(config), "--extra", str(folder / "tight.json"), "lstm"])
    assert "a training set of the config" in capsys.readouterr().err


def test_a_training_config_may_not_train_on_a_selection_set():
    from learning.config import ConfigError, TrainConfig
    from learning.data import SELECTION_SETS

    assert set(SELECTION_SETS) == {
        "select-5-tight", "select-10-tight", "select-15-tight", "select-20-tight",
        "select-clustered-10-tight", "select-clustered-20-tight",
        "select-rectangular-10-tight", "select-rectangular-20-tight",
    }  # fmt: skip
    with pytest.raises(ConfigError, match="select-15-tight, kept for choosing"):
        TrainConfig(datasets=["paper-training", "select-15-tight"])


def test_the_choice_is_recorded_and_a_model_chosen_on_these_worlds_is_flagged(tiny_split, capsys):
    import json

    from mrta_opt.bidders.neural import N_FEATURES, build_net, save_model

    folder, config = tiny_split
    model = folder / "plain.pt"
    save_model(build_net("nam", N_FEATURES), model)
    record = folder / "choice.json"
    more = str(folder / "more.json")
    assert main(["--config", str(config), "--extra", more, "--record", str(record),
                 str(model)]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "note:" not in out  # its record names no choice
    chosen_by = json.loads(record.read_text())["chosen_by"]
    assert chosen_by["sets"] == [f"held-out of {folder / 'tight.json'}",
                                 f"held-out of {folder / 'loose.json'}", more]  # fmt: skip
    assert chosen_by["chosen"] == str(model) and chosen_by["eligible"] == {str(model): True}
    assert chosen_by["command"].startswith("python -m learning.choose --config")
    # a model shipped with that record is flagged where it is scored on those worlds again
    flagged = folder / "flagged.pt"
    save_model(build_net("nam", N_FEATURES), flagged, record=json.loads(record.read_text()))
    assert main(["--config", str(config), str(flagged), str(model)]) == 0
    out = capsys.readouterr().out
    notes = [line for line in out.splitlines() if line.startswith("note:")]
    assert notes == [f"note: {flagged} was chosen on held-out of {folder / 'tight.json'}, "
                     f"held-out of {folder / 'loose.json'} (its record's chosen_by.sets): its "
                     "figures there are flattered by that choice"]  # fmt: skip


def test_a_record_that_cannot_be_written_is_refused_before_anything_runs(tiny_split, capsys):
    folder, config = tiny_split
    with pytest.raises(SystemExit):
        main(["--config", str(config), "--record", str(folder), "lstm"])
    err = capsys.readouterr().err
    assert "--record" in err and "is a folder" in err


@pytest.mark.parametrize("target", ["config", "training set", "extra set", "candidate"])
def test_a_record_over_an_input_of_the_choice_is_refused_and_the_input_kept(
    tiny_split, capsys, target
):
    from mrta_opt.bidders.neural import N_FEATURES, build_net, save_model

    folder, config = tiny_split
    model = folder / "candidate.pt"
    save_model(build_net("nam", N_FEATURES), model)
    inputs = {"config": config, "training set": folder / "tight.json",
              "extra set": folder / "more.json",
              "candidate": model.with_suffix(".json")}  # fmt: skip
    before = inputs[target].read_bytes()
    with pytest.raises(SystemExit):
        main(["--config", str(config), "--extra", str(folder / "more.json"),
              "--record", str(inputs[target]), str(model)])  # fmt: skip
    err = capsys.readouterr().err
    assert "--record" in err and "is the input file" in err
    assert inputs[target].read_bytes() == before


def test_a_portfolio_is_judged_by_the_better_run_on_each_world(tiny_split, capsys):
    """With ``warped`` as the first bidder, a candidate's portfolio never loses to warped, and
    its figures are those of ``solve(..., bidder="warped", portfolio=candidate)``."""
    import json

    import numpy as np

    import mrta_opt
    from learning.choose import evaluate_candidates
    from learning.config import load_config
    from learning.data import load_worlds, split

    folder, config = tiny_split
    cfg = load_config(config)
    _, held = split({n: load_worlds(n, cfg.data_dir) for n in cfg.datasets}, cfg.held_out)
    alone, paired = (evaluate_candidates(["path_time"], held, portfolio_with=partner)[0]
                     for partner in (None, "warped"))  # fmt: skip
    etas = []
    for w in held:
        s = mrta_opt.solve(w.problem, "cbba", bidder="warped", portfolio="path_time",
                           max_iterations=100)  # fmt: skip
        plain = mrta_opt.solve(w.problem, "cbba", max_iterations=100)
        etas.append(100 * w.optimum / s.cost - 100 * w.optimum / plain.cost)
    assert paired.mean_trade == pytest.approx(float(np.mean(etas)), abs=1e-9)
    assert paired.mean_trade >= max(alone.mean_trade, 0.0) - 1e-12
    assert paired.mean_bids >= max(alone.mean_bids, 0.0) - 1e-12
    for figures in paired.groups.values():
        assert figures["bids"]["worse"] == 0 and figures["trade"]["worse"] == 0
    record = folder / "portfolio-choice.json"
    assert main(["--config", str(config), "--portfolio-with", "warped", "--record", str(record),
                 "path_time"]) == 0  # fmt: skip
    assert "the better of warped's and the candidate's" in capsys.readouterr().out
    chosen_by = json.loads(record.read_text())["chosen_by"]
    assert chosen_by["portfolio_with"] == "warped" and "portfolio with warped" in chosen_by["rule"]
    assert chosen_by["rank"] == "bids" and "median on bids alone" in chosen_by["rule"]
    assert main(["--config", str(config), "--portfolio-with", "warped", "--rank", "trade",
                 "--record", str(record), "path_time"]) == 0  # fmt: skip
    chosen_by = json.loads(record.read_text())["chosen_by"]
    assert chosen_by["rank"] == "trade" and "median after trade" in chosen_by["rule"]
    assert chosen_by["worst_group_trade_median"]["path_time"] >= 0.0  # never below warped
    with pytest.raises(SystemExit):
        main(["--config", str(config), "--portfolio-with", "nobody", "path_time"])
    assert "nobody" in capsys.readouterr().err
