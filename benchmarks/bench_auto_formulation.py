"""Which formulation ``"auto"`` should pick on a binding capacity: dfj vs load.

For each swarm size and capacity rule, solves the first ``--worlds`` worlds of
``validation_set(n, K)`` with every ``backend:formulation`` config
(``threads=1``, one solve at a time, ``--cap`` seconds each) and prints the
median / max seconds and the timeouts per cell, plus a per-world "winner"
count. Capacity rules (``c = ceil(N_t / N_u)``): ``tight`` = c + 1, ``c+2``, ``2c``,
``3c``, ``nt-1`` = N_t - 1. Timings are wall clock on a shared machine.

    python benchmarks/bench_auto_formulation.py --sizes 10 --worlds 8
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time

from tabulate import tabulate

from mrta_opt import Problem, solve
from mrta_opt._script_args import count, int_list, milp_configs, names, run_or_refuse, seconds
from mrta_opt.worlds import validation_set

RULES = {
    "tight": lambda c, nt: c + 1,
    "c+2": lambda c, nt: c + 2,
    "2c": lambda c, nt: 2 * c,
    "3c": lambda c, nt: 3 * c,
    "nt-1": lambda c, nt: nt - 1,
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="10,20", type=int_list("agent counts"), help="agent counts")
    ap.add_argument("--worlds", type=count(1), default=8, help="worlds per cell")
    ap.add_argument("--rules", default=",".join(RULES), type=names("capacity rules", RULES),
                    help="capacity rules")  # fmt: skip
    ap.add_argument("--configs", default="highs:dfj,highs:load", type=milp_configs,
                    help="BACKEND:FORMULATION, comma-separated")  # fmt: skip
    ap.add_argument("--cap", type=seconds, default=60.0, help="time limit per solve (s)")
    args = ap.parse_args(argv)
    return run_or_refuse(ap, _run, args, argv)


def _run(args: argparse.Namespace, argv: list[str] | None) -> int:
    configs = args.configs
    print("command: python benchmarks/bench_auto_formulation.py " + " ".join(argv or sys.argv[1:]))
    rows = []
    for n_a in args.sizes:
        worlds = validation_set(n_a, args.worlds)
        for rule in args.rules:
            times = {c: [] for c in configs}
            outs = dict.fromkeys(configs, 0)
            wins = dict.fromkeys(configs, 0)
            caps = []
            for base in worlds:
                c = math.ceil(base.n_tasks / base.n_agents)
                cap = RULES[rule](c, base.n_tasks)
                caps.append(cap)
                p = Problem(base.agents, base.tasks, capacity=cap)
                got = {}
                for cfg in configs:
                    backend, _, formulation = cfg.partition(":")
                    t0 = time.perf_counter()
                    s = solve(p, "milp", backend=backend, formulation=formulation,
                              time_limit=args.cap, threads=1)
                    t = time.perf_counter() - t0
                    times[cfg].append(t)
                    outs[cfg] += s.status != "optimal"
                    got[cfg] = t if s.status == "optimal" else math.inf
                    print(f"  {n_a}x{p.n_tasks} L={cap} ({rule}) {cfg}: {s.status} {t:.2f}s "
                          f"{s.info.get('formulation')}", file=sys.stderr, flush=True)
                wins[min(got, key=got.get)] += 1
            for cfg in configs:
                rows.append([n_a, rule, f"{min(caps)}-{max(caps)}", len(worlds), cfg,
                             f"{statistics.median(times[cfg]):.2f}", f"{max(times[cfg]):.2f}",
                             outs[cfg], wins[cfg]])
    print(tabulate(rows, headers=["agents", "capacity", "L range", "worlds", "config",
                                  "median s", "max s", "timeouts", "fastest"],
                   tablefmt="github"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
