"""Ship a trained bidder: ``python -m learning.ship RUN_DIR NAME --datasets DIR``.

Copies ``RUN_DIR/best.pt`` to ``mrta_opt/models/NAME.pt`` and writes
``NAME.json``: the run's record (config, data, seed, wall time, commit, the
held-out evaluation it was selected on) plus

- ``evaluation``: median / p10 eta, p95 rounds and not-converged runs on the
  first ``--worlds`` worlds of each solved validation set in ``--datasets``
  (loose and tight, 5 to 20 agents), beside warped CBBA on the same worlds;
- ``check``: the costs and eta on 20 fixed validation worlds, which the test
  suite reproduces exactly (inference is deterministic).

Both measure consensus alone (``improve="none"``): the bidder, not Phase 3.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

import mrta_opt
from mrta_opt import worlds
from mrta_opt.batch import Job, run_jobs

__all__ = ["CHECK_WORLDS", "check_worlds", "evaluation_table", "main"]

MODELS = Path(__file__).resolve().parents[1] / "mrta_opt" / "models"
#: the 20 worlds of a shipped model's ``check`` row
CHECK_WORLDS = "worlds.validation_set(5, 10, capacity=c) for c in ('loose', 'tight')"


def check_worlds() -> list[mrta_opt.Problem]:
    """The 20 validation worlds whose costs a shipped model's JSON records."""
    return [p for c in ("loose", "tight") for p in worlds.validation_set(5, 10, capacity=c)]


def evaluation_table(bidder: str, datasets: Path, n_worlds: int, workers: int) -> list[dict]:
    """eta and rounds of ``bidder`` and of warped CBBA on the solved validation sets."""
    rows = []
    for capacity in ("loose", "tight"):
        for n_a in (5, 10, 15, 20):
            suffix = "" if capacity == "loose" else "-tight"
            path = datasets / f"paper-validation-{n_a}{suffix}.json"
            if not path.exists():
                continue
            ds = mrta_opt.load(path)
            probs, ref = ds.problems[:n_worlds], ds.optimal_costs[:n_worlds]
            for label in (bidder, "warped"):
                opts = {"bidder": label, "max_iterations": 100, "improve": "none"}
                jobs = [Job(p, "cbba", opts) for p in probs]
                sols: list[Any] = [None] * len(jobs)
                for res in run_jobs(jobs, workers=workers):
                    sols[res.index] = res.solution
                eta = [s.percent_optimality(r) for s, r in zip(sols, ref) if r is not None]
                rounds = [s.iterations for s in sols]
                rows.append({
                    "bidder": "warped" if label == "warped" else "this",
                    "agents": n_a, "capacity": capacity, "worlds": len(eta),
                    "eta_median": float(np.median(eta)),
                    "eta_p10": float(np.percentile(eta, 10)),
                    "rounds_p95": float(np.percentile(rounds, 95)),
                    "not_converged": int(sum(s.status == "not_converged" for s in sols)),
                })  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m learning.ship", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("name", help="the bidder name users will pass as bidder=NAME")
    ap.add_argument("--datasets", type=Path, default=Path("mrta-datasets"))
    ap.add_argument("--worlds", type=int, default=300, help="worlds per validation set")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--extra", type=Path, help="JSON of further fields (e.g. other seeds' runs)")
    args = ap.parse_args(argv)
    src = args.run_dir / "best.pt"
    record = json.loads((args.run_dir / "best.json").read_text(encoding="utf-8"))
    MODELS.mkdir(exist_ok=True)
    dst = MODELS / f"{args.name}.pt"
    shutil.copyfile(src, dst)
    shutil.copyfile(args.run_dir / "best.json", dst.with_suffix(".json"))  # loadable meanwhile
    check = []
    for p in check_worlds():
        s = mrta_opt.solve(p, "cbba", bidder=str(dst), improve="none")
        opt = mrta_opt.solve(p, "milp")
        check.append({"cost": s.cost, "optimum": opt.cost, "eta": s.percent_optimality(opt.cost),
                      "iterations": s.iterations})  # fmt: skip
    record["check"] = {"worlds": CHECK_WORLDS, "rows": check}
    record["evaluation"] = {
        "datasets": str(args.datasets), "worlds_per_set": args.worlds,
        "rows": evaluation_table(str(dst), args.datasets, args.worlds, args.workers),
    }  # fmt: skip
    if args.extra:
        record.update(json.loads(args.extra.read_text(encoding="utf-8")))
    (MODELS / f"{args.name}.json").write_text(
        json.dumps(record, indent=2, sort_keys=True) + "\n", encoding="utf-8"
    )
    print(f"shipped {dst} and {dst.with_suffix('.json')}")
    for row in record["evaluation"]["rows"]:
        print(row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
