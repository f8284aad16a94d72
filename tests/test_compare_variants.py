"""``compare`` rows that are variants of a method (``cbba[bidder=learned,improve=none]``)
and the ``learned`` alias of the default learned bidder."""

from __future__ import annotations

import json
import shutil

import pytest

import mrta_opt
from mrta_opt._cli_args import (
    chosen_methods,
    default_compare_methods,
    method_options,
    split_methods,
    variant_options,
)
from mrta_opt.bidders import shipped as shipped_module
from mrta_opt.cli import main
from mrta_opt.compare import method_of
from mrta_opt.errors import InvalidOptionError, ModelFormatError, MrtaError


def test_methods_split_on_commas_outside_brackets():
    text = "greedy, cbba[bidder=warped,improve=none] ,cbba,milp[time_limit=5]"
    assert split_methods(text) == ["greedy", "cbba[bidder=warped,improve=none]", "cbba",
                                   "milp[time_limit=5]"]  # fmt: skip
    assert method_of("cbba[bidder=warped,improve=none]") == "cbba"


def test_a_variant_reads_its_options_as_json_where_it_can():
    assert variant_options("milp[time_limit=5,formulation=load]") == {
        "time_limit": 5, "formulation": "load"}  # fmt: skip
    assert variant_options("cbba") == {}


@pytest.mark.parametrize("label, says", [
    ("cbba[improve=none", "METHOD\\[KEY=VALUE"),
    ("cbba[[improve=none]]", "METHOD\\[KEY=VALUE"),
    ("[improve=none]", "METHOD\\[KEY=VALUE"),
    ("cbba[improve]", "not KEY=VALUE"),
    ("cbba[]", "not KEY=VALUE"),
    ("cbba[improve=none,improve=trade]", "twice"),
])  # fmt: skip
def test_a_malformed_variant_is_refused_naming_it(label, says):
    with pytest.raises(MrtaError, match=says):
        variant_options(label)


def test_a_variant_option_the_method_does_not_take_is_refused():
    with pytest.raises(InvalidOptionError, match="colour"):
        chosen_methods("greedy,cbba[colour=red]")
    with pytest.raises(MrtaError, match="unknown method 'nope'"):
        chosen_methods("nope[x=1]")
    with pytest.raises(MrtaError, match="twice"):
        chosen_methods("cbba[improve=none],cbba[improve=none]")


def test_minus_o_applies_to_every_row_of_its_method_and_the_row_wins():
    rows = ["cbba", "cbba[improve=none]", "greedy"]
    opts = method_options([("cbba.improve", "search"), ("cbba.max_iterations", 50)], rows)
    assert opts["cbba"] == {"improve": "search", "max_iterations": 50}
    assert opts["cbba[improve=none]"] == {"improve": "none", "max_iterations": 50}
    assert "greedy" not in opts
    with pytest.raises(InvalidOptionError, match="not in this run"):
        method_options([("milp.time_limit", 5)], rows)


def test_compare_runs_each_variant_with_its_options(tmp_path, capsys):
    val = tmp_path / "v.json"
    assert main(["generate", "--paper", "validation", "--agents", "5", "--worlds", "3",
                 "--capacity", "tight", "-o", str(val)]) == 0  # fmt: skip
    res = tmp_path / "r.json"
    rows = "cbba[improve=none],cbba"
    assert main(["compare", str(val), "--methods", rows, "-q", "-o", str(res)]) == 0
    out = capsys.readouterr().out
    assert "cbba[improve=none]" in out
    sols = mrta_opt.load(res).solutions
    assert set(sols) == {"cbba[improve=none]", "cbba"}
    for alone, traded in zip(sols["cbba[improve=none]"], sols["cbba"]):
        assert alone.info["improve"] == "none" and traded.info["improve"] == "trade"
        assert alone.cost == pytest.approx(traded.info["cost_before_improve"], rel=1e-12)


def test_the_default_rows_put_the_learned_bidder_beside_warped_cbba():
    rows = default_compare_methods()
    learned_alone, learned_traded = "cbba[bidder=learned,improve=none]", "cbba[bidder=learned]"
    pair_alone = "cbba[bidder=learned,portfolio=lstm-partner,improve=none]"
    pair_traded = "cbba[bidder=learned,portfolio=lstm-partner]"
    assert rows == ["greedy", "bruteforce", "milp", "cbba[improve=none]", learned_alone,
                    pair_alone, "cbba", learned_traded, pair_traded]  # fmt: skip


def _models_copy(tmp_path, monkeypatch, alias):
    """A copy of the shipped models folder with its own aliases.json."""
    folder = tmp_path / "models"
    shutil.copytree(shipped_module._folder(), folder)
    (folder / "aliases.json").write_text(json.dumps(alias))
    monkeypatch.setattr(shipped_module, "_folder", lambda: folder)
    return folder


def test_the_learned_alias_is_a_shipped_model_with_the_weights_it_names():
    from mrta_opt.bidders import available_bidders
    from mrta_opt.bidders.neural import load_bidder, model_record

    alias = shipped_module.model_aliases()[shipped_module.LEARNED]
    models = shipped_module.shipped_models()
    assert models[shipped_module.LEARNED] == models[alias["model"]]
    assert alias["weights_sha256"] == model_record(models[alias["model"]])["weights_sha256"]
    assert shipped_module.LEARNED in available_bidders()
    p = mrta_opt.worlds.random_problem(6, 20, seed=4, capacity="tight")
    a = mrta_opt.solve(p, "cbba", bidder="learned")
    b = mrta_opt.solve(p, "cbba", bidder=alias["model"])
    assert a.routes == b.routes and a.info["bidder"] == "learned"
    assert load_bidder("learned").metadata["weights_sha256"] == alias["weights_sha256"]


def test_a_stale_alias_is_refused_naming_it(tmp_path, monkeypatch):
    from mrta_opt.bidders.neural import load_bidder

    _models_copy(tmp_path, monkeypatch, {"learned": {"model": "lstm", "weights_sha256": "0" * 64}})
    assert "learned" in shipped_module.shipped_models()
    with pytest.raises(ModelFormatError, match="alias is stale"):
        load_bidder("learned")


@pytest.mark.parametrize("alias", [
    {"learned": {"model": "no-such-model"}}, {"learned": "lstm"}, ["learned"],
    {"lstm": {"model": "nam"}},
])  # fmt: skip
def test_an_alias_of_nothing_shipped_or_of_a_model_name_is_ignored(tmp_path, monkeypatch, alias):
    _models_copy(tmp_path, monkeypatch, alias)
    models = shipped_module.shipped_models()
    assert "learned" not in models
    assert models["lstm"].name == "lstm.pt"
