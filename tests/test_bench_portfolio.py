"""benchmarks/bench_portfolio.py on a tiny solved set (a few seconds): its rows, and what a
portfolio that holds warped CBBA must show against warped alone."""

from __future__ import annotations


def test_bench_portfolio_rows_on_a_solved_tight_set(benchmark_script, tmp_path, capsys):
    from mrta_opt import worlds
    from mrta_opt.dataset_builder import build_dataset

    build_dataset("paper-validation-3-tight", worlds.validation_set(3, 4, seed=5, capacity="tight"),
                  cache_dir=tmp_path, workers=1, progress=False)  # fmt: skip
    bench = benchmark_script("bench_portfolio")
    argv = ["--datasets", str(tmp_path), "--sizes", "3", "--tight-worlds", "4",
            "--loose-worlds", "0", "--workers", "1", "--graph", "ring"]  # fmt: skip
    assert bench.main(argv) == 0
    out = capsys.readouterr().out
    assert "## 3 agents, tight: 4 worlds" in out
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in out.splitlines()
            if line.startswith("| ") and not line.startswith("| method")]  # fmt: skip
    assert [(r[0], r[1]) for r in rows] == [(label, imp) for imp in bench.IMPROVE
                                            for label, _ in bench.ROWS]  # fmt: skip
    for r in rows:
        if r[0] == "warped":
            assert r[5:8] == ["-", "-", "-"] and r[9] == "1.00"
        elif "warped" in r[0]:  # a portfolio that holds warped's own allocation
            assert float(r[6]) >= 0 and r[7] == "1.000"
            assert 0 <= int(r[10]) <= 100 and float(r[9]) > 1.0
