"""Ship a trained bidder: ``python -m learning.ship RUN_DIR NAME --datasets DIR [--replace]``.

Copies ``RUN_DIR/best.pt`` to ``mrta_opt/models/NAME.pt`` and writes
``NAME.json``: the run's record (config, data, seed, wall time, commit, the
held-out evaluation it was selected on, the weights' SHA-256) plus

- ``evaluation``: median / p10 eta, p95 rounds and not-converged runs on the
  first ``--worlds`` worlds of each solved validation set in ``--datasets``
  (loose and tight, 5 to 20 agents), beside warped CBBA on the same worlds;
- ``check``: the costs and eta on 20 fixed validation worlds, which the test
  suite reproduces exactly (inference is deterministic).

Both measure consensus alone (``improve="none"``): the bidder, not Phase 3.

A record names data sets, never folders of the machine that made it: the
training sets and the validation sets appear as ``{name: {"worlds": n,
"sha256": ...}}`` (:func:`worlds_sha256`), and the training config loses its
``data_dir`` and ``out_dir``.

``--extra FILE`` adds the fields of a JSON object (e.g. ``chosen_by``, from
``learning.choose --record``); a field the record holds already is refused,
naming it: those the model format writes (:data:`FORMAT_FIELDS`), those
ship writes (:data:`SHIP_FIELDS`) and those of the run's own record, so a
model always bids as its record and ``check`` rows say.

A name is never taken over silently. A name already shipped (its ``.pt`` or
``.json`` is in the models folder) is refused unless ``--replace`` is given.
An alias of ``aliases.json`` (``learned``, :func:`model_aliases`) is refused
as a name even then: a model of that name would shadow the alias. The model
an alias names is refused as a name too, even with ``--replace``: the alias
pins its weights' hash, so new weights under it would make the alias stale
(``bidder="learned"`` would then be refused). Ship under a new name instead;
pointing an alias at another model is a separate act, an edit of
``aliases.json`` (its ``model`` and ``weights_sha256``) that the test suite
checks.

``python -m learning.ship reship NAME... --data-dir DIR`` moves shipped models
to the unit-free observation that succeeds theirs (``phi-v1`` -> ``phi-v3``,
``phi-v2`` -> ``phi-v4``) with the same weights, if the held-out evaluation
allows it: it rebuilds the held-out worlds the model was selected on (the
last ``held_out`` share of each training set, as :mod:`learning.train` does;
with ``DIR`` lacking a whole solved set, only those worlds are solved, which
is the same split when every world of the set was proven optimal in
training), checks that the record's ``held_out_eval`` is reproduced exactly
on the old observation, evaluates the new one, and rewrites the record
(``obs_version``, ``held_out_eval``, the ``check`` rows) only when the new
evaluation is no worse (mean eta within ``--tolerance`` points, no more runs
that do not converge). Either way the record gets ``observation_change``
(both evaluations, whether the model moved), ``weights_sha256`` and names
and hashes for paths. The validation sets are never evaluated.
"""

from __future__ import annotations

import argparse
import copy
import hashlib
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

import mrta_opt
from learning.data import TRAINING_SETS, TrainingWorld, load_worlds
from learning.ship_checks import (
    FORMAT_FIELDS,
    SHIP_FIELDS,
    check_extra,
    model_name,
    name_refusal,
    read_extra,
)
from mrta_opt import worlds
from mrta_opt.batch import Job, run_jobs
from mrta_opt.bidders.neural import LEGACY_OBS_VERSIONS, features_of, load_net
from mrta_opt.dataset_builder import build_dataset
from mrta_opt.errors import MrtaError
from mrta_opt.files import atomic_write_bytes, atomic_write_text, read_regular_bytes

__all__ = [
    "CHECK_WORLDS",
    "FORMAT_FIELDS",
    "SHIP_FIELDS",
    "check_rows",
    "check_worlds",
    "evaluation_table",
    "held_out_evaluation",
    "held_out_worlds",
    "main",
    "reship",
    "worlds_sha256",
]

#: the seed that picks the held-out worlds of each evaluation (as in learning.train)
EVAL_PICK_SEED = 12345
#: machine paths a training config holds; records name data sets instead
MACHINE_PATHS = ("data_dir", "out_dir")

