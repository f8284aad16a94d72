"""Dynamic missions: warm / partial-reset / cold re-allocation after each event, eta against milp.

For each swarm size and capacity (``validation_set(n, capacity=...)``), the
first ``--worlds`` worlds each run the five standard events
(:func:`mrta_opt.dynamic.standard_events`: a task done, 10 % new tasks, a
failure, a join, 10 % new tasks again) under every policy. Per event and
policy it prints the median eta against the new problem's milp optimum
(``--time-limit`` seconds; ``proven`` counts the optima proven), the share
of events within 1 % of it, the median rounds and messages, and warm's
ratios to cold. A second pass repeats the warm run on a ring with
``--drop`` message loss and counts tasks lost or duplicated (always 0:
every allocation is verified).

    python benchmarks/bench_dynamic.py --sizes 10,20 --capacities loose,tight --worlds 20
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time

import pandas as pd
from tabulate import tabulate

import mrta_opt
from mrta_opt._script_args import GRAPHS, count, int_list, names, probability, seconds
from mrta_opt.dynamic import POLICIES, simulate, standard_events
from mrta_opt.files import atomic_write_text, check_output_path
from mrta_opt.worlds import validation_set

TARGET_ETA = {"loose": 0.99, "tight": 0.97}


#: the capacity policies the command offers
CAPACITIES = ("loose", "tight")


def run(sizes, capacities, worlds, policies, time_limit, graph, drop, robust):
    frames = []
    for n in sizes:
        for cap in capacities:
            for w, p in enumerate(validation_set(n, capacity=cap)[:worlds]):
                t = simulate(
                    p,
                    standard_events(p, seed=w),
                    policies=policies,
                    milp_options={"time_limit": time_limit, "threads": 1},
                    world=w,
                    seed=w,
                    graph=graph,
                )
                t["agents"], t["capacity"], t["pass"] = n, cap, "main"
                frames.append(t)
                if robust:
                    r = simulate(
                        p, standard_events(p, seed=w), policies=("warm", "partial_reset"),
                        reference=False, world=w, seed=w, graph="ring", drop_prob=drop,
                    )  # fmt: skip
                    r["agents"], r["capacity"], r["pass"] = n, cap, "ring+drop"
                    frames.append(r)
    return pd.concat(frames, ignore_index=True)


def summarise(df: pd.DataFrame) -> pd.DataFrame:
    main = df[(df["pass"] == "main") & df["error"].isna()]
    rows = []
    keys = ["agents", "capacity", "step", "event"]
    for key, g in main.groupby(keys, sort=True):
        cold = g[g["policy"] == "cold"]
        for pol, h in g.groupby("policy", sort=False):
            row = dict(zip(keys, key))
            row.update(
                policy=pol,
                n=len(h),
                proven=int(h["proven"].sum()),
                eta_med=h["eta"].median(),
                within_1pct=(h["eta"] >= 0.99).mean(),
                rounds=h["rounds"].median(),
                messages=h["messages"].median(),
            )
            if len(cold) and pol != "cold":
                row["d_eta_vs_cold"] = 100 * (h["eta"].median() - cold["eta"].median())
                row["msg_ratio"] = h["messages"].median() / cold["messages"].median()
                row["round_ratio"] = h["rounds"].median() / cold["rounds"].median()
            rows.append(row)
    return pd.DataFrame(rows)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="10,20", type=int_list("agent counts"), help="agent counts")
    ap.add_argument("--capacities", default="loose,tight",
                    type=names("capacity policies", CAPACITIES))  # fmt: skip
    ap.add_argument("--worlds", type=count(1), default=100, help="worlds per cell")
    ap.add_argument("--policies", default="warm,partial_reset,cold",
                    type=names("policies", POLICIES))  # fmt: skip
    ap.add_argument("--time-limit", type=seconds, default=30.0, help="milp seconds per problem")
    ap.add_argument("--graph", default="complete", choices=GRAPHS)
    ap.add_argument("--drop", type=probability, default=0.2, help="message loss of the ring pass")
    ap.add_argument("--no-robust", action="store_true", help="skip the ring + loss pass")
    ap.add_argument("--csv", default=None, help="write every row here")
    a = ap.parse_args(argv)
    if a.csv:  # checked before the run, not after it (a FIFO there would block the write)
        try:
            check_output_path(a.csv)
        except mrta_opt.MrtaError as exc:
            print(f"bench_dynamic: --csv: {exc}", file=sys.stderr)
            return 2
    t0 = time.perf_counter()
    df = run(a.sizes, a.capacities, a.worlds, tuple(a.policies), a.time_limit, a.graph, a.drop,
             not a.no_robust)  # fmt: skip
    if a.csv:
        atomic_write_text(a.csv, df.to_csv(index=False))
    print("$ python benchmarks/bench_dynamic.py " + " ".join(argv or sys.argv[1:]))
    s = summarise(df)
    print(tabulate(s, headers="keys", tablefmt="github", floatfmt=".3f", showindex=False))
    print()
    for (n, cap), g in s.groupby(["agents", "capacity"]):
        warm = g[g["policy"] == "warm"]
        print(
            f"{n} agents {cap}: warm median eta >= {TARGET_ETA[cap]:.0%} after every event: "
            f"{bool((warm['eta_med'] >= TARGET_ETA[cap]).all())}; within 0.3 pt of cold: "
            f"{bool((warm['d_eta_vs_cold'] >= -0.3).all())}; messages <= 50 % of cold: "
            f"{bool((warm['msg_ratio'] <= 0.5).all())}; rounds <= 50 %: "
            f"{bool((warm['round_ratio'] <= 0.5).all())}"
        )
    main_rows = df[df["pass"] == "main"]
    ok = main_rows[main_rows["error"].isna()]
    print(f"events within 1 % (warm): {statistics.mean(ok[ok.policy == 'warm'].eta >= 0.99):.1%}")
    print(f"refused events: {int(main_rows['error'].notna().sum())}")
    print(f"tasks lost or duplicated: {int(df['lost'].fillna(0).sum())} in {len(df)} rows "
          f"(ring + drop {a.drop}: {int((df['pass'] == 'ring+drop').sum())} rows)")  # fmt: skip
    print(f"wall {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
