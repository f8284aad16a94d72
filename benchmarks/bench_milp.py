"""Time to proven optimality: formulation x backend x swarm size, loose and tight.

Prints, per capacity policy and swarm size (paper validation distribution:
N_t uniform in [2 N_u, 4 N_u]), the median / p95 / max seconds of every
``backend:formulation`` configuration, how many worlds it proved optimal
within the cap, and the ratio of its median to the PuLP/CBC + MTZ baseline;
then the LP and LP+cuts gaps to the optimum; then larger single loose
instances. ``--config-worlds`` runs a slow configuration on the first worlds
only (the table says how many). Timings are wall clock on a shared machine:
rerun before trusting small differences.

    python benchmarks/bench_milp.py --worlds 10 --sizes 5,10,15,20
    python benchmarks/bench_milp.py --capacity tight --sizes 10,15,20 --worlds 50 \
        --configs highs:sp,highs:load,highs:dfj,pulp:mtz \
        --config-worlds highs:load=10,highs:dfj=5,pulp:mtz=5 --no-gaps --large ''
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import numpy as np
from tabulate import tabulate

from mrta_opt import lower_bound, solve
from mrta_opt._script_args import (
    comma_items,
    count,
    int_list,
    milp_configs,
    names,
    run_or_refuse,
    seconds,
)
from mrta_opt.worlds import random_problem, validation_set

BASELINE = "pulp:mtz"


def _run(p, config, cap):
    backend, _, formulation = config.partition(":")
    t0 = time.perf_counter()
    s = solve(p, "milp", backend=backend, formulation=formulation, time_limit=cap, threads=1)
    return time.perf_counter() - t0, s


def _entries(text: str, what: str) -> list[str]:
    """A comma list that may be empty (``''``: none); an empty entry is refused."""
    if not text.strip():
        return []
    try:
        return comma_items(text, what)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None


def _config_worlds(text: str) -> dict[str, int]:
    """``CONFIG=N,...`` (or nothing) as ``{CONFIG: N}``."""
    out: dict[str, int] = {}
    for item in _entries(text, "CONFIG=N entries"):
        config, sep, n = item.partition("=")
        if not sep:
            raise argparse.ArgumentTypeError(f"{item!r} is not CONFIG=N")
        out[milp_configs(config)[0]] = count(0)(n)
    return out


def _large(text: str) -> list[tuple[int, int]]:
    """``AxT,...`` (or nothing) as ``[(agents, tasks), ...]``."""
    out = []
    for item in _entries(text, "AGENTSxTASKS sizes"):
        a, sep, t = item.partition("x")
        if not sep:
            raise argparse.ArgumentTypeError(f"{item!r} is not AGENTSxTASKS")
        out.append((count(1)(a), count(1)(t)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--worlds", type=count(1), default=10, help="worlds per swarm size")
    ap.add_argument("--sizes", default="5,10,15,20", type=int_list("agent counts"),
                    help="agent counts")  # fmt: skip
    ap.add_argument("--capacity", default="loose,tight",
                    type=names("capacity policies", ("loose", "tight")))  # fmt: skip
    ap.add_argument(
        "--configs",
        default="highs:dfj,highs:load,highs:flow,highs:mtz,pyomo:dfj,cvxpy:dfj,pulp:dfj,pulp:mtz",
        type=milp_configs,
        help="backend:formulation list (formulation 'auto' allowed; scip:dfj is SCIP's "
        "branch-and-cut); pulp:mtz is the baseline",
    )
    ap.add_argument(
        "--config-worlds",
        default="",
        type=_config_worlds,
        help="CONFIG=N,...: run CONFIG on the first N worlds of each row only",
    )
    ap.add_argument("--no-gaps", action="store_true", help="skip the root-gap table")
    ap.add_argument("--cap", type=seconds, default=60.0, help="time limit per solve (s)")
    ap.add_argument("--large", default="50x200,100x400", type=_large,
                    help="single loose instances, or ''")  # fmt: skip
    ap.add_argument("--large-cap", type=seconds, default=120.0)
    args = ap.parse_args(argv)
    return run_or_refuse(ap, _tables, args, argv)


def _tables(args: argparse.Namespace, argv: list[str] | None) -> int:
    configs = args.configs
    limit = args.config_worlds
    print("command: python benchmarks/bench_milp.py " + " ".join(argv or sys.argv[1:]))
    rows, gaps = [], []
    for cap_policy in args.capacity:
        for n_a in args.sizes:
            worlds = validation_set(n_a, args.worlds, capacity=cap_policy)
            times: dict[str, list[float]] = {c: [] for c in configs}
            outs: dict[str, int] = {c: 0 for c in configs}
            best: list[float | None] = [None] * len(worlds)
            for k, p in enumerate(worlds):
                for c in configs:
                    if k >= limit.get(c, len(worlds)):
                        continue
                    t, s = _run(p, c, args.cap)
                    times[c].append(t)
                    if s.status != "optimal":
                        outs[c] += 1
                    elif best[k] is None or s.cost < best[k]:
                        best[k] = s.cost
                    print(f"  {cap_policy} {n_a}x{p.n_tasks} {c}: {s.status} {t:.2f}s",
                          file=sys.stderr, flush=True)
            base = statistics.median(times[BASELINE]) if BASELINE in times else None
            for c in configs:
                med = statistics.median(times[c])
                n = len(times[c])
                rows.append([cap_policy, n_a, c, n, f"{med:.2f}",
                             f"{float(np.percentile(times[c], 95)):.2f}", f"{max(times[c]):.2f}",
                             f"{n - outs[c]}/{n}", "-" if base is None else f"{med / base:.3f}"])
            lp, cuts = [], []
            for p, opt in zip(worlds, best):
                if args.no_gaps:
                    break
                if opt:
                    lp.append(100 * (opt - lower_bound(p, "lp", formulation="dfj")) / opt)
                    cuts.append(100 * (opt - lower_bound(p, "lp+cuts", formulation="dfj")) / opt)
            if lp:
                gaps.append([cap_policy, n_a, f"{statistics.median(lp):.2f}", f"{max(lp):.2f}",
                             f"{statistics.median(cuts):.2f}", f"{max(cuts):.2f}"])
    print(f"\nseconds to proven optimality, up to {args.worlds} worlds per row, cap {args.cap:g} s;"
          f" proven = optimal within the cap; ratio = median / median of {BASELINE}")
    print(tabulate(rows, headers=["capacity", "agents", "backend:formulation", "worlds",
                                  "median s", "p95 s", "max s", "proven", "ratio"],
                   tablefmt="github"))
    if gaps:
        print("\nroot gaps to the optimum (%), dfj LP and LP + cuts")
        print(tabulate(gaps, headers=["capacity", "agents", "LP median", "LP max",
                                      "LP+cuts median", "LP+cuts max"]))
    if args.large:
        big = []
        for n_a, n_t in args.large:
            spec = f"{n_a}x{n_t}"
            p = random_problem(n_a, n_t, seed=0, capacity="loose")
            t, s = _run(p, "highs:dfj", args.large_cap)
            big.append([spec, "highs:dfj", s.status, f"{t:.1f}", f"{s.cost:.3f}",
                        f"{100 * (s.gap or 0):.4f}"])
        print("\nlarge single instances (loose, seed 0)")
        print(tabulate(big, headers=["size", "config", "status", "seconds", "cost", "gap %"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
