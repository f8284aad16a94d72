"""How much the episodes of one world differ, per training set: what the group baseline weighs.

With ``baseline = "group"`` a world's advantages are its episodes' returns
minus their mean, and the update normalises them over the whole batch, so a
world pulls on the policy in proportion to the spread of its returns. This
script plays ``--rollouts`` sampled episodes of ``--worlds`` training worlds
of each set of a config (from its training split, as
:mod:`learning.train` cuts it), with a model's actor at the config's
sampling temperature, and prints per set the spread (std) of the returns
within a world, and each set's share of the batch's advantage mass under
``"group"`` and ``"group-scaled"`` (:func:`learning.rollout.group_advantages`).

Usage (from the project root)::

    python benchmarks/bench_return_spread.py --config learning/configs/lstm-gated-report.toml \\
        [--model lstm-gated-report] [--data-dir mrta-datasets] [--worlds 24] [--rollouts 8]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the training package

from learning.config import load_config
from learning.data import load_worlds, split
from learning.policy import Actor, Critic
from learning.rewards import RewardWeights
from learning.rollout import GROUP_STD_FLOOR, collect, group_advantages
from learning.run_files import COMMAND_ERRORS, error_message
from learning.workers import RolloutSpec
from mrta_opt._script_args import count
from mrta_opt.bidders.neural import load_bidder


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--config", required=True, help="a training config (its sets and sampling)")
    ap.add_argument("--model", default="learned", help="a shipped model's name or a .pt path")
    ap.add_argument("--data-dir", default="mrta-datasets")
    ap.add_argument("--worlds", type=count(1), default=24, help="training worlds per set")
    ap.add_argument("--rollouts", type=count(1), default=8, help="sampled episodes per world")
    ap.add_argument("--seed", type=count(0), default=0)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:  # the inputs: a bad one is named in one line, before any rollout
        cfg = load_config(args.config, data_dir=args.data_dir)
        net = load_bidder(args.model).net
        sets = {name: load_worlds(name, cfg.data_dir) for name in cfg.datasets}
    except COMMAND_ERRORS as exc:
        ap.error(error_message(exc))
    actor = Actor(net, residual=cfg.residual, warp=cfg.warp, tau=cfg.tau,
                  obs_version=cfg.obs_version).eval()  # fmt: skip
    spec = RolloutSpec(arch=cfg.arch, net=cfg.net, residual=cfg.residual, warp=cfg.warp,
                       obs_version=cfg.obs_version, objective=cfg.objective,
                       weights=RewardWeights(cfg.w_distance, cfg.w_coverage, cfg.w_agreement),
                       max_rounds=cfg.max_rounds)  # fmt: skip
    rng = np.random.default_rng(args.seed)
    picked, set_of = [], []
    for name in cfg.datasets:
        train, _ = split({name: sets[name]}, cfg.held_out)
        chosen = rng.choice(len(train), size=min(args.worlds, len(train)), replace=False)
        picked += [train[int(i)] for i in chosen]
        set_of += [name] * len(chosen)
    k = args.rollouts
    groups = np.repeat(np.arange(len(picked)), k)
    rollout = collect(actor, Critic(), [w for w in picked for _ in range(k)],
                      spec.engine_factory(actor), spec.weights, max_rounds=cfg.max_rounds,
                      gamma=cfg.gamma, lam=cfg.gae_lambda, rng=rng, groups=groups,
                      objective=cfg.objective)  # fmt: skip
    returns = np.bincount(rollout.step_world, weights=rollout.rewards, minlength=len(groups))
    spread = np.array([returns[groups == g].std() for g in range(len(picked))])
    mass = {}
    for scaled in (False, True):
        adv = group_advantages(np.arange(len(groups)), returns, groups, scaled=scaled)
        per_world = np.array([np.abs(adv[groups == g]).sum() for g in range(len(picked))])
        mass[scaled] = per_world / per_world.sum()
    given = sys.argv[1:] if argv is None else argv
    print("command: python " + " ".join([sys.argv[0], *given]))
    print(f"model {args.model}, tau {cfg.tau}, {k} episodes per world, objective {cfg.objective}\n")
    print("| set | worlds | return std: median | p10 | p90 | below the floor (%) "
          "| share of advantage mass: group | group-scaled |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    names = np.array(set_of)
    for name in cfg.datasets:
        sel = names == name
        s = spread[sel]
        print(f"| {name} | {sel.sum()} | {np.median(s):.4f} | {np.percentile(s, 10):.4f} "
              f"| {np.percentile(s, 90):.4f} | {100 * np.mean(s < GROUP_STD_FLOOR):.0f} "
              f"| {100 * mass[False][sel].sum():.0f} % "
              f"| {100 * mass[True][sel].sum():.0f} % |")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
