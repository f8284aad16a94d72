"""Train a neural bidder: ``mrta-opt train --config lstm`` (or ``python -m learning.train``).

Writes into ``<out_dir>/<arch>-s<seed>/``: ``config.json`` (the config of the
latest call), ``log.csv`` (one row per update), TensorBoard events (when
``tensorboard`` is installed), ``eval.csv`` (held-out evaluations),
``curve.png``, ``checkpoint.pt`` (resumable after a kill), ``resumes.jsonl``
(one line per resume, with what the resume changed) and ``best.pt`` /
``best.json``, the model selected on the held-out split, in the format
:func:`mrta_opt.bidders.neural.load_bidder` reads. Every file but the
TensorBoard events is written atomically (:mod:`mrta_opt.files`).

A resume continues from ``checkpoint.pt``. It refuses a changed network,
bid form, data or seed (:data:`learning.config.FIXED_ON_RESUME`) before
writing anything, and records any other change (a new time budget, more
updates, another learning rate) in ``resumes.jsonl``. Rows of ``log.csv``
and ``eval.csv`` after the checkpoint (written before a kill) are dropped,
so each update appears once.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import pickle
import subprocess
import sys
import tempfile
import time
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from learning.config import TrainConfig, config_changes, load_config
from learning.data import TrainingWorld, load_worlds, split
from learning.options import add_arguments
from learning.policy import Actor, Critic
from learning.ppo import collect, ppo_update
from learning.rewards import RewardWeights, optimality
from mrta_opt.bidders.neural import (
    OBS_VERSION,
    BidNet,
    NeuralBidder,
    build_net,
    features_of,
    save_model,
)
from mrta_opt.consensus import CbbaEngine
from mrta_opt.errors import DataFormatError
from mrta_opt.files import (
    atomic_write,
    atomic_write_bytes,
    atomic_write_text,
    read_regular_bytes,
    read_regular_text,
)

__all__ = ["CheckpointError", "evaluate", "main", "run_command", "train"]

LOG_FIELDS = (
    "update", "env_steps", "wall_s", "rollout_s", "update_s", "steps_per_s", "train_eta",
    "reward", "r_distance", "r_coverage", "r_agreement", "rounds", "truncated", "policy_loss",
    "value_loss", "entropy", "approx_kl", "clip_fraction", "explained_variance", "tau", "lr",
    "epochs_run",
)  # fmt: skip
EVAL_FIELDS = ("update", "mean_eta", "median_eta", "p10_eta", "p95_rounds", "not_converged")
#: a checkpoint holds these
_CHECKPOINT_KEYS = ("actor", "critic", "opt", "rng", "torch_rng", "update", "env_steps",
                    "wall_s", "best")  # fmt: skip


class CheckpointError(DataFormatError):
    """A ``checkpoint.pt`` that cannot be resumed from (truncated or damaged)."""


def evaluate(
    net: Any,
    worlds: list[TrainingWorld],
    *,
    residual: bool = True,
    warp: bool = True,
    obs_version: str = OBS_VERSION,
) -> dict[str, float]:
    """The deterministic bidder (what ships) on ``worlds``: eta and rounds.

    Runs the real :class:`~mrta_opt.bidders.neural.NeuralBidder` inside the
    engine, exactly as ``solve(p, "cbba", bidder=...)`` does.
    """
    bidder = NeuralBidder(net, residual=residual, warp=warp, obs_version=obs_version)
    etas, rounds, capped = [], [], 0
    engine = CbbaEngine(bidder)
    for w in worlds:
        res = engine.reset(w.problem).run(100)
        etas.append(optimality(w.problem.total_cost(res.routes), w.optimum))
        rounds.append(res.iterations)
        capped += not res.info["converged"]
    e = np.array(etas) * 100
    return {
        "mean_eta": float(e.mean()),
        "median_eta": float(np.median(e)),
        "p10_eta": float(np.percentile(e, 10)),
        "p95_rounds": float(np.percentile(rounds, 95)),
        "not_converged": float(capped),
    }


def _commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
            cwd=Path(__file__).resolve().parent,
        )  # fmt: skip
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def _writer(run_dir: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional: the CSV log always exists
        return None
    return SummaryWriter(str(run_dir / "tb"))


def _read_csv(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    return list(csv.DictReader(io.StringIO(read_regular_text(path, "log"))))


def _csv_text(fields: tuple[str, ...], rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\r\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: row.get(k) for k in fields})
    return buf.getvalue()


def _append_csv(path: Path, fields: tuple[str, ...], row: dict[str, Any]) -> None:
    """Add ``row`` to the CSV file ``path`` (written whole, atomically)."""
    if path.exists():
        buf = io.StringIO()
        csv.DictWriter(buf, fieldnames=fields, lineterminator="\r\n").writerow(
            {k: row.get(k) for k in fields}
        )
        atomic_write_text(path, read_regular_text(path, "log") + buf.getvalue())
    else:
        atomic_write_text(path, _csv_text(fields, [row]))


def _trim_csv(path: Path, fields: tuple[str, ...], last_update: int) -> None:
    """Drop the rows of ``path`` after update ``last_update`` (written after a checkpoint)."""
    rows = _read_csv(path)
    keep = [r for r in rows if int(r["update"]) <= last_update]
    if len(keep) < len(rows):
        atomic_write_text(path, _csv_text(fields, keep))


def _plot(run_dir: Path) -> None:
    """``curve.png``: the run's training curves (:func:`mrta_opt.studies.plot_training_curves`)."""
    import matplotlib

    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mrta_opt.studies import plot_training_curves

    ax = plot_training_curves([run_dir])
    ax.set_title(run_dir.name)
    fig = ax.figure
    fig.tight_layout()
    atomic_write(run_dir / "curve.png", lambda tmp: fig.savefig(tmp, dpi=120))
    plt.close(fig)


