"""Training speed per architecture: environment steps per second and seconds per PPO update.

One update is a rollout of ``--worlds`` training worlds x ``--rollouts`` sampled
episodes each (all agents of all worlds answered in one forward pass per
bundle-building step), then the PPO update (``--epochs`` x ``--minibatches``).
An environment step is one consensus round of one world. Runs in this process
with one torch thread, on 5-agent paper training worlds (loose and tight).

Usage (from the project root, where ``learning/`` lives)::

    python benchmarks/bench_training.py [--data-dir mrta-datasets] [--worlds 12]
        [--rollouts 8] [--repeats 3]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the training package

from learning.config import load_config
from learning.data import load_worlds
from learning.policy import Actor, Critic
from learning.ppo import collect, ppo_update
from learning.rewards import RewardWeights
from mrta_opt.bidders.neural import N_FEATURES, NeuralBidder, build_net
from mrta_opt.consensus import CbbaEngine

ARCHS = ("nam", "lstm", "set_transformer", "hybrid")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--data-dir", default="mrta-datasets")
    ap.add_argument("--worlds", type=int, default=12)
    ap.add_argument("--rollouts", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--archs", default=",".join(ARCHS))
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    pool = load_worlds("paper-training", args.data_dir) + load_worlds(
        "paper-training-tight", args.data_dir
    )
    rng = np.random.default_rng(0)
    print("command: python " + " ".join(sys.argv))
    print(f"\n{args.worlds} worlds x {args.rollouts} episodes per update, median of "
          f"{args.repeats} updates, 1 torch thread\n")  # fmt: skip
    print(f"{'arch':<16} {'env steps/s':>11} {'choices/s':>10} {'rollout s':>10} "
          f"{'update s':>9} {'s/update':>9}")  # fmt: skip
    for arch in args.archs.split(","):
        cfg = load_config(f"learning/configs/{arch}.toml")
        net = build_net(arch, N_FEATURES, **cfg.net)
        actor, critic = Actor(net, tau=cfg.tau), Critic()
        opt = torch.optim.Adam([*actor.parameters(), *critic.parameters()], lr=1e-4)
        rows = []
        for _ in range(args.repeats):
            idx = rng.choice(len(pool), args.worlds, replace=False)
            batch = [pool[i] for i in idx for _ in range(args.rollouts)]
            groups = np.repeat(np.arange(args.worlds), args.rollouts)
            t0 = time.perf_counter()
            ro = collect(actor, critic, batch, lambda n=net: CbbaEngine(NeuralBidder(n)),
                         RewardWeights(), max_rounds=30, gamma=1.0, lam=0.95, rng=rng,
                         groups=groups)  # fmt: skip
            t1 = time.perf_counter()
            ppo_update(actor, critic, ro, opt, epochs=cfg.epochs, minibatches=cfg.minibatches,
                       clip=0.2, clip_value=True, entropy_coef=0.0, value_coef=0.5,
                       max_grad_norm=0.5, target_kl=None, rng=rng)  # fmt: skip
            t2 = time.perf_counter()
            rows.append((len(ro.rewards) / (t1 - t0), len(ro.decisions.choice) / (t1 - t0),
                         t1 - t0, t2 - t1, t2 - t0))  # fmt: skip
        m = np.median(np.array(rows), axis=0)
        print(f"{arch:<16} {m[0]:>11.0f} {m[1]:>10.0f} {m[2]:>10.2f} {m[3]:>9.2f} {m[4]:>9.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
