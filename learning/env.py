"""The training environment: a batch of worlds on the same CBBA engine, round by round.

Each world is a :class:`~mrta_opt.CbbaEngine` (the very engine of
``solve(p, "cbba")``; no CBBA rule is copied here). An environment step is one
consensus round of every unfinished world. Within a round the engines run in
lockstep (:func:`mrta_opt.consensus.step_many`): every bundle-building
request of every world at the same point is answered by one call, so a
policy runs one batched forward pass for all agents of all worlds.

The names follow PettingZoo's ParallelEnv for each world: agents are named
``agent_0 ... agent_{n-1}``, :meth:`VecCbbaEnv.state` gives the critic's
global state and :meth:`VecCbbaEnv.observations` each agent's local view.
One world as a real ``pettingzoo.ParallelEnv`` (spaces, seeding, the
``step`` dicts) is :class:`learning.parallel_env.CbbaParallelEnv`; it needs
the optional ``pettingzoo`` package, which the trainer itself does not.

With a trade objective (``objective="trade"`` or ``"trade-terminal"``, see
:mod:`learning.rewards`) a world that has finished consensus (converged, or
truncated at the round cap) goes on through Phase 3 on the same engine,
exactly as ``solve(p, "cbba")`` does after consensus (``engine.step()``
until ``engine.done``; a Phase-3 round makes no bid request), and its last
step carries the terminal reward on the allocation after trade. The round
cap then ends the episode for real (Phase 3 has run), so it is not
bootstrapped. Under the ``"margin"`` objective an episode is paid once, on
the allocation consensus returns, against warped CBBA's on the same world
(:attr:`learning.data.TrainingWorld.warped_eta`); the round cap ends it for
real too, since that allocation is what ``solve`` returns at the cap.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from learning.data import TrainingWorld
from learning.rewards import (
    OBJECTIVES,
    TRADE_OBJECTIVES,
    Measures,
    RewardWeights,
    final_reward,
    margin_reward,
    measure,
    optimality,
    reward,
)
from mrta_opt.bidders.base import Bids
from mrta_opt.bidders.neural.observation import OBS_VERSION, Observation, observe
from mrta_opt.bidders.view import LocalView
from mrta_opt.consensus import CbbaEngine, StepResult, step_many
from mrta_opt.errors import InvalidOptionError
from mrta_opt.registry import check_int

__all__ = ["RoundOutcome", "VecCbbaEnv", "global_state"]

Answer = Callable[[list[tuple[int, LocalView]]], list[Bids]]


def _check_worlds(worlds: Sequence[TrainingWorld]) -> list[TrainingWorld]:
    """``worlds`` as a list, each a :class:`TrainingWorld`."""
    try:
        out = None if isinstance(worlds, (TrainingWorld, str, bytes)) else list(worlds)
    except TypeError:  # not iterable
        out = None
    if out is None:
        raise InvalidOptionError(f"VecCbbaEnv: worlds must be a sequence of TrainingWorld, "
                                 f"got {type(worlds).__name__}")  # fmt: skip
    for k, w in enumerate(out):
        if not isinstance(w, TrainingWorld):
            raise InvalidOptionError(
                f"VecCbbaEnv: worlds[{k}] is a {type(w).__name__}, not a TrainingWorld "
                "(learning.data.labelled makes one from a Problem)"
            )
    return out


def global_state(engine: CbbaEngine, m: Measures) -> NDArray[np.float64]:
    """The critic's view of one world before a round (:data:`learning.policy.GLOBAL_FEATURES`)."""
    p, s = engine.problem, engine.state
    n_t = max(p.n_tasks, 1)
    count = s.in_bundle.sum(axis=0)
    cap = p.max_route_length
    return np.array([
        m.eta, m.coverage, m.agreement,
        float((count > 1).mean()) if p.n_tasks else 0.0,
        float((count == 0).mean()) if p.n_tasks else 0.0,
        min(engine.round, 30) / 10.0,
        p.n_agents / 20.0, p.n_tasks / 80.0,
        p.n_tasks / (p.n_agents * cap), float(s.length.mean()) / cap,
        n_t / (p.n_agents * 10.0),
    ])  # fmt: skip


