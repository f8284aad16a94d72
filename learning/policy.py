"""The actor (a bid network and how it samples) and the centralised critic.

The action
    At every bundle-building step an agent with room chooses which task to
    take next, among the tasks its bid outbids (its *support*). The policy is
    a categorical distribution over the support with logits
    ``u_ij / (S * tau)``, where ``u`` is the learned score of
    :func:`mrta_opt.bidders.neural.learned_bids` (the classic warped score
    plus ``S * g``, ``g`` from the network once per round) and ``tau`` a
    learned temperature. The bid placed on the chosen task is the warped
    ``min(u_ij, last bid)`` (``u_ij`` itself with ``warp=False``), as at
    execution. Its mode (``argmax u``) is
    exactly what :class:`~mrta_opt.bidders.neural.NeuralBidder` does, so
    the deterministic policy that is evaluated and shipped is the policy
    trained, and an untrained actor's mode is warped CBBA.

    Why a choice and not a Gaussian on the bids: only the chosen task and its
    bid change the run; a Gaussian over every task's bid spends its variance
    on tasks that are never taken. The choice keeps the engine's own
    re-bidding after each insertion, so the classic part stays exact.

The critic sees the global state (training only): every agent's bundle and
the team's allocation measured against the optimum (:mod:`learning.rewards`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from mrta_opt.bidders.base import Bids
from mrta_opt.bidders.marginal import WarpedBidder
from mrta_opt.bidders.neural import OBS_VERSION, BidNet, learned_bids, observe_many, run_net
from mrta_opt.bidders.neural.bidder import PAPER_OFFSET
from mrta_opt.bidders.view import LocalView
from mrta_opt.consensus.table import outbids

__all__ = ["GLOBAL_FEATURES", "Actor", "Critic", "Decisions", "RolloutPolicy"]

#: what the critic sees per world and round (see :func:`learning.env.global_state`)
GLOBAL_FEATURES = 11


class Actor(nn.Module):
    """A bid network and the sampling temperature of its choices.

    Parameters
    ----------
    net : BidNet
    residual : bool
        The bid form (see :mod:`mrta_opt.bidders.neural.bidder`).
    warp : bool
        Place the warped bid ``min(u, last bid)`` (the bidder's ``warp``).
    tau : float
        Initial temperature, in mission diagonals.
    learn_tau : bool
        Whether the temperature is trained.
    obs_version : str
        The observation the network reads.
    """

    def __init__(self, net: BidNet, *, residual: bool = True, warp: bool = True,
                 tau: float = 0.05, learn_tau: bool = True,
                 obs_version: str = OBS_VERSION) -> None:  # fmt: skip
        super().__init__()
        self.net = net
        self.residual = residual
        self.warp = warp
        self.obs_version = obs_version
        self.log_tau = nn.Parameter(torch.tensor(math.log(tau)), requires_grad=learn_tau)

    def scores(self, base: Tensor, g: Tensor) -> Tensor:
        """``u / S`` from the classic score ``base = (C - delta) / S`` and ``g``."""
        return base + g if self.residual else PAPER_OFFSET + g

    def log_probs(self, base: Tensor, g: Tensor, support: Tensor) -> Tensor:
        """Log-probabilities over the support, ``(D, N)`` (``-inf`` off the support)."""
        logits = self.scores(base, g) / torch.exp(self.log_tau)
        return torch.log_softmax(logits.masked_fill(~support, -torch.inf), dim=-1)


class Critic(nn.Module):
    """``V(global state)``: a small MLP."""

    def __init__(self, n_in: int = GLOBAL_FEATURES, hidden: int = 64) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.Linear(n_in, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(),
            nn.Linear(hidden, 1),
        )  # fmt: skip

    def forward(self, state: Tensor) -> Tensor:
        """``(B, G) -> (B,)``."""
        return self.body(state).squeeze(-1)


@dataclass
class Decisions:
    """What a rollout recorded, in flat lists (padded into tensors for the update).

    Network inputs, one per (world, agent, round) where the network ran:
    ``features`` ``(n_tasks, F)``, ``world``, ``agent``, ``seq_step`` (how many
    times this agent's network ran before: its recurrent step).

    Choices, one per bundle-building step with a non-empty support:
    ``obs`` (index into the network inputs), ``base`` (classic score / S, 0 off
    the support), ``support``, ``choice``, ``logp`` (when sampled), ``round``.
    """

    features: list[NDArray[np.float32]] = field(default_factory=list)
    world: list[int] = field(default_factory=list)
    agent: list[int] = field(default_factory=list)
    seq_step: list[int] = field(default_factory=list)
    obs: list[int] = field(default_factory=list)
    base: list[NDArray[np.float32]] = field(default_factory=list)
    support: list[NDArray[np.bool_]] = field(default_factory=list)
    choice: list[int] = field(default_factory=list)
    logp: list[float] = field(default_factory=list)
    round: list[int] = field(default_factory=list)
    choice_world: list[int] = field(default_factory=list)


class RolloutPolicy:
    """Answers the engine requests of a batch of worlds; samples and records choices.

    The network runs once per agent and round (on the round's first request),
    for all worlds' first requests together in one forward pass; recurrent
    states are kept per world and agent.

    Parameters
    ----------
    actor : Actor
    eps : sequence of float
        Each world's engine bid tie tolerance (``CbbaEngine.eps``), so the
        support is the set of tasks the engine itself would let the agent take.
    rng : numpy.random.Generator or sequence of them
        Draws the Gumbel noise of the sampled choices: one generator for all
        worlds (its draws follow the order of the requests of the whole
        batch), or one per world (each world's draws depend on that world
        alone, so a rollout does not depend on how worlds are batched, e.g.
        across worker processes).
    sample : bool
        Sample choices (training) or take the mode ``argmax u`` (evaluation).
    record : bool
        Keep :class:`Decisions` for the update.
    """

    def __init__(self, actor: Actor, eps: Sequence[float], *,
                 rng: np.random.Generator | Sequence[np.random.Generator],
                 sample: bool = True, record: bool = True) -> None:  # fmt: skip
        n_worlds = len(eps)
        if not isinstance(rng, np.random.Generator) and len(rng) != n_worlds:
            raise ValueError(f"{len(rng)} random generators for {n_worlds} worlds")
        self.actor = actor
        self.eps = list(eps)
        self.rng = rng
        self.sample = sample
        self.record = record
        self.decisions = Decisions()
        self._g: list[NDArray[np.float64] | None] = [None] * n_worlds
        self._obs_row: list[NDArray[np.intp] | None] = [None] * n_worlds
        self._seq: list[NDArray[np.intp] | None] = [None] * n_worlds
        self._state: list[tuple[Tensor, Tensor] | None] = [None] * n_worlds
        self._classic = WarpedBidder()
        self._tau = float(torch.exp(actor.log_tau).detach())

    def _evaluate(self, requests: list[tuple[int, LocalView]]) -> None:
        """One forward pass for the round's first requests of every world."""
        views = [v for _, v in requests]
        obs, feats, real, _ = observe_many(views, version=self.actor.obs_version)
        net = self.actor.net
        state = None
        if net.recurrent:
            parts_h, parts_c = [], []
            width = feats.shape[1]
            for k, v in requests:
                if self._state[k] is None:
                    self._state[k] = net.initial_state(v.timestamps.shape[1], v.n_tasks)
                h, c = self._state[k]
                pad = width - v.n_tasks
                idx = torch.from_numpy(v.agents)
                parts_h.append(nn.functional.pad(h[idx], (0, 0, 0, pad)))
                parts_c.append(nn.functional.pad(c[idx], (0, 0, 0, pad)))
            state = (torch.cat(parts_h), torch.cat(parts_c))
        with torch.inference_mode():
            g, new = run_net(net, feats, real, state)
        r = 0
        for (k, v), o in zip(requests, obs):
            m, n = v.n_agents, v.n_tasks
            n_a = v.timestamps.shape[1]
            if self._g[k] is None:
                self._g[k] = np.full((n_a, n), np.inf)
                self._obs_row[k] = np.full(n_a, -1, dtype=np.intp)
                self._seq[k] = np.zeros(n_a, dtype=np.intp)
            # the ratchet of NeuralBidder: an agent's correction only ever falls
            self._g[k][v.agents] = np.minimum(self._g[k][v.agents], g[r : r + m, :n])
            if new is not None:
                h, c = self._state[k]
                idx = torch.from_numpy(v.agents)
                h[idx], c[idx] = new[0][r : r + m, :n], new[1][r : r + m, :n]
            if self.record:
                d = self.decisions
                for row, agent in enumerate(v.agents):
                    self._obs_row[k][agent] = len(d.features)
                    d.features.append(o.features[row])
                    d.world.append(k)
                    d.agent.append(int(agent))
                    d.seq_step.append(int(self._seq[k][agent]))
            self._seq[k][v.agents] += 1
            r += m

    def answer(self, requests: list[tuple[int, LocalView]]) -> list[Bids]:
        """Bids for each ``(world, view)`` request; the chosen task gets the top priority."""
        first = [(k, v) for k, v in requests if v.step == 0 and v.n_tasks and v.n_agents]
        if first:
            self._evaluate(first)
        out = []
        for k, v in requests:
            if not v.n_tasks or not v.n_agents:
                out.append(Bids(np.zeros((v.n_agents, v.n_tasks))))
                continue
            base = self._classic.bid(v)
            g = self._g[k][v.agents]
            values, u = learned_bids(
                base.priority, v.last_bid, v.scale, g,
                residual=self.actor.residual, warp=self.actor.warp,
            )  # fmt: skip
            if not self.sample and not self.record:
                out.append(Bids(values, u))
                continue
            support = ~v.in_bundle & outbids(values, v.agents[:, None], v.y, v.z, self.eps[k])
            s = v.scale if v.scale > 0 else 1.0
            logits = np.where(support, u / (s * self._tau), -np.inf)
            live = support.any(axis=1)
            if self.sample:
                gen = self.rng if isinstance(self.rng, np.random.Generator) else self.rng[k]
                noise = gen.gumbel(size=logits.shape)
                choice = np.argmax(np.where(support, logits + noise, -np.inf), axis=1)
            else:
                choice = np.argmax(logits, axis=1)
            priority = u.copy()
            rows = np.flatnonzero(live)
            priority[rows] = np.where(np.arange(v.n_tasks) == choice[rows, None], 1.0, 0.0)
            if self.record:
                live_logits = logits[rows]
                shift = live_logits.max(axis=1, keepdims=True)
                lse = np.log(np.exp(live_logits - shift).sum(axis=1)) + shift[:, 0]
                d = self.decisions
                base_s = np.where(support, base.priority / s, 0.0).astype(np.float32)
                for j, row in enumerate(rows):
                    agent = v.agents[row]
                    d.obs.append(int(self._obs_row[k][agent]))
                    d.base.append(base_s[row])
                    d.support.append(support[row])
                    d.choice.append(int(choice[row]))
                    d.logp.append(float(logits[row, choice[row]] - lse[j]))
                    d.round.append(int(v.round))
                    d.choice_world.append(k)
            out.append(Bids(values, priority))
        return out
