"""PPO under CTDE: rollouts on the engine, GAE on the team reward, the clipped update.

One rollout runs every world of a batch to convergence (or the round cap),
with the actor sampling each agent's choices from its local observation
only. Each (world, round) is a time step with the team's reward and the
critic's value of the global state before the round; GAE gives its
advantage, which every choice made in that round shares (the agents act
together, for one team reward). The update then runs ``epochs`` passes of
``minibatches`` minibatches, each made of whole worlds (a recurrent network
re-runs each agent's whole sequence of rounds), with the clipped surrogate,
a clipped value loss, an optional entropy bonus and gradient-norm clipping.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from learning.data import TrainingWorld
from learning.env import VecCbbaEnv
from learning.policy import Actor, Critic, Decisions, RolloutPolicy
from learning.rewards import RewardWeights
from mrta_opt.consensus import CbbaEngine

__all__ = ["Rollout", "UpdateStats", "collect", "gae", "ppo_update"]


@dataclass
class Rollout:
    """One batch of episodes.

    ``states``, ``rewards``, ``dones``, ``values``, ``advantages``,
    ``returns``, ``step_world``, ``step_round``: one entry per (world, round).
    ``decisions``: the actor's choices and network inputs.
    """

    decisions: Decisions
    states: NDArray[np.float64]
    rewards: NDArray[np.float64]
    dones: NDArray[np.bool_]
    step_world: NDArray[np.intp]
    step_round: NDArray[np.intp]
    values: NDArray[np.float64]
    advantages: NDArray[np.float64]
    returns: NDArray[np.float64]
    final_eta: NDArray[np.float64]
    rounds: NDArray[np.intp]
    truncated: int
    terms: NDArray[np.float64]


def gae(
    rewards: NDArray[np.float64],
    values: NDArray[np.float64],
    gamma: float,
    lam: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Advantages and returns of one episode (terminal after the last step)."""
    adv = np.zeros_like(rewards)
    last = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        nxt = values[t + 1] if t + 1 < len(rewards) else 0.0
        delta = rewards[t] + gamma * nxt - values[t]
        last = delta + gamma * lam * last
        adv[t] = last
    return adv, adv + values


