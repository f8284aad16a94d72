"""The observation ``Phi``: per (agent, task) features from the agent's LocalView only.

``observe(view)`` returns an ``(agents, tasks, F)`` float32 array, computed in
numpy, and two masks: ``real`` (the task exists; padding when views of
several worlds are stacked) and ``open`` (the agent may bid on it: not in its
bundle). Every length is divided by the mission scale (the diagonal of the
area every agent knows), every count by a size the agent knows, so one model
serves any workspace and swarm size. Nothing is read but the agent's own
``y``, ``z``, bundle, path, start, and the public task positions; the number
of agents is known from the length of the agent's own timestamp vector.

Versions, stored with every trained model (changing a feature means a new
version):

``phi-v3`` (:data:`OBS_VERSION`, the default)
    The reference paper's information model: the agent's own state and the
    task positions. No other agent's position. Unit-free: the bid-valued
    features (``winning_bid``, ``margin``, ``warped_bid``) have the bid
    constant's margin ``C - 2 S`` (:func:`~mrta_opt.bidders.base.length_margin`)
    taken off before they are divided by the scale ``S``, so they read
    ``2 - delta / S``-style values and the same world in any unit of length
    gives the same features (and routes).
``phi-v4`` (:data:`TEAM_OBS_VERSION`)
    ``phi-v3`` plus :data:`TEAM_FEATURES`, which read every agent's *start*
    position (:attr:`LocalView.team_dist_to_tasks`): public team knowledge in
    many deployments, but more than the paper's agents know. Nothing
    about other agents' current bundles or routes is read beyond consensus.
``phi-v5`` (:data:`MESSAGE_OBS_VERSION`)
    ``phi-v4`` plus :data:`MESSAGE_FEATURES`, which read the runner-up bid
    heard through the bid report, an extension of the consensus message
    (:mod:`mrta_opt.consensus.bid_report`; a bidder reading this version
    asks the engine for it, see :func:`message_of`).
``phi-v6`` (:data:`LAYOUT_OBS_VERSION`)
    ``phi-v5`` plus :data:`LAYOUT_FEATURES`, which say how the tasks lie: how
    clumped they are, how crowded each task's neighbourhood is and how far
    the agent's own start is from its nearest task, each against the spacing
    of uniformly scattered tasks. They read only the public task positions and
    the agent's own start.
``phi-v1``, ``phi-v2`` (:data:`LEGACY_OBS_VERSIONS`)
    The same columns as ``phi-v3`` and ``phi-v4``, but the bid-valued
    features are the bids divided by ``S``, constant included: ``C / S`` is
    ``2 + 1 / S`` on worlds of scale at least 1 and ``3`` below, so these
    features (and a model's routes) change with the unit of length. Still
    computed, so models saved with them keep loading and bidding as they did.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mrta_opt.bidders.marginal import WarpedBidder
from mrta_opt.bidders.view import LocalView

__all__ = [
    "FEATURES",
    "LAYOUT_FEATURES",
    "LAYOUT_OBS_VERSION",
    "LEGACY_OBS_VERSIONS",
    "MESSAGE_FEATURES",
    "MESSAGE_OBS_VERSION",
    "N_FEATURES",
    "OBS_VERSION",
    "OBS_VERSIONS",
    "TEAM_FEATURES",
    "TEAM_OBS_VERSION",
    "Observation",
    "features_of",
    "load_factor",
    "message_of",
    "observe",
    "observe_many",
    "uniform_spacing",
]

OBS_VERSION = "phi-v3"
TEAM_OBS_VERSION = "phi-v4"
MESSAGE_OBS_VERSION = "phi-v5"
LAYOUT_OBS_VERSION = "phi-v6"
#: the earlier versions of :data:`OBS_VERSION` and :data:`TEAM_OBS_VERSION`, whose
#: bid-valued features depend on the unit of length (kept so old models load)
LEGACY_OBS_VERSIONS: dict[str, str] = {"phi-v1": OBS_VERSION, "phi-v2": TEAM_OBS_VERSION}

#: feature names of ``phi-v1``, in column order
FEATURES: tuple[str, ...] = (
    "insertion_cost",  # cheapest insertion cost of the task into my path
    "dist_from_start",  # distance from my start to the task
    "dist_from_end",  # distance from the end of my path to the task
    "route_length",  # length of my current path
    "bundle_fill",  # tasks in my bundle / capacity
    "capacity_left",  # (capacity - bundle) / capacity
    "load_factor",  # N_t / (N_u * capacity): how tight capacity is
    "winning_bid",  # the winning bid I know of, less the bid margin (0: none)
    "winner_me",  # 1 if I believe I win the task
    "winner_other",  # 1 if I believe another agent wins it
    "winner_none",  # 1 if nobody is known to hold it
    "margin",  # my classic (unwarped) score minus the winning bid (less the margin: none)
    "position_regret",  # second-cheapest minus cheapest insertion position of the task
    "choice_regret",  # my insertion cost of the task minus my cheapest other task's
    "nearest_task",  # distance to the nearest other task
    "neighbours_free",  # share of the task's 3 nearest tasks nobody holds
    "neighbours_mine",  # share of the task's 3 nearest tasks I hold
    "dist_to_centroid",  # distance from the task to the centroid of all tasks
    "unclaimed_share",  # share of all tasks nobody is known to hold
    "round",  # consensus round / 10
    "warped_bid",  # the classic warped bid min(C - delta, last bid), less the bid margin
)
N_FEATURES = len(FEATURES)

#: the columns ``phi-v2`` adds after ``phi-v1``'s: they read the team's start positions
TEAM_FEATURES: tuple[str, ...] = (
    "start_rank",  # share of the other agents whose start is nearer the task than mine
    "start_regret",  # nearest other agent's start-to-task distance minus mine
    "winner_start_gap",  # the believed winner's start-to-task distance minus mine (0: none / me)
)

#: the columns ``phi-v5`` adds after ``phi-v4``'s: they read the bid report
MESSAGE_FEATURES: tuple[str, ...] = (
    "runner_up_bid",  # the best bid heard from neither me nor the winner, less the margin (0: none)
    "runner_up_lead",  # my claim (a task I hold) or warped bid minus that runner-up (0: none)
)

#: the columns ``phi-v6`` adds after ``phi-v5``'s; each length is divided by the spacing
#: ``0.5 sqrt(A / N_t)`` that uniformly scattered tasks would have (``A``: the area of the
#: tasks' bounding box), so 1 reads "as if uniform" on any workspace and size
LAYOUT_FEATURES: tuple[str, ...] = (
    "task_clumping",  # mean nearest-task distance over the uniform spacing (Clark-Evans ratio)
    "task_isolation",  # the task's nearest-task distance over the uniform spacing
    "start_remoteness",  # my start's distance to its nearest task over the uniform spacing
)  # each clipped at 10

#: observation version -> its feature names
OBS_VERSIONS: dict[str, tuple[str, ...]] = {
    OBS_VERSION: FEATURES,
    TEAM_OBS_VERSION: FEATURES + TEAM_FEATURES,
    MESSAGE_OBS_VERSION: FEATURES + TEAM_FEATURES + MESSAGE_FEATURES,
    LAYOUT_OBS_VERSION: FEATURES + TEAM_FEATURES + MESSAGE_FEATURES + LAYOUT_FEATURES,
    "phi-v1": FEATURES,
    "phi-v2": FEATURES + TEAM_FEATURES,
}
_TEAM_VERSIONS = frozenset({TEAM_OBS_VERSION, "phi-v2", MESSAGE_OBS_VERSION, LAYOUT_OBS_VERSION})


def features_of(version: str) -> tuple[str, ...]:
    """The feature names of observation ``version``.

    Raises
    ------
    ValueError
        For an unknown version, naming the known ones.
    """
    try:
        return OBS_VERSIONS[version]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown observation version {version!r}; known: {', '.join(OBS_VERSIONS)}"
        ) from None


def message_of(version: str) -> str:
    """The consensus message a bidder reading observation ``version`` needs:
    ``"bid_report"`` for ``phi-v5`` and ``phi-v6``, else ``"standard"``."""
    return "bid_report" if "runner_up_bid" in features_of(version) else "standard"


_NEIGHBOURS = 3
_CLIP = 4.0  # lengths beyond 4 diagonals (the inf of tasks on the path) are clipped
_SPACINGS_CLIP = 10.0  # the layout features' ratios to the uniform spacing are clipped here


class Observation:
    """Features and masks of a batch of agents.

    Attributes
    ----------
    features : ndarray, float32, shape (m, n_tasks, F)
    real : ndarray of bool, shape (m, n_tasks)
        The task exists (False only in padding).
    open : ndarray of bool, shape (m, n_tasks)
        The agent may bid on the task (real and not in its bundle).
    score : ndarray, shape (m, n_tasks)
        The classic unwarped score ``C - delta`` (``-inf`` on the bundle), the
        base a residual bidder corrects.
    last_bid : ndarray, shape (m,)
        The agent's bid on the last task of its bundle (``inf`` if empty).
    scale : float
        The mission scale the features are divided by.
    """

    __slots__ = ("features", "last_bid", "open", "real", "scale", "score")

    def __init__(
        self,
        features: NDArray[np.float32],
        real: NDArray[np.bool_],
        open_: NDArray[np.bool_],
        score: NDArray[np.float64],
        last_bid: NDArray[np.float64],
        scale: float,
    ) -> None:
        self.features = features
        self.real = real
        self.open = open_
        self.score = score
        self.last_bid = last_bid
        self.scale = scale


# the last world's (task_dist array, neighbour table), replaced as one tuple (thread-safe)
_neighbour_cache: list[tuple[object, NDArray[np.intp]]] = []


def _neighbour_table(task_dist: NDArray[np.float64]) -> NDArray[np.intp]:
    """Indices of each task's nearest other tasks, nearest first, ``(n_tasks, k)`` (k may be 0).

    The last world's table is kept, compared by the identity of its
    (read-only, cached) distance matrix."""
    cached = _neighbour_cache[0] if _neighbour_cache else None
    if cached is not None and cached[0] is task_dist:
        return cached[1]
    n = task_dist.shape[0]
    k = min(_NEIGHBOURS, n - 1)
    if k <= 0:
        return np.zeros((n, 0), dtype=np.intp)
    d = task_dist + np.diag(np.full(n, np.inf))
    # a stable sort: the nearest k, ties to the lower index, the same on every CPU (numpy
    # leaves the order within argpartition's first k undefined, and its paths differ by CPU)
    table = np.argsort(d, axis=1, kind="stable")[:, :k]
    _neighbour_cache[:] = [(task_dist, table)]
    return table


def world_load_factor(n_tasks: int, n_agents: int, capacity: int) -> float:
    """``N_t / (N_u L_t)``: how tight capacity is on a world of this size, which every
    agent knows."""
    return n_tasks / (n_agents * float(capacity))


def load_factor(view: LocalView) -> float:
    """:func:`world_load_factor` of the view's world (the ``load_factor`` feature)."""
    return world_load_factor(view.n_tasks, view.timestamps.shape[1], view.capacity)


