"""Portfolios of CBBA runs against single bidders, on the paper's validation worlds.

A portfolio (``solve(p, "cbba", bidder=A, portfolio=B)``) runs consensus and
Phase 3 once per bidder on the same graph and keeps the allocation of lower
team cost, which the agents agree on by flooding their route costs
(:mod:`mrta_opt.consensus.portfolio`). It is never costlier than ``A`` alone.
Whether the learned bidder earns its place in it is measured against a
portfolio of two classic bidders, ``warped + path_time``: the gain any
second start gives, learned or not.

Rows, each with ``improve="none"`` (bids alone) and ``"trade"`` (the
default): by default ``warped``, ``learned`` (the default learned bidder),
``warped + path_time``, ``learned + warped``, ``learned + path_time`` and
all three; ``--rows`` names others, each a bidder or bidders joined by
``+`` (the first is ``bidder``, the rest its ``portfolio``), warped CBBA
always among them as the reference. Columns: median eta, its 10th
percentile, the share of worlds within 1 % of the optimum; the paired
per-world difference against warped CBBA with the same Phase 3 (median,
mean and the one-sided Wilcoxon p-value for "worse than warped"); p95
rounds, the median ratio of messages to warped's on the same world, the
share of worlds where the first bidder's allocation was kept, and median ms
per solve (solves run in a process pool, one thread each).

eta is ``100 D*/D`` against each world's stored proven optimum
(``paper-validation-<n>[-tight].json`` from ``mrta-opt dataset build`` in
``--datasets``); worlds without one are left out and counted. ``--graph``
and ``--drop-prob`` set the communication graph and message loss of every
run (the cost flood of a portfolio runs on the same graph and loss).

Usage (from the project root)::

    python benchmarks/bench_portfolio.py --datasets mrta-datasets
        [--tight-worlds 300] [--loose-worlds 300] [--sizes 5,10,15,20] [--workers 2]
        [--graph ring] [--drop-prob 0.2] [--rows warped,learned+path_time,learned+lstm]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the training package

import mrta_opt
from learning.evaluation import paired_stats
from mrta_opt._script_args import GRAPHS, count, int_list, probability
from mrta_opt.batch import Job, run_jobs

DEFAULT_ROWS = ("warped", "learned", "warped+path_time", "learned+warped", "learned+path_time",
                "learned+warped+path_time")  # fmt: skip
IMPROVE = ("none", "trade")

Rows = tuple[tuple[str, dict[str, Any]], ...]


def parse_rows(specs: str | tuple[str, ...]) -> Rows:
    """``(label, solve options)`` per row from ``"a,b+c"`` specs, warped CBBA's row first."""
    names = specs.split(",") if isinstance(specs, str) else list(specs)
    rows: list[tuple[str, dict[str, Any]]] = [("warped", {"bidder": "warped"})]
    for spec in names:
        parts = [part.strip() for part in spec.split("+")]
        if not all(parts):
            raise SystemExit(f"bench_portfolio: --rows: {spec!r} has an empty bidder name")
        label = " + ".join(parts)
        if label != "warped" and label not in dict(rows):
            opts: dict[str, Any] = {"bidder": parts[0]}
            if len(parts) > 1:
                opts["portfolio"] = parts[1:]
            rows.append((label, opts))
    return tuple(rows)


ROWS = parse_rows(DEFAULT_ROWS)