MODELS = Path(__file__).resolve().parents[1] / "mrta_opt" / "models"
#: the 20 worlds of a shipped model's ``check`` row
CHECK_WORLDS = "worlds.validation_set(5, 10, capacity=c) for c in ('loose', 'tight')"


def check_worlds() -> list[mrta_opt.Problem]:
    """The 20 validation worlds whose costs a shipped model's JSON records."""
    return [p for c in ("loose", "tight") for p in worlds.validation_set(5, 10, capacity=c)]


def worlds_sha256(problems: Sequence[mrta_opt.Problem]) -> str:
    """The content hash of a data set's worlds, independent of where it is stored.

    SHA-256 over, for each world in order, ``n_agents``, ``n_tasks`` and the
    capacity (``-1``: none) as little-endian int64, then the agent and task
    coordinates as little-endian float64.
    """
    h = hashlib.sha256()
    for p in problems:
        cap = -1 if p.capacity is None else int(p.capacity)
        h.update(np.array([p.n_agents, p.n_tasks, cap], dtype="<i8").tobytes())
        h.update(np.ascontiguousarray(p.agents, dtype="<f8").tobytes())
        h.update(np.ascontiguousarray(p.tasks, dtype="<f8").tobytes())
    return h.hexdigest()


def _describe(problems: Sequence[mrta_opt.Problem]) -> dict[str, Any]:
    return {"worlds": len(problems), "sha256": worlds_sha256(problems)}


def _without_paths(config: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in config.items() if k not in MACHINE_PATHS}


def _training_datasets(record: dict[str, Any], data_dir: Path | None) -> dict[str, Any]:
    """Names and hashes of the training sets: the proven worlds the run trained on."""
    training = record["training"]
    out = {}
    for name in training["config"]["datasets"]:
        n_used = training.get("data", {}).get(name)
        if name.endswith(".json"):  # a set labelled elsewhere, named by its file
            if not Path(name).is_file():
                raise ValueError(f"training set {name}: no such solved dataset file")
            problems = [w.problem for w in load_worlds(name, data_dir or ".")]
            name = Path(name).stem  # a record names data sets, not paths of this machine
        elif data_dir is not None and (data_dir / f"{name}.json").is_file():
            problems = [w.problem for w in load_worlds(name, data_dir)]
        elif name in TRAINING_SETS and n_used == len(generated := TRAINING_SETS[name]()):
            problems = generated  # every world of the set was proven: the set is its generator's
        else:
            raise ValueError(
                f"training set {name!r}: put its solved file {name}.json in the data folder "
                "to record its hash"
            )
        if n_used is not None and len(problems) != n_used:
            raise ValueError(
                f"training set {name!r}: {len(problems)} worlds, the run used {n_used}"
            )
        out[name] = _describe(problems)
    return out


def evaluation_table(bidder: str, datasets: Path, n_worlds: int, workers: int) -> list[dict]:
    """eta and rounds of ``bidder`` and of warped CBBA on the solved validation sets."""
    return _evaluation(bidder, datasets, n_worlds, workers)[0]


def _validation_sets(datasets: Path, n_worlds: int) -> dict[str, Any]:
    """The solved validation sets in ``datasets``: name -> (capacity, agents, problems, optima)."""
    out = {}
    for capacity in ("loose", "tight"):
        for n_a in (5, 10, 15, 20):
            suffix = "" if capacity == "loose" else "-tight"
            path = datasets / f"paper-validation-{n_a}{suffix}.json"
            if not path.exists():
                continue
            ds = mrta_opt.load(path)
            out[path.stem] = (capacity, n_a, ds.problems[:n_worlds], ds.optimal_costs[:n_worlds])
    return out


def _evaluation(
    bidder: str, datasets: Path, n_worlds: int, workers: int
) -> tuple[list[dict], dict[str, Any]]:
    """The evaluation rows and the name and hash of each validation set read."""
    rows = []
    sets = _validation_sets(datasets, n_worlds)
    for capacity, n_a, probs, ref in sets.values():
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
    return rows, {name: _describe(v[2]) for name, v in sets.items()}


