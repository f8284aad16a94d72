"""Rollouts played in worker processes: ``TrainConfig.workers``.

Each worker process holds the training worlds (sent once, when the pool
starts), builds its own copy of the actor and of the engine factory from a
:class:`RolloutSpec`, and runs one torch thread. Each update the trainer
ships the actor's current weights with the episodes to play; every worker
plays its contiguous share of the batch with :func:`learning.rollout.play`
(the lockstep batched forward pass over all its worlds kept inside it) and
the parent joins the shares (:func:`~learning.rollout.merge_episodes`) and
runs the critic, GAE and the update.

Random streams: episode ``k`` of an update samples its choices from its own
generator, ``default_rng([seed, k])``, where ``seed`` is drawn once per
update from the trainer's generator. What an episode does thus depends on
the seed, its world and the weights alone, not on which worker plays it or
beside which other worlds: a run is the same for a given seed and worker
count, and the same for two worker counts up to the float path of the
batched forward pass (a forward over other batch shapes can round
differently; with bitwise equal network outputs the rollouts are equal).

Workers use the ``spawn`` start method (no fork of a process holding torch
threads) and nothing but the CPU.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from learning.data import TrainingWorld
from learning.policy import Actor
from learning.rewards import TRADE_OBJECTIVES, RewardWeights
from learning.rollout import Episodes, merge_episodes, play
from mrta_opt.bidders.neural import NeuralBidder, build_net, features_of
from mrta_opt.consensus import CbbaEngine

__all__ = [
    "RolloutSpec",
    "RolloutWorkers",
    "balanced_shares",
    "episode_rngs",
    "play_share",
    "world_cost",
]


@dataclass(frozen=True)
class RolloutSpec:
    """What a worker needs to rebuild the actor and play: the network and bid form,
    the objective, the reward weights and the round cap."""

    arch: str
    net: dict[str, Any] = field(default_factory=dict)
    residual: bool = True
    warp: bool = True
    obs_version: str = "phi-v1"
    objective: str = "consensus"
    weights: RewardWeights = field(default_factory=RewardWeights)
    max_rounds: int = 30

    def actor(self) -> Actor:
        """A fresh actor of this form (weights to be loaded)."""
        net = build_net(self.arch, len(features_of(self.obs_version)), **self.net)
        return Actor(net, residual=self.residual, warp=self.warp, obs_version=self.obs_version)

    def engine_factory(self, actor: Actor) -> Any:
        """``make_engine()`` with ``actor``'s network (Phase 3 on for a trade objective)."""
        improve = "trade" if self.objective in TRADE_OBJECTIVES else "none"

        def make_engine() -> CbbaEngine:
            bidder = NeuralBidder(actor.net, residual=self.residual, warp=self.warp,
                                  obs_version=self.obs_version)  # fmt: skip
            return CbbaEngine(bidder, improve=improve)

        return make_engine


def episode_rngs(seed: int, episodes: Sequence[int]) -> list[np.random.Generator]:
    """The random stream of each episode position of an update."""
    return [np.random.default_rng([seed, int(k)]) for k in episodes]


def play_share(
    actor: Actor,
    spec: RolloutSpec,
    worlds: Sequence[TrainingWorld],
    seed: int,
    first: int,
) -> Episodes:
    """Play ``worlds``, positions ``first, first + 1, ...`` of the update's batch.

    What a worker runs; the same call in this process gives the same episodes.
    """
    rngs = episode_rngs(seed, range(first, first + len(worlds)))
    actor.eval()
    return play(actor, worlds, spec.engine_factory(actor), spec.weights,
                max_rounds=spec.max_rounds, rng=rngs, objective=spec.objective)  # fmt: skip


def balanced_shares(costs: Sequence[float], n: int) -> list[NDArray[np.intp]]:
    """Cut positions ``0 .. len(costs) - 1`` into at most ``n`` contiguous, non-empty shares
    of about equal total cost.

    Each cut is placed where the running cost is nearest its target
    (``q / n`` of the total). Equal costs give shares whose sizes differ by
    at most one; a batch ordered by world size (a mixture drawn set by set) is
    not split into a share of small worlds and a share of large ones.
    """
    m = len(costs)
    if m == 0:
        return []
    n = max(1, min(n, m))
    running = np.cumsum(np.asarray(costs, dtype=float))
    cuts = [0]
    for q in range(1, n):
        target = running[-1] * q / n
        cut = int(np.argmin(np.abs(running - target))) + 1
        cuts.append(min(max(cut, cuts[-1] + 1), m - (n - q)))
    cuts.append(m)
    return [np.arange(a, b, dtype=np.intp) for a, b in itertools.pairwise(cuts)]


def world_cost(world: TrainingWorld) -> float:
    """A world's estimated rollout cost: agents x tasks (the bundle-building work of a round)."""
    return float(world.problem.n_agents * world.problem.n_tasks)


# -- inside a worker process ------------------------------------------------------
_WORLDS: list[TrainingWorld] = []
_SPEC: RolloutSpec | None = None
_ACTOR: Actor | None = None


def _start(worlds: list[TrainingWorld], spec: RolloutSpec) -> None:
    global _WORLDS, _SPEC, _ACTOR
    torch.set_num_threads(1)
    _WORLDS, _SPEC, _ACTOR = worlds, spec, spec.actor()


def _play(state: dict[str, torch.Tensor], index: list[int], seed: int, first: int) -> Episodes:
    assert _SPEC is not None and _ACTOR is not None
    _ACTOR.load_state_dict(state)
    return play_share(_ACTOR, _SPEC, [_WORLDS[i] for i in index], seed, first)


class RolloutWorkers:
    """A pool of ``n`` worker processes that play rollouts with copies of the actor.

    Parameters
    ----------
    n : int
        Worker processes (at least 1).
    worlds : sequence of TrainingWorld
        The worlds episodes are drawn from (sent to each worker once).
    spec : RolloutSpec

    Use as a context manager, or call :meth:`close`.
    """

    def __init__(self, n: int, worlds: Sequence[TrainingWorld], spec: RolloutSpec) -> None:
        if n < 1:
            raise ValueError(f"workers must be >= 1, got {n}")
        self.n = n
        self.spec = spec
        self._costs = np.array([world_cost(w) for w in worlds])
        self._pool = ProcessPoolExecutor(
            n, mp_context=mp.get_context("spawn"), initializer=_start,
            initargs=(list(worlds), spec),
        )  # fmt: skip

    def play(self, actor: Actor, index: Sequence[int], seed: int) -> Episodes:
        """Play one episode of world ``index[k]`` per position ``k``, with ``actor``'s weights.

        The batch is cut into ``n`` contiguous shares of about equal estimated
        cost (:func:`balanced_shares`), one per worker; the episodes come back
        in batch order.
        """
        state = {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()}
        shares = balanced_shares(self._costs[np.asarray(index, dtype=np.intp)], self.n)
        futures = [
            self._pool.submit(_play, state, [int(index[i]) for i in s], seed, int(s[0]))
            for s in shares
        ]
        return merge_episodes([f.result() for f in futures])

    def close(self) -> None:
        """Stop the worker processes."""
        self._pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self) -> RolloutWorkers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
