"""Choose among trained bidders on a config's held-out split: ``python -m learning.choose``.

::

    python -m learning.choose --config learning/configs/lstm-gated.toml \\
        --data-dir mrta-datasets [--extra select-15-tight ...] [--workers 2] \\
        lstm-gated runs/a/best.pt runs/b/best.pt

Every candidate (a shipped model's name or a ``.pt`` path) and warped CBBA
solve every held-out world of the config's training sets (the last
``held_out`` share of each, as :mod:`learning.train` splits them; never the
validation sets), and every world of each ``--extra`` set (the
``select-*`` sets of :data:`learning.data.SELECTION_SETS`, which no config
trains on, or solved dataset files), with
``solve(p, "cbba", bidder=..., improve="trade")``. Per
(size, capacity) group the table gives the paired differences
``eta_candidate - eta_warped`` in points, bids alone and after Phase-3
trade: median, mean and the one-sided Wilcoxon p-value for "worse than
warped" (:func:`learning.evaluation.paired_stats`), and for bids alone the
shares of worlds better and worse than warped (the rest are ties, where a
median often sits).

The rule (:func:`choose`): a candidate is *eligible* when it does no harm in
every group of the paper's uniform layout and on both figures (median >= 0
and p(worse) >= 0.05), and, in every group of another layout family (the
``select-clustered-*`` and ``select-rectangular-*`` sets, which no config
trains on), has a median no more than :data:`FAMILY_TOLERANCE` points below
warped on both figures. Among the eligible, the best is the one with the
highest worst-group median on bids alone over the uniform groups, then the
highest mean after trade over all worlds, then the highest mean on bids
alone. With ``--rank trade``, for candidates trained for the allocation
after Phase 3 (``learning.es --improve trade``), the best is the one with
the highest worst-group median after trade, then the highest mean after
trade, then the highest mean on bids alone: the eligibility is the same.
With no eligible candidate nothing is chosen (exit status 1). The
family groups guard against a model that has learned the training layout
rather than the problem; they do not rank, so a choice is not steered
towards them.

``--portfolio-with B`` scores each candidate as the second bidder of a
portfolio with ``B`` (``solve(p, "cbba", bidder=B, portfolio=candidate)``),
which keeps the cheaper of the two runs' allocations: each world's eta, bids
alone and after trade, is the better of ``B``'s and the candidate's, from
``B``'s solves made once and the candidate's own (a portfolio's runs are
those same solves; ``tests/test_portfolio.py`` checks it). The rule is the
same; the portfolio is what it judges.

An ``--extra`` set is refused where it is a training set of the config or
another ``--extra``: by its file (a named set is its ``NAME.json`` in the
data folder, a path is resolved, links followed), and by content (a world
that is also in a training set, either part of it, or in another extra
set), since its worlds would be trained on or paired twice.

``--record FILE`` writes the choice as a JSON object, ``{"chosen_by": ...}``
(the command, shell-quoted, the rule, the sets it was made on, each
candidate's figures and the one chosen), for ``python -m learning.ship ...
--extra FILE``. A
candidate whose own record names the sets it was chosen on
(``chosen_by.sets``) and shares some with this choice gets a note under the
table: a model chosen on some worlds scores high there by luck as well as
by merit, so its figures on them flatter it against the others.

The training runs select their checkpoints on a sample of the held-out
worlds (``eval_worlds``); this compares finished candidates on all of them,
and on the extra sets, which make the small groups (30 held-out worlds of
the 150-world 15- and 20-agent sets) less noisy.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from learning.config import ConfigError, TrainConfig, load_config
from learning.data import TrainingWorld, load_worlds, split
from learning.evaluation import _group_order, is_family_group, paired_stats, world_group
from learning.run_files import COMMAND_ERRORS, error_message
from mrta_opt.batch import Job, run_jobs
from mrta_opt.bidders import make_bidder
from mrta_opt.errors import MrtaError
from mrta_opt.files import atomic_write_text, check_output_path, same_file

__all__ = ["FAMILY_TOLERANCE", "RANKS", "RULE", "Candidate", "choice_sets", "choose", "chosen_on",
           "evaluate_candidates", "main"]  # fmt: skip


#: the figure the best eligible candidate is ranked by: consensus alone, or after Phase 3
RANKS = ("bids", "trade")

#: a paired difference (eta points) within this of 0 is a tie in the better / worse shares
TIE = 1e-9
#: p(worse) below this is harm (a one-sided test at 5 %)
HARM_P = 0.05
#: how far (eta points) below warped CBBA a median may be in a group of a layout family
#: no config trains on
FAMILY_TOLERANCE = 0.5


def rule(rank: str = "bids") -> str:
    """The rule of :func:`choose` with ``rank``, as a record states it."""
    figure = "on bids alone" if rank == "bids" else "after trade"
    return ("learning.choose: no harm in any uniform-layout group (bids alone and after trade) "
            f"and no median more than {FAMILY_TOLERANCE:g} below warped in any other layout "
            f"family's group, then the worst uniform group's median {figure}, then the mean "
            "after trade")  # fmt: skip


#: the rule of :func:`choose` with the default rank
RULE = rule()


def _passes(label: str, stats: dict[str, float]) -> bool:
    """Whether one group's figure keeps a candidate eligible (the module's rule)."""
    if is_family_group(label):
        return stats["median"] >= -FAMILY_TOLERANCE
    return stats["median"] >= 0 and stats["p_worse"] >= HARM_P


@dataclass(frozen=True)
class Candidate:
    """A candidate's paired statistics against warped CBBA on the held-out worlds.

    Attributes
    ----------
    name : str
        As given (a shipped name or a path).
    groups : dict
        ``group -> {"bids": stats, "trade": stats}`` with the keys of
        :func:`learning.evaluation.paired_stats` plus ``mean`` and ``n`` (worlds).
    mean_bids, mean_trade : float
        The mean paired difference over every held-out world.
    """

    name: str
    groups: dict[str, dict[str, dict[str, float]]]
    mean_bids: float
    mean_trade: float

    @property
    def failing(self) -> list[str]:
        """The groups that make the candidate ineligible, as ``"group (figure)"``."""
        return [f"{label} ({figure})" for label, g in self.groups.items()
                for figure, s in g.items() if not _passes(label, s)]  # fmt: skip

    @property
    def eligible(self) -> bool:
        """No harm in any uniform-layout group, and no median more than
        :data:`FAMILY_TOLERANCE` below warped in another family's, bids alone or
        after trade."""
        return not self.failing

    @property
    def worst_bids(self) -> float:
        """The worst uniform-layout group's median difference, bids alone (the
        worst group's, where every group is of another family)."""
        return self._worst("bids")

    @property
    def worst_trade(self) -> float:
        """As :attr:`worst_bids`, after Phase-3 trade."""
        return self._worst("trade")

    def _worst(self, figure: str) -> float:
        ranked = [g for label, g in self.groups.items() if not is_family_group(label)]
        return min(g[figure]["median"] for g in ranked or self.groups.values())