def check_rows(bidder: str, optima: Sequence[float] | None = None) -> list[dict[str, Any]]:
    """The ``check`` rows of ``bidder`` on :func:`check_worlds` (optima solved unless given)."""
    rows = []
    for k, p in enumerate(check_worlds()):
        s = mrta_opt.solve(p, "cbba", bidder=bidder, improve="none")
        opt = mrta_opt.solve(p, "milp").cost if optima is None else float(optima[k])
        rows.append({"cost": s.cost, "optimum": opt, "eta": s.percent_optimality(opt),
                     "iterations": s.iterations})  # fmt: skip
    return rows


def _held_out_tail(
    name: str, n_used: int | None, held_out: float, data_dir: Path, workers: int
) -> list[TrainingWorld]:
    """The held-out worlds of one training set, as :func:`learning.data.split` cuts them."""
    if (data_dir / f"{name}.json").is_file():
        ws = load_worlds(name, data_dir)
        if n_used is not None and len(ws) != n_used:
            raise ValueError(
                f"{data_dir / name}.json: {len(ws)} proven worlds, training used {n_used}"
            )
        return ws[len(ws) - math.ceil(held_out * len(ws)) :]
    generated = TRAINING_SETS[name]() if name in TRAINING_SETS else None
    if generated is None or n_used != len(generated):
        raise ValueError(
            f"training set {name!r}: not every world was proven optimal in training, so its "
            f"held-out split needs the whole solved set: put {name}.json in {data_dir}"
        )
    k = math.ceil(held_out * n_used)
    tail_name = f"{name}-held-out"
    build_dataset(tail_name, generated[n_used - k :], cache_dir=data_dir, workers=workers,
                  progress=False, options={"threads": 1})  # fmt: skip
    ws = load_worlds(str(data_dir / f"{tail_name}.json"), data_dir)
    if len(ws) != k:
        raise ValueError(f"{tail_name}: {len(ws)} of {k} held-out worlds proven optimal")
    return ws


def held_out_worlds(
    record: dict[str, Any], data_dir: str | Path, *, workers: int = 1
) -> list[TrainingWorld]:
    """The held-out worlds a model's ``held_out_eval`` was measured on.

    The last ``held_out`` share of each training set (in the config's order),
    then ``eval_worlds`` of them picked as :mod:`learning.train` picks them.
    Sets missing from ``data_dir`` are rebuilt there: only their held-out
    worlds are solved, which is exact when every world of the set was proven
    optimal in training (the record's ``training.data`` counts say so).
    """
    training = record["training"]
    cfg = training["config"]
    counts = training.get("data", {})
    held = [
        w
        for name in cfg["datasets"]
        for w in _held_out_tail(name, counts.get(name), cfg["held_out"], Path(data_dir), workers)
    ]
    pick = np.random.default_rng(EVAL_PICK_SEED).permutation(len(held))[: cfg["eval_worlds"]]
    return [held[i] for i in sorted(pick)]


def held_out_evaluation(
    pt: str | Path, held: Sequence[TrainingWorld], obs_version: str | None = None
) -> dict[str, float]:
    """``learning.train.evaluate`` of a saved model, on its own or another observation."""
    import torch

    from learning.train import evaluate

    torch.set_num_threads(1)
    net, doc = load_net(pt)
    version = doc["obs_version"] if obs_version is None else obs_version
    return evaluate(net, list(held), residual=doc["residual"], warp=doc["warp"],
                    obs_version=version)  # fmt: skip


def _no_worse(before: dict[str, float], after: dict[str, float], tolerance: float) -> bool:
    return (
        after["mean_eta"] >= before["mean_eta"] - tolerance
        and after["not_converged"] <= before["not_converged"]
    )