def _load_checkpoint(path: Path) -> dict[str, Any]:
    """The checkpoint at ``path``, or :class:`CheckpointError` pointing to ``--fresh``."""
    try:
        state = torch.load(io.BytesIO(read_regular_bytes(path, "checkpoint")), weights_only=True)
        missing = [k for k in _CHECKPOINT_KEYS if k not in state]
    except (RuntimeError, EOFError, OSError, ValueError, TypeError, pickle.UnpicklingError,
            zipfile.BadZipFile) as exc:  # fmt: skip
        raise CheckpointError(
            f"{path}: cannot resume: the checkpoint is truncated or damaged ({exc}); "
            "start over with --fresh (resume=False), or delete it"
        ) from None
    if missing:
        raise CheckpointError(
            f"{path}: cannot resume: the checkpoint lacks {', '.join(missing)}; "
            "start over with --fresh (resume=False), or delete it"
        )
    return state


def _recorded_config(state: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """The config the checkpoint was written with (older checkpoints: ``config.json``)."""
    if "config" in state:
        return json.loads(state["config"])
    path = run_dir / "config.json"
    return json.loads(read_regular_text(path, "config")) if path.exists() else {}


def _engine_factory(net: BidNet, cfg: TrainConfig) -> Any:
    """``make_engine()`` for the rollouts: the engine with the network being trained."""

    def make_engine() -> CbbaEngine:
        return CbbaEngine(NeuralBidder(net, residual=cfg.residual, warp=cfg.warp,
                                       obs_version=cfg.obs_version))  # fmt: skip

    return make_engine


def _save_best(run_dir: Path, net: BidNet, cfg: TrainConfig, record: dict[str, Any]) -> None:
    """``best.pt`` and ``best.json``: the model format, each file replaced atomically."""
    with tempfile.TemporaryDirectory(dir=run_dir, prefix=".best-") as tmp:
        pt, js = save_model(net, Path(tmp) / "best.pt", residual=cfg.residual, warp=cfg.warp,
                            obs_version=cfg.obs_version, record=record)  # fmt: skip
        atomic_write_bytes(run_dir / "best.pt", pt.read_bytes())
        atomic_write_bytes(run_dir / "best.json", js.read_bytes())


@dataclass
class _Progress:
    """Where a run stands: what the checkpoint saves besides the weights."""

    update: int = 0
    env_steps: int = 0
    wall_s: float = 0.0  # wall time of earlier calls
    best: float = -math.inf
    last_eval: int = -1


class _Run:
    """One training run's networks, data and files; :func:`train` drives it."""

    def __init__(self, cfg: TrainConfig, run_dir: Path, writer: Any) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.writer = writer
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.sets = {name: load_worlds(name, cfg.data_dir) for name in cfg.datasets}
        self.train_worlds, self.held = split(self.sets, cfg.held_out)
        pick = np.random.default_rng(12345).permutation(len(self.held))[: cfg.eval_worlds]
        self.eval_worlds = [self.held[i] for i in sorted(pick)]
        self.net = build_net(cfg.arch, len(features_of(cfg.obs_version)), **cfg.net)
        self.actor = Actor(self.net, residual=cfg.residual, warp=cfg.warp, tau=cfg.tau,
                           learn_tau=cfg.learn_tau, obs_version=cfg.obs_version)  # fmt: skip
        self.critic = Critic()
        self.opt = torch.optim.Adam([
            {"params": [p for p in self.actor.parameters() if p.requires_grad], "lr": cfg.lr},
            {"params": self.critic.parameters(), "lr": cfg.critic_lr},
        ])  # fmt: skip
        self.weights = RewardWeights(cfg.w_distance, cfg.w_coverage, cfg.w_agreement)
        self.make_engine = _engine_factory(self.net, cfg)
        self.progress = _Progress()
        self.t_start = time.perf_counter()

    def wall(self) -> float:
        """Wall time of the run so far, over every call."""
        return self.progress.wall_s + time.perf_counter() - self.t_start

    def restore(self, state: dict[str, Any]) -> None:
        """Continue from a checkpoint's weights, optimiser, random states and progress."""
        try:
            self.actor.load_state_dict(state["actor"])
            self.critic.load_state_dict(state["critic"])
            self.opt.load_state_dict(state["opt"])
        except (RuntimeError, ValueError, KeyError) as exc:
            raise CheckpointError(
                f"{self.run_dir / 'checkpoint.pt'}: cannot resume: its weights do not fit this "
                f"config ({str(exc).splitlines()[0]}); start over with --fresh"
            ) from None
        self.rng.bit_generator.state = json.loads(state["rng"])
        torch.set_rng_state(state["torch_rng"])
        self.progress = _Progress(
            update=int(state["update"]), env_steps=int(state["env_steps"]),
            wall_s=float(state["wall_s"]), best=float(state["best"]),
            last_eval=int(state.get("last_eval", -1)),
        )  # fmt: skip

    def checkpoint(self) -> None:
        """Write ``checkpoint.pt`` (atomically)."""
        p = self.progress
        state = {
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "opt": self.opt.state_dict(), "rng": json.dumps(self.rng.bit_generator.state),
            "torch_rng": torch.get_rng_state(), "update": p.update, "env_steps": p.env_steps,
            "wall_s": self.wall(), "best": p.best, "last_eval": p.last_eval,
            "config": json.dumps(self.cfg.to_dict()),
        }  # fmt: skip
        atomic_write(self.run_dir / "checkpoint.pt", lambda tmp: torch.save(state, tmp))

    def evaluate(self) -> dict[str, float]:
        """Evaluate the deterministic bidder on the held-out worlds; keep it if it is the best."""
        cfg, p = self.cfg, self.progress
        row = evaluate(self.net, self.eval_worlds, residual=cfg.residual, warp=cfg.warp,
                       obs_version=cfg.obs_version)  # fmt: skip
        _append_csv(self.run_dir / "eval.csv", EVAL_FIELDS, {"update": p.update, **row})
        p.last_eval = p.update
        if self.writer is not None:
            for k, v in row.items():
                self.writer.add_scalar(f"eval/{k}", v, p.update)
        if row["mean_eta"] > p.best:
            p.best = row["mean_eta"]
            record = {
                "training": {
                    "config": cfg.to_dict(), "seed": cfg.seed, "update": p.update,
                    "env_steps": p.env_steps, "wall_s": self.wall(), "commit": _commit(),
                    "data": {n: len(w) for n, w in self.sets.items()},
                    "held_out_worlds": len(self.held), "eval_worlds": len(self.eval_worlds),
                },
                "held_out_eval": row,
            }  # fmt: skip
            _save_best(self.run_dir, self.net, cfg, record)
        return row

    def update(self) -> dict[str, Any]:
        """One PPO update: anneal, sample worlds, collect, update; returns its log row."""
        cfg, p = self.cfg, self.progress
        update = p.update + 1
        frac = 1.0 - (update - 1) / cfg.updates
        lrs = (cfg.lr * frac, cfg.critic_lr * frac) if cfg.anneal_lr else (cfg.lr, cfg.critic_lr)
        for group, lr in zip(self.opt.param_groups, lrs):
            group["lr"] = lr
        n_worlds = min(cfg.worlds_per_update, len(self.train_worlds))
        idx = self.rng.choice(len(self.train_worlds), size=n_worlds, replace=False)
        k = cfg.rollouts_per_world
        batch = [self.train_worlds[i] for i in idx for _ in range(k)]
        groups = np.repeat(np.arange(len(idx)), k) if cfg.baseline == "group" else None
        t0 = time.perf_counter()
        self.actor.eval()
        rollout = collect(self.actor, self.critic, batch, self.make_engine, self.weights,
                          max_rounds=cfg.max_rounds, gamma=cfg.gamma, lam=cfg.gae_lambda,
                          rng=self.rng, groups=groups)  # fmt: skip
        t1 = time.perf_counter()
        self.actor.train()
        stats = ppo_update(
            self.actor, self.critic, rollout, self.opt, epochs=cfg.epochs,
            minibatches=cfg.minibatches, clip=cfg.clip, clip_value=cfg.clip_value,
            entropy_coef=cfg.entropy_coef, value_coef=cfg.value_coef,
            max_grad_norm=cfg.max_grad_norm, target_kl=cfg.target_kl, rng=self.rng,
        )  # fmt: skip
        self.actor.eval()
        t2 = time.perf_counter()
        p.update = update
        p.env_steps += len(rollout.rewards)
        terms = rollout.reward_terms
        row = {
            "update": update, "env_steps": p.env_steps, "wall_s": self.wall(),
            "rollout_s": t1 - t0, "update_s": t2 - t1,
            "steps_per_s": len(rollout.rewards) / max(t1 - t0, 1e-9),
            "train_eta": float(rollout.final_eta.mean() * 100),
            "reward": float(rollout.rewards.sum() / len(batch)),
            "r_distance": float(terms[:, 0].sum() / len(batch)),
            "r_coverage": float(terms[:, 1].sum() / len(batch)),
            "r_agreement": float(terms[:, 2].sum() / len(batch)),
            "rounds": float(rollout.rounds.mean()), "truncated": rollout.truncated,
            "lr": lrs[0], **asdict(stats),
        }  # fmt: skip
        _append_csv(self.run_dir / "log.csv", LOG_FIELDS, row)
        if self.writer is not None:
            for key, value in row.items():
                if key != "update":
                    self.writer.add_scalar(f"train/{key}", value, update)
        return row


def _record_resume(run_dir: Path, update: int, changes: dict[str, tuple[Any, Any]]) -> None:
    """Add one line to ``resumes.jsonl``: the update resumed from and what changed."""
    path = run_dir / "resumes.jsonl"
    old = read_regular_text(path, "log") if path.exists() else ""
    line = {"update": update, "changed": {k: list(v) for k, v in changes.items()}}
    atomic_write_text(path, old + json.dumps(line) + "\n")
    if changes:
        what = ", ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in changes.items())
        print(f"{run_dir}: resumed at update {update}; changed: {what}", file=sys.stderr)


def train(
    cfg: TrainConfig,
    *,
    resume: bool = True,
    progress: bool | None = None,
    stop_after: int | None = None,
) -> Path:
    """Run (or resume) one training run; returns its folder.

    Parameters
    ----------
    cfg : TrainConfig
    resume : bool
        Continue from ``checkpoint.pt`` when the run folder has one.
    progress : bool, optional
        Show a progress bar (default: when attached to a terminal).
    stop_after : int, optional
        Stop after this many updates in this call (a run cut into slices);
        a later call with ``resume`` continues exactly where it stopped.

    Raises
    ------
    CheckpointError
        For a checkpoint that cannot be read (truncated, damaged).
    ConfigError
        For a resume that changes what :data:`~learning.config.FIXED_ON_RESUME`
        names; nothing is written then.
    """
    from tqdm.auto import tqdm

    torch.set_num_threads(1)
    run_dir = Path(cfg.out_dir) / f"{cfg.arch}-s{cfg.seed}"
    ckpt = run_dir / "checkpoint.pt"
    saved = _load_checkpoint(ckpt) if resume and ckpt.exists() else None
    changes = config_changes(_recorded_config(saved, run_dir), cfg) if saved else {}
    run_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(run_dir / "config.json", json.dumps(cfg.to_dict(), indent=2) + "\n")
    if saved is None:
        for name in ("log.csv", "eval.csv", "resumes.jsonl"):
            (run_dir / name).unlink(missing_ok=True)
    writer = _writer(run_dir)
    run = _Run(cfg, run_dir, writer)
    if saved is not None:
        run.restore(saved)
        _trim_csv(run_dir / "log.csv", LOG_FIELDS, run.progress.update)
        _trim_csv(run_dir / "eval.csv", EVAL_FIELDS, run.progress.update)
        _record_resume(run_dir, run.progress.update, changes)
    start = run.progress.update
    if start == 0:
        run.evaluate()
    bar = tqdm(total=cfg.updates, initial=start, desc=run_dir.name,
               disable=None if progress is None else not progress)  # fmt: skip
    try:
        while run.progress.update < cfg.updates:
            out_of_time = cfg.time_budget_s is not None and run.wall() >= cfg.time_budget_s
            sliced = stop_after is not None and run.progress.update >= start + stop_after
            if out_of_time or sliced:
                break
            row = run.update()
            update = run.progress.update
            bar.update()
            bar.set_postfix(eta=f"{row['train_eta']:.2f}", best=f"{run.progress.best:.2f}")
            if update % cfg.eval_every == 0 or update == cfg.updates:
                run.evaluate()
            if update % cfg.checkpoint_every == 0 or update == cfg.updates:
                run.checkpoint()
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    if run.progress.last_eval != run.progress.update:
        run.evaluate()  # a run stopped between evaluations
    run.checkpoint()
    _plot(run_dir)
    return run_dir


def run_command(args: argparse.Namespace, prog: str = "mrta-opt train") -> int:
    """Run the parsed command line; a bad config or checkpoint is one line and status 2."""
    from mrta_opt.errors import MrtaError

    try:
        cfg = load_config(
            args.config, seed=args.seed, updates=args.updates, out_dir=args.out_dir,
            data_dir=args.data_dir, time_budget_s=args.time_budget_s,
        )  # fmt: skip
        run_dir = train(cfg, resume=not args.fresh, progress=False if args.quiet else None)
    except (MrtaError, ValueError, KeyError, FileNotFoundError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"{prog}: error: {message}", file=sys.stderr)
        return 2
    print(f"run folder: {run_dir}; best model: {run_dir / 'best.pt'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """The command line: a config file plus a few overrides."""
    ap = argparse.ArgumentParser(prog="python -m learning.train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    add_arguments(ap)
    return run_command(ap.parse_args(argv), prog="python -m learning.train")


if __name__ == "__main__":
    sys.exit(main())
