"""benchmarks/bench_generalise.py on a tiny setting (a few seconds): the table's rows,
its reference column and the paired statistics of a model that bids exactly as warped."""

from __future__ import annotations

import pytest


@pytest.mark.parametrize(("limit", "ref"), [("5", "opt"), ("0", "lb")])
def test_bench_generalise_pairs_an_untrained_model_with_warped(
    benchmark_script, tmp_path, capsys, limit, ref
):
    from mrta_opt.bidders.neural import N_FEATURES, build_net, save_model

    model = tmp_path / "untrained.pt"
    save_model(build_net("nam", N_FEATURES), model)  # bids exactly as warped
    argv = ["--model", str(model), "--worlds", "3", "--sizes", "3", "--families", "clustered",
            "--capacities", "tight", "--milp-limit", limit, "--workers", "1"]  # fmt: skip
    assert benchmark_script("bench_generalise").main(argv) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| clus")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert cells[:5] == ["clustered", "3", "tight", "3", ref]
    # bids alone and bids + trade: no difference, all within 1 %, no evidence of harm
    assert cells[6:10] == ["+0.00", "+0.00", "100", "1.000"]
    assert cells[11:15] == ["+0.00", "+0.00", "100", "1.000"]
    assert 0 <= int(cells[15]) <= 100 and len(cells) == 16


def test_bench_generalise_on_solved_validation_sets_uses_their_optima(
    benchmark_script, tmp_path, capsys
):
    from mrta_opt import worlds
    from mrta_opt.bidders.neural import N_FEATURES, build_net, save_model
    from mrta_opt.dataset_builder import build_dataset

    for name, cap in (("paper-validation-3", "loose"), ("paper-validation-3-tight", "tight")):
        build_dataset(name, worlds.validation_set(3, 4, seed=9, capacity=cap),
                      cache_dir=tmp_path, workers=1, progress=False)  # fmt: skip
    model = tmp_path / "untrained.pt"
    save_model(build_net("nam", N_FEATURES), model)
    argv = ["--model", str(model), "--validation", str(tmp_path), "--sizes", "3",
            "--worlds", "4", "--tight-worlds", "2", "--workers", "1"]  # fmt: skip
    assert benchmark_script("bench_generalise").main(argv) == 0
    out = capsys.readouterr().out
    rows = [line for line in out.splitlines() if line.startswith("| paper")]
    cells = [[c.strip() for c in r.strip("|").split("|")] for r in rows]
    assert [c[:5] for c in cells] == [["paper", "3", "loose", "4", "opt"],
                                      ["paper", "3", "tight", "2", "opt"]]  # fmt: skip
    assert all(c[6] == "+0.00" and c[11] == "+0.00" for c in cells)
    assert "without a proven optimum (left out): 0" in out


def test_a_bound_that_runs_out_of_time_falls_back_to_the_assignment_bound(
    benchmark_script, monkeypatch
):
    import mrta_opt
    from mrta_opt import worlds

    bench = benchmark_script("bench_generalise")
    real = mrta_opt.lower_bound

    def no_lp(problem, relaxation="lp+cuts", **kw):
        if relaxation == "lp+cuts":
            raise mrta_opt.MrtaError("HiGHS did not solve the LP relaxation within time_limit=1 s")
        return real(problem, relaxation, **kw)

    monkeypatch.setattr(bench.mrta_opt, "lower_bound", no_lp)
    problems = worlds.family_set("uniform", 3, 3, capacity="tight")
    refs = bench.references(problems, milp_limit=0, workers=1)
    assert [kind for _, kind in refs] == ["asg"] * 3
    assert all(ref == real(p, "assignment") for (ref, _), p in zip(refs, problems))
    assert bench._ref_label([kind for _, kind in refs]) == "lb, asg 3"


def test_several_models_share_the_worlds_and_each_row_equals_its_own_run(
    benchmark_script, tmp_path, capsys
):
    from mrta_opt.bidders.neural import N_FEATURES, build_net, save_model

    model = tmp_path / "untrained.pt"
    save_model(build_net("nam", N_FEATURES), model)
    base = ["--worlds", "3", "--sizes", "4", "--families", "uniform", "--capacities", "tight",
            "--milp-limit", "5", "--workers", "1"]  # fmt: skip
    bench = benchmark_script("bench_generalise")

    def table_rows(argv):
        assert bench.main(argv) == 0
        lines = capsys.readouterr().out.splitlines()
        return [[c.strip() for c in r.strip("|").split("|")] for r in lines if r.startswith("| ")]

    both = table_rows(["--model", f"{model},lstm-team", *base])
    assert both[0][:2] == ["model", "family"]
    assert [r[0] for r in both[1:]] == [str(model), "lstm-team"]
    for row in both[1:]:
        alone = table_rows(["--model", row[0], *base])
        assert alone[1] == row[1:]  # the same figures as the model's own run
    assert both[1][7:9] == ["+0.00", "+0.00"]
    with pytest.raises(SystemExit):
        bench.main(["--model", "lstm-team,lstm-team", *base])
    assert "distinct models" in capsys.readouterr().err


def test_a_portfolio_around_a_warped_model_is_never_below_warped(
    benchmark_script, tmp_path, capsys
):
    from mrta_opt.bidders.neural import N_FEATURES, build_net, save_model

    model = tmp_path / "untrained.pt"
    save_model(build_net("nam", N_FEATURES), model)  # bids exactly as warped
    argv = ["--model", str(model), "--portfolio", "time_discounted", "--worlds", "4",
            "--sizes", "4", "--families", "uniform", "--capacities", "tight",
            "--milp-limit", "5", "--workers", "1"]  # fmt: skip
    assert benchmark_script("bench_generalise").main(argv) == 0
    out = capsys.readouterr().out
    assert "portfolio=['time_discounted']" in out
    rows = [line for line in out.splitlines() if line.startswith("| unif")]
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    # the first run is warped's own allocation, so no world can be worse, before or after trade
    assert float(cells[7]) >= 0 and float(cells[12]) >= 0
    assert cells[9] == cells[14] == "1.000"
