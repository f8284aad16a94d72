"""Evolution strategies on a linear term over a trained LSTM bidder: ``python -m learning.es``.

::

    python -m learning.es --config learning/configs/lstm-gated-report.toml \\
        --init lstm-gated-report --out-dir runs/es/s0 [--iterations 120] [--seed 0] \\
        [--start runs/es/other:120 [--start-other-improve]] [--workers 2] \\
        [--data-dir mrta-datasets] [--partner learned] [--improve trade]

The bidder's network ``g(x)`` gets a linear term in its features, ``g(x) + w . x``
(inside the gates), and ES fits ``w`` (antithetic Gaussian perturbations,
Salimans et al. 2017, with an Adam step on the estimated gradient) for

    fitness(w) = mean over a batch of training worlds of tanh((eta_w - eta_warped) / T)

where ``eta_w`` is the eta of the allocation consensus returns with that
bidder (deterministic, ``improve="none"``), ``eta_warped`` warped CBBA's on
the same world, both in points, and ``T`` the ``--temperature`` (1 point).
With ``--improve trade`` both etas are those of the allocation after Phase 3
(``CbbaEngine(bidder, improve="trade")``, what ``solve(p, "cbba")`` returns by
default): the fitness then rewards bids that leave allocations the trade
improves well, not the best consensus allocation.
PPO improves the mean return of the *sampled* policy; the targets ask how
the *deterministic* bidder's paired difference to warped CBBA is spread over
worlds, and ES optimises a statistic of exactly those runs. The tanh makes
it a smooth share of the worlds won: a point gained where the bidder ties
or loses counts more than a point added to a large gain. Every candidate of
an iteration runs on the same worlds (``--per-set`` from each training set
of the config, from its training split, never the held-out share), so the
comparison between them is paired.

With ``--partner B`` the fitted bidder is trained as the second start of a
portfolio with ``B`` (``solve(p, "cbba", bidder=B, portfolio=fitted)``),
which keeps the cheaper of the two allocations: ``eta_w`` above becomes
``max(eta_w, eta_B)``, ``B``'s etas computed once per world. A candidate
then gains only where it beats ``B``, so ES looks for a bidder that
differs from ``B`` where differing pays, not one that is good alone.

The linear term lives in two extra hidden units of the LSTM head
(:func:`with_linear_term`), so every result is a plain ``lstm`` model: it
loads, bids and ships as any other. The run folder holds ``run.json`` (the
run's record, written before the first iteration: the config keys ES reads,
the settings, the init model and its weights' hash, the start, the
partner), ``log.csv`` (one row per iteration), ``weights.jsonl`` (``w``
after every iteration, which ``--start RUN:K`` starts from) and, every
``--save-every`` iterations and at the end, ``iter-K/best.pt`` with its
record ``best.json`` (``run.json``'s ``training`` plus the iteration), which
``learning.choose`` compares and ``learning.ship`` ships. The record's
``config`` holds only what ES reads of the config: ``datasets``,
``held_out`` and ``data_dir`` (the network, its observation and bid form
are the init model's, in the record's own fields).

``--start RUN:K`` must come from a run over the same init model (the
weights' hash in its record) and with the same ``--improve``: a ``w`` fitted
over another network means nothing here, and one fitted for another
objective is refused unless ``--start-other-improve`` says it is meant (the
record's ``start`` names the start's mode either way).

Counts are bounded: ``iterations`` and ``save_every`` at most
:data:`MAX_ITERATIONS`, ``pairs`` at most :data:`MAX_PAIRS`, ``per_set`` at
most :data:`MAX_PER_SET`, ``workers`` at most
:data:`learning.options.MAX_WORKERS` and ``seed`` at most
:data:`learning.options.MAX_SEED` (as for a training run), checked before
anything is read or written.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import multiprocessing
import re
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from learning.config import load_config
from learning.data import TrainingWorld, load_worlds, split, with_warped_eta
from learning.linear_term import LINEAR_UNITS as LINEAR_UNITS  # the term's units
from learning.linear_term import with_linear_term
from learning.options import MAX_SEED, MAX_WORKERS
from learning.rewards import optimality
from learning.run_files import (
    COMMAND_ERRORS,
    add_settings_options,
    append_csv,
    git_commit,
    new_run_folder,
    report_command_error,
    save_best,
    settings_from_options,
)
from mrta_opt.bidders import Bidder, make_bidder
from mrta_opt.bidders.neural import NeuralBidder, load_net
from mrta_opt.bidders.neural.nets import LstmNet
from mrta_opt.bidders.shipped import shipped_models
from mrta_opt.consensus import CbbaEngine
from mrta_opt.files import atomic_write_text, read_regular_bytes, read_regular_text
from mrta_opt.registry import check_choice, check_int, check_number
from mrta_opt.worlds import MAX_WORLDS

__all__ = [
    "MAX_ITERATIONS",
    "MAX_PAIRS",
    "MAX_PER_SET",
    "EsSettings",
    "adam_ascent",
    "antithetic_gradient",
    "run_es",
    "win_rate",
    "with_linear_term",
]

#: what runs after consensus in the fitness: nothing (bids alone) or Phase-3 trade
IMPROVE_CHOICES = ("none", "trade")

#: the most iterations (and the largest ``save_every``) a run takes: each one solves every
#: candidate on a batch of worlds, so a million is far beyond any run's time
MAX_ITERATIONS = 10**6
#: the most antithetic pairs an iteration draws (2 * pairs + 1 candidates, each solved on
#: the batch); also what bounds the perturbation matrix, ``pairs x n_features``
MAX_PAIRS = 10_000
#: the most worlds drawn from each training set per iteration (a set's own size caps it)
MAX_PER_SET = MAX_WORLDS
#: the config keys ES reads, the only ones its record holds
CONFIG_KEYS = ("datasets", "held_out", "data_dir")
#: the run's record, written before the first iteration
RUN_RECORD = "run.json"

#: ``mean_delta`` / ``median_delta``: the current ``w`` against warped CBBA; ``pair_*``: the
#: portfolio of the partner and ``w`` (equal to the former without a partner)
LOG_FIELDS = ("iteration", "fitness", "mean_delta", "median_delta", "pair_mean_delta",
              "pair_median_delta", "w_norm", "wall_s")  # fmt: skip


@dataclasses.dataclass(frozen=True)
class EsSettings:
    """The ES run's settings (see the module docstring); checked on construction."""

    iterations: int = 120
    pairs: int = 8
    per_set: int = 16
    sigma: float = 0.01
    lr: float = 0.005
    temperature: float = 1.0
    seed: int = 0
    workers: int = 2
    save_every: int = 40
    improve: str = "none"

    def __post_init__(self) -> None:
        maxima = {"iterations": MAX_ITERATIONS, "pairs": MAX_PAIRS, "per_set": MAX_PER_SET,
                  "workers": MAX_WORKERS, "save_every": MAX_ITERATIONS}  # fmt: skip
        for name, most in maxima.items():
            check_int("learning.es", name, getattr(self, name), minimum=1, maximum=most)
        check_int("learning.es", "seed", self.seed, minimum=0, maximum=MAX_SEED)
        for name in ("sigma", "temperature"):
            check_number("learning.es", name, getattr(self, name), low=0.0, low_open=True)
        check_number("learning.es", "lr", self.lr, low=0.0)
        check_choice("learning.es", "improve", self.improve, IMPROVE_CHOICES)