def reship(
    name: str, data_dir: str | Path, *, tolerance: float = 0.05, workers: int = 1
) -> dict[str, Any]:
    """Move a shipped model to the unit-free successor of its observation, same weights.

    Returns
    -------
    dict
        ``name``, ``from``, ``to``, ``before``, ``after`` (held-out
        evaluations) and ``shipped`` (whether the record was rewritten).

    Raises
    ------
    ValueError
        If the held-out worlds do not reproduce the record's ``held_out_eval``
        (they are not the worlds the model was selected on).
    """
    pt = MODELS / f"{name}.pt"
    js = pt.with_suffix(".json")
    record = json.loads(read_regular_bytes(js, "model record"))
    old = record["obs_version"]
    new = LEGACY_OBS_VERSIONS.get(old)
    if new is None:
        return {"name": name, "from": old, "to": old, "shipped": False, "note": "unit-free"}
    held = held_out_worlds(record, data_dir, workers=workers)
    before = held_out_evaluation(pt, held)
    recorded = record["held_out_eval"]
    # the record may predate figures evaluate() adds (bids + trade): compare what it holds
    if any(
        not math.isclose(before[k], recorded[k], rel_tol=0, abs_tol=1e-9)
        for k in recorded
        if k in before
    ):
        raise ValueError(f"{name}: held-out worlds give {before}, the record says {recorded}")
    after = held_out_evaluation(pt, held, obs_version=new)
    out = {"name": name, "from": old, "to": new, "before": before, "after": after,
           "worlds": len(held), "shipped": _no_worse(before, after, tolerance)}  # fmt: skip
    doc = _without_machine_paths(record, Path(data_dir))
    data = read_regular_bytes(pt, "weight file")
    doc["weights_sha256"] = hashlib.sha256(data).hexdigest()
    rule = f"mean eta within {tolerance} points, no more runs that do not converge"
    doc["observation_change"] = {
        "from": old, "to": new, "weights": "unchanged", "held_out_worlds": len(held),
        "held_out_eval_before": before, "held_out_eval_after": after, "rule": rule,
        "moved": out["shipped"],
    }  # fmt: skip
    if out["shipped"]:
        doc["obs_version"] = new
        doc["features"] = list(features_of(new))
        doc["held_out_eval"] = after
        if isinstance(doc.get("evaluation"), dict):
            doc["evaluation"]["obs_version"] = old  # measured before the move, not again
    atomic_write_text(js, json.dumps(doc, indent=2, sort_keys=True) + "\n")
    if out["shipped"]:
        optima = [row["optimum"] for row in record["check"]["rows"]]
        doc["check"] = {"worlds": CHECK_WORLDS, "rows": check_rows(str(pt), optima)}
        atomic_write_text(js, json.dumps(doc, indent=2, sort_keys=True) + "\n")
        out["check_changed"] = doc["check"]["rows"] != record["check"]["rows"]
    return out


def _without_machine_paths(record: dict[str, Any], data_dir: Path) -> dict[str, Any]:
    """A copy of ``record`` naming data sets (and their hashes) instead of folders."""
    doc = copy.deepcopy(record)
    doc["training"]["config"] = _without_paths(doc["training"]["config"])
    doc["training"]["datasets"] = _training_datasets(record, data_dir)
    evaluation = doc.get("evaluation")
    if isinstance(evaluation, dict) and not isinstance(evaluation.get("datasets"), dict):
        n = evaluation.get("worlds_per_set")
        names = sorted({
            f"paper-validation-{r['agents']}" + ("" if r["capacity"] == "loose" else "-tight")
            for r in evaluation.get("rows", [])
        })  # fmt: skip
        evaluation["datasets"] = {v: _describe(_paper_problems(v, n)) for v in names}
    return doc


def _paper_problems(name: str, n_worlds: int) -> list[mrta_opt.Problem]:
    """The first ``n_worlds`` worlds of a validation set, from their generator."""
    from mrta_opt.dataset_builder import paper_problems

    base, tight = (name[: -len("-tight")], True) if name.endswith("-tight") else (name, False)
    return paper_problems(base, n_worlds, capacity="tight" if tight else "loose")


def _reship_main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m learning.ship reship",
                                 description="move shipped models to the unit-free observation")
    ap.add_argument("names", nargs="+", help="shipped model names")
    ap.add_argument("--data-dir", type=Path, required=True,
                    help="solved training sets (missing held-out worlds are solved there)")
    ap.add_argument("--tolerance", type=float, default=0.05,
                    help="mean-eta points the held-out evaluation may lose")
    ap.add_argument("--workers", type=int, default=1)  # fmt: skip
    args = ap.parse_args(argv)
    if not math.isfinite(args.tolerance) or args.tolerance < 0:
        ap.error(f"--tolerance must be a finite number of points, at least 0, got {args.tolerance}")
    if args.workers < 1:
        ap.error(f"--workers must be at least 1, got {args.workers}")
    for name in args.names:
        if not (MODELS / f"{model_name(ap, name)}.pt").is_file():
            ap.error(f"{name}: no shipped model of that name in {MODELS}")
    try:
        for name in args.names:
            print(json.dumps(reship(name, args.data_dir, tolerance=args.tolerance,
                                    workers=args.workers)), flush=True)  # fmt: skip
    except _SHIP_ERRORS as exc:
        ap.exit(2, f"{ap.prog}: error: {_message(exc)}\n")
    return 0