def _etas(worlds: Sequence[TrainingWorld], bidder: str, workers: int) -> tuple[Any, Any]:
    """eta (percent) of every world, after consensus and after Phase 3."""
    jobs = [Job(w.problem, "cbba", {"bidder": bidder, "improve": "trade", "max_iterations": 100})
            for w in worlds]  # fmt: skip
    bids, trade = np.zeros(len(worlds)), np.zeros(len(worlds))
    for res in run_jobs(jobs, workers=workers):
        s, opt = res.solution, worlds[res.index].optimum
        if s is None:
            raise RuntimeError(f"{bidder}: world {res.index} failed: {res.error}")
        bids[res.index] = 100.0 * opt / s.info["cost_before_improve"]
        trade[res.index] = 100.0 * opt / s.cost
    return bids, trade


def evaluate_candidates(
    names: Sequence[str], worlds: Sequence[TrainingWorld], *, workers: int = 1,
    portfolio_with: str | None = None,
) -> list[Candidate]:  # fmt: skip
    """Each candidate's :class:`Candidate` against warped CBBA on ``worlds``; with
    ``portfolio_with``, the portfolio's of that bidder and the candidate."""
    groups = [world_group(w) for w in worlds]
    order = sorted(set(groups), key=_group_order)
    ref_bids, ref_trade = _etas(worlds, "warped", workers)
    floor_bids = floor_trade = np.full(len(worlds), -np.inf)
    if portfolio_with is not None:
        floor_bids, floor_trade = _etas(worlds, portfolio_with, workers)
    out = []
    for name in names:
        bids, trade = _etas(worlds, name, workers)
        bids, trade = np.maximum(bids, floor_bids), np.maximum(trade, floor_trade)
        per: dict[str, dict[str, dict[str, float]]] = {}
        for g in order:
            mask = np.array([x == g for x in groups])
            per[g] = {}
            for figure, mine, ref in (("bids", bids, ref_bids), ("trade", trade, ref_trade)):
                stats = paired_stats(mine[mask], ref[mask])
                delta = mine[mask] - ref[mask]
                stats["mean"] = float(delta.mean())
                stats["better"] = float((delta > TIE).mean() * 100)
                stats["worse"] = float((delta < -TIE).mean() * 100)
                stats["n"] = float(mask.sum())
                per[g][figure] = stats
        out.append(Candidate(name, per, float((bids - ref_bids).mean()),
                             float((trade - ref_trade).mean())))  # fmt: skip
    return out


