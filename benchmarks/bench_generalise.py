"""Does a learned bidder do no harm? Warped CBBA against learned models, size x family.

For each world family (``mrta_opt.worlds.family_set``: ``uniform``,
``clustered``, ``rectangular``, ``depot``), swarm size and capacity, both bidders solve
the same worlds with ``solve(p, "cbba", improve="trade")``: the allocation
before Phase 3 is *bids alone*, after it *bids + trade*. The columns are the
paired per-world differences ``eta_learned - eta_warped`` in eta points: the
median, the 10th percentile, the share of worlds where the learned cost is
within 1 % of warped's (or better), and the one-sided Wilcoxon signed-rank
p-value for "learned worse than warped" (small p: harm). The last column is
the share of worlds where warped CBBA + trade already reaches the reference:
where that is the optimum, no bidder can gain there, so a share of half or
more caps the median Δ after trade at 0.

eta is ``100 * ref / cost``. The reference ``ref`` of a world is its MILP
optimum when the MILP proves it within ``--milp-limit`` seconds, else the
``lp+cuts`` lower bound (:func:`mrta_opt.lower_bound`; eta is then a lower
bound on the true eta, and the pair's difference keeps its sign). Where
the ``lp+cuts`` LP does not finish within that time either, the reference
is the weaker ``assignment`` bound. The ``ref`` column says which: ``opt``,
``lb`` or ``opt k/n`` (k worlds proven), with ``asg m`` where m worlds fell
back to the assignment bound.

``--validation DIR`` runs the paper's validation sets instead (the solved
datasets ``paper-validation-<n>.json`` and ``paper-validation-<n>-tight.json``
of ``mrta-opt dataset build`` in ``DIR``; family ``paper``, 5-20 agents, the
first ``--worlds`` loose and ``--tight-worlds`` tight worlds of each): the
reference is each world's stored proven optimum, and worlds without one are
left out and counted.

Usage (from the project root)::

    python benchmarks/bench_generalise.py --model lstm-team [--worlds 30]
        [--sizes 5,10,15,20,30,50] [--families uniform,clustered,rectangular,depot]
        [--capacities loose,tight] [--milp-limit 20] [--workers 2]

    python benchmarks/bench_generalise.py --model learned --validation mrta-datasets
        [--worlds 1000] [--tight-worlds 300] [--sizes 5,10,15,20]

``--portfolio B1+B2`` runs every model with those bidders beside it
(``solve(p, "cbba", bidder=model, portfolio=[B1, B2])``, bids alone and
with trade solved separately); warped CBBA stays alone.

``--model`` is a shipped model's name or a ``.pt`` path, or several of them,
comma-separated: each is then compared with the same warped CBBA solves on
the same worlds and references, one row per model (the first column names
it), so that models are compared side by side in one run.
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
from mrta_opt._script_args import count, int_list, names, seconds
from mrta_opt.batch import Job, run_jobs
from mrta_opt.bidders import make_bidder

SIZES = (5, 10, 15, 20, 30, 50)


def references(
    problems: list[mrta_opt.Problem], milp_limit: float, workers: int
) -> list[tuple[float, str]]:
    """Per world ``(ref, kind)``: the MILP optimum when proven within the limit
    (``"opt"``), else the ``lp+cuts`` bound (``"lb"``), or the assignment bound
    where that LP does not finish in time (``"asg"``); MILPs solved in the pool."""
    out: list[tuple[float, str] | None] = [None] * len(problems)
    if milp_limit > 0:
        jobs = [Job(p, "milp", {"time_limit": milp_limit}) for p in problems]
        for res in run_jobs(jobs, workers=workers):
            s = res.solution
            if s is not None and s.status == "optimal" and s.cost > 0:
                out[res.index] = (float(s.cost), "opt")
    for k, p in enumerate(problems):
        if out[k] is None:
            try:
                bound = mrta_opt.lower_bound(p, "lp+cuts", time_limit=max(milp_limit, 1.0))
                out[k] = (float(bound), "lb")
            except mrta_opt.MrtaError:  # the LP did not finish in time
                out[k] = (float(mrta_opt.lower_bound(p, "assignment")), "asg")
    return [r for r in out if r is not None]


def validation_cells(folder: Path, sizes: list[int], n_loose: int, n_tight: int):
    """``(capacity, n_agents, problems, refs, unproven)`` of the solved validation sets."""
    from mrta_opt.io import load

    for n_agents in sizes:
        for capacity, n in (("loose", n_loose), ("tight", n_tight)):
            name = f"paper-validation-{n_agents}{'-tight' if capacity == 'tight' else ''}"
            ds = load(folder / f"{name}.json")
            pairs = [(p, c) for p, c in zip(ds.problems[:n], ds.optimal_costs[:n])]
            proven = [(p, float(c)) for p, c in pairs if c is not None and c > 0]
            yield (capacity, n_agents, [p for p, _ in proven], [(c, "opt") for _, c in proven],
                   len(pairs) - len(proven))  # fmt: skip


#: eta at or above this is at the reference (the optimum: nothing left to gain)
AT_REF = 100.0 - 1e-6


def _ref_label(kinds: list[str]) -> str:
    k, n, asg = kinds.count("opt"), len(kinds), kinds.count("asg")
    label = "opt" if k == n else "lb" if k == 0 else f"opt {k}/{n}"
    return label + (f", asg {asg}" if asg else "")


def _eta(ref: float, cost: float) -> float:
    return 100.0 if cost <= 0 else 100.0 * ref / cost


def rows(problems: list, models: list[str], refs: list[tuple[float, str]], workers: int,
         portfolio: list[str] | None = None) -> dict[str, dict[str, Any]]:  # fmt: skip
    """The paired statistics of one (family, size, capacity) cell, per model: every model
    against the same warped CBBA solves and references. With ``portfolio``, each model
    runs with those bidders beside it (``solve(..., portfolio=...)``), solved once with
    bids alone and once with trade, since the run a portfolio keeps after trade need
    not be the one it would keep before."""
    opts = {"max_iterations": 100, "improve": "trade"}
    runs = [("warped", "trade", {"bidder": "warped"})]
    for m in models:
        if portfolio:
            runs += [(m, imp, {"bidder": m, "portfolio": portfolio}) for imp in ("none", "trade")]
        else:
            runs.append((m, "trade", {"bidder": m}))
    jobs = [Job(p, "cbba", dict(opts, improve=imp, **o)) for _, imp, o in runs for p in problems]
    sols: list[Any] = [None] * len(jobs)
    for res in run_jobs(jobs, workers=workers):
        sols[res.index] = res.solution
    n = len(problems)
    ref = [r for r, _ in refs]
    part = {(b, imp): sols[k * n:(k + 1) * n] for k, (b, imp, _) in enumerate(runs)}
    bids, trade = {}, {}
    for b in ["warped", *models]:
        if (b, "none") in part:  # a portfolio, solved with bids alone
            costs = [s.cost for s in part[(b, "none")]]
        else:  # one run: its allocation before Phase 3
            costs = [s.info["cost_before_improve"] for s in part[(b, "trade")]]
        bids[b] = [_eta(r, c) for r, c in zip(ref, costs)]
        trade[b] = [_eta(r, s.cost) for r, s in zip(ref, part[(b, "trade")])]
    out: dict[str, dict[str, Any]] = {}
    for model in models:
        cell: dict[str, Any] = {"worlds": n, "ref": _ref_label([kind for _, kind in refs])}
        for figure, e in (("bids", bids), ("trade", trade)):
            cell[figure] = paired_stats(e[model], e["warped"])
            cell[figure]["warped"] = float(np.median(e["warped"]))
        cell["warped_at_ref"] = float(np.mean([eta >= AT_REF for eta in trade["warped"]]))
        out[model] = cell
    return out


def _cells(stats: dict[str, float]) -> list[str]:
    return [f"{stats['warped']:.2f}", f"{stats['median']:+.2f}", f"{stats['p10']:+.2f}",
            f"{100 * stats['within_1pct']:.0f}", f"{stats['p_worse']:.3f}"]  # fmt: skip


def _print_rows(family: str, n_agents: int, capacity: str, cell: dict[str, dict[str, Any]],
                named: bool) -> None:  # fmt: skip
    """One table row per model (led by the model's name where several are compared)."""
    for model, r in cell.items():
        at_ref = f"{100 * r['warped_at_ref']:.0f}"
        cells = [*([model] if named else []), family, str(n_agents), capacity, str(r["worlds"]),
                 r["ref"], *_cells(r["bids"]), *_cells(r["trade"]), at_ref]  # fmt: skip
        print("| " + " | ".join(cells) + " |", flush=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--model", required=True, type=names("models"),
                    help="a shipped learned model's name or a .pt path; several, comma-separated, "
                         "are compared side by side on the same worlds")  # fmt: skip
    ap.add_argument("--portfolio",
                    help="bidders each model runs beside it (solve's portfolio=), '+'-separated, "
                         "e.g. time_discounted or warped+time_discounted")  # fmt: skip
    ap.add_argument("--worlds", type=count(1), default=30, help="worlds per cell")
    ap.add_argument("--sizes", default=",".join(map(str, SIZES)), type=int_list("swarm sizes"))
    ap.add_argument("--families", default=",".join(worlds.WORLD_FAMILIES),
                    type=names("world families", worlds.WORLD_FAMILIES))  # fmt: skip
    ap.add_argument("--capacities", default="loose,tight",
                    type=names("capacity policies", ("loose", "tight")))  # fmt: skip
    ap.add_argument("--milp-limit", type=seconds, default=20.0,
                    help="seconds for the MILP reference (0: lp+cuts only)")  # fmt: skip
    ap.add_argument("--workers", type=count(1), default=2, help="process-pool size for the solves")
    ap.add_argument("--validation", type=Path,
                    help="folder of the solved paper validation sets (instead of families)")
    ap.add_argument("--tight-worlds", type=count(0), default=300,
                    help="tight worlds per size with --validation")  # fmt: skip
    args = ap.parse_args(argv)
    models = args.model
    if len(set(models)) != len(models):
        ap.error(f"--model must name distinct models, got {','.join(models)!r}")
    named = len(models) > 1
    portfolio = [b for b in (args.portfolio or "").split("+") if b] or None
    for bidder in [*models, *(portfolio or [])]:  # a name or a .pt path, refused by name first
        try:
            make_bidder(bidder)
        except mrta_opt.MrtaError as exc:
            ap.error(f"{bidder}: {exc}")
    shown = sys.argv if argv is None else ["benchmarks/bench_generalise.py", *argv]
    print("command: python " + " ".join(shown))
    per_row = (f"the first {args.worlds} loose and {args.tight_worlds} tight worlds of each "
               "validation set" if args.validation is not None else f"{args.worlds} worlds per row")
    beside = f" with portfolio={portfolio}" if portfolio else ""
    print(f"model: {','.join(models)}{beside}; {per_row}; Δ = eta learned - eta warped "
          "(points), paired per world; p(worse): one-sided Wilcoxon\n")  # fmt: skip
    header = [*(["model"] if named else []), "family", "agents", "capacity", "worlds", "ref"]
    for figure in ("bids", "bids+trade"):
        header += [f"{figure} warped med", "Δ med", "Δ p10", "≤1% (%)", "p(worse)"]
    header.append("warped+trade at ref (%)")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    t0 = time.perf_counter()
    sizes = args.sizes
    if args.validation is not None:
        unproven = 0
        for capacity, n_agents, problems, refs, missing in validation_cells(
            args.validation, sizes, args.worlds, args.tight_worlds
        ):
            unproven += missing
            cell = rows(problems, models, refs, args.workers, portfolio)
            _print_rows("paper", n_agents, capacity, cell, named)
        print(f"\nworlds without a proven optimum (left out): {unproven}")
    else:
        for family in args.families:
            for n_agents in sizes:
                for capacity in args.capacities:
                    problems = worlds.family_set(family, n_agents, args.worlds, capacity=capacity)
                    refs = references(problems, args.milp_limit, args.workers)
                    cell = rows(problems, models, refs, args.workers, portfolio)
                    _print_rows(family, n_agents, capacity, cell, named)
    print(f"\n{time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