def solve_all(problems: list, workers: int, network: dict[str, Any] | None = None,
              rows: Rows = ROWS) -> dict[tuple[str, str], list]:  # fmt: skip
    """Every row's solutions, keyed by (row, improve); ``network``: graph and loss options."""
    keys = [(label, imp) for label, _ in rows for imp in IMPROVE]
    opts = {(label, imp): dict(o, improve=imp, max_iterations=100, **(network or {}))
            for label, o in rows for imp in IMPROVE}  # fmt: skip
    jobs = [Job(p, "cbba", opts[key]) for key in keys for p in problems]
    out: dict[tuple[str, str], list] = {key: [None] * len(problems) for key in keys}
    for res in run_jobs(jobs, workers=workers):
        key, k = keys[res.index // len(problems)], res.index % len(problems)
        out[key][k] = res.solution
    return out


def table(sols: dict[tuple[str, str], list], ref: list[float], rows_run: Rows = ROWS
          ) -> list[list[str]]:  # fmt: skip
    rows = []
    for imp in IMPROVE:
        warped = sols[("warped", imp)]
        eta_w = np.array([s.percent_optimality(r) for s, r in zip(warped, ref)])
        msgs_w = np.array([s.messages for s in warped], dtype=float)
        for label, _ in rows_run:
            run = sols[(label, imp)]
            eta = np.array([s.percent_optimality(r) for s, r in zip(run, ref)])
            d = eta - eta_w
            paired = paired_stats(eta, eta_w) if label != "warped" else None
            kept = [s.info.get("portfolio_choice") for s in run]
            first = f"{np.mean([k == 0 for k in kept]) * 100:.0f}" if kept[0] is not None else "-"
            rows.append([
                label, imp,
                f"{np.median(eta):.2f}", f"{np.percentile(eta, 10):.2f}",
                f"{np.mean(eta >= 99.0) * 100:.0f}",
                "-" if paired is None else f"{paired['median']:+.2f}",
                "-" if paired is None else f"{np.mean(d):+.2f}",
                "-" if paired is None else f"{paired['p_worse']:.3f}",
                f"{np.percentile([s.iterations for s in run], 95):.0f}",
                f"{np.median(np.array([s.messages for s in run]) / msgs_w):.2f}",
                first,
                f"{np.median([1000 * s.runtime_s for s in run]):.1f}",
            ])  # fmt: skip
    return rows


HEADER = ["method", "improve", "eta med", "eta p10", "≤1 % of opt (%)", "Δ med", "Δ mean",
          "p(worse)", "rounds p95", "msgs / warped", "first kept (%)", "ms med"]  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--datasets", default="mrta-datasets", help="solved validation datasets")
    ap.add_argument("--tight-worlds", type=count(0), default=300, help="tight worlds per size")
    ap.add_argument("--loose-worlds", type=count(0), default=300, help="loose worlds per size")
    ap.add_argument("--sizes", default="5,10,15,20", type=int_list("swarm sizes"),
                    help="swarm sizes")  # fmt: skip
    ap.add_argument("--workers", type=count(1), default=2, help="process-pool size")
    ap.add_argument("--graph", default="complete", choices=GRAPHS,
                    help="communication graph of every run")  # fmt: skip
    ap.add_argument("--drop-prob", type=probability, default=0.0,
                    help="message loss of every run (loss seed 0)")  # fmt: skip
    ap.add_argument("--rows", default=",".join(DEFAULT_ROWS),
                    help="comma-separated rows, each a bidder or bidders joined by +")  # fmt: skip
    args = ap.parse_args(argv)
    rows_run = parse_rows(args.rows)
    try:
        for _, opts in rows_run:
            for name in [opts["bidder"], *opts.get("portfolio", [])]:
                mrta_opt.bidders.make_bidder(name)
    except mrta_opt.MrtaError as exc:
        print(f"bench_portfolio: --rows: {exc}", file=sys.stderr)
        return 2
    if not Path(args.datasets).is_dir():
        print(f"bench_portfolio: --datasets {args.datasets}: not a folder of solved validation "
              "sets (build them with `mrta-opt dataset build`)", file=sys.stderr)  # fmt: skip
        return 2
    given = sys.argv[1:] if argv is None else argv
    print("python benchmarks/bench_portfolio.py " + " ".join(given))
    for capacity, n_worlds in (("tight", args.tight_worlds), ("loose", args.loose_worlds)):
        if n_worlds <= 0:
            continue
        for n_a in args.sizes:
            suffix = "-tight" if capacity == "tight" else ""
            path = Path(args.datasets) / f"paper-validation-{n_a}{suffix}.json"
            if not path.exists():
                print(f"\n(skipped: {path} missing; build it with `mrta-opt dataset build`)")
                continue
            ds = mrta_opt.load(path)
            pairs = [(p, r) for p, r in zip(ds.problems[:n_worlds], ds.optimal_costs[:n_worlds])
                     if r is not None]  # fmt: skip
            unproven = min(n_worlds, len(ds)) - len(pairs)
            t0 = time.perf_counter()
            network: dict[str, Any] = {"graph": args.graph}
            if args.drop_prob > 0:
                network.update(drop_prob=args.drop_prob, seed=0)
            sols = solve_all([p for p, _ in pairs], args.workers, network, rows_run)
            rows = table(sols, [r for _, r in pairs], rows_run)
            print(f"\n## {n_a} agents, {capacity}: {len(pairs)} worlds of {path.name} "
                  f"({unproven} without a proven optimum left out), "
                  f"{time.perf_counter() - t0:.0f} s\n")  # fmt: skip
            print("| " + " | ".join(HEADER) + " |")
            print("|" + "---|" * len(HEADER))
            for row in rows:
                print("| " + " | ".join(row) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
