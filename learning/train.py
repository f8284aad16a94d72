"""Train a neural bidder: ``mrta-opt train --config lstm`` (or ``python -m learning.train``).

Writes into ``<out_dir>/<arch>-s<seed>/``: ``config.json`` (the config of the
latest call), ``log.csv`` (one row per update), TensorBoard events (when
``tensorboard`` is installed), ``eval.csv`` (held-out evaluations: bids alone
and bids + Phase-3 trade, the paired differences against warped CBBA per
(size, capacity) group, :mod:`learning.evaluation`), ``curve.png``,
``checkpoint.pt`` (resumable after a kill), ``resumes.jsonl`` (one line per
resume, with what the resume changed) and ``best.pt`` / ``best.json``, the
model selected on the held-out split by the config's ``selection`` and
``select_on``, in the format :func:`mrta_opt.bidders.neural.load_bidder`
reads. Every file but the TensorBoard events is written atomically
(:mod:`mrta_opt.files`, :mod:`learning.run_files`).

A resume continues from ``checkpoint.pt``. It refuses a changed network,
bid form, data, seed, start temperature or selection rule
(:data:`learning.config.FIXED_ON_RESUME`) before writing anything, and
records any other change (a new time budget, more updates, another learning
rate, objective or worker count) in ``resumes.jsonl``. Rows of ``log.csv``
and ``eval.csv`` after the checkpoint (written before a kill) are dropped, so
each update appears once.

Nothing is written, and with ``--fresh`` nothing is deleted, before the
inputs are checked: the config, the checkpoint (its config and whether its
weights fit), the logs a resume trims, the training sets and the start
weights. A fresh start then removes the old run's logs, resume record and
checkpoint, so a kill before its first checkpoint cannot resume the old run
beside the new run's logs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from learning.config import (
    GROUP_BASELINES,
    ConfigError,
    TrainConfig,
    config_changes,
    load_config,
)
from learning.data import load_worlds, sample_mixture, split, with_warped_eta
from learning.evaluation import (
    eval_fields,
    evaluate,
    pick_eval_worlds,
    run_bidder,
    selection_score,
    world_group,
)
from learning.options import add_arguments
from learning.policy import Actor, Critic
from learning.ppo import ppo_update
from learning.rewards import RewardWeights
from learning.rollout import collect, finish
from learning.run_files import (
    COMMAND_ERRORS,
    CheckpointError,
    append_csv,
    git_commit,
    load_checkpoint,
    plot_run,
    read_csv,
    record_resume,
    recorded_config,
    report_command_error,
    save_best,
    tensorboard_writer,
    trim_csv,
)
from learning.start_model import start_weights
from learning.start_model import widened_inputs as widened_inputs  # learning.layout_gate's
from learning.workers import RolloutSpec, RolloutWorkers
from mrta_opt.bidders.neural import build_net, features_of
from mrta_opt.errors import DataFormatError
from mrta_opt.files import atomic_write, atomic_write_text

__all__ = ["CheckpointError", "evaluate", "main", "run_command", "train"]

LOG_FIELDS = (
    "update", "env_steps", "wall_s", "rollout_s", "update_s", "steps_per_s", "train_eta",
    "train_eta_trade", "reward", "r_distance", "r_coverage", "r_agreement", "r_trade", "rounds",
    "truncated", "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction",
    "explained_variance", "tau", "lr", "epochs_run",
)  # fmt: skip


@dataclass
class _Progress:
    """Where a run stands: what the checkpoint saves besides the weights.

    ``best`` and ``best_tie`` are the kept model's selection score
    (:func:`learning.evaluation.selection_score`).
    """

    update: int = 0
    env_steps: int = 0
    wall_s: float = 0.0  # wall time of earlier calls
    best: float = -math.inf
    best_tie: float = -math.inf
    last_eval: int = -1


class _Run:
    """One training run's networks, data, rollout workers and files; :func:`train` drives it.

    Making one writes nothing: it loads the data and the start weights, which
    :func:`train` checks this way before it touches the run folder.
    """

    def __init__(self, cfg: TrainConfig, run_dir: Path, writer: Any = None) -> None:
        self.cfg = cfg
        self.run_dir = run_dir
        self.writer = writer
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.sets = {name: load_worlds(name, cfg.data_dir) for name in cfg.datasets}
        self.train_worlds, self.held = split(self.sets, cfg.held_out)
        if cfg.objective == "margin":
            self.train_worlds = with_warped_eta(self.train_worlds)
        self.eval_worlds = pick_eval_worlds(self.held, cfg.eval_worlds)
        self.eval_fields = eval_fields([world_group(w) for w in self.eval_worlds])
        self.reference = run_bidder("warped", self.eval_worlds)  # deterministic: once per run
        self.net = build_net(cfg.arch, len(features_of(cfg.obs_version)), **cfg.net)
        self.start = start_weights(cfg, self.net)
        # the network's sizes with the start's gates, so the workers play what this process does
        sizes = {k: v for k, v in self.net.config.items() if k != "n_features"}
        spec = RolloutSpec(arch=cfg.arch, net=sizes, residual=cfg.residual, warp=cfg.warp,
                           obs_version=cfg.obs_version, objective=cfg.objective,
                           weights=RewardWeights(cfg.w_distance, cfg.w_coverage,
                                                 cfg.w_agreement),
                           max_rounds=cfg.max_rounds)  # fmt: skip
        self.spec = spec
        self.actor = Actor(self.net, residual=cfg.residual, warp=cfg.warp, tau=cfg.tau,
                           learn_tau=cfg.learn_tau, obs_version=cfg.obs_version)  # fmt: skip
        self.critic = Critic()
        self.opt = torch.optim.Adam([
            {"params": [p for p in self.actor.parameters() if p.requires_grad], "lr": cfg.lr},
            {"params": self.critic.parameters(), "lr": cfg.critic_lr},
        ])  # fmt: skip
        self.make_engine = spec.engine_factory(self.actor)
        self.workers = None
        if cfg.workers > 1:
            self.workers = RolloutWorkers(cfg.workers, self.train_worlds, spec)
        self.progress = _Progress()
        self.t_start = time.perf_counter()

    def _train_sets(self) -> list[list[Any]]:
        """The training part of each set, in ``datasets`` order (as ``train_worlds`` holds them)."""
        out, start = [], 0
        for worlds_ in self.sets.values():
            n = len(worlds_) - math.ceil(self.cfg.held_out * len(worlds_))
            out.append(self.train_worlds[start : start + n])
            start += n
        return out

    def close(self) -> None:
        """Stop the rollout workers."""
        if self.workers is not None:
            self.workers.close()

    def wall(self) -> float:
        """Wall time of the run so far, over every call."""
        return self.progress.wall_s + time.perf_counter() - self.t_start

    def restore(self, state: dict[str, Any]) -> None:
        """Continue from a checkpoint's weights, optimiser, random states and progress.

        Raises
        ------
        CheckpointError
            For weights that do not fit the config, or a damaged checkpoint.
        """
        try:
            self._restore(state)
        except CheckpointError:
            raise  # already names the checkpoint and what does not fit
        except (TypeError, ValueError, KeyError) as exc:
            raise CheckpointError(f"{self.run_dir / 'checkpoint.pt'}: cannot resume, it is "
                                  f"damaged ({exc}); use --fresh to start over") from None

    def _restore(self, state: dict[str, Any]) -> None:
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
            best_tie=float(state.get("best_tie", 0.0 if self.cfg.selection == "mean"
                                     else -math.inf)),
            last_eval=int(state.get("last_eval", -1)),
        )  # fmt: skip

    def checkpoint(self) -> None:
        """Write ``checkpoint.pt`` (atomically)."""
        p = self.progress
        state = {
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "opt": self.opt.state_dict(), "rng": json.dumps(self.rng.bit_generator.state),
            "torch_rng": torch.get_rng_state(), "update": p.update, "env_steps": p.env_steps,
            "wall_s": self.wall(), "best": p.best, "best_tie": p.best_tie,
            "last_eval": p.last_eval, "config": json.dumps(self.cfg.to_dict()),
        }  # fmt: skip
        atomic_write(self.run_dir / "checkpoint.pt", lambda tmp: torch.save(state, tmp))

    def evaluate(self) -> dict[str, Any]:
        """Evaluate the deterministic bidder on the held-out worlds; keep it if it is the best."""
        cfg, p = self.cfg, self.progress
        row = evaluate(self.net, self.eval_worlds, residual=cfg.residual, warp=cfg.warp,
                       obs_version=cfg.obs_version, reference=self.reference)  # fmt: skip
        score = selection_score(row, cfg.selection, cfg.select_on)
        row["score"] = score[0]
        append_csv(self.run_dir / "eval.csv", self.eval_fields, {"update": p.update, **row})
        p.last_eval = p.update
        if self.writer is not None:
            for k, v in row.items():
                if isinstance(v, float):
                    self.writer.add_scalar(f"eval/{k}", v, p.update)
        if score > (p.best, p.best_tie):
            p.best, p.best_tie = score
            record = {
                "training": {
                    "config": cfg.to_dict(), "seed": cfg.seed, "update": p.update,
                    "env_steps": p.env_steps, "wall_s": self.wall(), "commit": git_commit(),
                    "data": {n: len(w) for n, w in self.sets.items()},
                    "held_out_worlds": len(self.held), "eval_worlds": len(self.eval_worlds),
                    "init_from": self.start,
                    "selection": {"rule": cfg.selection, "on": cfg.select_on,
                                  "score": list(score)},
                },
                "held_out_eval": row,
            }  # fmt: skip
            save_best(self.run_dir, self.net, residual=cfg.residual, warp=cfg.warp,
                      obs_version=cfg.obs_version, record=record)  # fmt: skip
        return row

    def _draw(self) -> list[int]:
        """The training worlds of one update (uniform, or per set in ``dataset_weights``)."""
        cfg = self.cfg
        n = min(cfg.worlds_per_update, len(self.train_worlds))
        if cfg.dataset_weights is None:
            return self.rng.choice(len(self.train_worlds), size=n, replace=False).tolist()
        sizes = [len(s) for s in self._train_sets()]
        return sample_mixture(sizes, cfg.dataset_weights, n, self.rng).tolist()

    def update(self) -> dict[str, Any]:
        """One PPO update: anneal, sample worlds, collect, update; returns its log row."""
        cfg, p = self.cfg, self.progress
        update = p.update + 1
        frac = 1.0 - (update - 1) / cfg.updates
        lrs = (cfg.lr * frac, cfg.critic_lr * frac) if cfg.anneal_lr else (cfg.lr, cfg.critic_lr)
        for group, lr in zip(self.opt.param_groups, lrs):
            group["lr"] = lr
        idx = self._draw()
        k = cfg.rollouts_per_world
        index = [i for i in idx for _ in range(k)]
        groups = np.repeat(np.arange(len(idx)), k) if cfg.baseline in GROUP_BASELINES else None
        scaled = cfg.baseline == "group-scaled"
        t0 = time.perf_counter()
        self.actor.eval()
        if self.workers is None:
            rollout = collect(self.actor, self.critic, [self.train_worlds[i] for i in index],
                              self.make_engine, self.spec.weights, max_rounds=cfg.max_rounds,
                              gamma=cfg.gamma, lam=cfg.gae_lambda, rng=self.rng, groups=groups,
                              objective=cfg.objective, scaled=scaled)  # fmt: skip
        else:
            episodes = self.workers.play(self.actor, index, int(self.rng.integers(2**63)))
            rollout = finish(episodes, self.critic, gamma=cfg.gamma, lam=cfg.gae_lambda,
                             groups=groups, scaled=scaled)  # fmt: skip
        t1 = time.perf_counter()
        self.actor.train()
        torch.set_num_threads(cfg.update_threads)
        try:
            stats = ppo_update(
                self.actor, self.critic, rollout, self.opt, epochs=cfg.epochs,
                minibatches=cfg.minibatches, clip=cfg.clip, clip_value=cfg.clip_value,
                entropy_coef=cfg.entropy_coef, value_coef=cfg.value_coef,
                max_grad_norm=cfg.max_grad_norm, target_kl=cfg.target_kl, rng=self.rng,
            )  # fmt: skip
        finally:
            torch.set_num_threads(1)  # the rollouts and evaluations: one thread
        self.actor.eval()
        t2 = time.perf_counter()
        p.update = update
        p.env_steps += len(rollout.rewards)
        terms, n = rollout.reward_terms, len(index)
        trade = rollout.final_eta_trade
        row = {
            "update": update, "env_steps": p.env_steps, "wall_s": self.wall(),
            "rollout_s": t1 - t0, "update_s": t2 - t1,
            "steps_per_s": len(rollout.rewards) / max(t1 - t0, 1e-9),
            "train_eta": float(rollout.final_eta.mean() * 100),
            "train_eta_trade": float(trade.mean() * 100) if not np.isnan(trade).all() else None,
            "reward": float(rollout.rewards.sum() / n),
            "r_distance": float(terms[:, 0].sum() / n),
            "r_coverage": float(terms[:, 1].sum() / n),
            "r_agreement": float(terms[:, 2].sum() / n),
            "r_trade": float(rollout.trade_terms.sum() / n),
            "rounds": float(rollout.rounds.mean()), "truncated": rollout.truncated,
            "lr": lrs[0], **asdict(stats),
        }  # fmt: skip
        append_csv(self.run_dir / "log.csv", LOG_FIELDS, row)
        if self.writer is not None:
            for key, value in row.items():
                if key != "update" and value is not None:
                    self.writer.add_scalar(f"train/{key}", value, update)
        return row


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
        For a checkpoint that cannot be read (truncated, damaged), whose
        config is not an object of config keys, or whose weights do not fit
        the config.
    ConfigError
        For a resume that changes what :data:`~learning.config.FIXED_ON_RESUME`
        names, or a start model that does not fit the config.
    DataFormatError
        For a training set that cannot be used, or a log whose updates a
        resume cannot read.

    For each of these, and for a missing dataset or start model, nothing is
    written to the run folder and nothing is removed from it.
    """
    torch.set_num_threads(1)
    run_dir = Path(cfg.out_dir) / f"{cfg.arch}-s{cfg.seed}"
    ckpt = run_dir / "checkpoint.pt"
    saved = load_checkpoint(ckpt) if resume and ckpt.exists() else None
    changes = _resume_changes(saved, run_dir, cfg) if saved is not None else {}
    run = _Run(cfg, run_dir)  # the data and the start weights, checked before any write
    writer = None
    try:
        if saved is not None:
            run.restore(saved)
            for name in ("log.csv", "eval.csv"):
                _check_logged_updates(run_dir / name)
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(run_dir / "config.json", json.dumps(cfg.to_dict(), indent=2) + "\n")
        if saved is None:
            for name in ("log.csv", "eval.csv", "resumes.jsonl", "checkpoint.pt"):
                (run_dir / name).unlink(missing_ok=True)
        else:
            trim_csv(run_dir / "log.csv", LOG_FIELDS, run.progress.update)
            trim_csv(run_dir / "eval.csv", run.eval_fields, run.progress.update)
            record_resume(run_dir, run.progress.update, changes)
        writer = run.writer = tensorboard_writer(run_dir)
        _loop(run, stop_after, progress)
    finally:
        run.close()
        if writer is not None:
            writer.close()
    plot_run(run_dir)
    return run_dir


