"""``NeuralBidder``: a bid network inside the CBBA engine, through the Bidder protocol.

The network runs once per agent and consensus round, on the round's first
request (as the reference paper's Algorithm 1 computes its bids), and gives a
correction ``g_ij`` per task. Within the round the classic part is recomputed
after every insertion, as the warped bidder does. Residual form (default)::

    u_ij = (C - delta_ij) + S * g_ij          S: the mission scale

so an untrained network (last layer zero) bids exactly the classic ``warped``
score. Paper form (``residual=False``): ``u_ij = S * (3 + g_ij)``, the
network's output is the bid (up to that fixed affine map, which keeps an
untrained bid positive), fixed for the round. With ``warp=True`` (default)
the bid placed is ``min(u_ij, last bid in my bundle)``, which keeps CBBA
convergent; the task to take is chosen by the unwarped ``u``, as the classic
warped bidder does.

The correction is a ratchet: within a run an agent's ``g_ij`` is the least
the network has given it so far, so a learned term can lower an agent's
interest in a task but never escalate it round after round (two agents
raising each other's bids is the oscillation that stops a learned CBBA from
converging). An untrained network (``g = 0``) is unaffected.

Each network evaluation is one torch call for all agents asked, under
``torch.inference_mode``, with one intra-op thread by default. A recurrent
network keeps a state per (agent, task), advanced once per round.

A bidder is shareable across threads and runs: the engine bids with
``bidder.for_run(n_agents, n_tasks)``, a light copy that holds the run's
corrections and recurrent state and shares the (read-only) network. Calling
``bid`` on the bidder itself keeps that memory on the object (cleared by
``reset``), for one run at a time. torch's intra-op thread count is global
to the process: the bidders set it under one lock, only while no other
bidder is evaluating, and the last one to finish restores it.
"""

from __future__ import annotations

import copy
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from mrta_opt.bidders.base import BaseBidder, Bids
from mrta_opt.bidders.marginal import WarpedBidder
from mrta_opt.bidders.neural.nets import BidNet
from mrta_opt.bidders.neural.observation import (
    OBS_VERSION,
    features_of,
    load_factor,
    message_of,
    observe,
    world_load_factor,
)
from mrta_opt.bidders.view import LocalView
from mrta_opt.problem import Problem

__all__ = ["PAPER_OFFSET", "NeuralBidder", "learned_bids", "run_net"]

#: the paper form's bid is ``S * (PAPER_OFFSET + g)``
PAPER_OFFSET = 3.0

State = tuple[torch.Tensor, torch.Tensor] | None

# torch.set_num_threads is process-global: bidders evaluating at the same time
# share one setting, made by the first to start and restored by the last to end
_threads_lock = threading.Lock()
_threads_users = 0
_threads_saved: int | None = None


@contextmanager
def _intra_op_threads(threads: int | None) -> Iterator[None]:
    """Run with ``threads`` torch intra-op threads (``None``: as is), safely under threads."""
    global _threads_users, _threads_saved
    if threads is None:
        yield
        return
    with _threads_lock:
        if _threads_users == 0:
            previous = torch.get_num_threads()
            if previous != threads:
                torch.set_num_threads(threads)
                _threads_saved = previous
        _threads_users += 1
    try:
        yield
    finally:
        with _threads_lock:
            _threads_users -= 1
            if _threads_users == 0 and _threads_saved is not None:
                torch.set_num_threads(_threads_saved)
                _threads_saved = None


