"""Phase 3 benchmark: ``improve`` after CBBA, against proven optima.

Prints (and the command that produced them):

1. Quality per capacity (loose: the paper's validation worlds; tight:
   ``L_t = ceil(N_t/N_u) + 1``) and swarm size, complete graph, warped
   bidder, one row per Phase-3 configuration (:data:`CONFIGS`; the ablation
   of pair trades, cycles/chains and neighbourhood search): median eta
   ``100 * D* / D``, the share of worlds within 1 % of the optimum
   (``D <= 1.01 D*``), p10 eta, the median ratio of Phase-3 messages to
   CBBA's own, and the median ms of the whole solve.
2. Graphs: the same on ring and geometric graphs (reliable links).
3. Quality against a message budget (``improve_messages`` as a fraction of
   each world's CBBA messages).
4. Speed: median ms of a 20 x 80 world (loose and tight), each configuration.

Optima come from solved datasets ``<datasets>/paper-validation-<n>[-tight].json``
when present, else the same worlds (``worlds.validation_set``) are solved with
``milp`` (``--time-limit`` s each) through ``dataset_builder.build_dataset``
into ``--cache`` (resumable). Worlds without a proven optimum are skipped and
counted in the table's heading.

Usage::

    python benchmarks/bench_improve.py --cache /tmp/cache --worlds 100 [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

import mrta_opt
from mrta_opt import worlds
from mrta_opt._script_args import count, int_list, names, seconds
from mrta_opt.dataset_builder import build_dataset
from mrta_opt.dataset_cache import read_record

SWARMS = (5, 10, 15, 20)
WITHIN = 1.01  # "within 1 %": D <= 1.01 D*
CONFIGS: dict[str, dict[str, Any]] = {
    "none": {"improve": "none"},
    "pairs": {"improve": "trade", "improve_options": {"chains": False}},
    "pairs+chains": {"improve": "trade"},
    "pairs+search": {"improve": "search", "improve_options": {"chains": False}},
    "pairs+chains+search": {"improve": "search"},
}
BUDGETS = (0.05, 0.1, 0.25, 0.5, 1.0, 2.0)

# the flags' converters: each value is checked when the command line is read
sizes = int_list("swarm sizes")
capacities = names("capacity policies", ("loose", "tight"))
configs = names("Phase-3 configurations", CONFIGS)


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def _med(values: list[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def optima(
    n_agents: int,
    n_worlds: int,
    capacity: str,
    datasets: Path | None,
    cache: Path,
    time_limit: float = 60.0,
) -> tuple[list, list, str]:
    """The first ``n_worlds`` validation worlds, those with proven optima, and the source."""
    name = f"paper-validation-{n_agents}" + ("" if capacity == "loose" else f"-{capacity}")
    if datasets is not None and (datasets / f"{name}.json").exists():
        ds = mrta_opt.load(datasets / f"{name}.json")
        pairs = [(p, c) for p, c in zip(ds.problems[:n_worlds], ds.optimal_costs) if c is not None]
        return [p for p, _ in pairs], [c for _, c in pairs], f"{name}.json"
    problems = worlds.validation_set(n_agents, n_worlds, capacity=capacity)
    if datasets is not None and (datasets / name / "worlds").is_dir():
        pairs = []
        for k, p in enumerate(problems):
            rec = read_record(datasets / name / "worlds" / f"{k:06d}.json", p)
            if rec is not None and rec[0].status == "optimal":
                pairs.append((p, rec[0].cost))
        return [p for p, _ in pairs], [c for _, c in pairs], f"records of {datasets / name}"
    ds = build_dataset(
        name,
        problems,
        cache_dir=cache,
        workers=1,
        progress=False,
        options={"time_limit": time_limit},
    )
    pairs = [(p, c) for p, c in zip(ds.problems, ds.optimal_costs) if c is not None]
    return [p for p, _ in pairs], [c for _, c in pairs], f"milp {time_limit:g} s (cache {cache})"


def run(problems: list, options: dict[str, Any], **extra: Any) -> list:
    """``solve(p, "cbba", **options)`` on every world, seeded by its index."""
    return [mrta_opt.solve(p, "cbba", seed=k, **options, **extra) for k, p in enumerate(problems)]


def summary(sols: list, opts: list[float]) -> dict[str, float]:
    """Median eta, share within 1 %, p10 eta, message ratio (median), ms (median)."""
    eta = [s.percent_optimality(o) for s, o in zip(sols, opts)]
    within = [s.cost <= WITHIN * o + 1e-9 for s, o in zip(sols, opts)]
    extra = [s.info.get("improve_messages", 0) for s in sols]
    cbba = [s.info.get("consensus_messages", s.messages) for s in sols]
    return {
        "median": _med(eta),
        "within": 100.0 * float(np.mean(within)) if within else float("nan"),
        "p10": _pct(eta, 10),
        "ratio": _med([e / c if c else 0.0 for e, c in zip(extra, cbba)]),
        "ms": _med([1000 * s.runtime_s for s in sols]),
    }


HEADER = (
    f"| {'config':<20} | {'eta med':>7} | {'within 1 %':>10} | {'eta p10':>7} "
    f"| {'msgs/CBBA':>9} | {'ms med':>7} |\n|{'-' * 22}|{'-' * 9}|{'-' * 12}|{'-' * 9}"
    f"|{'-' * 11}|{'-' * 9}|"
)


def _line(label: str, r: dict[str, float]) -> str:
    return (
        f"| {label:<20} | {r['median']:7.2f} | {r['within']:9.0f}% | {r['p10']:7.2f} "
        f"| {r['ratio']:9.2f} | {r['ms']:7.1f} |"
    )


def quality_table(
    capacity: str,
    swarms: tuple[int, ...],
    n_worlds: dict[int, int],
    configs: list[str],
    args: argparse.Namespace,
    graph: str = "complete",
) -> None:
    print(f"\n## {capacity} capacity, {graph} graph, reliable links, warped bidder\n")
    for n_a in swarms:
        if n_worlds.get(n_a, 0) <= 0:
            continue
        problems, opts, source = optima(
            n_a, n_worlds[n_a], capacity, args.datasets, args.cache, args.time_limit
        )
        print(f"### {n_a} agents: {len(problems)} of {n_worlds[n_a]} worlds proven, {source}\n")
        print(HEADER)
        for name in configs:
            print(_line(name, summary(run(problems, CONFIGS[name], graph=graph), opts)))
        print()


def budget_table(
    capacity: str, n_a: int, n_worlds: int, configs: list[str], args: argparse.Namespace
) -> None:
    problems, opts, source = optima(
        n_a, n_worlds, capacity, args.datasets, args.cache, args.time_limit
    )
    print(
        f"\n## Message budget: {capacity} {n_a} agents, {len(problems)} worlds ({source}); "
        "improve_messages = fraction x the world's CBBA messages\n"
    )
    print(
        f"| {'config':<20} | {'budget':>6} | {'eta med':>7} | {'within 1 %':>10} "
        f"| {'msgs/CBBA':>9} |"
    )
    print(f"|{'-' * 22}|{'-' * 8}|{'-' * 9}|{'-' * 12}|{'-' * 11}|")
    base = run(problems, CONFIGS["none"])
    for name in configs:
        for frac in BUDGETS:
            sols = [
                mrta_opt.solve(
                    p, "cbba", seed=k, improve_messages=int(frac * b.messages), **CONFIGS[name]
                )
                for k, (p, b) in enumerate(zip(problems, base))
            ]
            r = summary(sols, opts)
            print(
                f"| {name:<20} | {frac:6.2f} | {r['median']:7.2f} | {r['within']:9.0f}% "
                f"| {r['ratio']:9.2f} |"
            )


def speed_table(repeats: int, configs: list[str]) -> None:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"\n## Speed: {repeats} worlds of 20 x 80, complete graph, median over worlds of the "
        f"best of 3 runs (1 with search) after a warm-up run, load average at start {load:.1f}\n"
    )
    print("| capacity | " + " | ".join(configs) + " |")
    print("|---|" + "---|" * len(configs))
    for capacity in ("loose", "tight"):
        ms: dict[str, list[float]] = {c: [] for c in configs}
        for k in range(repeats):
            p = worlds.random_problem(20, 80, seed=2000 + k, capacity=capacity)
            for c in configs:
                mrta_opt.solve(p, "cbba", **CONFIGS[c])
                best = np.inf
                for _ in range(1 if "search" in c else 3):
                    t = time.perf_counter()
                    mrta_opt.solve(p, "cbba", **CONFIGS[c])
                    best = min(best, time.perf_counter() - t)
                ms[c].append(1000 * best)
        print(f"| {capacity} | " + " | ".join(f"{_med(ms[c]):.1f}" for c in configs) + " |")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--worlds", type=count(0), default=100, help="worlds per size (quality)")
    parser.add_argument(
        "--tight-worlds",
        default=None,
        type=int_list("worlds per size", minimum=0),
        help="worlds per size for tight capacity, e.g. '100,100,50,50' (0 skips a size), or one "
        "count for every size",
    )
    parser.add_argument("--sizes", default=",".join(map(str, SWARMS)), type=sizes)
    parser.add_argument("--capacities", default="loose,tight", type=capacities)
    parser.add_argument("--configs", default=",".join(CONFIGS), type=configs,
                        help="comma list of CONFIGS")  # fmt: skip
    parser.add_argument("--graph-worlds", type=count(0), default=50)
    parser.add_argument("--graph-sizes", default="10", type=sizes)
    parser.add_argument("--graph-configs", default="none,pairs+chains,pairs+chains+search",
                        type=configs)  # fmt: skip
    parser.add_argument("--budget-worlds", type=count(0), default=50)
    parser.add_argument("--budget-size", type=count(1), default=10)
    parser.add_argument("--budget-configs", default="pairs+chains,pairs+chains+search",
                        type=configs)  # fmt: skip
    parser.add_argument("--speed-repeats", type=count(0), default=10)
    parser.add_argument("--datasets", type=Path, default=None, help="folder of solved datasets")
    parser.add_argument("--cache", type=Path, default=Path("bench-improve-cache"))
    parser.add_argument("--time-limit", type=seconds, default=60.0, help="milp s per world")
    parser.add_argument("--quick", action="store_true", help="small settings (smoke run)")
    args = parser.parse_args(argv)
    if args.tight_worlds is not None and len(args.tight_worlds) == 1:
        args.tight_worlds = args.tight_worlds * len(args.sizes)
    if args.tight_worlds is not None and len(args.tight_worlds) != len(args.sizes):
        parser.error(f"--tight-worlds gives {len(args.tight_worlds)} counts for "
                     f"{len(args.sizes)} sizes; give one per size, or one for all")  # fmt: skip
    if args.quick:
        args.worlds, args.graph_worlds, args.budget_worlds, args.speed_repeats = 4, 3, 3, 1
        args.sizes, args.graph_sizes, args.budget_size, args.tight_worlds = [5], [5], 5, None
    print("# Phase 3 benchmark")
    print(
        "command: python " + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    )
    swarms = tuple(args.sizes)
    for capacity in args.capacities:
        n_worlds = {n: args.worlds for n in swarms}
        if capacity == "tight" and args.tight_worlds:
            n_worlds.update(zip(swarms, args.tight_worlds))
        quality_table(capacity, swarms, n_worlds, args.configs, args)
    if args.graph_worlds > 0:
        gs = tuple(args.graph_sizes)
        for graph in ("ring", "geometric"):
            for capacity in args.capacities:
                quality_table(
                    capacity, gs, dict.fromkeys(gs, args.graph_worlds), args.graph_configs, args,
                    graph,
                )  # fmt: skip
    if args.budget_worlds > 0:
        for capacity in args.capacities:
            budget_table(capacity, args.budget_size, args.budget_worlds, args.budget_configs, args)
    if args.speed_repeats > 0:
        speed_table(args.speed_repeats, args.configs)


if __name__ == "__main__":
    main()