def choose(candidates: Sequence[Candidate], rank: str = "bids") -> Candidate | None:
    """The best eligible candidate by the module's rule, or ``None``; ``rank`` (one of
    :data:`RANKS`) names the figure whose worst uniform group ranks them."""
    if rank not in RANKS:
        raise ValueError(f"rank must be one of {', '.join(RANKS)}, got {rank!r}")
    eligible = [c for c in candidates if c.eligible]
    if not eligible:
        return None
    def worst(c: Candidate) -> float:
        return c.worst_trade if rank == "trade" else c.worst_bids

    return max(eligible, key=lambda c: (worst(c), c.mean_trade, c.mean_bids))


def choice_sets(datasets: Sequence[str], extras: Sequence[str]) -> list[str]:
    """The sets a choice is made on: ``"held-out of NAME"`` for each training set of
    the config (its held-out part), then each extra set whole, by name."""
    return [*(f"held-out of {name}" for name in datasets), *extras]


def chosen_on(name: str) -> list[str]:
    """The sets a candidate was itself chosen on, from its record's ``chosen_by.sets``
    (empty for a model without one, or a classic bidder)."""
    record = getattr(make_bidder(name), "metadata", None)
    chosen_by = record.get("chosen_by") if isinstance(record, dict) else None
    sets = chosen_by.get("sets") if isinstance(chosen_by, dict) else None
    return [str(s) for s in sets] if isinstance(sets, list) else []


def _record(candidates: Sequence[Candidate], best: Candidate | None, command: str,
            sets: Sequence[str], portfolio_with: str | None = None,
            rank: str = "bids") -> dict[str, Any]:  # fmt: skip
    """The choice as a record's ``chosen_by``."""
    text = rule(rank)
    if portfolio_with is not None:
        text = (f"{text}; each candidate judged as the second bidder of a portfolio with "
                f"{portfolio_with} (each world's eta the better of the two runs')")  # fmt: skip
    return {"chosen_by": {
        "command": command, "rule": text, "sets": list(sets), "portfolio_with": portfolio_with,
        "eligible": {c.name: c.eligible for c in candidates},
        "rank": rank,
        "worst_group_bids_median": {c.name: round(c.worst_bids, 4) for c in candidates},
        "worst_group_trade_median": {c.name: round(c.worst_trade, 4) for c in candidates},
        "mean_delta_bids": {c.name: round(c.mean_bids, 4) for c in candidates},
        "mean_delta_trade": {c.name: round(c.mean_trade, 4) for c in candidates},
        "chosen": None if best is None else best.name,
    }}  # fmt: skip


