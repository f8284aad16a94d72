"""Learned bidders against classic CBBA and the optimum, on the same worlds.

Tables (each printed with the command that produced it):

1. Paper validation worlds, loose capacity (``paper-validation-<n>.json``) and
   tight capacity (``paper-validation-<n>-tight.json``, ``L_t = ceil(N_t/N_u)+1``),
   solved datasets from ``mrta-opt dataset build`` in ``--datasets``. eta is
   ``100 D*/D`` against each world's proven optimum; unproven worlds are
   counted and left out. Methods: every shipped (or ``--bidders``) learned
   bidder with warping on and off, ``warped``, ``time_discounted`` and
   ``greedy``. Columns: median and p10 eta, p95 rounds, not-converged runs,
   median ms per solve.
   Warping-off rows run until the round cap on most worlds, so
   ``--nowarp-worlds`` may limit them to each set's first worlds; the
   tables below use warping on only.
2. Generalisation to 50 agents x 200 tasks (loose): eta against the
   ``lp+cuts`` lower bound (so a lower bound on the true eta).
3. Message loss: ring graph, ``drop_prob=0.2``, 10 agents.
4. Speed: 20 agents x 80 tasks, every method solved in this process on one
   thread (torch and BLAS), methods interleaved world by world, median ms.

Every table also gives, for each learned row, the paired per-world difference
against warped CBBA (``Δ med``: median of ``eta_learned - eta_warped`` over the
same worlds, in points) and the one-sided Wilcoxon signed-rank p-value for
"learned worse than warped" (``p(worse)``; a size-by-family version with
trade is ``benchmarks/bench_generalise.py``).

Every CBBA row is consensus alone (``improve="none"``): the Phase-3 trade is
measured by ``benchmarks/bench_improve.py``.

Solves run in a process pool of ``--workers`` (one torch / BLAS thread each),
so the ms column is per solve on one thread, with the pool's neighbour busy.

Usage::

    python benchmarks/bench_learned.py --datasets mrta-datasets [--worlds 1000]
        [--tight-worlds 300] [--bidders lstm,nam,learned+path_time] [--workers 2]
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
from mrta_opt import worlds
from mrta_opt._script_args import count, int_list, names
from mrta_opt.batch import Job, run_jobs
from mrta_opt.bidders import make_bidder, shipped_models
from mrta_opt.bidders.shipped import model_aliases

SWARMS = (5, 10, 15, 20)


def _methods(bidders: list[str]) -> list[tuple[str, str, dict[str, Any]]]:
    out: list[tuple[str, str, dict[str, Any]]] = []
    for b in bidders:
        first, *others = (part.strip() for part in b.split("+"))  # "A+B": a portfolio
        opts: dict[str, Any] = {"bidder": first, **({"portfolio": others} if others else {})}
        out.append((f"cbba/{b}", "cbba", opts))
        out.append((f"cbba/{b} nowarp", "cbba", dict(opts, bidder_options={"warp": False})))
    out += [
        ("cbba/warped", "cbba", {"bidder": "warped"}),
        ("cbba/time_discounted", "cbba", {"bidder": "time_discounted"}),
        ("greedy", "greedy", {}),
    ]
    return out


def _run(problems: list, methods: list, workers: int, extra: dict[str, Any] | None = None,
         nowarp_worlds: int | None = None):  # fmt: skip
    """Solutions per method label; ``nowarp`` rows on the first ``nowarp_worlds`` only."""
    jobs, keys = [], []
    out: dict[str, list] = {}
    for label, method, opts in methods:
        o = dict(opts)
        if method == "cbba":
            o.setdefault("max_iterations", 100)
            o.setdefault("improve", "none")
            o.update(extra or {})
        subset = problems
        if label.endswith("nowarp") and nowarp_worlds is not None:
            subset = problems[:nowarp_worlds]
        out[label] = [None] * len(subset)
        for k, p in enumerate(subset):
            jobs.append(Job(p, method, o))
            keys.append((label, k))
    for res in run_jobs(jobs, workers=workers):
        label, k = keys[res.index]
        out[label][k] = res.solution
    return out


def _paired(label: str, sols: list, warped: list | None, ref: list[float | None]) -> list[str]:
    """``Δ med`` and ``p(worse)`` of a learned row against warped on the same worlds."""
    if warped is None or not label.startswith("cbba/") or label in _CLASSIC:
        return ["-", "-"]
    pairs = [(s.percent_optimality(r), w.percent_optimality(r))
             for s, w, r in zip(sols, warped, ref) if r is not None]  # fmt: skip
    stats = paired_stats([a for a, _ in pairs], [b for _, b in pairs])
    return [f"{stats['median']:+.2f}", f"{stats['p_worse']:.3f}"]


_CLASSIC = ("cbba/warped", "cbba/time_discounted")


def _row(label: str, sols: list, ref: list[float | None], warped: list | None = None) -> list[Any]:
    eta = [s.percent_optimality(r) for s, r in zip(sols, ref) if r is not None]
    rounds = [s.iterations for s in sols if s.iterations is not None]
    nc = sum(s.status == "not_converged" for s in sols)
    ms = [1000 * s.runtime_s for s in sols]
    return [
        label,
        f"{np.median(eta):.2f}",
        f"{np.percentile(eta, 10):.2f}",
        f"{np.percentile(rounds, 95):.0f}" if rounds else "-",
        nc if rounds else "-",
        f"{np.median(ms):.1f}",
        *_paired(label, sols, warped, ref),
    ]


def _print(title: str, rows: list[list[Any]]) -> None:
    from tabulate import tabulate

    print(f"\n## {title}\n")
    header = ["method", "eta med", "eta p10", "rounds p95", "not conv", "ms med", "Δ med",
              "p(worse)"]  # fmt: skip
    print(tabulate(rows, headers=header, tablefmt="github"))


def validation_tables(args: argparse.Namespace, methods: list) -> None:
    for capacity, n_worlds in (("loose", args.worlds), ("tight", args.tight_worlds)):
        if n_worlds <= 0:
            continue
        for n_a in args.sizes:
            suffix = "" if capacity == "loose" else "-tight"
            path = Path(args.datasets) / f"paper-validation-{n_a}{suffix}.json"
            if not path.exists():
                print(f"\n(skipped: {path} missing; build it with `mrta-opt dataset build`)")
                continue
            ds = mrta_opt.load(path)
            problems, ref = ds.problems[:n_worlds], list(ds.optimal_costs[:n_worlds])
            unproven = sum(r is None for r in ref)
            t0 = time.perf_counter()
            sols = _run(problems, methods, args.workers, nowarp_worlds=args.nowarp_worlds)
            rows = [_row(label, sols[label], ref, sols["cbba/warped"][: len(sols[label])])
                    for label, _, _ in methods if sols[label]]  # fmt: skip
            nowarp = min(len(problems), args.nowarp_worlds)
            _print(
                f"{n_a} agents, {capacity} capacity: {len(problems)} worlds of {path.name} "
                f"(nowarp rows: the first {nowarp}), "
                f"{unproven} without a proven optimum (left out of eta), "
                f"{time.perf_counter() - t0:.0f} s",
                rows,
            )


def large_table(args: argparse.Namespace, methods: list) -> None:
    n_a, n_t = 50, 200
    problems = [worlds.random_problem(n_a, n_t, seed=50_000 + k, side=100.0)
                for k in range(args.large)]  # fmt: skip
    ref = [mrta_opt.lower_bound(p, "lp+cuts", time_limit=120) for p in problems]
    sols = _run(problems, methods, args.workers)
    rows = [_row(label, sols[label], ref, sols["cbba/warped"]) for label, _, _ in methods]
    _print(f"Generalisation: {n_a} x {n_t}, loose, {args.large} worlds; eta against the "
           "lp+cuts lower bound (a lower bound on the true eta)", rows)  # fmt: skip


def loss_table(args: argparse.Namespace, methods: list) -> None:
    path = Path(args.datasets) / "paper-validation-10.json"
    if not path.exists():
        return
    ds = mrta_opt.load(path)
    n = min(args.loss_worlds, len(ds))
    problems, ref = ds.problems[:n], list(ds.optimal_costs[:n])
    sols = _run(problems, methods, args.workers, {"graph": "ring", "drop_prob": 0.2, "seed": 0})
    rows = [_row(label, sols[label], ref, sols["cbba/warped"]) for label, _, _ in methods]
    _print(f"Message loss: 10 agents, ring graph, drop_prob=0.2, {n} worlds", rows)


def speed_table(args: argparse.Namespace, methods: list) -> None:
    import torch

    torch.set_num_threads(1)
    problems = [worlds.random_problem(20, 80, seed=80_000 + k, capacity=cap)
                for k in range(args.speed_worlds) for cap in ("loose", "tight")]  # fmt: skip
    runs = [(label, method, dict(opts, improve="none") if method == "cbba" else opts)
            for label, method, opts in methods]  # fmt: skip
    ms: dict[str, list[float]] = {label: [] for label, _, _ in runs}
    for p in problems[:2]:  # warm-up: model loading, caches
        for _, method, opts in runs:
            mrta_opt.solve(p, method, **opts)
    for p in problems:
        for label, method, opts in runs:
            t0 = time.perf_counter()
            mrta_opt.solve(p, method, **opts)
            ms[label].append(1000 * (time.perf_counter() - t0))
    tight = np.array([p.capacity_binding for p in problems])
    warped = np.array(ms["cbba/warped"])
    base = {half: np.median(warped[mask]) for half, mask in (("loose", ~tight), ("tight", tight))}
    print(f"\n## Speed: 20 x 80, {len(problems)} worlds (half loose, half tight), one thread, "
          "interleaved\n")  # fmt: skip
    # each half on its own: their times differ about 3x, so a median over both lands wherever
    # the halves meet
    print("| method | ms median loose | x warped loose | ms median tight | x warped tight "
          "| ms p90 |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for label, values in ms.items():
        v = np.array(values)
        loose_ms, tight_ms = np.median(v[~tight]), np.median(v[tight])
        print(f"| {label} | {loose_ms:.1f} | {loose_ms / base['loose']:.2f} | {tight_ms:.1f} "
              f"| {tight_ms / base['tight']:.2f} | {np.percentile(v, 90):.1f} |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--datasets", default="mrta-datasets", help="solved validation datasets")
    ap.add_argument("--worlds", type=count(0), default=1000, help="loose worlds per swarm size")
    ap.add_argument("--tight-worlds", type=count(0), default=300, help="tight worlds per size")
    ap.add_argument("--sizes", default="5,10,15,20", type=int_list("swarm sizes"),
                    help="swarm sizes")  # fmt: skip
    ap.add_argument("--bidders", type=names("bidders"),
                    help="learned bidders (default: every shipped model); "
                    "A+B is a portfolio of A and B (solve(..., bidder=A, portfolio=[B]))")
    ap.add_argument("--large", type=count(0), default=5, help="50 x 200 worlds (0: skip)")
    ap.add_argument("--loss-worlds", type=count(0), default=300,
                    help="worlds of the message-loss row")  # fmt: skip
    ap.add_argument("--workers", type=count(1), default=2, help="process-pool size")
    ap.add_argument("--nowarp-worlds", type=count(0), default=1000,
                    help="worlds per set for the warping-off rows (run to the cap)")  # fmt: skip
    ap.add_argument("--speed-worlds", type=count(0), default=20,
                    help="20 x 80 worlds per capacity in the speed table (0: skip)")  # fmt: skip
    args = ap.parse_args(argv)
    reads_sets = max(args.worlds, args.tight_worlds, args.nowarp_worlds, args.loss_worlds) > 0
    if reads_sets and not Path(args.datasets).is_dir():
        print(f"bench_learned: --datasets {args.datasets}: not a folder of solved validation "
              "sets (build them with `mrta-opt dataset build`, or set the world counts to 0)",
              file=sys.stderr)  # fmt: skip
        return 2
    args.sizes = tuple(args.sizes)
    aliases = model_aliases()  # another name for a shipped model: one row each
    bidders = args.bidders or [n for n in shipped_models() if n not in aliases]
    for spec in bidders:  # a name, a .pt path, or A+B; refused by name before any run
        for name in spec.split("+"):
            try:
                make_bidder(name)
            except mrta_opt.MrtaError as exc:
                ap.error(f"--bidders {spec}: {exc}")
    print("command: python " + " ".join(sys.argv))
    print(f"learned bidders: {', '.join(bidders) or 'none shipped'}")
    methods = _methods(bidders)
    validation_tables(args, methods)
    warped_only = [m for m in methods if not m[0].endswith("nowarp")]  # nowarp runs to the cap
    if args.large:
        large_table(args, warped_only)
    if args.loss_worlds:
        loss_table(args, warped_only)
    if args.speed_worlds:
        speed_table(args, warped_only)
    return 0


if __name__ == "__main__":
    sys.exit(main())