def collect(
    actor: Actor,
    critic: Critic,
    worlds: Sequence[TrainingWorld],
    make_engine: Callable[[], CbbaEngine],
    weights: RewardWeights,
    *,
    max_rounds: int,
    gamma: float,
    lam: float,
    rng: np.random.Generator,
    sample: bool = True,
    groups: Sequence[int] | None = None,
) -> Rollout:
    """Run every world of ``worlds`` to the end with the actor; returns the rollout.

    Parameters
    ----------
    groups : sequence of int, optional
        Which entries of ``worlds`` are rollouts of the same world. Given, the
        advantage of every round of an episode is its return minus the mean
        return of its group (the shared baseline of POMO, Kwon et al. 2020),
        which removes the spread of world difficulty from the gradient; the
        critic is still trained, as a diagnostic. Without it, GAE on the
        critic's values.
    """
    env = VecCbbaEnv(worlds, make_engine, weights, max_rounds)
    env.reset()
    policy = RolloutPolicy(actor, [e.eps for e in env.engines], rng=rng, sample=sample)
    states, rewards, dones, s_world, s_round, terms = [], [], [], [], [], []
    truncated = 0
    while env.active.size:
        active = env.active
        before = env.state()[active]
        rounds = [env.engines[k].round + 1 for k in active]
        outcomes = env.step(policy.answer)
        for j, o in enumerate(outcomes):
            states.append(before[j])
            rewards.append(o.reward)
            dones.append(o.done)
            s_world.append(o.world)
            s_round.append(rounds[j])
            terms.append(o.terms)
            truncated += o.truncated
    st = np.array(states)
    with torch.no_grad():
        values = critic(torch.as_tensor(st, dtype=torch.float32)).double().numpy()
    rew = np.array(rewards)
    sw = np.array(s_world, dtype=np.intp)
    sr = np.array(s_round, dtype=np.intp)
    adv = np.zeros_like(rew)
    ret = np.zeros_like(rew)
    for k in range(len(worlds)):
        idx = np.flatnonzero(sw == k)
        idx = idx[np.argsort(sr[idx])]
        a, r = gae(rew[idx], values[idx], gamma, lam)
        adv[idx], ret[idx] = a, r
    if groups is not None:
        group = np.asarray(groups)
        episode = np.bincount(sw, weights=rew, minlength=len(worlds))
        mean = {g: episode[group == g].mean() for g in np.unique(group)}
        adv = np.array([episode[k] - mean[group[k]] for k in sw])
    return Rollout(
        decisions=policy.decisions,
        states=st,
        rewards=rew,
        dones=np.array(dones),
        step_world=sw,
        step_round=sr,
        values=values,
        advantages=adv,
        returns=ret,
        final_eta=env.final_etas(),
        rounds=np.array([e.round for e in env.engines], dtype=np.intp),
        truncated=truncated,
        terms=np.array(terms),
    )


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
    """
    width = max(d.features[r].shape[0] for r in obs_rows)
    n_f = d.features[obs_rows[0]].shape[1]
    net = actor.net
    world = np.asarray(d.world)[obs_rows]
    agent = np.asarray(d.agent)[obs_rows]
    step = np.asarray(d.seq_step)[obs_rows]
    keys = sorted(set(zip(world.tolist(), agent.tolist())))
    key_index = {key: q for q, key in enumerate(keys)}
    length = int(step.max()) + 1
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
    xt, rt = torch.from_numpy(x), torch.from_numpy(real)
    if net.recurrent:
        state = net.initial_state(len(keys), width)
        outs = []
        for t in range(length):
            g, new = net(xt[:, t], rt[:, t], state)
            keep = torch.from_numpy(valid[:, t])[:, None, None]
            state = (torch.where(keep, new[0], state[0]), torch.where(keep, new[1], state[1]))
            outs.append(g)
        g_all = torch.stack(outs, dim=1)  # (Q, T, N)
    else:
        q, t = len(keys), length
        g_all = net(xt.view(q * t, width, n_f), rt.view(q * t, width))[0].view(q, t, width)
    g_all = torch.cummin(g_all, dim=1).values
    return g_all[torch.from_numpy(where[:, 0]), torch.from_numpy(where[:, 1])]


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
    """Run the clipped PPO update on ``rollout``; returns its statistics."""
    d = rollout.decisions
    n_choices = len(d.choice)
    worlds = np.unique(rollout.step_world)
    choice_world = np.asarray(d.choice_world, dtype=np.intp)
    obs_world = np.asarray(d.world, dtype=np.intp)
    choice_obs = np.asarray(d.obs, dtype=np.intp)
    # the advantage of the (world, round) each choice was made in
    pairs = zip(rollout.step_world.tolist(), rollout.step_round.tolist())
    key = {pair: i for i, pair in enumerate(pairs)}
    choice_step = np.array([key[(w, r)] for w, r in zip(d.choice_world, d.round)], dtype=np.intp)
    adv_all = rollout.advantages[choice_step] if n_choices else np.zeros(0)
    if n_choices > 1:
        adv_all = (adv_all - adv_all.mean()) / (adv_all.std() + 1e-8)
    width = max((b.shape[0] for b in d.base), default=0)
    base = np.zeros((n_choices, width), dtype=np.float32)
    support = np.zeros((n_choices, width), dtype=bool)
    for i in range(n_choices):
        n = d.base[i].shape[0]
        base[i, :n] = d.base[i]
        support[i, :n] = d.support[i]
    choice = np.asarray(d.choice, dtype=np.int64)
    logp_old = np.asarray(d.logp)
    stats: list[tuple[float, ...]] = []
    epochs_run = 0
    params = [p for g in opt.param_groups for p in g["params"]]
    for _ in range(epochs):
        epochs_run += 1
        kls = []
        for group in np.array_split(rng.permutation(worlds), minibatches):
            if group.size == 0:
                continue
            in_group = np.isin(choice_world, group)
            ci = np.flatnonzero(in_group)
            si = np.flatnonzero(np.isin(rollout.step_world, group))
            obs_rows = np.flatnonzero(np.isin(obs_world, group))
            loss = torch.zeros(())
            p_loss = ent = kl = cf = torch.zeros(())
            if ci.size:
                g = _network_outputs(actor, d, obs_rows)
                row_of = np.full(len(d.features), -1, dtype=np.intp)
                row_of[obs_rows] = np.arange(obs_rows.size)
                gi = g[torch.from_numpy(row_of[choice_obs[ci]])]
                wd = gi.shape[1]
                b = torch.from_numpy(base[ci, :wd])
                sup = torch.from_numpy(support[ci, :wd])
                logp_all = actor.log_probs(b, gi, sup)
                logp = logp_all.gather(1, torch.from_numpy(choice[ci])[:, None]).squeeze(1)
                ratio = torch.exp(logp - torch.from_numpy(logp_old[ci]).float())
                a = torch.from_numpy(adv_all[ci]).float()
                p_loss = -torch.min(ratio * a, ratio.clamp(1 - clip, 1 + clip) * a).mean()
                probs = logp_all.exp()
                ent = -(probs * logp_all.masked_fill(~sup, 0.0)).sum(-1).mean()
                with torch.no_grad():
                    log_ratio = logp - torch.from_numpy(logp_old[ci]).float()
                    kl = ((ratio - 1) - log_ratio).mean()
                    cf = ((ratio - 1).abs() > clip).float().mean()
                loss = p_loss - entropy_coef * ent
            st = torch.as_tensor(rollout.states[si], dtype=torch.float32)
            v = critic(st)
            ret = torch.as_tensor(rollout.returns[si], dtype=torch.float32)
            v_old = torch.as_tensor(rollout.values[si], dtype=torch.float32)
            v_loss = (v - ret) ** 2
            if clip_value:
                v_clip = v_old + (v - v_old).clamp(-clip, clip)
                v_loss = torch.max(v_loss, (v_clip - ret) ** 2)
            v_loss = 0.5 * v_loss.mean()
            loss = loss + value_coef * v_loss
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
            opt.step()
            kls.append(float(kl))
            stats.append(tuple(float(t.detach()) for t in (p_loss, v_loss, ent, kl, cf)))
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
