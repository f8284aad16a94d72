"""Does a learned bidder do no harm? Warped CBBA against one learned model, size x family.

For each world family (``mrta_opt.worlds.family_set``: ``uniform``,
``clustered``, ``rectangular``), swarm size and capacity, both bidders solve
the same worlds with ``solve(p, "cbba", improve="trade")``: the allocation
before Phase 3 is *bids alone*, after it *bids + trade*. The columns are the
paired per-world differences ``eta_learned - eta_warped`` in eta points: the
median, the 10th percentile, the share of worlds where the learned cost is
within 1 % of warped's (or better), and the one-sided Wilcoxon signed-rank
p-value for "learned worse than warped" (small p: harm).

eta is ``100 * ref / cost``. The reference ``ref`` of a world is its MILP
optimum when the MILP proves it within ``--milp-limit`` seconds, else the
``lp+cuts`` lower bound (:func:`mrta_opt.lower_bound`; eta is then a lower
bound on the true eta, and the pair's difference keeps its sign). The
``ref`` column says which: ``opt``, ``lb`` or ``opt k/n`` (k worlds proven).

Usage (from the project root)::

    python benchmarks/bench_generalise.py --model lstm-team [--worlds 30]
        [--sizes 5,10,15,20,30,50] [--families uniform,clustered,rectangular]
        [--capacities loose,tight] [--milp-limit 20] [--workers 2]

``--model`` is a shipped model's name or a ``.pt`` path.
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
from mrta_opt.batch import Job, run_jobs

FAMILIES = ("uniform", "clustered", "rectangular")
SIZES = (5, 10, 15, 20, 30, 50)


def reference(problem: mrta_opt.Problem, milp_limit: float) -> tuple[float, bool]:
    """``(ref, proven)``: the MILP optimum when proven within the limit, else ``lp+cuts``."""
    if milp_limit > 0:
        s = mrta_opt.solve(problem, "milp", time_limit=milp_limit)
        if s.status == "optimal" and s.cost > 0:
            return float(s.cost), True
    return float(mrta_opt.lower_bound(problem, "lp+cuts", time_limit=max(milp_limit, 1.0))), False


def _ref_label(proven: list[bool]) -> str:
    k, n = sum(proven), len(proven)
    return "opt" if k == n else "lb" if k == 0 else f"opt {k}/{n}"


def _eta(ref: float, cost: float) -> float:
    return 100.0 if cost <= 0 else 100.0 * ref / cost


def row(problems: list, model: str, milp_limit: float, workers: int) -> dict[str, Any]:
    """The paired statistics of one (family, size, capacity) cell."""
    refs = [reference(p, milp_limit) for p in problems]
    opts = {"max_iterations": 100, "improve": "trade"}
    jobs = [Job(p, "cbba", dict(opts, bidder=b)) for b in ("warped", model) for p in problems]
    sols: list[Any] = [None] * len(jobs)
    for res in run_jobs(jobs, workers=workers):
        sols[res.index] = res.solution
    n = len(problems)
    etas: dict[str, dict[str, list[float]]] = {"bids": {}, "trade": {}}
    for name, part in (("warped", sols[:n]), ("learned", sols[n:])):
        ref = [r for r, _ in refs]
        etas["bids"][name] = [_eta(r, s.info["cost_before_improve"]) for r, s in zip(ref, part)]
        etas["trade"][name] = [_eta(r, s.cost) for r, s in zip(ref, part)]
    out: dict[str, Any] = {"worlds": n, "ref": _ref_label([pr for _, pr in refs])}
    for figure, e in etas.items():
        out[figure] = paired_stats(e["learned"], e["warped"])
        out[figure]["warped"] = float(np.median(e["warped"]))
    return out


def _cells(stats: dict[str, float]) -> list[str]:
    return [f"{stats['warped']:.2f}", f"{stats['median']:+.2f}", f"{stats['p10']:+.2f}",
            f"{100 * stats['within_1pct']:.0f}", f"{stats['p_worse']:.3f}"]  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--model", required=True, help="a shipped learned model's name or a .pt path")
    ap.add_argument("--worlds", type=int, default=30, help="worlds per cell")
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)))
    ap.add_argument("--families", default=",".join(FAMILIES))
    ap.add_argument("--capacities", default="loose,tight")
    ap.add_argument("--milp-limit", type=float, default=20.0,
                    help="seconds for the MILP reference (0: lp+cuts only)")  # fmt: skip
    ap.add_argument("--workers", type=int, default=2, help="process-pool size for the solves")
    args = ap.parse_args(argv)
    shown = sys.argv if argv is None else ["benchmarks/bench_generalise.py", *argv]
    print("command: python " + " ".join(shown))
    print(f"model: {args.model}; {args.worlds} worlds per row; Δ = eta learned - eta warped "
          "(points), paired per world; p(worse): one-sided Wilcoxon\n")  # fmt: skip
    header = ["family", "agents", "capacity", "worlds", "ref"]
    for figure in ("bids", "bids+trade"):
        header += [f"{figure} warped med", "Δ med", "Δ p10", "≤1% (%)", "p(worse)"]
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    t0 = time.perf_counter()
    for family in args.families.split(","):
        for n_agents in (int(s) for s in args.sizes.split(",")):
            for capacity in args.capacities.split(","):
                problems = worlds.family_set(family, n_agents, args.worlds, capacity=capacity)
                r = row(problems, args.model, args.milp_limit, args.workers)
                cells = [family, str(n_agents), capacity, str(r["worlds"]), r["ref"],
                         *_cells(r["bids"]), *_cells(r["trade"])]  # fmt: skip
                print("| " + " | ".join(cells) + " |", flush=True)
    print(f"\n{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