def _table(candidates: Sequence[Candidate]) -> str:
    lines = ["| candidate | group | worlds | bids Δ med | bids Δ mean | bids better / worse (%) "
             "| bids p(worse) | trade Δ med | trade Δ mean | trade p(worse) |",
             "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for c in candidates:
        for g, figures in c.groups.items():
            b, t = figures["bids"], figures["trade"]
            lines.append(
                f"| {c.name} | {g} | {int(b['n'])} | {b['median']:+.2f} | {b['mean']:+.2f} "
                f"| {b['better']:.0f} / {b['worse']:.0f} "
                f"| {b['p_worse']:.3f} | {t['median']:+.2f} | {t['mean']:+.2f} "
                f"| {t['p_worse']:.3f} |"
            )
        lines.append(f"| {c.name} | all | | | {c.mean_bids:+.2f} | | | | {c.mean_trade:+.2f} | |")
    return "\n".join(lines)


def _inputs(args: argparse.Namespace, cfg: TrainConfig, data_dir: str | Path) -> list[Path]:
    """Every file the choice reads: the config, candidate weights and records, the sets."""
    files = [Path(args.config)]
    for name in [*args.candidates, *([args.portfolio_with] if args.portfolio_with else [])]:
        if name.endswith(".pt"):
            files += [Path(name), Path(name).with_suffix(".json")]
    for name in [*cfg.datasets, *args.extra]:
        files.append(Path(name) if name.endswith(".json") else Path(data_dir) / f"{name}.json")
    return files


def _set_file(name: str, data_dir: str | Path) -> Path:
    """The file a set is read from (:func:`learning.data.load_worlds`), resolved: a ``.json``
    name is a path, any other name ``NAME.json`` in the data folder."""
    path = Path(name) if name.endswith(".json") else Path(data_dir) / f"{name}.json"
    return path.resolve()


def _same_set(extras: Sequence[str], datasets: Sequence[str], data_dir: str | Path) -> str | None:
    """Why an extra set is refused by its file (a training set of the config, or given
    twice), or None."""
    trained = [(d, _set_file(d, data_dir)) for d in datasets]
    seen: list[tuple[str, Path]] = []
    for name in extras:
        path = _set_file(name, data_dir)
        same = [d for d, f in trained if same_file(path, f)]
        if same:
            also = "" if same == [name] else f" (it is {same[0]}'s file {path})"
            return (f"--extra {name}: a training set of the config{also}; its held-out part is "
                    "already used")  # fmt: skip
        twice = [e for e, f in seen if same_file(path, f)]
        if twice:
            also = "" if twice == [name] else f" (as {twice[0]}, file {path})"
            return f"--extra {name}: given twice{also}; its worlds would be paired twice"
        seen.append((name, path))
    return None


def _world_key(world: TrainingWorld) -> tuple[Any, ...]:
    p = world.problem
    return (p.n_agents, p.n_tasks, p.capacity, np.ascontiguousarray(p.agents).tobytes(),
            np.ascontiguousarray(p.tasks).tobytes())  # fmt: skip


def _shared_worlds(
    sets: dict[str, list[TrainingWorld]], extras: dict[str, list[TrainingWorld]]
) -> str | None:
    """Why an extra set is refused by content (a world also in a training set or in
    another extra set), or None."""
    owner: dict[tuple[Any, ...], str] = {}
    for name, ws in sets.items():
        for w in ws:
            owner.setdefault(_world_key(w), f"training set {name}")
    for name, ws in extras.items():
        mine = f"extra set {name}"
        for k, w in enumerate(ws):
            key = _world_key(w)
            other = owner.setdefault(key, mine)
            if other != mine:
                return (f"--extra {name}: its world {k} is also in {other}; a choice may "
                        "neither score training worlds nor pair a world twice")  # fmt: skip
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m learning.choose", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--config", required=True, help="the training config whose split to use")
    ap.add_argument("--data-dir", help="where the solved training sets are (default: config's)")
    ap.add_argument("--extra", action="append", default=[], metavar="SET",
                    help="a further set to use whole (e.g. select-15-tight), repeatable")
    ap.add_argument("--workers", type=int, default=1, help="process-pool size for the solves")
    ap.add_argument("--record", metavar="FILE",
                    help="write the choice as JSON, for learning.ship --extra")
    ap.add_argument("--portfolio-with", metavar="BIDDER",
                    help="judge each candidate as the second bidder of a portfolio with BIDDER")
    ap.add_argument("--rank", choices=RANKS, default="bids",
                    help="the figure whose worst uniform group ranks the eligible: bids alone "
                    "(default) or after trade")  # fmt: skip
    ap.add_argument("candidates", nargs="+", help="bidder names or .pt paths")
    args = ap.parse_args(argv)
    if args.workers < 1:
        ap.error(f"--workers must be at least 1, got {args.workers}")
    try:
        cfg = load_config(args.config)
    except (ConfigError, OSError) as exc:
        ap.error(str(exc))
    for name in [*args.candidates, *([args.portfolio_with] if args.portfolio_with else [])]:
        try:
            make_bidder(name)
        except MrtaError as exc:
            ap.error(f"candidate {name}: {exc}")
    data_dir = args.data_dir or cfg.data_dir
    if args.record:
        try:
            check_output_path(args.record, sources=_inputs(args, cfg, data_dir))
        except MrtaError as exc:
            ap.error(f"--record: {exc}")
    refused = _same_set(args.extra, cfg.datasets, data_dir)
    if refused:
        ap.error(refused)
    try:
        sets = {name: load_worlds(name, data_dir) for name in cfg.datasets}
        _, held = split(sets, cfg.held_out)
    except COMMAND_ERRORS as exc:
        ap.error(f"--config {args.config}: {error_message(exc)}")
    try:
        extras = {name: load_worlds(name, data_dir) for name in args.extra}
    except COMMAND_ERRORS as exc:
        ap.error(f"--extra: {error_message(exc)}")
    refused = _shared_worlds(sets, extras)
    if refused:
        ap.error(refused)
    extra = [w for ws in extras.values() for w in ws]
    shown = ["python", "-m", "learning.choose", *(sys.argv[1:] if argv is None else argv)]
    command = shlex.join(shown)
    print("command: " + command)
    also = f", and all {len(extra)} of {', '.join(args.extra)}" if extra else ""
    print(f"held-out worlds: {len(held)} (the last {cfg.held_out:g} of "
          f"{', '.join(cfg.datasets)}){also}; Δ = eta candidate - eta warped, paired per world")
    if args.portfolio_with:
        print(f"each candidate's eta is the portfolio's: the better of {args.portfolio_with}'s and "
              "the candidate's on each world")
    print()
    candidates = evaluate_candidates(args.candidates, [*held, *extra], workers=args.workers,
                                     portfolio_with=args.portfolio_with)  # fmt: skip
    print(_table(candidates))
    best = choose(candidates, args.rank)
    sets = choice_sets(cfg.datasets, args.extra)
    print()
    for c in candidates:
        verdict = "eligible" if c.eligible else f"harms in {', '.join(c.failing)}"
        print(f"{c.name}: {verdict}, worst-group median bids {c.worst_bids:+.2f}, "
              f"after trade {c.worst_trade:+.2f}, mean after trade {c.mean_trade:+.2f}")
    for c in candidates:
        shared = [s for s in chosen_on(c.name) if s in sets]
        if shared:
            print(f"note: {c.name} was chosen on {', '.join(shared)} (its record's "
                  "chosen_by.sets): its figures there are flattered by that choice")
    if args.record:
        atomic_write_text(args.record,
                          json.dumps(_record(candidates, best, command, sets,
                                             args.portfolio_with, args.rank),
                                     indent=2) + "\n")  # fmt: skip
    if best is None:
        print("\nchosen: none (every candidate harms in some group)")
        return 1
    print(f"\nchosen: {best.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
