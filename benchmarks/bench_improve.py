"""Phase 3 benchmark (issue 12): ``improve = none / route / trade`` after CBBA.

Prints three tables (and the command that produced them):

1. Quality per capacity (loose: the paper's validation worlds; tight:
   ``L_t = ceil(N_t/N_u) + 1``) and swarm size, complete graph, per bidder:
   median and 10th-percentile eta ``100 * D* / D``, extra rounds and extra
   messages of Phase 3 (medians), the median ratio of the extra messages to
   CBBA's own, and the median ms of the whole solve; centralised
   ``improve_routes`` on the consensus routes is the reference row.
2. Graphs and message loss: ``trade`` on complete, ring and geometric graphs,
   ``drop_prob`` 0 and 0.2, against ``none`` on the same graph.
3. Speed: median ms of a 20 x 80 world (loose and tight), ``none`` vs ``trade``.

Optima come from solved datasets ``<datasets>/paper-validation-<n>[-tight].json``
when present (worlds without a proven optimum are skipped), else the same
worlds (``worlds.validation_set``) are solved with ``milp`` through
``dataset_builder.build_dataset`` into ``--cache`` (resumable).

Usage::

    python benchmarks/bench_improve.py --datasets /work/data --worlds 300 [--quick]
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
from mrta_opt.dataset_builder import _read_record, build_dataset
from mrta_opt.heuristics.local_search import improve_routes

SWARMS = (5, 10, 15, 20)
MODES = ("none", "route", "trade")


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def _med(values: list[float]) -> float:
    return float(statistics.median(values)) if values else float("nan")


def optima(
    n_agents: int, n_worlds: int, capacity: str, datasets: Path | None, cache: Path
) -> tuple[list, list, str]:
    """``n_worlds`` worlds with proven optima, and where they came from."""
    name = f"paper-validation-{n_agents}" + ("" if capacity == "loose" else f"-{capacity}")
    if datasets is not None and (datasets / f"{name}.json").exists():
        ds = mrta_opt.load(datasets / f"{name}.json")
        pairs = [(p, c) for p, c in zip(ds.problems, ds.optimal_costs) if c is not None]
        if len(pairs) >= n_worlds:
            pairs = pairs[:n_worlds]
            return [p for p, _ in pairs], [c for _, c in pairs], f"{name}.json"
    problems = worlds.validation_set(n_agents, n_worlds, capacity=capacity)
    if datasets is not None and (datasets / name / "worlds").is_dir():
        # a build still running: read its finished records (read only)
        pairs = []
        for k, p in enumerate(problems):
            rec = _read_record(datasets / name / "worlds" / f"{k:06d}.json", p)
            if rec is not None and rec[0].status == "optimal":
                pairs.append((p, rec[0].cost))
        if len(pairs) >= min(n_worlds, 50):
            src = f"{len(pairs)} finished records of {datasets / name}"
            return [p for p, _ in pairs], [c for _, c in pairs], src
    ds = build_dataset(
        name, problems, cache_dir=cache, workers=1, progress=False, options={"time_limit": 60}
    )
    pairs = [(p, c) for p, c in zip(ds.problems, ds.optimal_costs) if c is not None]
    return [p for p, _ in pairs], [c for _, c in pairs], f"milp (cache {cache / name})"


def _row(label: str, sols: list, opts: list[float], base_msgs: list[int] | None) -> str:
    eta = [s.percent_optimality(o) for s, o in zip(sols, opts)]
    rounds = [s.info.get("improve_rounds", 0) for s in sols]
    extra = [s.info.get("improve_messages", 0) for s in sols]
    cbba = [s.info.get("consensus_messages", s.messages) for s in sols]
    ratio = [e / c if c else 0.0 for e, c in zip(extra, cbba)]
    ms = [1000 * s.runtime_s for s in sols]
    return (
        f"{label:<22} {_med(eta):8.2f} {_pct(eta, 10):8.2f} {_med(rounds):7.1f} "
        f"{_med(extra):8.0f} {_med(cbba):8.0f} {_med(ratio):6.2f} {_pct(ratio, 90):6.2f} "
        f"{_med(ms):8.2f}"
    )


HEADER = (
    f"{'run':<22} {'eta med':>8} {'eta p10':>8} {'+rounds':>7} {'+msgs':>8} {'cbba msg':>8} "
    f"{'ratio':>6} {'r p90':>6} {'ms med':>8}"
)


def quality_table(
    capacity: str,
    swarms: tuple[int, ...],
    n_worlds: int,
    bidders: tuple[str, ...],
    datasets: Path | None,
    cache: Path,
) -> None:
    print(
        f"\n## Quality: {capacity} capacity, complete graph, reliable links "
        f"(+rounds/+msgs: Phase 3 only, medians; ratio: +msgs / CBBA's messages, median "
        "and p90)\n"
    )
    for n_a in swarms:
        problems, opts, source = optima(n_a, n_worlds, capacity, datasets, cache)
        print(f"### {n_a} agents: {len(problems)} worlds, optima from {source}\n")
        print(HEADER)
        print("-" * len(HEADER))
        for bidder in bidders:
            base = None
            for mode in MODES:
                sols = [mrta_opt.solve(p, "cbba", bidder=bidder, improve=mode) for p in problems]
                print(_row(f"{bidder}/{mode}", sols, opts, None))
                if mode == "none":
                    base = sols
            assert base is not None
            ref_eta, ref_ms = [], []
            for p, s, o in zip(problems, base, opts):
                t = time.perf_counter()
                r = improve_routes(p, s.routes)
                ref_ms.append(1000 * (time.perf_counter() - t + s.runtime_s))
                ref_eta.append(100 * o / p.total_cost(r) if p.total_cost(r) > 0 else 100.0)
            print(
                f"{bidder + '/central LS':<22} {_med(ref_eta):8.2f} {_pct(ref_eta, 10):8.2f} "
                f"{'-':>7} {'-':>8} {'-':>8} {'-':>6} {'-':>6} {_med(ref_ms):8.2f}"
            )
        print()


def graph_table(
    capacity: str, swarms: tuple[int, ...], n_worlds: int, datasets: Path | None, cache: Path
) -> None:
    print(
        f"\n## Graphs and message loss: warped bidder, {capacity} capacity, "
        "trade vs none on the same graph\n"
    )
    head = HEADER + f" {'capped':>6}"
    for n_a in swarms:
        problems, opts, source = optima(n_a, n_worlds, capacity, datasets, cache)
        print(f"### {n_a} agents: {len(problems)} worlds, optima from {source}\n")
        print(head)
        print("-" * len(head))
        for graph in ("complete", "ring", "geometric"):
            for drop in (0.0, 0.2):
                for mode in ("none", "trade"):
                    sols = [
                        mrta_opt.solve(
                            p,
                            "cbba",
                            graph=graph,
                            drop_prob=drop,
                            seed=k,
                            improve=mode,
                            max_iterations=1000,
                        )
                        for k, p in enumerate(problems)
                    ]
                    capped = sum(s.info.get("improve_status") == "round_cap" for s in sols)
                    label = f"{graph} d={drop:g} {mode}"
                    print(
                        _row(label, sols, opts, None) + f" {capped if mode != 'none' else '-':>6}"
                    )
        print()


def speed_table(repeats: int) -> None:
    print(f"\n## Speed: 20 x 80 worlds, complete graph, median of {repeats} (second run timed)\n")
    head = f"{'capacity':<9} {'none ms':>8} {'route ms':>9} {'trade ms':>9} {'trades':>7}"
    head += f" {'target':>7}"
    print(head)
    print("-" * len(head))
    for capacity in ("loose", "tight"):
        ms: dict[str, list[float]] = {m: [] for m in MODES}
        trades = []
        for k in range(repeats):
            p = worlds.random_problem(20, 80, seed=2000 + k, capacity=capacity)
            for mode in MODES:
                mrta_opt.solve(p, "cbba", improve=mode)
                t = time.perf_counter()
                s = mrta_opt.solve(p, "cbba", improve=mode)
                ms[mode].append(1000 * (time.perf_counter() - t))
                if mode == "trade":
                    trades.append(s.info["trades"])
        print(
            f"{capacity:<9} {_med(ms['none']):8.1f} {_med(ms['route']):9.1f} "
            f"{_med(ms['trade']):9.1f} {_med(trades):7.1f} {'50':>7}"
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--worlds", type=int, default=300, help="worlds per size (quality)")
    parser.add_argument(
        "--tight-worlds",
        default=None,
        help="worlds per size for tight capacity, e.g. '300,300,60,0' (0 skips a size; "
        "default: --worlds)",
    )
    parser.add_argument("--graph-worlds", type=int, default=100)
    parser.add_argument("--graph-sizes", default="10,20")
    parser.add_argument("--speed-repeats", type=int, default=20)
    parser.add_argument("--datasets", type=Path, default=None, help="folder of solved datasets")
    parser.add_argument("--cache", type=Path, default=Path("bench-improve-cache"))
    parser.add_argument("--sizes", default=",".join(map(str, SWARMS)))
    parser.add_argument("--capacities", default="loose,tight")
    parser.add_argument("--bidders", default="warped", help="comma list, e.g. warped,lstm")
    parser.add_argument("--no-graphs", action="store_true")
    parser.add_argument("--no-speed", action="store_true")
    parser.add_argument("--quick", action="store_true", help="small settings (smoke run)")
    args = parser.parse_args(argv)
    if args.quick:
        args.worlds, args.graph_worlds, args.speed_repeats = 5, 3, 2
        args.sizes, args.graph_sizes, args.tight_worlds = "5,10", "5", None
    print("# Phase 3 benchmark (improve = none / route / trade)")
    print(
        "command: python " + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])])
    )
    swarms = tuple(int(n) for n in args.sizes.split(",") if n)
    bidders = tuple(b for b in args.bidders.split(",") if b)
    tight_n = (
        dict(zip(swarms, (int(x) for x in args.tight_worlds.split(","))))
        if args.tight_worlds
        else {}
    )
    for capacity in args.capacities.split(","):
        if capacity == "tight" and tight_n:
            for n_a in swarms:
                if tight_n.get(n_a, args.worlds) == 0:  # 0: skip this size
                    continue
                quality_table(
                    capacity, (n_a,), tight_n.get(n_a, args.worlds), bidders, args.datasets,
                    args.cache,
                )  # fmt: skip
        else:
            quality_table(capacity, swarms, args.worlds, bidders, args.datasets, args.cache)
    if not args.no_graphs and args.graph_worlds > 0:
        gs = tuple(int(n) for n in args.graph_sizes.split(",") if n)
        for capacity in args.capacities.split(","):
            graph_table(capacity, gs, args.graph_worlds, args.datasets, args.cache)
    if not args.no_speed:
        speed_table(args.speed_repeats)


if __name__ == "__main__":
    main()
