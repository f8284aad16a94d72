"""benchmarks/bench_portfolio.py on a tiny solved set (a few seconds): its rows, and what a
portfolio that holds warped CBBA must show against warped alone."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def tiny_validation(tmp_path_factory):
    """A solved ``paper-validation-3-tight`` of 4 worlds."""
    from mrta_opt import worlds
    from mrta_opt.dataset_builder import build_dataset

    root = tmp_path_factory.mktemp("portfolio-bench")
    build_dataset("paper-validation-3-tight", worlds.validation_set(3, 4, seed=5, capacity="tight"),
                  cache_dir=root, workers=1, progress=False)  # fmt: skip
    return ["--datasets", str(root), "--sizes", "3", "--tight-worlds", "4", "--loose-worlds", "0",
            "--workers", "1"]  # fmt: skip


def _table_rows(out):
    return [[c.strip() for c in line.strip("|").split("|")] for line in out.splitlines()
            if line.startswith("| ") and not line.startswith("| method")]  # fmt: skip


def test_bench_portfolio_rows_on_a_solved_tight_set(benchmark_script, tiny_validation, capsys):
    bench = benchmark_script("bench_portfolio")
    assert bench.main([*tiny_validation, "--graph", "ring"]) == 0
    out = capsys.readouterr().out
    assert "## 3 agents, tight: 4 worlds" in out
    rows = _table_rows(out)
    assert [(r[0], r[1]) for r in rows] == [(label, imp) for imp in bench.IMPROVE
                                            for label, _ in bench.ROWS]  # fmt: skip
    for r in rows:
        if r[0] == "warped":
            assert r[5:8] == ["-", "-", "-"] and r[9] == "1.00"
        elif "warped" in r[0]:  # a portfolio that holds warped's own allocation
            assert float(r[6]) >= 0 and r[7] == "1.000"
            assert 0 <= int(r[10]) <= 100 and float(r[9]) > 1.0


def test_rows_name_any_portfolio_with_warped_always_first(benchmark_script, tiny_validation,
                                                          capsys):  # fmt: skip
    bench = benchmark_script("bench_portfolio")
    assert bench.main([*tiny_validation, "--rows", "path_time + warped,path_time"]) == 0
    rows = _table_rows(capsys.readouterr().out)
    assert [r[0] for r in rows] == ["warped", "path_time + warped", "path_time"] * 2
    for r in rows:
        if r[0] == "path_time + warped":
            assert float(r[6]) >= 0 and r[7] == "1.000"  # never below warped, which it holds
    assert bench.main([*tiny_validation, "--rows", "learned+nobody"]) == 2
    assert "unknown bidder 'nobody'" in capsys.readouterr().err
    with pytest.raises(SystemExit, match="empty bidder name"):
        bench.main([*tiny_validation, "--rows", "learned+"])
