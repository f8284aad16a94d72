"""CBBA benchmark: quality and convergence per bidder, scaling, communication graphs.

Prints three tables (and the command that produced them):

1. Paper validation distribution (5, 10, 15, 20 agents, 2-4 tasks per agent,
   loose capacity): per bidder and swarm size, median and 10th-percentile
   percent optimality ``100 * D* / D``, iterations (median, 95th percentile),
   not-converged runs and median runtime, side by side with centralised
   ``greedy``. Optimal costs come from solved datasets
   (``<datasets>/paper-validation-<n>.json``, see ``mrta_opt.dataset_builder``) when
   present, else from ``solve(p, "milp")`` on the fly (``bruteforce`` for at
   most 11 tasks when no MILP is registered).
2. Scaling: median runtime of the default bidder on a complete graph (loose
   capacity) from 5 x 20 to 100 x 400, against the targets.
3. Graphs: complete vs line vs random geometric (smallest connecting radius):
   iterations and messages, median over the same worlds.

Usage::

    python benchmarks/bench_cbba.py [--worlds 100] [--datasets DIR] [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import mrta_opt
from mrta_opt import worlds
from mrta_opt._script_args import count, int_list, names
from mrta_opt.algorithms import methods
from mrta_opt.bidders import available_bidders, make_bidder
from mrta_opt.errors import MrtaError

SWARMS = (5, 10, 15, 20)
SCALING = ((5, 20), (10, 40), (20, 80), (50, 200), (100, 400))
TARGETS_S = {(20, 80): 0.020, (100, 400): 0.5}


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def _optima(
    n_agents: int, n_worlds: int, datasets: Path | None, capacity: str = "loose"
) -> tuple[list, list, str]:
    if datasets is not None:
        suffix = "" if capacity == "loose" else f"-{capacity}"
        path = datasets / f"paper-validation-{n_agents}{suffix}.json"
        if path.exists():
            ds = mrta_opt.load(path)
            if len(ds) >= n_worlds and all(c is not None for c in ds.optimal_costs[:n_worlds]):
                return ds.problems[:n_worlds], list(ds.optimal_costs[:n_worlds]), path.name
    problems = worlds.validation_set(n_agents, n_worlds, capacity=capacity)
    exact = "milp" if "milp" in methods() else "bruteforce"
    costs = []
    for p in problems:
        s = mrta_opt.solve(p, exact)
        if s.status != "optimal":
            raise RuntimeError(f"{exact} did not prove optimality on a {p}")
        costs.append(s.cost)
    return problems, costs, f"solve(p, {exact!r})"


def quality_table(
    n_worlds: int,
    datasets: Path | None,
    bidders: tuple[str, ...],
    capacity: str = "loose",
    swarms: tuple[int, ...] = SWARMS,
) -> None:
    print(
        f"\n## Quality and convergence: paper validation worlds, {capacity} capacity, "
        f"complete graph, {n_worlds} worlds per swarm size, max_iterations=100\n"
    )
    header = (
        f"{'agents':>6} {'method':<20} {'eta med':>8} {'eta p10':>8} {'it med':>7} "
        f"{'it p95':>7} {'not conv':>8} {'ms med':>8} {'vs greedy':>9}"
    )
    print(header)
    print("-" * len(header))
    for n_a in swarms:
        problems, optima, source = _optima(n_a, n_worlds, datasets, capacity)
        greedy_eta = []
        rows = []
        for name in ("greedy", *bidders):
            eta, its, ms, nc = [], [], [], 0
            for p, opt in zip(problems, optima):
                if name == "greedy":
                    s = mrta_opt.solve(p, "greedy")
                else:
                    s = mrta_opt.solve(p, "cbba", bidder=name, max_iterations=100, improve="none")
                    its.append(s.iterations)
                    nc += s.status == "not_converged"
                eta.append(s.percent_optimality(opt))
                ms.append(1000 * s.runtime_s)
            if name == "greedy":
                greedy_eta = eta
            rows.append((name, eta, its, ms, nc))
        for name, eta, its, ms, nc in rows:
            label = name if name == "greedy" else f"cbba/{name}"
            ratio = statistics.median(eta) / statistics.median(greedy_eta)
            it_med = f"{statistics.median(its):7.1f}" if its else f"{'-':>7}"
            it_p95 = f"{_pct(its, 95):7.1f}" if its else f"{'-':>7}"
            print(
                f"{n_a:>6} {label:<20} {statistics.median(eta):8.2f} {_pct(eta, 10):8.2f} "
                f"{it_med} {it_p95} {nc if its else '-':>8} {statistics.median(ms):8.2f} "
                f"{ratio:9.3f}"
            )
        print(f"{'':>6} (optima from {source})")


def scaling_table(repeats: int, max_size: tuple[int, int]) -> None:
    print(
        f"\n## Scaling: default bidder, complete graph, loose capacity, median of {repeats} "
        "worlds (each solved twice, the second run timed)\n"
    )
    header = (
        f"{'agents':>6} {'tasks':>6} {'cbba ms':>9} {'greedy ms':>10} {'ratio':>7} "
        f"{'iters':>6} {'target ms':>10} {'met':>4}"
    )
    print(header)
    print("-" * len(header))
    for n_a, n_t in SCALING:
        if n_a * n_t > max_size[0] * max_size[1]:
            continue
        c_ms, g_ms, its = [], [], []
        for k in range(repeats):
            p = worlds.random_problem(n_a, n_t, seed=1000 + k, capacity="loose")
            mrta_opt.solve(p, "cbba", improve="none")  # warm caches (distance matrices)
            t = time.perf_counter()
            s = mrta_opt.solve(p, "cbba", improve="none")
            c_ms.append(1000 * (time.perf_counter() - t))
            its.append(s.iterations)
            t = time.perf_counter()
            mrta_opt.solve(p, "greedy")
            g_ms.append(1000 * (time.perf_counter() - t))
        c, g = statistics.median(c_ms), statistics.median(g_ms)
        target = TARGETS_S.get((n_a, n_t))
        met = "-" if target is None else ("yes" if c <= 1000 * target else "no")
        tgt = "-" if target is None else f"{1000 * target:.0f}"
        print(
            f"{n_a:>6} {n_t:>6} {c:9.1f} {g:10.1f} {c / g:7.2f} {statistics.median(its):6.1f} "
            f"{tgt:>10} {met:>4}"
        )


def graph_table(n_worlds: int) -> None:
    print(
        f"\n## Communication graphs: default bidder, paper validation worlds, "
        f"{n_worlds} worlds per size, medians\n"
    )
    header = (
        f"{'agents':>6} {'graph':<10} {'diameter':>8} {'iters':>6} {'it p95':>7} "
        f"{'messages':>9} {'not conv':>8} {'same as complete':>17}"
    )
    print(header)
    print("-" * len(header))
    for n_a in (10, 20):
        problems = worlds.validation_set(n_a, n_worlds)
        base = [mrta_opt.solve(p, "cbba", improve="none").routes for p in problems]
        for graph in ("complete", "line", "geometric"):
            its, msgs, diam, nc, same = [], [], [], 0, 0
            for p, b in zip(problems, base):
                s = mrta_opt.solve(p, "cbba", graph=graph, max_iterations=1000, improve="none")
                its.append(s.iterations)
                msgs.append(s.messages)
                diam.append(s.info["diameter"])
                nc += s.status == "not_converged"
                same += s.routes == b
            print(
                f"{n_a:>6} {graph:<10} {statistics.median(diam):8.1f} "
                f"{statistics.median(its):6.1f} {_pct(its, 95):7.1f} "
                f"{statistics.median(msgs):9.0f} {nc:>8} {same:>12}/{len(problems)}"
            )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--worlds", type=count(1), default=100, help="worlds per swarm size")
    parser.add_argument("--scaling-repeats", type=count(1), default=5)
    parser.add_argument("--graph-worlds", type=count(1), default=30)
    parser.add_argument(
        "--datasets",
        type=Path,
        default=None,
        help="folder holding paper-validation-<n>.json solved datasets",
    )
    parser.add_argument(
        "--bidders", default=",".join(available_bidders()), type=names("bidders")
    )
    parser.add_argument(
        "--capacity",
        choices=["loose", "tight"],
        default="loose",
        help="capacity policy of the quality table (tight: ceil(N_t/N_u) + 1)",
    )
    parser.add_argument(
        "--sizes",
        default=",".join(map(str, SWARMS)),
        type=int_list("swarm sizes"),
        help="swarm sizes of the quality table",
    )
    parser.add_argument("--no-scaling", action="store_true", help="skip the scaling table")
    parser.add_argument("--no-graphs", action="store_true", help="skip the graph table")
    parser.add_argument("--quick", action="store_true", help="small settings (smoke run)")
    args = parser.parse_args(argv)
    for bidder in args.bidders:  # a name or a .pt path, refused by name before any run
        try:
            make_bidder(bidder)
        except MrtaError as exc:
            parser.error(f"--bidders: {exc}")
    if args.quick:
        args.worlds, args.scaling_repeats, args.graph_worlds = 5, 1, 3
    print("# CBBA benchmark")
    print(
        "command: python " + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    )
    quality_table(args.worlds, args.datasets, tuple(args.bidders), args.capacity,
                  tuple(args.sizes))  # fmt: skip
    if not args.no_scaling:
        scaling_table(args.scaling_repeats, (100, 400) if not args.quick else (20, 80))
    if not args.no_graphs:
        graph_table(args.graph_worlds)


if __name__ == "__main__":
    main()