def win_rate(
    eta: NDArray[np.float64], warped_eta: NDArray[np.float64], temperature: float
) -> float:
    """``mean(tanh((eta - warped_eta) / temperature))``: etas in points."""
    return float(np.mean(np.tanh((np.asarray(eta) - np.asarray(warped_eta)) / temperature)))


def antithetic_gradient(
    f_plus: NDArray[np.float64], f_minus: NDArray[np.float64], eps: NDArray[np.float64],
    sigma: float,
) -> NDArray[np.float64]:  # fmt: skip
    """The ES estimate of the fitness gradient from pairs ``w +- sigma eps``."""
    diff = np.asarray(f_plus) - np.asarray(f_minus)
    return (diff[:, None] * eps).sum(axis=0) / (2 * len(diff) * sigma)


def adam_ascent(
    w: NDArray[np.float64], grad: NDArray[np.float64], m: NDArray[np.float64],
    v: NDArray[np.float64], step: int, lr: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:  # fmt: skip
    """One Adam step *up* the gradient (betas 0.9, 0.999); ``step`` counts from 1.
    Returns the new ``w`` and moments."""
    m = 0.9 * m + 0.1 * grad
    v = 0.999 * v + 0.001 * grad**2
    m_hat, v_hat = m / (1 - 0.9**step), v / (1 - 0.999**step)
    return w + lr * m_hat / (np.sqrt(v_hat) + 1e-8), m, v


# what each evaluating process holds: the base network, its record, the worlds and what
# runs after consensus
_held: dict[str, Any] = {}


def _hold(base_path: str, worlds: list[TrainingWorld], improve: str) -> None:
    torch.set_num_threads(1)
    net, doc = load_net(base_path)
    _held.update(net=net, doc=doc, worlds=worlds, improve=improve)


def _consensus_etas(bidder: Bidder, index: Sequence[int]) -> NDArray[np.float64]:
    """eta (points) of consensus with ``bidder``, then the held ``improve``, on the held
    worlds ``index``."""
    engine = CbbaEngine(bidder, improve=_held["improve"])
    out = []
    for i in index:
        world = _held["worlds"][i]
        routes = engine.reset(world.problem).run(100).routes
        out.append(100.0 * optimality(world.problem.total_cost(routes), world.optimum))
    return np.array(out)


def _etas(w: NDArray[np.float64], index: Sequence[int]) -> NDArray[np.float64]:
    """eta (points) of the bidder ``net + w . x`` on the held worlds ``index``."""
    net, doc = _held["net"], _held["doc"]
    bidder = NeuralBidder(with_linear_term(net, w), residual=doc["residual"], warp=doc["warp"],
                          obs_version=doc["obs_version"])  # fmt: skip
    return _consensus_etas(bidder, index)


def _named_etas(bidder: str, index: Sequence[int]) -> NDArray[np.float64]:
    """eta (points) of the bidder named ``bidder`` on the held worlds ``index``."""
    return _consensus_etas(make_bidder(bidder), index)


def _start_training(run: Path) -> dict[str, Any]:
    """The ``training`` record of the ES run folder ``run``: its ``run.json``, else the
    record of its latest snapshot ``iter-K/best.json`` (runs made before ``run.json``)."""
    paths = [run / RUN_RECORD] if (run / RUN_RECORD).is_file() else []
    if not paths:
        snapshots = [(int(m.group(1)), f) for f in run.glob("iter-*/best.json")
                     if (m := re.fullmatch(r"iter-(\d+)", f.parent.name))]  # fmt: skip
        paths = [f for _, f in sorted(snapshots, reverse=True)[:1]]
    if not paths:
        raise ValueError(f"start {run}: no {RUN_RECORD} nor iter-K/best.json, so nothing says "
                         "which model and objective its weights were fitted for")  # fmt: skip
    try:
        doc = json.loads(read_regular_text(paths[0], "ES run record"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{paths[0]}: not JSON ({exc.msg}, line {exc.lineno})") from None
    training = doc.get("training") if isinstance(doc, dict) else None
    if not isinstance(training, dict) or training.get("method") != "es":
        raise ValueError(f"{paths[0]}: not the record of an ES run (no training.method 'es')")
    return training


def _check_start(run: Path, init_sha256: str, improve: str, other_improve: bool) -> str:
    """The improve mode of the start run ``run``, refused unless its init model's weights
    are ``init_sha256`` and (unless ``other_improve``) its mode is ``improve``."""
    training = _start_training(run)
    init = training.get("init_from")
    theirs = init.get("weights_sha256") if isinstance(init, dict) else None
    if not isinstance(theirs, str):
        raise ValueError(f"start {run}: its record names no weights hash of its init model, so "
                         "it cannot be checked against --init")  # fmt: skip
    if theirs != init_sha256:
        name = init.get("model") if isinstance(init, dict) else None
        raise ValueError(f"start {run}: fitted over init model {name!r} (weights "
                         f"{theirs[:12]}...), not over this --init (weights "
                         f"{init_sha256[:12]}...): its w means nothing on another network")
    es = training.get("es")
    mode = es.get("improve", "none") if isinstance(es, dict) else "none"  # older runs: "none"
    if mode != improve and not other_improve:
        raise ValueError(f"start {run}: fitted with --improve {mode}, this run fits --improve "
                         f"{improve}; pass --start-other-improve to start from it all the same")
    return str(mode)


def _start_weights(start: str | None, n_features: int) -> tuple[NDArray[np.float64], Any]:
    """``w`` from ``RUN:K`` (the K-th row of ``RUN/weights.jsonl``), or zeros."""
    if start is None:
        return np.zeros(n_features), None
    run, it = _start_parts(start)
    path = Path(run) / "weights.jsonl"
    w = None
    for line_no, line in enumerate(read_regular_text(path, "ES weights").splitlines(), start=1):
        try:
            row = json.loads(line)
            if row["iteration"] == int(it):
                w = np.asarray(row["w"], dtype=np.float64)
                break
        except (ValueError, TypeError, KeyError) as exc:
            raise ValueError(f"{path}, line {line_no}: not a row {{\"iteration\": K, \"w\": "
                             f"[...]}} of an ES run ({exc})") from None  # fmt: skip
    if w is None:
        raise ValueError(f"{path} has no iteration {it}")
    if w.shape != (n_features,) or not np.isfinite(w).all():
        raise ValueError(f"{path}, iteration {it}: w must be {n_features} finite numbers, the "
                         f"weights the network reads")  # fmt: skip
    return w, {"run": Path(run).name, "iteration": int(it)}


def _start_parts(start: str) -> tuple[str, str]:
    """``RUN_DIR`` and ``K`` of ``RUN_DIR:K``."""
    run, _, it = start.rpartition(":")
    if not run or not it.isdigit() or int(it) < 1:
        raise ValueError(f"start must be RUN_DIR:ITERATION, got {start!r}")
    return run, it


def run_es(
    config: str | Path, init: str, out_dir: str | Path, settings: EsSettings,
    *, data_dir: str | Path | None = None, start: str | None = None,
    partner: str | None = None, start_other_improve: bool = False,
) -> Path:  # fmt: skip
    """Fit a linear term over model ``init`` by ES on ``config``'s training split.

    Parameters
    ----------
    config : str or path
        A training config: its ``datasets``, ``held_out`` share and ``data_dir``.
    init : str
        An ``lstm`` model: a shipped model's name or a ``.pt`` path.
    out_dir : str or path
        The run folder; it must not hold files yet (a run never writes over
        another's).
    settings : EsSettings
    data_dir : str or path, optional
        The solved training sets, instead of the config's.
    start : str, optional
        ``RUN_DIR:K``: start from ``w`` after iteration ``K`` of an earlier run
        over the same init model and with the same ``settings.improve``.
    partner : str, optional
        A bidder name or ``.pt`` path: fit the second start of a portfolio
        with it (the module docstring), instead of a bidder on its own.
    start_other_improve : bool
        Accept a ``start`` run fitted with another ``improve`` mode.

    Returns
    -------
    Path
        The run folder (see the module docstring).

    Raises
    ------
    ValueError
        For a used ``out_dir``, an init model that is not an ``lstm``, or a
        ``start`` that is malformed or from a run over another init model
        (or, unless ``start_other_improve``, another improve mode), or
        ``start_other_improve`` without a ``start``.
    """
    cfg = load_config(config, **({"data_dir": str(data_dir)} if data_dir is not None else {}))
    out = new_run_folder(out_dir)
    base_path = str(shipped_models().get(init, init))
    base, doc = load_net(base_path)
    if doc["arch"] != "lstm":
        raise ValueError(f"{init}: a linear term needs an lstm model, got {doc['arch']!r}")
    n_features = int(base.config["n_features"])
    init_sha256 = hashlib.sha256(read_regular_bytes(base_path, "weights")).hexdigest()
    w, started = _start_weights(start, n_features)
    if start_other_improve and start is None:
        raise ValueError("start_other_improve (--start-other-improve) needs a start (--start)")
    if start is not None:
        run_dir = Path(_start_parts(start)[0])
        started["improve"] = _check_start(run_dir, init_sha256, settings.improve,
                                          start_other_improve)  # fmt: skip
    if partner is not None:
        make_bidder(partner)  # an unknown name fails here, before any world is solved
    sets, worlds, data = [], [], {}
    for name in cfg.datasets:
        loaded = load_worlds(name, cfg.data_dir)
        data[name] = len(loaded)
        train, _ = split({name: loaded}, cfg.held_out)
        sets.append(np.arange(len(worlds), len(worlds) + len(train)))
        worlds += train
    if settings.improve == "none":
        worlds = with_warped_eta(worlds)  # the bids-alone reference, computed once per set
    s = settings
    used = cfg.to_dict()
    record = {"training": {
        "method": "es", "config": {k: used[k] for k in CONFIG_KEYS}, "es": dataclasses.asdict(s),
        "init_from": {"model": init, "weights_sha256": init_sha256},
        "start": started, "seed": s.seed, "commit": git_commit(), "data": data,
        "partner": None if partner is None else _partner_record(partner),
    }}  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / RUN_RECORD, json.dumps(record, indent=2, sort_keys=True) + "\n")
    rng = np.random.default_rng(s.seed)
    m, v = np.zeros(n_features), np.zeros(n_features)
    t0 = time.perf_counter()
    pool = None
    if s.workers > 1:
        pool = ProcessPoolExecutor(s.workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_hold,
                                   initargs=(base_path, worlds, s.improve))  # fmt: skip
    else:
        _hold(base_path, worlds, s.improve)
    try:
        everywhere = np.arange(len(worlds))
        if s.improve == "none":
            warped = np.array([100.0 * world.warped_eta for world in worlds])
        else:
            warped = _evaluate(pool, ["warped"], everywhere, s.workers, _named_etas)[0]
        floor = np.full(len(worlds), -np.inf)  # a portfolio keeps at least the partner's eta
        if partner is not None:
            floor = _evaluate(pool, [partner], everywhere, s.workers, _named_etas)[0]
        for it in range(1, s.iterations + 1):
            index = np.concatenate([rng.choice(ix, size=min(s.per_set, len(ix)), replace=False)
                                    for ix in sets])  # fmt: skip
            eps = rng.standard_normal((s.pairs, n_features))
            candidates = [w, *(w + s.sigma * e for e in eps), *(w - s.sigma * e for e in eps)]
            etas = _evaluate(pool, candidates, index, s.workers)
            fit = np.array([win_rate(np.maximum(e, floor[index]), warped[index], s.temperature)
                            for e in etas])  # fmt: skip
            grad = antithetic_gradient(fit[1 : 1 + s.pairs], fit[1 + s.pairs :], eps, s.sigma)
            w, m, v = adam_ascent(w, grad, m, v, it, s.lr)
            delta = etas[0] - warped[index]
            pair = np.maximum(etas[0], floor[index]) - warped[index]
            append_csv(out / "log.csv", LOG_FIELDS, {
                "iteration": it, "fitness": fit[0], "mean_delta": float(delta.mean()),
                "median_delta": float(np.median(delta)), "pair_mean_delta": float(pair.mean()),
                "pair_median_delta": float(np.median(pair)), "w_norm": float(np.linalg.norm(w)),
                "wall_s": time.perf_counter() - t0,
            })  # fmt: skip
            with open(out / "weights.jsonl", "a", encoding="utf-8") as fh:
                fh.write(json.dumps({"iteration": it, "w": w.tolist()}) + "\n")
            if it % s.save_every == 0 or it == s.iterations:
                _save(out / f"iter-{it}", with_linear_term(base, w), doc, record, it, w,
                      time.perf_counter() - t0)  # fmt: skip
    finally:
        if pool is not None:
            pool.shutdown()
    return out


def _evaluate(
    pool: ProcessPoolExecutor | None, candidates: Sequence[Any], index: NDArray[np.intp],
    workers: int, etas_of: Callable[[Any, Sequence[int]], NDArray[np.float64]] = _etas,
) -> list[NDArray[np.float64]]:  # fmt: skip
    """Each candidate's etas (``etas_of(candidate, worlds)``) on the worlds ``index``,
    the worlds shared out among the workers."""
    if pool is None:
        return [etas_of(c, index.tolist()) for c in candidates]
    chunks = [c.tolist() for c in np.array_split(index, workers) if len(c)]
    futures = [[pool.submit(etas_of, c, chunk) for chunk in chunks] for c in candidates]
    return [np.concatenate([f.result() for f in parts]) for parts in futures]


def _partner_record(partner: str) -> dict[str, Any]:
    """The partner's name, and its weights' checksum where it is a trained model."""
    path = shipped_models().get(partner, partner if partner.endswith(".pt") else None)
    if path is None:
        return {"bidder": partner}
    _, doc = load_net(str(path))
    return {"bidder": partner, "weights_sha256": doc.get("weights_sha256")}


def _save(folder: Path, net: LstmNet, doc: dict[str, Any], record: dict[str, Any], it: int,
          w: NDArray[np.float64], wall_s: float) -> None:  # fmt: skip
    """``folder/best.pt`` and ``best.json``: the model after iteration ``it``."""
    folder.mkdir()
    rec = json.loads(json.dumps(record))
    rec["training"].update(iteration=it, wall_s=wall_s, linear_term=w.tolist())
    save_best(folder, net, residual=doc["residual"], warp=doc["warp"],
              obs_version=doc["obs_version"], record=rec)  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m learning.es", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--config", required=True, help="a training config: its sets and split")
    ap.add_argument("--init", required=True, help="an lstm model: a shipped name or a .pt path")
    ap.add_argument("--out-dir", required=True, help="a new run folder")
    ap.add_argument("--data-dir", help="the solved training sets (default: the config's)")
    ap.add_argument("--start", help="start w from RUN_DIR:ITERATION of an earlier ES run")
    ap.add_argument("--start-other-improve", action="store_true",
                    help="accept a --start run fitted with another --improve")
    ap.add_argument("--partner", help="fit the second start of a portfolio with this bidder")
    add_settings_options(ap, EsSettings)
    args = ap.parse_args(argv)
    try:
        settings = settings_from_options(args, EsSettings)
        run = run_es(args.config, args.init, args.out_dir, settings, data_dir=args.data_dir,
                     start=args.start, partner=args.partner,
                     start_other_improve=args.start_other_improve)  # fmt: skip
    except COMMAND_ERRORS as exc:
        return report_command_error("python -m learning.es", exc)
    print(f"ES run written to {run}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
