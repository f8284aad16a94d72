"""Rollouts on the engine: episodes played by the actor, then their values and advantages.

A rollout is two steps. :func:`play` runs a batch of worlds to the end with
the actor sampling each agent's choices from its local observation only, and
records what happened (:class:`Episodes`: no critic involved). :func:`finish`
adds the critic's values, GAE and (optionally) the group baseline, giving a
:class:`Rollout` for :func:`learning.ppo.ppo_update`. Between the two,
episodes played in several processes are joined by :func:`merge_episodes`
(:mod:`learning.workers`); :func:`collect` is both steps in this process.

Each (world, round) is a time step with the team's reward and the critic's
value of the global state before the round; every choice made in that round
shares its advantage (the agents act together, for one team reward).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from learning.data import TrainingWorld
from learning.env import VecCbbaEnv
from learning.policy import Actor, Critic, Decisions, RolloutPolicy
from learning.rewards import RewardWeights
from mrta_opt.consensus import CbbaEngine

__all__ = [
    "GROUP_STD_FLOOR",
    "Episodes",
    "Rollout",
    "collect",
    "finish",
    "gae",
    "group_advantages",
    "merge_episodes",
    "play",
]

#: added to a world's spread of returns before :func:`group_advantages` divides by it
#: (a team reward of 0.002 is a quarter point of eta at the default ``w_distance``)
GROUP_STD_FLOOR = 0.002

Rng = np.random.Generator | Sequence[np.random.Generator]


@dataclass
class Episodes:
    """What :func:`play` recorded: one batch of episodes, before the critic.

    One entry per (world, round) step: ``states``, ``rewards``,
    ``reward_terms``, ``trade_terms``, ``truncations``, ``step_world``,
    ``step_round`` (as in :class:`Rollout`). ``cut_world`` and ``cut_state``:
    the episodes truncated at the round cap that GAE bootstraps from, with
    the global state after their last round (only under the ``"consensus"``
    objective: under the others the last round is paid for real). One entry
    per episode: ``final_eta``, ``final_eta_trade``, ``rounds``. ``truncated`` counts the truncated
    episodes; ``decisions`` holds the actor's choices and network inputs.
    """

    decisions: Decisions
    states: NDArray[np.float64]
    rewards: NDArray[np.float64]
    reward_terms: NDArray[np.float64]
    trade_terms: NDArray[np.float64]
    truncations: NDArray[np.bool_]
    step_world: NDArray[np.intp]
    step_round: NDArray[np.intp]
    cut_world: NDArray[np.intp]
    cut_state: NDArray[np.float64]
    final_eta: NDArray[np.float64]
    final_eta_trade: NDArray[np.float64]
    rounds: NDArray[np.intp]
    truncated: int


@dataclass
class Rollout:
    """One batch of episodes.

    One entry per (world, round) step: ``states`` (the critic's input before
    the round), ``rewards``, ``reward_terms`` (``r_D, r_C, r_A``),
    ``trade_terms`` (the gain of Phase 3 in eta, on an episode's last step
    under a trade objective, else 0),
    ``truncations`` (the step ended its episode at the round cap, so the run
    would have gone on), ``step_world``, ``step_round``, ``values``,
    ``advantages`` and ``returns`` (the critic's targets).
    One entry per episode: ``last_values`` (the critic's value of the state
    after a truncated episode's last round, which GAE bootstraps from; 0 for
    converged episodes), ``final_eta``, ``final_eta_trade`` (after Phase 3,
    with a trade objective; NaN otherwise), ``rounds`` (consensus rounds).
    ``truncated`` counts the truncated episodes; ``decisions`` holds the
    actor's choices and network inputs.
    """

    decisions: Decisions
    states: NDArray[np.float64]
    rewards: NDArray[np.float64]
    reward_terms: NDArray[np.float64]
    trade_terms: NDArray[np.float64]
    truncations: NDArray[np.bool_]
    step_world: NDArray[np.intp]
    step_round: NDArray[np.intp]
    values: NDArray[np.float64]
    advantages: NDArray[np.float64]
    returns: NDArray[np.float64]
    last_values: NDArray[np.float64]
    final_eta: NDArray[np.float64]
    final_eta_trade: NDArray[np.float64]
    rounds: NDArray[np.intp]
    truncated: int


def gae(
    rewards: NDArray[np.float64],
    values: NDArray[np.float64],
    gamma: float,
    lam: float,
    last_value: float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Advantages and returns of one episode.

    Parameters
    ----------
    rewards, values : ndarray, shape (T,)
        The episode's rewards and the critic's values of the states before them.
    gamma, lam : float
        Discount and GAE ``lambda``.
    last_value : float
        The value of the state after the last step: 0 for an episode that
        terminated (converged), the critic's value for one truncated at the
        round cap (the time limit is not part of the task).
    """
    adv = np.zeros_like(rewards)
    last = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        nxt = values[t + 1] if t + 1 < len(rewards) else last_value
        delta = rewards[t] + gamma * nxt - values[t]
        last = delta + gamma * lam * last
        adv[t] = last
    return adv, adv + values


def group_advantages(
    step_world: NDArray[np.intp],
    rewards: NDArray[np.float64],
    groups: Sequence[int],
    scaled: bool = False,
) -> NDArray[np.float64]:
    """The shared baseline: each step's advantage is its episode's return minus
    the mean return of the episodes of the same world.

    This is POMO's baseline (Kwon et al. 2020; RL4CO's ``shared`` baseline):
    it removes the spread of world difficulty from the gradient without a
    critic. Every step of an episode gets the episode's advantage (the
    undiscounted return: the team reward telescopes to the final measures).

    With ``scaled``, each world's differences are also divided by the spread
    of its returns, ``std + GROUP_STD_FLOOR`` (as GRPO does, Shao et al.
    2024), so every world whose episodes differ weighs about the same in the
    update; without it a world weighs by its spread
    (``benchmarks/bench_return_spread.py`` measures both). The floor keeps
    a world whose episodes barely differ from being blown up to full weight.

    Parameters
    ----------
    step_world : ndarray of int, shape (steps,)
        The episode of each step.
    rewards : ndarray, shape (steps,)
        The team reward of each step.
    groups : sequence of int, one per episode
        Episodes with the same group are rollouts of the same world.
    scaled : bool
        Divide each world's differences by the spread of its returns.
    """
    group = np.asarray(groups)
    episode = np.bincount(step_world, weights=rewards, minlength=len(group))
    adv = np.zeros(len(group))
    for g in np.unique(group):
        members = group == g
        adv[members] = episode[members] - episode[members].mean()
        if scaled:
            adv[members] /= episode[members].std() + GROUP_STD_FLOOR
    return adv[step_world]


def play(
    actor: Actor,
    worlds: Sequence[TrainingWorld],
    make_engine: Callable[[], CbbaEngine],
    weights: RewardWeights,
    *,
    max_rounds: int,
    rng: Rng,
    sample: bool = True,
    objective: str = "consensus",
) -> Episodes:
    """Run every world of ``worlds`` to the end with the actor; returns what happened.

    Parameters
    ----------
    actor : Actor
    worlds : sequence of TrainingWorld
        One episode each (repeat a world for several episodes of it).
    make_engine : callable
        ``make_engine() -> CbbaEngine`` (with ``improve="trade"`` for a trade objective).
    weights : RewardWeights
    max_rounds : int
        The round cap: an episode still running after it is truncated.
    rng : numpy.random.Generator or sequence of them
        Draws the sampled choices: one generator, or one per world (see
        :class:`~learning.policy.RolloutPolicy`).
    sample : bool
        Sample choices (training) or take the mode.
    objective : {"consensus", "trade", "trade-terminal", "margin"}
        What the episode is judged on (:mod:`learning.rewards`).
    """
    env = VecCbbaEnv(worlds, make_engine, weights, max_rounds, objective=objective)
    env.reset()
    policy = RolloutPolicy(actor, [e.eps for e in env.engines], rng=rng, sample=sample)
    states, rewards, truncations, s_world, s_round, terms, trade = [], [], [], [], [], [], []
    after_truncation: dict[int, NDArray[np.float64]] = {}
    n_truncated = 0
    while env.active.size:
        active = env.active
        before = env.state()[active]
        rounds = [env.engines[k].round + 1 for k in active]
        outcomes = env.step(policy.answer)
        for j, o in enumerate(outcomes):
            states.append(before[j])
            rewards.append(o.reward)
            truncations.append(o.truncated)
            s_world.append(o.world)
            s_round.append(rounds[j])
            terms.append(o.reward_terms)
            trade.append(o.trade_term)
            n_truncated += o.truncated
            if o.truncated and objective == "consensus":
                after_truncation[o.world] = env.state_of(o.world)
    cut = sorted(after_truncation)
    n_state = len(states[0]) if states else 0
    return Episodes(
        decisions=policy.decisions,
        states=np.array(states).reshape(len(states), n_state),
        rewards=np.array(rewards, dtype=np.float64),
        reward_terms=np.array(terms, dtype=np.float64).reshape(len(terms), 3),
        trade_terms=np.array(trade, dtype=np.float64),
        truncations=np.array(truncations, dtype=bool),
        step_world=np.array(s_world, dtype=np.intp),
        step_round=np.array(s_round, dtype=np.intp),
        cut_world=np.array(cut, dtype=np.intp),
        cut_state=np.array([after_truncation[k] for k in cut]).reshape(len(cut), n_state),
        final_eta=env.final_etas(),
        final_eta_trade=env.final_etas_trade(),
        # the consensus rounds (the engine's round also counts Phase-3 rounds)
        rounds=np.array(
            [e.consensus_rounds if e.improving else e.round for e in env.engines], dtype=np.intp
        ),
        truncated=n_truncated,
    )


def merge_episodes(parts: Sequence[Episodes]) -> Episodes:
    """One :class:`Episodes` from batches played apart, in order (their worlds renumbered).

    Episode ``k`` of part ``q`` becomes episode ``k`` plus the number of
    episodes of the parts before it; network-input indices are shifted alike.
    """
    episodes = np.cumsum([0] + [len(p.final_eta) for p in parts])
    inputs = np.cumsum([0] + [len(p.decisions.features) for p in parts])
    d = Decisions()
    for q, p in enumerate(parts):
        e, f = int(episodes[q]), int(inputs[q])
        pd = p.decisions
        d.features += pd.features
        d.world += [w + e for w in pd.world]
        d.agent += pd.agent
        d.seq_step += pd.seq_step
        d.obs += [o + f for o in pd.obs]
        d.base += pd.base
        d.support += pd.support
        d.choice += pd.choice
        d.logp += pd.logp
        d.round += pd.round
        d.choice_world += [w + e for w in pd.choice_world]

    def cat(name: str) -> NDArray:
        return np.concatenate([getattr(p, name) for p in parts])

    return Episodes(
        decisions=d, states=cat("states"), rewards=cat("rewards"),
        reward_terms=cat("reward_terms"), trade_terms=cat("trade_terms"),
        truncations=cat("truncations"),
        step_world=np.concatenate([p.step_world + episodes[q] for q, p in enumerate(parts)]),
        step_round=cat("step_round"),
        cut_world=np.concatenate([p.cut_world + episodes[q] for q, p in enumerate(parts)]),
        cut_state=cat("cut_state"), final_eta=cat("final_eta"),
        final_eta_trade=cat("final_eta_trade"), rounds=cat("rounds"),
        truncated=sum(p.truncated for p in parts),
    )  # fmt: skip


def finish(
    ep: Episodes,
    critic: Critic,
    *,
    gamma: float,
    lam: float,
    groups: Sequence[int] | None = None,
    scaled: bool = False,
) -> Rollout:
    """The critic's values, GAE and the advantages of played episodes.

    Parameters
    ----------
    ep : Episodes
    critic : Critic
    gamma, lam : float
        Discount and GAE ``lambda``.
    groups : sequence of int, optional
        Which episodes are rollouts of the same world. Given, the advantages
        are :func:`group_advantages`; the critic is still trained (on the GAE
        returns), as a diagnostic. Without it, GAE on the critic's values.
    scaled : bool
        With ``groups``: divide each world's advantages by the spread of its
        returns (:func:`group_advantages`).
    """
    n_episodes = len(ep.final_eta)
    dtype = next(critic.parameters()).dtype
    with torch.no_grad():
        values = critic(torch.as_tensor(ep.states, dtype=dtype)).double().numpy()
    last_values = np.zeros(n_episodes)
    if ep.cut_world.size:
        with torch.no_grad():
            tail = torch.as_tensor(ep.cut_state, dtype=dtype)
            last_values[ep.cut_world] = critic(tail).double().numpy()
    rew, sw, sr = ep.rewards, ep.step_world, ep.step_round
    adv = np.zeros_like(rew)
    ret = np.zeros_like(rew)
    for k in range(n_episodes):
        idx = np.flatnonzero(sw == k)
        idx = idx[np.argsort(sr[idx])]
        a, r = gae(rew[idx], values[idx], gamma, lam, last_value=float(last_values[k]))
        adv[idx], ret[idx] = a, r
    if groups is not None:
        adv = group_advantages(sw, rew, groups, scaled=scaled)
    return Rollout(
        decisions=ep.decisions, states=ep.states, rewards=rew, reward_terms=ep.reward_terms,
        trade_terms=ep.trade_terms, truncations=ep.truncations, step_world=sw, step_round=sr,
        values=values, advantages=adv, returns=ret, last_values=last_values,
        final_eta=ep.final_eta, final_eta_trade=ep.final_eta_trade, rounds=ep.rounds,
        truncated=ep.truncated,
    )  # fmt: skip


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
    rng: Rng,
    sample: bool = True,
    groups: Sequence[int] | None = None,
    objective: str = "consensus",
    scaled: bool = False,
) -> Rollout:
    """:func:`play` then :func:`finish`, in this process; returns the rollout.

    The parameters are those of the two (see them).
    """
    ep = play(actor, worlds, make_engine, weights, max_rounds=max_rounds, rng=rng,
              sample=sample, objective=objective)  # fmt: skip
    return finish(ep, critic, gamma=gamma, lam=lam, groups=groups, scaled=scaled)