def learned_bids(
    score: NDArray[np.float64],
    last_bid: NDArray[np.float64],
    scale: float,
    g: NDArray[np.float64],
    *,
    residual: bool = True,
    warp: bool = True,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The bids placed and the learned score ``u`` from the network's output ``g``.

    Parameters
    ----------
    score : ndarray, shape (m, n_tasks)
        The classic unwarped score ``C - delta`` (``-inf`` on the bundle).
    last_bid : ndarray, shape (m,)
        Each agent's bid on the last task of its bundle (``inf`` if empty).
    scale : float
        The mission scale ``S``.
    g : ndarray, shape (m, n_tasks)
        The network's output.

    Returns
    -------
    values, priority : ndarray, shape (m, n_tasks)
        The bids (warped if ``warp``) and the unwarped score ``u`` that picks
        the task to take; ``-inf`` where ``score`` is.
    """
    s = scale if scale > 0 else 1.0
    u = score + s * g if residual else s * (PAPER_OFFSET + g)
    u = np.where(np.isneginf(score), -np.inf, u)
    values = np.minimum(u, last_bid[:, None]) if warp else u
    return values, u


def run_net(
    net: BidNet,
    features: NDArray[np.float32],
    real: NDArray[np.bool_],
    state: State = None,
) -> tuple[NDArray[np.float64], State]:
    """One forward pass on stacked features ``(B, N, F)``; ``g`` as float64 ``(B, N)``."""
    g, new = net(torch.from_numpy(features), torch.from_numpy(real), state)
    return g.double().numpy(), new


class NeuralBidder(BaseBidder):
    """A :class:`~mrta_opt.bidders.Bidder` whose score is corrected (or made) by a network.

    Parameters
    ----------
    net : BidNet
        The network (see :mod:`mrta_opt.bidders.neural.nets`).
    residual : bool
        Correct the classic warped score (default) or bid the network's output.
    warp : bool
        Cap each new bid at the agent's last bid (keeps CBBA convergent).
    name : str, optional
        For reports; default ``"neural-<arch>"``.
    threads : int or None
        torch intra-op threads while bidding (default 1; ``None``: leave as is).
        The setting is process-wide: while several bidders evaluate at once,
        the first one's setting holds.
    metadata : dict, optional
        The model's JSON record (architecture, training, evaluation).
    obs_version : str
        The observation the network reads (``"phi-v3"``, default, or
        ``"phi-v4"``, ``"phi-v5"`` (which has the engine send the bid report),
        or the unit-dependent predecessors ``"phi-v1"`` and ``"phi-v2"``; see
        :mod:`mrta_opt.bidders.neural.observation`).
    """

    recompute = True

    def __init__(
        self,
        net: BidNet,
        *,
        residual: bool = True,
        warp: bool = True,
        name: str | None = None,
        threads: int | None = 1,
        metadata: dict[str, Any] | None = None,
        obs_version: str = OBS_VERSION,
    ) -> None:
        if not isinstance(net, BidNet):
            raise TypeError(f"net must be a BidNet, got {type(net).__name__}")
        n_features = len(features_of(obs_version))
        if net.config.get("n_features") != n_features:
            raise ValueError(
                f"the network reads {net.config.get('n_features')} features, "
                f"observation {obs_version!r} has {n_features}"
            )
        for opt, value in (("residual", residual), ("warp", warp)):
            if not isinstance(value, bool):
                raise TypeError(f"{opt} must be True or False, got {value!r}")
        self.net = net.eval()
        self.residual = residual
        self.warp = warp
        self.name = name or f"neural-{net.arch}"
        self.threads = threads
        self._record: dict[str, Any] = dict(metadata or {})
        self._metadata: dict[str, Any] | None = None
        self.obs_version = obs_version
        #: the consensus message the observation needs (``"bid_report"`` for phi-v5)
        self.message = message_of(obs_version)
        self._classic = WarpedBidder()
        self._g: NDArray[np.float64] | None = None
        self._state: State = None

    def __repr__(self) -> str:
        return (
            f"NeuralBidder(name={self.name!r}, arch={self.net.arch!r}, "
            f"residual={self.residual}, warp={self.warp}, obs_version={self.obs_version!r})"
        )

    @property
    def metadata(self) -> dict[str, Any]:
        """The model's record (training config, evaluation): this bidder's own copy,
        made on first access, so changing it changes no other bidder."""
        if self._metadata is None:
            self._metadata = copy.deepcopy(self._record)
        return self._metadata

    def bid_scale(self, scale: float) -> float:
        """Bids are lengths (the classic score plus ``S g``): ties are relative to the scale."""
        return self._classic.bid_scale(scale)

    def reset(self, n_agents: int, n_tasks: int) -> None:
        """Clear the round's corrections and the recurrent state for a new world."""
        self._g = np.full((n_agents, n_tasks), np.inf)
        self._state = self.net.initial_state(n_agents, n_tasks) if self.net.recurrent else None

    def for_run(self, n_agents: int, n_tasks: int) -> NeuralBidder:
        """A copy for one run: its own corrections and recurrent state, the same network.

        The engine bids with it, so this bidder can serve other runs (and
        threads) at the same time; nothing of the run is written to ``self``.
        """
        run = copy.copy(self)
        run._g = None
        run._state = None
        run.reset(n_agents, n_tasks)
        return run

    def _gate_closed(self, view: LocalView) -> bool:
        """Whether the network's load gate makes its output 0 on this world: then the
        network (and the observation) need not run."""
        return self._gate_closed_at(load_factor(view))

    def _gate_closed_at(self, load: float) -> bool:
        """The gate's decision at load factor ``load``. The margin keeps this exactly
        the network's own float32 decision."""
        gate = self.net.load_gate
        return gate is not None and float(np.float32(load)) < gate[0] - 1e-6

    def message_for(self, problem: Problem) -> str:
        """The consensus message on ``problem``: standard where the load gate is closed
        (nothing reads the bid report there, so it is not sent), else :attr:`message`.
        The load factor ``N_t / (N_u L_t)`` is public, so every agent agrees."""
        load = world_load_factor(problem.n_tasks, problem.n_agents, problem.max_route_length)
        return "standard" if self._gate_closed_at(load) else self.message

    def _evaluate(self, view: LocalView) -> None:
        """Run the network on the view's agents; store their corrections (and state)."""
        assert self._g is not None
        if self._gate_closed(view):
            self._g[view.agents] = np.minimum(self._g[view.agents], 0.0)
            return
        obs = observe(view, version=self.obs_version)
        rows = view.agents
        state = None
        every_agent = False
        if self._state is not None:
            n = self._state[0].shape[0]
            every_agent = len(rows) == n and bool((rows == np.arange(n)).all())
            if every_agent:  # the usual lockstep request: no gather, no scatter
                state = self._state
            else:
                idx = torch.from_numpy(rows)
                state = (self._state[0][idx], self._state[1][idx])
        with _intra_op_threads(self.threads), torch.inference_mode():
            g, new = run_net(self.net, obs.features, obs.real, state)
            # in inference mode: the state may hold inference tensors from a full step
            if new is not None and self._state is not None:
                if every_agent:
                    self._state = (new[0], new[1])
                else:
                    self._state[0][idx], self._state[1][idx] = new
        assert self._g is not None
        self._g[rows] = np.minimum(self._g[rows], g)

    def bid(self, view: LocalView) -> Bids:
        """Bids of the view's agents; the network runs on a round's first request."""
        if self._g is None or self._g.shape != (view.timestamps.shape[1], view.n_tasks):
            self.reset(view.timestamps.shape[1], view.n_tasks)
        if view.n_tasks and view.n_agents and view.step == 0:
            self._evaluate(view)
        assert self._g is not None
        base = self._classic.bid(view)
        assert base.priority is not None
        g = self._g[view.agents]
        if self.residual and self.warp and not g.any():
            return base  # no correction (a closed gate): exactly the warped bid
        values, priority = learned_bids(
            base.priority,
            view.last_bid,
            view.scale,
            g,
            residual=self.residual,
            warp=self.warp,
        )
        return Bids(values, priority)