def observe(
    view: LocalView, reward: float | None = None, version: str = OBS_VERSION
) -> Observation:
    """``Phi`` for every agent of ``view`` (see :data:`OBS_VERSIONS`).

    Parameters
    ----------
    view : LocalView
        The agents' local information.
    reward : float, optional
        ``C`` of the classic score; default that of the warped bidder, whose
        own bids (:class:`~mrta_opt.bidders.WarpedBidder`) are the base.
    version : str
        ``"phi-v3"`` (default), ``"phi-v4"`` (adds :data:`TEAM_FEATURES`) or
        ``"phi-v5"`` (adds :data:`MESSAGE_FEATURES` too), ``"phi-v6"`` (adds
        :data:`LAYOUT_FEATURES` too); ``"phi-v1"`` and
        ``"phi-v2"`` are the unit-dependent predecessors of v3 and v4.
    """
    names = features_of(version)
    m, n = view.n_agents, view.n_tasks
    s = view.scale if view.scale > 0 else 1.0
    real = np.ones((m, n), dtype=bool)
    feats = np.zeros((m, n, len(names)), dtype=np.float32)
    if n == 0 or m == 0:
        empty = np.zeros((m, n))
        return Observation(feats, real, real.copy(), empty, np.full(m, np.inf), s)
    classic = WarpedBidder(reward)
    base = classic.bid(view)
    # the bid constant C is 2 S plus a margin: bid-valued features drop the margin
    # (phi-v3, phi-v4), which is what makes them independent of the unit of length
    legacy = version in LEGACY_OBS_VERSIONS
    offset = 0.0 if legacy else classic.constant(view.scale) - 2.0 * view.scale
    open_ = ~view.in_bundle
    delta = view.delta
    assert base.priority is not None
    score = np.where(open_, base.priority, -np.inf)
    warped = np.where(open_, base.values, -np.inf)
    last = view.last_bid
    y, z = view.y, view.z
    me = view.agents[:, None]
    length = view.length.astype(np.float64)
    cap = float(view.capacity)

    def put(name: str, value: NDArray[np.float64] | float) -> None:
        feats[:, :, names.index(name)] = value

    put("insertion_cost", np.where(open_, np.minimum(delta / s, _CLIP), 0.0))
    put("dist_from_start", view.dist_to_tasks / s)
    put("dist_from_end", view.dist_from_end / s)
    put("route_length", (view.route_length / s)[:, None])
    put("bundle_fill", (length / cap)[:, None])
    put("capacity_left", ((cap - length) / cap)[:, None])
    put("load_factor", load_factor(view))
    none = z < 0
    if offset:
        y = np.where(none, 0.0, y - offset)  # a held task's bid less the margin; none: 0
    mine = z == me
    put("winning_bid", np.clip(y / s, -_CLIP, _CLIP))
    put("winner_me", mine)
    put("winner_other", ~none & ~mine)
    put("winner_none", none)
    put("margin", np.where(open_, np.clip((score - offset - y) / s, -_CLIP, _CLIP), 0.0))
    table = view.insertion_table()  # (m, width + 1, n)
    if table.shape[1] >= 2:
        two = np.partition(table, 1, axis=1)[:, :2, :]
        regret = np.where(np.isfinite(two[:, 1]), two[:, 1] - two[:, 0], 0.0)
        put("position_regret", np.where(open_, np.minimum(regret / s, _CLIP), 0.0))
    if n > 1:
        low = np.partition(np.where(open_, delta, np.inf), 1, axis=1)[:, :2]
        other = np.where(delta <= low[:, :1], low[:, 1:2], low[:, :1])  # best among the others
        regret = np.where(np.isfinite(other), delta - other, _CLIP * s)
        put("choice_regret", np.where(open_, np.clip(regret / s, -_CLIP, _CLIP), 0.0))
    tdist = view.task_dist
    if n > 1:
        nn = _neighbour_table(tdist)
        put("nearest_task", (tdist[np.arange(n), nn[:, 0]] / s)[None, :])
        put("neighbours_free", none[:, nn].mean(axis=2))
        put("neighbours_mine", mine[:, nn].mean(axis=2))
    centroid = view.tasks.mean(axis=0)
    put("dist_to_centroid", (np.linalg.norm(view.tasks - centroid, axis=1) / s)[None, :])
    put("unclaimed_share", none.mean(axis=1)[:, None])
    put("round", min(view.round, 30) / 10.0)
    put("warped_bid", np.where(open_, np.clip((warped - offset) / s, -_CLIP, _CLIP), 0.0))
    if version in _TEAM_VERSIONS:
        _team_features(view, put, z, mine | none, s)
    if "runner_up_bid" in names:
        runner_up = view.runner_up
        heard = runner_up > 0.0
        put("runner_up_bid", np.where(heard, np.clip((runner_up - offset) / s, -_CLIP, _CLIP), 0.0))
        own = np.where(mine, view.y, np.where(open_, warped, np.nan))
        lead = np.where(heard & np.isfinite(own), (own - runner_up) / s, 0.0)
        put("runner_up_lead", np.clip(lead, -_CLIP, _CLIP))
    if "task_clumping" in names:
        _layout_features(view, put)
    return Observation(feats, real, open_, score, last, s)


