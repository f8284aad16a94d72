"""One training world as a PettingZoo ``ParallelEnv``: an action is a round's bids per agent.

This is the reference paper's interface (Algorithm 1: each agent's bids are
computed once per round, before its bundle loop) and the shape other
multi-agent libraries expect; the trainer itself steps a batch of worlds
with :class:`learning.env.VecCbbaEnv` and does not need this module. It
needs the optional ``pettingzoo`` package (``pip install "mrta-opt[train]"``).

Spaces
    ``observation_space(agent)``: the agent's local features ``Phi``, a
    ``Box`` of shape ``(n_tasks, F)`` (float32; see
    :mod:`mrta_opt.bidders.neural.observation`). ``action_space(agent)``:
    one bid per task, a ``Box`` of shape ``(n_tasks,)`` (float64). Bids must
    be finite: the engine refuses NaN and infinities.
Step
    ``step(actions)`` takes ``{agent: bids}`` (agents left out keep the
    engine's own bidder's bids; a name that is not an agent, or bids that
    are not ``n_tasks`` finite real numbers, raise) and runs one consensus
    round; it returns
    ``(observations, rewards, terminations, truncations, infos)``, each keyed
    by agent. The reward is the team's; ``terminations`` is convergence and
    ``truncations`` the round cap ``max_rounds``. ``infos`` hold the
    measures the reward is made of (``eta``, ``coverage``, ``agreement``:
    :mod:`learning.rewards`), ``round`` and ``score``, the classic warped
    score ``C - delta`` a residual bid corrects.
Seeding
    ``reset(seed=...)`` seeds the action spaces (agent ``i`` with
    ``seed + i``) and the engine (its message loss, when ``drop_prob > 0``).
    ``options`` are accepted and not read (the PettingZoo API test passes some).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

from learning.data import TrainingWorld
from learning.env import VecCbbaEnv
from learning.rewards import RewardWeights
from mrta_opt.bidders.base import Bids
from mrta_opt.bidders.neural.observation import OBS_VERSION, features_of
from mrta_opt.bidders.view import LocalView
from mrta_opt.consensus import CbbaEngine
from mrta_opt.errors import InvalidBidError, InvalidOptionError
from mrta_opt.registry import check_choice

__all__ = ["CbbaParallelEnv"]

Obs = NDArray[np.float32]
Action = NDArray[np.float64]


class CbbaParallelEnv(ParallelEnv[str, Obs, Action]):
    """One world as a PettingZoo ``ParallelEnv`` over the CBBA engine.

    Parameters
    ----------
    world : TrainingWorld
        The world with its optimum (the reward measures against it).
    make_engine : callable
        ``make_engine() -> CbbaEngine``; its bidder answers for agents whose
        bids a step leaves out.
    weights : RewardWeights
    max_rounds : int
        Rounds after which the episode is truncated.
    """

    metadata: ClassVar[dict[str, Any]] = {"name": "mrta_cbba_v0", "render_modes": []}

    def __init__(self, world: TrainingWorld, make_engine: Callable[[], CbbaEngine],
                 weights: RewardWeights, max_rounds: int = 30) -> None:  # fmt: skip
        self._vec = VecCbbaEnv([world], make_engine, weights, max_rounds)
        self.possible_agents = VecCbbaEnv.agent_names(world.problem.n_agents)
        self.agents = []
        self.render_mode = None
        n_tasks = world.problem.n_tasks
        version = getattr(make_engine().bidder, "obs_version", OBS_VERSION)
        n_features = len(features_of(version))
        self._obs_spaces = {
            a: spaces.Box(-np.inf, np.inf, (n_tasks, n_features), np.float32)
            for a in self.possible_agents
        }
        self._action_spaces = {
            a: spaces.Box(-np.inf, np.inf, (n_tasks,), np.float64) for a in self.possible_agents
        }

    def observation_space(self, agent: str) -> spaces.Box:
        """The local features of ``agent``: ``(n_tasks, F)`` float32."""
        return self._obs_spaces[check_choice("CbbaParallelEnv", "agent", agent,
                                             self.possible_agents)]  # fmt: skip

    def action_space(self, agent: str) -> spaces.Box:
        """One bid per task: ``(n_tasks,)`` float64."""
        return self._action_spaces[check_choice("CbbaParallelEnv", "agent", agent,
                                                self.possible_agents)]  # fmt: skip

    def _observe(self) -> tuple[dict[str, Obs], dict[str, NDArray[np.float64]]]:
        obs = self._vec.observations(0)
        names = self.possible_agents
        return (
            {a: obs[a].features[0] for a in names},
            {a: np.asarray(obs[a].score[0], dtype=np.float64) for a in names},
        )

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Obs], dict[str, dict[str, Any]]]:
        """``(observations, infos)`` at round 0."""
        self._vec.reset(seed)
        if seed is not None:
            for i, a in enumerate(self.possible_agents):
                self._action_spaces[a].seed(seed + i)
        self.agents = list(self.possible_agents)
        obs, score = self._observe()
        return obs, {a: self._info(0, score[a]) for a in self.agents}

    def _info(self, round_: int, score: NDArray[np.float64]) -> dict[str, Any]:
        m = self._vec.measures[0]
        return {"eta": m.eta, "coverage": m.coverage, "agreement": m.agreement,
                "round": round_, "score": score}  # fmt: skip

    def state(self) -> NDArray[np.float64]:
        """The critic's global state of the world (:func:`learning.env.global_state`)."""
        return self._vec.state()[0]

    def step(self, actions: dict[str, Action]) -> tuple[
        dict[str, Obs], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict]
    ]:  # fmt: skip
        """One consensus round with the given bids.

        Raises
        ------
        RuntimeError
            Before :meth:`reset` or once the episode is over.
        InvalidOptionError
            For ``actions`` that are not a mapping of agent names.
        InvalidBidError
            For bids that are not ``n_tasks`` finite real numbers.
        """
        if not self.agents:
            raise RuntimeError("CbbaParallelEnv: no episode is running; call reset() first")
        given = self._actions(actions)
        engine = self._vec.engines[0]
        default = engine.bidder.bid(engine.observe())
        values = np.array(getattr(default, "values", default), dtype=np.float64)
        for i, name in enumerate(self.possible_agents):
            if name in given:
                values[i] = given[name]

        def answer(requests: list[tuple[int, LocalView]]) -> list[Bids]:
            return [Bids(values[v.agents]) for _, v in requests]

        (out,) = self._vec.step(answer)
        obs, score = self._observe()
        names = self.possible_agents
        rewards = {a: out.reward for a in names}
        terminations = {a: out.done and not out.truncated for a in names}
        truncations = {a: out.truncated for a in names}
        infos = {a: self._info(out.step.round, score[a]) for a in names}
        if out.done:
            self.agents = []
        return obs, rewards, terminations, truncations, infos

    def _actions(self, actions: Any) -> dict[str, Action]:
        """``actions`` checked: agent names to ``(n_tasks,)`` finite real bids."""
        if not isinstance(actions, Mapping):
            raise InvalidOptionError(f"CbbaParallelEnv.step: actions must be a dict of agent "
                                     f"name to bids, got {type(actions).__name__}")  # fmt: skip
        shape = (self._vec.worlds[0].problem.n_tasks,)
        out = {}
        for name, bids in actions.items():
            check_choice("CbbaParallelEnv.step", "actions key", name, self.possible_agents)
            a = np.asarray(bids)
            if a.dtype.kind not in "iuf":
                raise InvalidBidError(f"CbbaParallelEnv.step: bids of {name} have dtype "
                                      f"{a.dtype}; bids must be real numbers")  # fmt: skip
            if a.shape != shape:
                raise InvalidBidError(f"CbbaParallelEnv.step: bids of {name} have shape "
                                      f"{a.shape}, expected {shape} (one per task)")  # fmt: skip
            bad = np.flatnonzero(~np.isfinite(a))
            if bad.size:
                raise InvalidBidError(f"CbbaParallelEnv.step: bids of {name} are not finite at "
                                      f"tasks {bad[:10].tolist()}")  # fmt: skip
            out[name] = a.astype(np.float64)
        return out
