"""benchmarks/bench_learned.py: a portfolio given as ``A+B`` among its bidders."""

from __future__ import annotations


def test_a_portfolio_row_in_the_speed_table(benchmark_script, capsys):
    bench = benchmark_script("bench_learned")
    label, method, opts = bench._methods(["warped + path_time"])[0]
    assert (label, method, opts) == ("cbba/warped + path_time", "cbba",
                                     {"bidder": "warped", "portfolio": ["path_time"]})  # fmt: skip
    skipped = ["--worlds", "--tight-worlds", "--nowarp-worlds", "--large", "--loss-worlds"]
    argv = [*(x for flag in skipped for x in (flag, "0")), "--speed-worlds", "1",
            "--bidders", "warped+path_time"]  # fmt: skip
    assert bench.main(argv) == 0
    rows = {line.split("|")[1].strip(): line for line in capsys.readouterr().out.splitlines()
            if line.startswith("| cbba/")}  # fmt: skip
    assert set(rows) == {"cbba/warped+path_time", "cbba/warped", "cbba/time_discounted"}
    ms = [float(c) for c in rows["cbba/warped+path_time"].strip("|").split("|")[1:]]
    assert all(v > 0 for v in ms)