def uniform_spacing(tasks: NDArray[np.float64]) -> float:
    """``0.5 sqrt(A / N_t)``: the mean nearest-neighbour distance of ``N_t`` points
    scattered uniformly over the tasks' bounding box, of area ``A`` (Clark and Evans
    1954). Tasks on one line or one point get a floor of a millionth of their extent."""
    extent = tasks.max(axis=0) - tasks.min(axis=0)
    floor = 1e-6 * float(np.hypot(*extent)) if tasks.shape[0] > 1 else 0.0
    area = max(float(extent[0] * extent[1]), floor * floor)
    return 0.5 * np.sqrt(area / tasks.shape[0]) if area > 0 else 0.0


def _layout_features(view: LocalView, put: Callable[[str, NDArray[Any] | float], None]) -> None:
    """:data:`LAYOUT_FEATURES` (all 0 where the tasks are one point or only one)."""
    n = view.n_tasks
    spacing = uniform_spacing(view.tasks)
    if n < 2 or spacing <= 0:
        return
    tdist = view.task_dist
    nearest = tdist[np.arange(n), _neighbour_table(tdist)[:, 0]]  # the cached table's first
    put("task_clumping", min(float(nearest.mean()) / spacing, _SPACINGS_CLIP))
    put("task_isolation", np.minimum(nearest / spacing, _SPACINGS_CLIP)[None, :])
    remote = view.dist_to_tasks.min(axis=1) / spacing
    put("start_remoteness", np.minimum(remote, _SPACINGS_CLIP)[:, None])