@dataclass(frozen=True)
class RoundOutcome:
    """What one environment step did to one world.

    ``reward_terms`` are ``(r_D, r_C, r_A)`` of the consensus round; ``done``
    is converged or truncated, and ``truncated`` is the round cap (the run
    would go on). With a trade objective the last step also has
    ``eta_trade`` (eta after Phase 3) and ``trade_term`` (``eta_trade`` minus
    the eta after the last consensus round); otherwise ``None`` and 0.
    """

    world: int
    reward: float
    reward_terms: tuple[float, float, float]
    measures: Measures
    done: bool
    truncated: bool
    step: StepResult
    eta_trade: float | None = None
    trade_term: float = 0.0


class VecCbbaEnv:
    """A batch of training worlds stepped one consensus round at a time.

    Parameters
    ----------
    worlds : sequence of TrainingWorld
        Worlds with their optimum and optimal owners (the trainer's knowledge).
    make_engine : callable
        ``make_engine() -> CbbaEngine`` (bidder, graph, message loss).
    weights : RewardWeights
    max_rounds : int
        Rounds after which a world is truncated, an integer ``>= 1``.
    objective : {"consensus", "trade", "trade-terminal", "margin"}
        What the episode is judged on (:mod:`learning.rewards`). A trade
        objective needs engines with Phase 3 (``CbbaEngine(improve="trade")``);
        ``"margin"`` needs every world's ``warped_eta``
        (:func:`learning.data.with_warped_eta`).

    Raises
    ------
    InvalidOptionError
        For a world that is not a :class:`~learning.data.TrainingWorld`, a
        ``make_engine`` that is not callable, ``weights`` that are not
        :class:`~learning.rewards.RewardWeights` or a ``max_rounds`` that is
        not an integer ``>= 1``.
    ValueError
        For an unknown ``objective``, or ``"margin"`` without ``warped_eta``.
    """

    def __init__(
        self,
        worlds: Sequence[TrainingWorld],
        make_engine: Callable[[], CbbaEngine],
        weights: RewardWeights,
        max_rounds: int = 30,
        objective: str = "consensus",
    ) -> None:
        if objective not in OBJECTIVES:
            raise ValueError(f"unknown objective {objective!r}; known: {', '.join(OBJECTIVES)}")
        self.objective = objective
        self.worlds = _check_worlds(worlds)
        if not callable(make_engine):
            raise InvalidOptionError(f"VecCbbaEnv: make_engine must be callable (returning a "
                                     f"CbbaEngine), got {type(make_engine).__name__}")  # fmt: skip
        if not isinstance(weights, RewardWeights):
            raise InvalidOptionError(f"VecCbbaEnv: weights must be a RewardWeights, "
                                     f"got {type(weights).__name__}")  # fmt: skip
        if objective == "margin" and not all(np.isfinite(w.warped_eta) for w in self.worlds):
            raise ValueError("objective 'margin' needs each world's warped_eta: pass the worlds "
                             "through learning.data.with_warped_eta first")  # fmt: skip
        self.make_engine = make_engine
        self.weights = weights
        self.max_rounds = check_int("VecCbbaEnv", "max_rounds", max_rounds, minimum=1)
        self.engines: list[CbbaEngine] = []
        self.measures: list[Measures] = []
        self.initial: list[Measures] = []
        self.eta_trade: NDArray[np.float64] = np.zeros(0)
        self.done: NDArray[np.bool_] = np.zeros(0, dtype=bool)
        self._started = False

    # -- PettingZoo-style names ----------------------------------------------
    @staticmethod
    def agent_names(n_agents: int) -> list[str]:
        """``possible_agents`` of a world with ``n_agents`` agents."""
        return [f"agent_{i}" for i in range(n_agents)]

    def reset(self, seed: int | None = None) -> tuple[list[dict[str, Observation]], list[dict]]:
        """Start every world at round 0; returns each world's observations and infos.

        ``seed`` (given) seeds world ``k``'s engine with ``seed + k``: its only
        randomness is message loss (``drop_prob``); without it the engines keep
        the seed ``make_engine`` gave them; it is an integer ``>= 0`` or ``None``.
        """
        seed = check_int("VecCbbaEnv.reset", "seed", seed, minimum=0, allow_none=True)
        self._started = False
        self.engines = []
        for k, w in enumerate(self.worlds):
            engine = self.make_engine()
            if not isinstance(engine, CbbaEngine):
                raise InvalidOptionError(f"VecCbbaEnv: make_engine() must return a CbbaEngine, "
                                         f"got {type(engine).__name__}")  # fmt: skip
            if self.objective in TRADE_OBJECTIVES and engine.improve == "none":
                raise ValueError(
                    f"objective {self.objective!r} needs engines with Phase 3: make_engine "
                    "must build CbbaEngine(..., improve='trade')"
                )
            if seed is not None:
                engine.seed = seed + k
            self.engines.append(engine.reset(w.problem))
        self.measures = [
            measure(w.problem, e.state, w.optimum, w.owner)
            for w, e in zip(self.worlds, self.engines)
        ]
        self.initial = list(self.measures)
        self.eta_trade = np.full(len(self.worlds), np.nan)
        self.done = np.zeros(len(self.worlds), dtype=bool)
        self._started = True
        return [self.observations(k) for k in range(len(self.worlds))], [{} for _ in self.worlds]

    def _world(self, k: int) -> int:
        """``k`` if it is the index of a world of a reset environment."""
        self._require_reset()
        n = len(self.worlds)
        return int(check_int("VecCbbaEnv", "world index", k, minimum=0, maximum=n - 1))

    def _require_reset(self) -> None:
        if not self._started:
            raise RuntimeError("VecCbbaEnv: call reset() first")

    def observations(self, k: int) -> dict[str, Observation]:
        """Each agent's local observation in world ``k`` (its own view only)."""
        engine = self.engines[self._world(k)]
        names = self.agent_names(engine.problem.n_agents)
        version = getattr(engine.bidder, "obs_version", OBS_VERSION)
        return {name: observe(engine.observe([i]), version=version) for i, name in enumerate(names)}

    def state(self) -> NDArray[np.float64]:
        """Global state of every world, ``(n_worlds, G)`` (the critic's input)."""
        self._require_reset()
        return np.stack([global_state(e, m) for e, m in zip(self.engines, self.measures)])

    def state_of(self, k: int) -> NDArray[np.float64]:
        """Global state of world ``k`` alone, ``(G,)``."""
        k = self._world(k)
        return global_state(self.engines[k], self.measures[k])

    @property
    def active(self) -> NDArray[np.intp]:
        """Worlds still running."""
        return np.flatnonzero(~self.done)

    def step(self, answer: Answer) -> list[RoundOutcome]:
        """One round of every active world, requests answered by ``answer``.

        ``answer`` receives ``(world index, LocalView)`` pairs and returns one
        :class:`~mrta_opt.bidders.Bids` per pair.

        Raises
        ------
        RuntimeError
            Before :meth:`reset`, or once every world is done (reset to start
            a new episode).
        """
        self._require_reset()
        active = self.active
        if not active.size:
            raise RuntimeError("VecCbbaEnv: every world is done; call reset() to start again")
        engines = [self.engines[k] for k in active]
        results = step_many(engines, lambda reqs: answer([(int(active[j]), v) for j, v in reqs]))
        out = []
        for k, res in zip(active, results):
            w = self.worlds[k]
            after = measure(w.problem, self.engines[k].state, w.optimum, w.owner)
            r, r_d, r_c, r_a = reward(self.measures[k], after, self.weights)
            self.measures[k] = after
            truncated = not res.converged and self.engines[k].round >= self.max_rounds
            done = res.converged or truncated
            self.done[k] = done
            eta_trade, trade_term = None, 0.0
            if self.objective == "margin":
                r = margin_reward(after.eta, w.warped_eta) if done else 0.0
            elif self.objective in TRADE_OBJECTIVES:
                if done:
                    eta_trade = self._trade(k)
                    trade_term = eta_trade - after.eta
                    r = final_reward(self.objective, r, self.weights,
                                     eta_initial=self.initial[k].eta, eta_consensus=after.eta,
                                     eta_trade=eta_trade)  # fmt: skip
                elif self.objective == "trade-terminal":
                    r = 0.0
            out.append(RoundOutcome(int(k), r, (r_d, r_c, r_a), after, done, truncated, res,
                                    eta_trade, trade_term))  # fmt: skip
        return out

    def _trade(self, k: int) -> float:
        """Run Phase 3 on world ``k``'s engine to its end; eta of the allocation after it."""
        engine, w = self.engines[k], self.worlds[k]
        engine.start_improvement()  # ends consensus here (a no-op once converged)
        while not engine.done:
            engine.step()
        eta = optimality(w.problem.total_cost(engine.result().routes), w.optimum)
        self.eta_trade[k] = eta
        return eta

    def final_etas(self) -> NDArray[np.float64]:
        """``D* / D`` of every world's current valid allocation (consensus alone)."""
        return np.array([m.eta for m in self.measures])

    def final_etas_trade(self) -> NDArray[np.float64]:
        """``D* / D`` after Phase 3, per world (NaN where it has not run)."""
        return self.eta_trade.copy()
