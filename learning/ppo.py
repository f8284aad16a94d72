"""PPO under CTDE: the clipped update on a rollout of the engine.

The rollout (:mod:`learning.rollout`, re-exported here) runs every world of
a batch to convergence (or the round cap), with the actor sampling each
agent's choices from its local observation only. Each (world, round) is a
time step with the team's reward and the critic's value of the global state
before the round; GAE gives its advantage, which every choice made in that
round shares (the agents act together, for one team reward). The update then
runs ``epochs`` passes of ``minibatches`` minibatches, each made of whole
worlds (a recurrent network re-runs each agent's whole sequence of rounds),
with the clipped surrogate, a clipped value loss, an optional entropy bonus
and gradient-norm clipping.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from learning.policy import Actor, Critic, Decisions
from learning.rollout import Rollout, collect, gae, group_advantages

__all__ = [
    "ChoiceBatch",
    "Rollout",
    "UpdateStats",
    "choice_batch",
    "choice_log_probs",
    "collect",
    "gae",
    "group_advantages",
    "ppo_update",
]


@dataclass
class UpdateStats:
    """What one PPO update measured (logged every update)."""

    policy_loss: float
    value_loss: float
    entropy: float
    approx_kl: float
    clip_fraction: float
    explained_variance: float
    tau: float
    epochs_run: int


def _network_outputs(actor: Actor, d: Decisions, obs_rows: NDArray[np.intp]) -> Tensor:
    """The corrections the choices used, ``(len(obs_rows), N)``, with gradients.

    Each (world, agent) sequence that ``obs_rows`` touch is re-run in the
    order it ran (a recurrent network from a zero state), and the ratchet of
    :class:`~mrta_opt.bidders.neural.NeuralBidder` is applied: the correction
    at a round is the least the network gave up to that round (``cummin``).
    The sequences run in buckets of worlds with the same task count, so a
    mixture of small and large worlds is not padded to the largest (in a
    5-20 agent mixture that computes under half the rows), and a recurrent
    network's sequences run longest first, each round on those still
    running; columns past a world's tasks are 0.
    """
    world = np.asarray(d.world)[obs_rows]
    n_rows = np.array([d.features[r].shape[0] for r in obs_rows], dtype=np.intp)
    worlds_, inverse = np.unique(world, return_inverse=True)
    world_width = np.zeros(len(worlds_), dtype=np.intp)
    np.maximum.at(world_width, inverse, n_rows)
    width = int(world_width.max())
    row_width = world_width[inverse]
    order, parts = [], []
    for w in np.unique(row_width):
        sel = np.flatnonzero(row_width == w)
        g = _sequence_outputs(actor.net, d, obs_rows[sel], int(w))
        parts.append(torch.nn.functional.pad(g, (0, width - int(w))))
        order.append(sel)
    position = np.empty(len(obs_rows), dtype=np.intp)
    position[np.concatenate(order)] = np.arange(len(obs_rows))
    return torch.cat(parts)[torch.from_numpy(position)]


def _sequence_outputs(net: Any, d: Decisions, obs_rows: NDArray[np.intp], width: int) -> Tensor:
    """:func:`_network_outputs` for rows whose worlds have at most ``width`` tasks."""
    n_f = d.features[obs_rows[0]].shape[1]
    world = np.asarray(d.world)[obs_rows]
    agent = np.asarray(d.agent)[obs_rows]
    step = np.asarray(d.seq_step)[obs_rows]
    # sequences longest first, so each round runs the network on a prefix of them
    seq_len: dict[tuple[int, int], int] = {}
    for key, t in zip(zip(world.tolist(), agent.tolist()), step.tolist()):
        seq_len[key] = max(seq_len.get(key, 0), t + 1)
    keys = sorted(seq_len, key=lambda key: (-seq_len[key], key))
    key_index = {key: q for q, key in enumerate(keys)}
    length = int(step.max()) + 1
    running = np.array([seq_len[key] for key in keys], dtype=np.intp)
    x = np.zeros((len(keys), length, width, n_f), dtype=np.float32)
    real = np.zeros((len(keys), length, width), dtype=bool)
    valid = np.zeros((len(keys), length), dtype=bool)
    where = np.empty((len(obs_rows), 2), dtype=np.intp)
    for i, r in enumerate(obs_rows):
        q = key_index[(int(world[i]), int(agent[i]))]
        t = int(step[i])
        n = d.features[r].shape[0]
        x[q, t, :n] = d.features[r]
        real[q, t, :n] = True
        valid[q, t] = True
        where[i] = q, t
    prefix = np.arange(length)[None, :] < valid.sum(axis=1)[:, None]
    if not (valid == prefix).all():
        raise ValueError("a minibatch must hold whole sequences (every earlier round)")
    dtype = next(net.parameters()).dtype
    xt, rt = torch.from_numpy(x).to(dtype), torch.from_numpy(real)
    if net.recurrent:
        state = net.initial_state(len(keys), width)
        outs = []
        for t in range(length):
            # the first n sequences are still running at round t; the others have ended
            n = int((running > t).sum())
            g, new = net(xt[:n, t], rt[:n, t], (state[0][:n], state[1][:n]))
            state = (torch.cat([new[0], state[0][n:]]), torch.cat([new[1], state[1][n:]]))
            outs.append(torch.nn.functional.pad(g, (0, 0, 0, len(keys) - n)))
        g_all = torch.stack(outs, dim=1)  # (Q, T, N); 0 past a sequence's end
    else:
        q, t = len(keys), length
        g_all = net(xt.view(q * t, width, n_f), rt.view(q * t, width))[0].view(q, t, width)
    g_all = torch.cummin(g_all, dim=1).values
    return g_all[torch.from_numpy(where[:, 0]), torch.from_numpy(where[:, 1])]


@dataclass(frozen=True)
class ChoiceBatch:
    """The rollout's choices as padded arrays, one row per choice.

    ``base`` (classic score / S, 0 off the support) and ``support``, shape
    ``(choices, N)``; ``choice`` (the task taken), ``logp_old`` (its
    log-probability when sampled), ``world`` (the episode), ``obs`` (the
    network input it used) and ``advantage`` (that of its (world, round)
    step, which every choice of the round shares).
    """

    base: NDArray[np.float32]
    support: NDArray[np.bool_]
    choice: NDArray[np.int64]
    logp_old: NDArray[np.float64]
    world: NDArray[np.intp]
    obs: NDArray[np.intp]
    advantage: NDArray[np.float64]


def choice_batch(rollout: Rollout) -> ChoiceBatch:
    """Pad the choices of ``rollout`` into a :class:`ChoiceBatch`."""
    decisions = rollout.decisions
    n_choices = len(decisions.choice)
    pairs = zip(rollout.step_world.tolist(), rollout.step_round.tolist())
    step_of = {pair: i for i, pair in enumerate(pairs)}
    choice_step = np.array(
        [step_of[(w, r)] for w, r in zip(decisions.choice_world, decisions.round)], dtype=np.intp
    )
    width = max((b.shape[0] for b in decisions.base), default=0)
    base = np.zeros((n_choices, width), dtype=np.float32)
    support = np.zeros((n_choices, width), dtype=bool)
    for i in range(n_choices):
        n = decisions.base[i].shape[0]
        base[i, :n] = decisions.base[i]
        support[i, :n] = decisions.support[i]
    return ChoiceBatch(
        base=base,
        support=support,
        choice=np.asarray(decisions.choice, dtype=np.int64),
        logp_old=np.asarray(decisions.logp),
        world=np.asarray(decisions.choice_world, dtype=np.intp),
        obs=np.asarray(decisions.obs, dtype=np.intp),
        advantage=rollout.advantages[choice_step] if n_choices else np.zeros(0),
    )


def choice_log_probs(
    actor: Actor,
    decisions: Decisions,
    batch: ChoiceBatch,
    episodes: NDArray[np.intp],
) -> tuple[NDArray[np.intp], Tensor, Tensor, Tensor]:
    """The current policy's log-probabilities of the choices made in ``episodes``.

    Every network sequence of those episodes is re-run
    (:func:`_network_outputs`), with gradients.

    Returns
    -------
    rows : ndarray of int
        The choices (rows of ``batch``) of ``episodes``.
    logp : Tensor, shape (len(rows),)
        Of the task each choice took.
    logp_all : Tensor, shape (len(rows), N)
        Over every task (``-inf`` off the support).
    support : Tensor of bool, shape (len(rows), N)
    """
    rows = np.flatnonzero(np.isin(batch.world, episodes))
    obs_rows = np.flatnonzero(np.isin(np.asarray(decisions.world, dtype=np.intp), episodes))
    g = _network_outputs(actor, decisions, obs_rows)
    row_of = np.full(len(decisions.features), -1, dtype=np.intp)
    row_of[obs_rows] = np.arange(obs_rows.size)
    g_choice = g[torch.from_numpy(row_of[batch.obs[rows]])]
    width = g_choice.shape[1]
    base = torch.from_numpy(batch.base[rows, :width]).to(g_choice.dtype)
    support = torch.from_numpy(batch.support[rows, :width])
    logp_all = actor.log_probs(base, g_choice, support)
    logp = logp_all.gather(1, torch.from_numpy(batch.choice[rows])[:, None]).squeeze(1)
    return rows, logp, logp_all, support


def ppo_update(
    actor: Actor,
    critic: Critic,
    rollout: Rollout,
    opt: torch.optim.Optimizer,
    *,
    epochs: int,
    minibatches: int,
    clip: float,
    clip_value: bool,
    entropy_coef: float,
    value_coef: float,
    max_grad_norm: float,
    target_kl: float | None,
    rng: np.random.Generator,
) -> UpdateStats:
    """Run the clipped PPO update on ``rollout``; returns its statistics.

    Each of ``epochs`` passes shuffles the episodes into ``minibatches``
    minibatches of whole episodes (a recurrent network re-runs each agent's
    whole sequence). The loss is the clipped surrogate on the normalised
    advantages, minus ``entropy_coef`` times the entropy, plus ``value_coef``
    times the (clipped) value loss; gradients are clipped to
    ``max_grad_norm``. A pass whose mean approximate KL exceeds ``target_kl``
    ends the update. The tensors take the networks' dtype (float32, or
    float64 for a network cast with ``.double()``).
    """
    decisions = rollout.decisions
    batch = choice_batch(rollout)
    n_choices = batch.choice.size
    episodes = np.unique(rollout.step_world)
    dtype = next(critic.parameters()).dtype
    advantage = batch.advantage
    if n_choices > 1:
        advantage = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
    params = [p for g in opt.param_groups for p in g["params"]]
    stats: list[tuple[float, ...]] = []
    epochs_run = 0
    for _ in range(epochs):
        epochs_run += 1
        kls = []
        for episodes_mb in np.array_split(rng.permutation(episodes), minibatches):
            if episodes_mb.size == 0:
                continue
            has_choices = np.isin(batch.world, episodes_mb).any()
            step_rows = np.flatnonzero(np.isin(rollout.step_world, episodes_mb))
            zero = torch.zeros((), dtype=dtype)
            loss = zero
            policy_loss = entropy = approx_kl = clip_fraction = zero
            if has_choices:
                # policy loss: the clipped surrogate
                choice_rows, logp, logp_all, support = choice_log_probs(
                    actor, decisions, batch, episodes_mb
                )
                logp_old = torch.from_numpy(batch.logp_old[choice_rows]).to(dtype)
                log_ratio = logp - logp_old
                ratio = torch.exp(log_ratio)
                adv = torch.from_numpy(advantage[choice_rows]).to(dtype)
                surrogate = torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv)
                policy_loss = -surrogate.mean()
                # entropy over each choice's support
                probs = logp_all.exp()
                entropy = -(probs * logp_all.masked_fill(~support, 0.0)).sum(-1).mean()
                with torch.no_grad():
                    approx_kl = ((ratio - 1) - log_ratio).mean()
                    clip_fraction = ((ratio - 1).abs() > clip).to(dtype).mean()
                loss = policy_loss - entropy_coef * entropy
            # value loss: the critic against the returns, clipped around the old values
            state = torch.as_tensor(rollout.states[step_rows], dtype=dtype)
            value = critic(state)
            returns = torch.as_tensor(rollout.returns[step_rows], dtype=dtype)
            value_old = torch.as_tensor(rollout.values[step_rows], dtype=dtype)
            value_loss = (value - returns) ** 2
            if clip_value:
                value_clipped = value_old + (value - value_old).clamp(-clip, clip)
                value_loss = torch.max(value_loss, (value_clipped - returns) ** 2)
            value_loss = 0.5 * value_loss.mean()
            loss = loss + value_coef * value_loss
            # optimise
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
            opt.step()
            kls.append(float(approx_kl))
            measured = (policy_loss, value_loss, entropy, approx_kl, clip_fraction)
            stats.append(tuple(float(t.detach()) for t in measured))
        if target_kl is not None and kls and float(np.mean(kls)) > target_kl:
            break
    s = np.array(stats) if stats else np.zeros((1, 5))
    var = float(np.var(rollout.returns))
    ev = 1.0 - float(np.var(rollout.returns - rollout.values)) / var if var > 0 else 0.0
    return UpdateStats(
        policy_loss=float(s[:, 0].mean()),
        value_loss=float(s[:, 1].mean()),
        entropy=float(s[:, 2].mean()),
        approx_kl=float(s[:, 3].mean()),
        clip_fraction=float(s[:, 4].mean()),
        explained_variance=ev,
        tau=float(torch.exp(actor.log_tau).detach()),
        epochs_run=epochs_run,
    )