def _team_features(
    view: LocalView,
    put: Callable[[str, NDArray[Any]], None],
    z: NDArray[np.intp],
    not_other: NDArray[np.bool_],
    s: float,
) -> None:
    """:data:`TEAM_FEATURES` from the team's start-to-task distances."""
    team = view.team_dist_to_tasks  # (N_u, n)
    n_agents = team.shape[0]
    mine = team[view.agents]  # (m, n)
    if n_agents < 2:
        return
    closer = (team[None, :, :] < mine[:, None, :]).sum(axis=1)
    put("start_rank", closer / (n_agents - 1))
    low = np.partition(team, 1, axis=0)[:2]  # the two nearest starts of each task
    nearest_other = np.where(mine <= low[0][None, :], low[1][None, :], low[0][None, :])
    put("start_regret", np.clip((nearest_other - mine) / s, -_CLIP, _CLIP))
    winner = np.where(not_other, view.agents[:, None], z)
    gap = np.take_along_axis(team, winner, axis=0) - mine
    put("winner_start_gap", np.clip(gap / s, -_CLIP, _CLIP))


def observe_many(
    views: Sequence[LocalView], reward: float | None = None, version: str = OBS_VERSION
) -> tuple[list[Observation], NDArray[np.float32], NDArray[np.bool_], NDArray[np.bool_]]:
    """``Phi`` of views of several worlds, stacked and padded to the most tasks.

    Returns
    -------
    observations : list of Observation
        One per view.
    features : ndarray, float32, shape (sum of agents, max tasks, F)
    real, open : ndarray of bool, shape (sum of agents, max tasks)
        Padding is neither real nor open.
    """
    obs = [observe(v, reward, version) for v in views]
    rows = sum(o.features.shape[0] for o in obs)
    width = max((o.features.shape[1] for o in obs), default=0)
    feats = np.zeros((rows, width, len(features_of(version))), dtype=np.float32)
    real = np.zeros((rows, width), dtype=bool)
    open_ = np.zeros((rows, width), dtype=bool)
    r = 0
    for o in obs:
        m, n = o.real.shape
        feats[r : r + m, :n] = o.features
        real[r : r + m, :n] = o.real
        open_[r : r + m, :n] = o.open
        r += m
    return obs, feats, real, open_
