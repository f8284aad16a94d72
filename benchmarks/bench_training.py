"""Training speed per architecture: environment steps per second and seconds per PPO update.

One update is a rollout of ``--worlds`` training worlds x ``--rollouts`` sampled
episodes each (all agents of all worlds answered in one forward pass per
bundle-building step), then the PPO update (``--epochs`` x ``--minibatches``).
An environment step is one consensus round of one world. The update runs in
this process on ``--update-threads`` torch threads (``TrainConfig.update_threads``;
each count is timed in turn), the rollout on one thread: in this process
with ``--workers 1``, or in N worker processes (``TrainConfig.workers``,
:mod:`learning.workers`; the pool is started before the timing), on the training sets ``--sets`` (by
default the 5-agent paper sets, loose and tight), each update drawing an
equal share of its worlds from each set. ``--objective trade`` adds Phase 3
after each episode.

Usage (from the project root, where ``learning/`` lives)::

    python benchmarks/bench_training.py [--data-dir mrta-datasets] [--worlds 12]
        [--rollouts 8] [--repeats 3] [--workers 1,2] [--objective consensus]
        [--sets paper-training,paper-training-tight] [--update-threads 1,2]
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
from learning.data import load_worlds, sample_mixture
from learning.policy import Critic
from learning.ppo import ppo_update
from learning.rewards import RewardWeights
from learning.rollout import collect, finish
from learning.run_files import COMMAND_ERRORS, error_message
from learning.workers import RolloutSpec, RolloutWorkers
from mrta_opt._script_args import count, int_list, names

ARCHS = ("nam", "lstm", "set_transformer", "hybrid")


def _time(arch: str, n_workers: int, update_threads: int, pool: list, sizes: list[int],
          args: argparse.Namespace) -> np.ndarray:  # fmt: skip
    """Median (env steps/s, choices/s, rollout s, update s, s/update) over the repeats."""
    cfg = load_config(f"learning/configs/{arch}.toml")
    spec = RolloutSpec(arch=arch, net=cfg.net, objective=args.objective)
    actor, critic = spec.actor(), Critic()
    actor.log_tau.data.fill_(np.log(cfg.tau))
    opt = torch.optim.Adam([*actor.parameters(), *critic.parameters()], lr=1e-4)
    rng = np.random.default_rng(0)  # the same worlds for every worker count
    workers = RolloutWorkers(n_workers, pool, spec) if n_workers > 1 else None
    rows = []
    try:
        if workers is not None:  # start the processes (spawn, imports) before timing
            workers.play(actor, [0], seed=0)
        for _ in range(args.repeats):
            idx = sample_mixture(sizes, [1.0] * len(sizes), args.worlds, rng)
            index = [int(i) for i in idx for _ in range(args.rollouts)]
            groups = np.repeat(np.arange(args.worlds), args.rollouts)
            t0 = time.perf_counter()
            if workers is None:
                ro = collect(actor, critic, [pool[i] for i in index], spec.engine_factory(actor),
                             RewardWeights(), max_rounds=30, gamma=1.0, lam=0.95, rng=rng,
                             groups=groups, objective=args.objective)  # fmt: skip
            else:
                ep = workers.play(actor, index, seed=int(rng.integers(2**63)))
                ro = finish(ep, critic, gamma=1.0, lam=0.95, groups=groups)
            t1 = time.perf_counter()
            torch.set_num_threads(update_threads)
            ppo_update(actor, critic, ro, opt, epochs=cfg.epochs, minibatches=cfg.minibatches,
                       clip=0.2, clip_value=True, entropy_coef=0.0, value_coef=0.5,
                       max_grad_norm=0.5, target_kl=None, rng=rng)  # fmt: skip
            t2 = time.perf_counter()
            torch.set_num_threads(1)
            rows.append((len(ro.rewards) / (t1 - t0), len(ro.decisions.choice) / (t1 - t0),
                         t1 - t0, t2 - t1, t2 - t0))  # fmt: skip
    finally:
        if workers is not None:
            workers.close()
    return np.median(np.array(rows), axis=0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--data-dir", default="mrta-datasets")
    ap.add_argument("--worlds", type=count(1), default=12)
    ap.add_argument("--rollouts", type=count(1), default=8)
    ap.add_argument("--repeats", type=count(1), default=3)
    ap.add_argument("--archs", default=",".join(ARCHS), type=names("architectures", ARCHS))
    ap.add_argument("--workers", default="1", type=int_list("worker counts"),
                    help="worker counts to time, e.g. 1,2")  # fmt: skip
    ap.add_argument("--update-threads", default="1", type=int_list("thread counts"),
                    help="torch threads of the PPO update to time, e.g. 1,2")
    ap.add_argument("--objective", default="consensus", choices=("consensus", "trade"))
    ap.add_argument("--sets", default="paper-training,paper-training-tight",
                    type=names("training sets"),
                    help="training sets the worlds are drawn from, in equal shares")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    try:  # a set that is not one is named in one line, before any rollout
        sets = [load_worlds(name, args.data_dir) for name in args.sets]
    except COMMAND_ERRORS as exc:
        ap.error(error_message(exc))
    pool, sizes = [w for s in sets for w in s], [len(s) for s in sets]
    print("command: python " + " ".join(sys.argv))
    print(f"\n{args.worlds} worlds x {args.rollouts} episodes per update, median of "
          f"{args.repeats} updates, 1 torch thread per rollout process, "
          f"objective {args.objective}, sets {','.join(args.sets)} in equal shares\n")
    print(f"{'arch':<16} {'workers':>7} {'update threads':>14} {'env steps/s':>11} "
          f"{'choices/s':>10} {'rollout s':>10} {'update s':>9} {'s/update':>9}")  # fmt: skip
    for arch in args.archs:
        for n_workers in args.workers:
            for threads in args.update_threads:
                m = _time(arch, n_workers, threads, pool, sizes, args)
                print(f"{arch:<16} {n_workers:>7} {threads:>14} {m[0]:>11.0f} {m[1]:>10.0f} "
                      f"{m[2]:>10.2f} {m[3]:>9.2f} {m[4]:>9.2f}", flush=True)  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
