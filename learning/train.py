"""Train a neural bidder: ``python -m learning.train --config learning/configs/lstm.toml``.

Writes into ``<out_dir>/<arch>-s<seed>/``: ``log.csv`` (one row per update),
TensorBoard events (when ``tensorboard`` is installed), ``eval.csv`` (held-out
evaluations), ``curve.png``, ``checkpoint.pt`` (resumable after a kill) and
``best.pt`` / ``best.json``, the model selected on the held-out split, in the
format :func:`mrta_opt.bidders.neural.load_bidder` reads.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np
import torch

from learning.config import TrainConfig, load_config
from learning.data import TrainingWorld, load_worlds, split
from learning.policy import Actor, Critic
from learning.ppo import collect, ppo_update
from learning.rewards import RewardWeights
from mrta_opt.bidders.neural import (
    OBS_VERSION,
    NeuralBidder,
    build_net,
    features_of,
    save_model,
)
from mrta_opt.consensus import CbbaEngine

__all__ = ["evaluate", "main", "train"]

LOG_FIELDS = (
    "update", "env_steps", "wall_s", "rollout_s", "update_s", "steps_per_s", "train_eta",
    "reward", "r_distance", "r_coverage", "r_agreement", "rounds", "truncated", "policy_loss",
    "value_loss", "entropy", "approx_kl", "clip_fraction", "explained_variance", "tau", "lr",
    "epochs_run",
)  # fmt: skip
EVAL_FIELDS = ("update", "mean_eta", "median_eta", "p10_eta", "p95_rounds", "not_converged")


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
        cost = w.problem.total_cost(res.routes)
        etas.append(1.0 if cost <= 0 else min(1.0, w.optimum / cost))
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


def _append_csv(path: Path, fields: tuple[str, ...], row: dict[str, Any]) -> None:
    new = not path.exists()
    with path.open("a", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        if new:
            w.writeheader()
        w.writerow({k: row.get(k) for k in fields})


def _plot(run_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with (run_dir / "eval.csv").open(encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return
    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot([int(r["update"]) for r in rows], [float(r["mean_eta"]) for r in rows], marker=".")
    ax.set_xlabel("PPO update")
    ax.set_ylabel("held-out mean eta (%)")
    ax.set_title(run_dir.name)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(run_dir / "curve.png", dpi=120)
    plt.close(fig)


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
    """
    from tqdm.auto import tqdm

    torch.set_num_threads(1)
    run_dir = Path(cfg.out_dir) / f"{cfg.arch}-s{cfg.seed}"
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    sets = {name: load_worlds(name, cfg.data_dir) for name in cfg.datasets}
    train_worlds, held = split(sets, cfg.held_out)
    pick = np.random.default_rng(12345).permutation(len(held))[: cfg.eval_worlds]
    eval_worlds = [held[i] for i in sorted(pick)]
    net = build_net(cfg.arch, len(features_of(cfg.obs_version)), **cfg.net)
    actor = Actor(net, residual=cfg.residual, tau=cfg.tau, learn_tau=cfg.learn_tau,
                  obs_version=cfg.obs_version)  # fmt: skip
    critic = Critic()
    opt = torch.optim.Adam([
        {"params": [p for p in actor.parameters() if p.requires_grad], "lr": cfg.lr},
        {"params": critic.parameters(), "lr": cfg.critic_lr},
    ])  # fmt: skip
    weights = RewardWeights(cfg.w_distance, cfg.w_coverage, cfg.w_agreement)
    start, env_steps, wall0, best = 0, 0, 0.0, -math.inf
    ckpt = run_dir / "checkpoint.pt"
    if resume and ckpt.exists():
        state = torch.load(ckpt, weights_only=True)
        actor.load_state_dict(state["actor"])
        critic.load_state_dict(state["critic"])
        opt.load_state_dict(state["opt"])
        rng.bit_generator.state = json.loads(state["rng"])
        torch.set_rng_state(state["torch_rng"])
        start, env_steps = int(state["update"]), int(state["env_steps"])
        wall0, best = float(state["wall_s"]), float(state["best"])
    else:
        for name in ("log.csv", "eval.csv"):
            (run_dir / name).unlink(missing_ok=True)

    def make_engine() -> CbbaEngine:
        return CbbaEngine(NeuralBidder(net, residual=cfg.residual, warp=cfg.warp,
                                       obs_version=cfg.obs_version))  # fmt: skip

    def checkpoint(update: int, wall: float) -> None:
        tmp = ckpt.with_suffix(".tmp")
        torch.save({
            "actor": actor.state_dict(), "critic": critic.state_dict(),
            "opt": opt.state_dict(), "rng": json.dumps(rng.bit_generator.state),
            "torch_rng": torch.get_rng_state(), "update": update, "env_steps": env_steps,
            "wall_s": wall, "best": best,
        }, tmp)  # fmt: skip
        os.replace(tmp, ckpt)

    def run_eval(update: int) -> dict[str, float]:
        nonlocal best
        row = evaluate(net, eval_worlds, residual=cfg.residual, warp=cfg.warp,
                       obs_version=cfg.obs_version)  # fmt: skip
        _append_csv(run_dir / "eval.csv", EVAL_FIELDS, {"update": update, **row})
        if writer is not None:
            for k, v in row.items():
                writer.add_scalar(f"eval/{k}", v, update)
        if row["mean_eta"] > best:
            best = row["mean_eta"]
            record = {
                "training": {
                    "config": cfg.to_dict(), "seed": cfg.seed, "update": update,
                    "env_steps": env_steps, "wall_s": wall0 + time.perf_counter() - t_start,
                    "commit": _commit(),
                    "data": {n: len(w) for n, w in sets.items()},
                    "held_out_worlds": len(held), "eval_worlds": len(eval_worlds),
                },
                "held_out_eval": row,
            }  # fmt: skip
            save_model(net, run_dir / "best.pt", residual=cfg.residual, warp=cfg.warp,
                       obs_version=cfg.obs_version, record=record)  # fmt: skip
        return row

    writer = _writer(run_dir)
    t_start = time.perf_counter()
    if start == 0:
        run_eval(0)
    bar = tqdm(total=cfg.updates, initial=start, desc=run_dir.name,
               disable=None if progress is None else not progress)  # fmt: skip
    update = start
    try:
        for update in range(start + 1, cfg.updates + 1):
            wall = wall0 + time.perf_counter() - t_start
            out_of_time = cfg.time_budget_s is not None and wall >= cfg.time_budget_s
            if out_of_time or (stop_after is not None and update > start + stop_after):
                update -= 1
                break
            frac = 1.0 - (update - 1) / cfg.updates
            lrs = (cfg.lr, cfg.critic_lr)
            if cfg.anneal_lr:
                lrs = (cfg.lr * frac, cfg.critic_lr * frac)
            for group, lr in zip(opt.param_groups, lrs):
                group["lr"] = lr
            idx = rng.choice(len(train_worlds), size=min(cfg.worlds_per_update, len(train_worlds)),
                             replace=False)  # fmt: skip
            t0 = time.perf_counter()
            actor.eval()
            k = cfg.rollouts_per_world
            batch = [train_worlds[i] for i in idx for _ in range(k)]
            groups = np.repeat(np.arange(len(idx)), k) if cfg.baseline == "group" else None
            ro = collect(actor, critic, batch, make_engine, weights, max_rounds=cfg.max_rounds,
                         gamma=cfg.gamma, lam=cfg.gae_lambda, rng=rng, groups=groups)
            t1 = time.perf_counter()
            actor.train()
            stats = ppo_update(
                actor, critic, ro, opt, epochs=cfg.epochs, minibatches=cfg.minibatches,
                clip=cfg.clip, clip_value=cfg.clip_value, entropy_coef=cfg.entropy_coef,
                value_coef=cfg.value_coef, max_grad_norm=cfg.max_grad_norm,
                target_kl=cfg.target_kl, rng=rng,
            )  # fmt: skip
            actor.eval()
            t2 = time.perf_counter()
            env_steps += len(ro.rewards)
            row = {
                "update": update, "env_steps": env_steps,
                "wall_s": wall0 + time.perf_counter() - t_start,
                "rollout_s": t1 - t0, "update_s": t2 - t1,
                "steps_per_s": len(ro.rewards) / max(t1 - t0, 1e-9),
                "train_eta": float(ro.final_eta.mean() * 100),
                "reward": float(ro.rewards.sum() / len(batch)),
                "r_distance": float(ro.terms[:, 0].sum() / len(batch)),
                "r_coverage": float(ro.terms[:, 1].sum() / len(batch)),
                "r_agreement": float(ro.terms[:, 2].sum() / len(batch)),
                "rounds": float(ro.rounds.mean()), "truncated": ro.truncated,
                "lr": lrs[0], **asdict(stats),
            }  # fmt: skip
            _append_csv(run_dir / "log.csv", LOG_FIELDS, row)
            if writer is not None:
                for k, v in row.items():
                    if k != "update":
                        writer.add_scalar(f"train/{k}", v, update)
            bar.update()
            bar.set_postfix(eta=f"{row['train_eta']:.2f}", best=f"{best:.2f}")
            if update % cfg.eval_every == 0 or update == cfg.updates:
                run_eval(update)
            if update % cfg.checkpoint_every == 0 or update == cfg.updates:
                checkpoint(update, wall0 + time.perf_counter() - t_start)
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    if update % cfg.eval_every and update > start:
        run_eval(update)
    checkpoint(update, wall0 + time.perf_counter() - t_start)
    _plot(run_dir)
    return run_dir


def main(argv: list[str] | None = None) -> int:
    """The command line: a config file plus a few overrides."""
    ap = argparse.ArgumentParser(prog="python -m learning.train", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--config", required=True, help="a TOML file from learning/configs/")
    ap.add_argument("--seed", type=int, help="override the config's seed")
    ap.add_argument("--updates", type=int, help="override the number of PPO updates")
    ap.add_argument("--out-dir", help="override the output folder")
    ap.add_argument("--data-dir", help="override where solved training sets are cached")
    ap.add_argument("--time-budget", type=float, dest="time_budget_s",
                    help="stop after this many seconds of wall time")  # fmt: skip
    ap.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    cfg = load_config(
        args.config, seed=args.seed, updates=args.updates, out_dir=args.out_dir,
        data_dir=args.data_dir, time_budget_s=args.time_budget_s,
    )  # fmt: skip
    run_dir = train(cfg, resume=not args.fresh, progress=False if args.quiet else None)
    print(f"run folder: {run_dir}; best model: {run_dir / 'best.pt'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