_JSON_KINDS = {list: "an array", str: "a string", type(None): "null", bool: "true or false",
               int: "a number", float: "a number"}  # fmt: skip


def _resume_changes(
    saved: dict[str, Any], run_dir: Path, cfg: TrainConfig
) -> dict[str, tuple[Any, Any]]:
    """What ``cfg`` changes against the config the checkpoint was written with.

    Raises
    ------
    CheckpointError
        For a recorded config that is not JSON or not an object of config keys.
    ConfigError
        For a change :data:`~learning.config.FIXED_ON_RESUME` refuses.
    """
    ckpt = run_dir / "checkpoint.pt"
    try:
        old = recorded_config(saved, run_dir)
        if not isinstance(old, dict):
            kind = _JSON_KINDS.get(type(old), type(old).__name__)
            raise CheckpointError(f"{ckpt}: cannot resume, its config is damaged ({kind}, not "
                                  "an object of config keys); use --fresh to start over")
        return config_changes(old, cfg)
    except (TypeError, ValueError, KeyError) as exc:
        if isinstance(exc, (ConfigError, CheckpointError)):
            raise
        raise CheckpointError(f"{ckpt}: cannot resume, its config is damaged ({exc}); "
                              "use --fresh to start over") from None  # fmt: skip


def _check_logged_updates(path: Path) -> None:
    """Refuse a log whose ``update`` column is not whole numbers (what a resume trims by),
    naming the line, before anything is written."""
    for line, row in enumerate(read_csv(path), start=2):
        try:
            int(row["update"])
        except (KeyError, TypeError, ValueError):
            raise DataFormatError(f"{path}, line {line}: the update {row.get('update')!r} "
                                  "is not a whole number; mend the row or use --fresh") from None


def _loop(run: _Run, stop_after: int | None, progress: bool | None) -> None:
    """Update, evaluate and checkpoint to the end (from where :func:`train` resumed)."""
    from tqdm.auto import tqdm

    cfg, run_dir = run.cfg, run.run_dir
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
    if run.progress.last_eval != run.progress.update:
        run.evaluate()  # a run stopped between evaluations
    run.checkpoint()


def run_command(args: argparse.Namespace, prog: str = "mrta-opt train") -> int:
    """Run the parsed command line; a bad config or checkpoint is one line and status 2."""
    try:
        cfg = load_config(
            args.config, seed=args.seed, updates=args.updates, out_dir=args.out_dir,
            data_dir=args.data_dir, time_budget_s=args.time_budget_s,
        )  # fmt: skip
        run_dir = train(cfg, resume=not args.fresh, progress=False if args.quiet else None)
    except COMMAND_ERRORS as exc:
        return report_command_error(prog, exc)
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