#: what the ship commands report in one line with exit status 2 (bad input)
_SHIP_ERRORS = (MrtaError, ValueError, KeyError, TypeError, OSError)


def _message(exc: BaseException) -> str:
    if isinstance(exc, (KeyError, TypeError)):  # a record without a field, or of another shape
        return f"the run record lacks or mistypes a field ({exc})"
    return str(exc)


def _read_run(run_dir: Path) -> tuple[bytes, dict[str, Any]]:
    """The weights and the record of a run folder."""
    if not run_dir.is_dir():
        raise ValueError(f"{run_dir}: not a run folder (it should hold best.pt and best.json)")
    try:
        record = json.loads(read_regular_bytes(run_dir / "best.json", "run record"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{run_dir / 'best.json'}: not JSON ({exc.msg})") from None
    training = record.get("training") if isinstance(record, dict) else None
    if not isinstance(training, dict) or not isinstance(training.get("config"), dict):
        raise ValueError(f'{run_dir / "best.json"}: not a run record (no "training" object '
                         'with its "config")')  # fmt: skip
    load_net(run_dir / "best.pt")  # a readable model of a known architecture, or ModelFormatError
    return read_regular_bytes(run_dir / "best.pt", "weights"), record


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["reship"]:
        return _reship_main(argv[1:])
    ap = argparse.ArgumentParser(prog="python -m learning.ship", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("name", help="the bidder name users will pass as bidder=NAME")
    ap.add_argument("--datasets", type=Path, default=Path("mrta-datasets"))
    ap.add_argument("--data-dir", type=Path,
                    help="the solved training sets, to record their hashes (default: the run's)")
    ap.add_argument("--worlds", type=int, default=300, help="worlds per validation set")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--extra", type=Path,
                    help="a JSON file of further fields (e.g. other seeds' runs); only new "
                    "fields, never one of the record's own")  # fmt: skip
    ap.add_argument("--replace", action="store_true",
                    help="replace a model already shipped under NAME (never an alias, nor "
                    "the model an alias names)")  # fmt: skip
    args = ap.parse_args(argv)
    name = model_name(ap, args.name)
    for option in ("worlds", "workers"):
        if getattr(args, option) < 1:
            ap.error(f"--{option} must be at least 1, got {getattr(args, option)}")
    refused = name_refusal(name, args.replace, MODELS)
    if refused:
        ap.error(refused)
    dst = MODELS / f"{name}.pt"
    try:  # everything is read and measured before anything is written
        extra = read_extra(args.extra) if args.extra else {}
        data, record = _read_run(args.run_dir)
        if args.extra:
            check_extra(extra, record, args.extra)
        if not _validation_sets(args.datasets, 1):
            raise ValueError(f"--datasets {args.datasets}: holds no solved validation set "
                             "(paper-validation-N[-tight].json)")  # fmt: skip
        src = args.run_dir / "best.pt"
        data_dir = args.data_dir or Path(record["training"]["config"].get("data_dir", "."))
        record["weights_sha256"] = hashlib.sha256(data).hexdigest()
        record["training"]["datasets"] = _training_datasets(record, data_dir)
        record["training"]["config"] = _without_paths(record["training"]["config"])
        record["check"] = {"worlds": CHECK_WORLDS, "rows": check_rows(str(src))}
        rows, sets = _evaluation(str(src), args.datasets, args.worlds, args.workers)
    except _SHIP_ERRORS as exc:
        ap.exit(2, f"{ap.prog}: error: {_message(exc)}\n")
    record["evaluation"] = {"datasets": sets, "worlds_per_set": args.worlds, "rows": rows}
    record.update(extra)
    atomic_write_bytes(dst, data)
    atomic_write_text(dst.with_suffix(".json"), json.dumps(record, indent=2, sort_keys=True) + "\n")
    print(f"shipped {dst} and {dst.with_suffix('.json')}")
    for row in record["evaluation"]["rows"]:
        print(row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
