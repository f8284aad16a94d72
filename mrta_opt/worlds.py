"""Seeded random worlds, including the reference paper's distributions.

Every set is reproducible: world ``k`` of a set depends only on the set's
seed and ``k`` (``numpy.random.SeedSequence`` spawn keys), so the first 100
worlds of a 1000-world set are the 100-world set.

Arguments are checked before anything is drawn: counts are integers (not
booleans) within :data:`MAX_AGENTS`, :data:`MAX_TASKS` and
:data:`MAX_WORLDS`, seeds are integers ``>= 0`` (a
``numpy.random.SeedSequence`` or ``None`` for fresh entropy), and anything
else raises :class:`~mrta_opt.errors.InvalidProblemError` naming the
argument.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from mrta_opt.errors import InvalidOptionError, InvalidProblemError
from mrta_opt.problem import MAX_COORDINATE, Problem
from mrta_opt.registry import check_int

__all__ = [
    "MAX_AGENTS",
    "MAX_TASKS",
    "MAX_WORLDS",
    "PAPER_SIDE_RANGE",
    "PAPER_VALIDATION_AGENTS",
    "WORLD_FAMILIES",
    "CapacityPolicy",
    "family_set",
    "family_world",
    "paper_world",
    "random_problem",
    "resolve_capacity",
    "training_set",
    "validation_set",
]

CapacityPolicy = Literal["loose", "tight"] | int | None

PAPER_SIDE_RANGE = (25.0, 55.0)
PAPER_TRAINING_AGENTS = 5
PAPER_TRAINING_TASKS = (10, 20)
PAPER_VALIDATION_AGENTS = (5, 10, 15, 20)
PAPER_TASKS_PER_AGENT = (2, 4)
TRAINING_SEED = 20260
VALIDATION_SEED = 20261
FAMILY_SEED = 20262

#: named world families beside the paper's uniform square (:func:`family_set`)
WORLD_FAMILIES: tuple[str, ...] = ("uniform", "clustered", "rectangular", "depot")
_CLUSTERS = (2, 5)  # clustered: this many task clusters (inclusive)
_CLUSTER_STD = 0.06  # clustered: each cluster's standard deviation, as a share of the side
_ASPECT = 4.0  # rectangular: width / height, at the paper square's area
_DEPOTS = (1, 3)  # depot: this many bases the agents start from (inclusive)
_DEPOT_STD = 0.03  # depot: the spread of the starts around their base, as a share of the side

#: most agents one generated world may hold (so that a typo does not allocate terabytes)
MAX_AGENTS = 10**6
#: most tasks one generated world may hold
MAX_TASKS = 10**6
#: most worlds one generated set may hold (a set is built in memory, world by world)
MAX_WORLDS = 10**7
#: most agents of a validation or family set, whose worlds hold up to 4 tasks per agent
_MAX_SET_AGENTS = MAX_TASKS // PAPER_TASKS_PER_AGENT[1]

Seed = int | np.random.SeedSequence | None


def _check_count(
    where: str, name: str, value: Any, minimum: int, maximum: int | None = None
) -> int:
    """``value`` as an int in ``[minimum, maximum]``, else :class:`InvalidProblemError`."""
    try:
        n = check_int(where, name, value, minimum=minimum)
    except InvalidOptionError as exc:
        raise InvalidProblemError(str(exc)) from None
    assert n is not None
    if maximum is not None and n > maximum:
        raise InvalidProblemError(
            f"{where}: {name}={n} is above the limit of {maximum:,} (worlds are built in memory)"
        )
    return n


def _check_seed(where: str, seed: Any) -> int | np.random.SeedSequence | None:
    """``seed`` if it is an int ``>= 0`` (as an int), a ``SeedSequence`` or ``None``."""
    if isinstance(seed, np.random.SeedSequence):
        return seed
    try:
        return check_int(where, "seed", seed, minimum=0, allow_none=True)
    except InvalidOptionError as exc:
        raise InvalidProblemError(f"{exc} (or a numpy.random.SeedSequence)") from None


def _check_side(where: str, side: Any, name: str = "side") -> float:
    """``side`` if it is a positive finite number at most ``MAX_COORDINATE``."""
    ok = not isinstance(side, (bool, np.bool_)) and isinstance(
        side, (int, float, np.integer, np.floating)
    )
    try:
        ok = ok and math.isfinite(side) and 0 < side <= MAX_COORDINATE
    except OverflowError:  # an int beyond the float range
        ok = False
    if not ok:
        raise InvalidProblemError(
            f"{where}: {name} must be a positive number at most {MAX_COORDINATE:g} (the "
            f"coordinate limit that keeps every distance finite), got {side!r}"
        )
    return side


def _check_policy(where: str, policy: Any) -> None:
    """``policy`` is a capacity policy (see :func:`resolve_capacity`)."""
    if policy is None or (isinstance(policy, str) and policy in ("loose", "tight")):
        return
    if isinstance(policy, (int, np.integer)) and not isinstance(policy, (bool, np.bool_)):
        if policy >= 1:
            return
    raise InvalidProblemError(
        f"{where}: capacity policy must be 'loose', 'tight', an int >= 1 or None, got {policy!r}"
    )


def _check_rng(where: str, rng: Any) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise InvalidProblemError(
            f"{where}: rng must be a numpy.random.Generator (e.g. numpy.random.default_rng(0)), "
            f"got {type(rng).__name__}"
        )
    return rng


def resolve_capacity(policy: CapacityPolicy, n_agents: int, n_tasks: int) -> int | None:
    """Turn a capacity policy into ``L_t``.

    ``"loose"``: ``L_t = N_t`` (at least 1); ``"tight"``: ``ceil(N_t / N_u) + 1``;
    an int ``>= 1`` is used as is; ``None`` means unlimited.

    Raises
    ------
    InvalidProblemError
        For another policy (a bool, a float, an int below 1, ...), or
        ``n_agents`` not an integer ``>= 1`` or ``n_tasks`` not an integer ``>= 0``.
    """
    _check_policy("resolve_capacity", policy)
    n_agents = _check_count("resolve_capacity", "n_agents", n_agents, 1)
    n_tasks = _check_count("resolve_capacity", "n_tasks", n_tasks, 0)
    if policy is None:
        return None
    if policy == "loose":
        return max(1, n_tasks)
    if policy == "tight":
        return math.ceil(n_tasks / n_agents) + 1
    return int(policy)


def _rng(seed: Seed, index: int | None = None) -> np.random.Generator:
    if index is None:
        return np.random.default_rng(seed)
    entropy = seed.entropy if isinstance(seed, np.random.SeedSequence) else seed
    return np.random.default_rng(np.random.SeedSequence(entropy, spawn_key=(index,)))


def random_problem(
    n_agents: int,
    n_tasks: int,
    side: float = 50.0,
    seed: Seed = None,
    capacity: CapacityPolicy = None,
) -> Problem:
    """Agents and tasks uniform in the square ``[0, side]^2``.

    Parameters
    ----------
    n_agents, n_tasks : int
        Sizes: ``1 <= n_agents <= MAX_AGENTS``, ``0 <= n_tasks <= MAX_TASKS``.
    side : float
        Side of the square workspace (positive, at most ``MAX_COORDINATE``).
    seed : int, optional
        Seed of the generator (an integer ``>= 0``, or a
        ``numpy.random.SeedSequence``); ``None`` draws fresh entropy.
    capacity : {'loose', 'tight'}, int or None
        Capacity policy (see :func:`resolve_capacity`); ``None`` is unlimited.

    Raises
    ------
    InvalidProblemError
        For an argument of the wrong type or out of range, naming it.
    """
    n_agents = _check_count("random_problem", "n_agents", n_agents, 1, MAX_AGENTS)
    n_tasks = _check_count("random_problem", "n_tasks", n_tasks, 0, MAX_TASKS)
    _check_side("random_problem", side)
    seed = _check_seed("random_problem", seed)
    _check_policy("random_problem", capacity)
    rng = _rng(seed)
    return _uniform_world(rng, n_agents, n_tasks, side, capacity)


def _uniform_world(
    rng: np.random.Generator, n_agents: int, n_tasks: int, side: float, capacity: CapacityPolicy
) -> Problem:
    agents = rng.uniform(0.0, side, size=(n_agents, 2))
    tasks = rng.uniform(0.0, side, size=(n_tasks, 2))
    return Problem(agents, tasks, resolve_capacity(capacity, n_agents, n_tasks))


def paper_world(
    rng: np.random.Generator,
    n_agents: int,
    task_range: tuple[int, int],
    side_range: tuple[float, float] = PAPER_SIDE_RANGE,
    capacity: CapacityPolicy = "loose",
) -> Problem:
    """One world of the paper's kind: ``N_t`` and the side drawn uniformly (inclusive).

    Parameters
    ----------
    rng : numpy.random.Generator
        The world's generator.
    n_agents : int
        Swarm size, ``1 <= n_agents <= MAX_AGENTS``.
    task_range : (int, int)
        Least and most tasks, ``0 <= lo <= hi <= MAX_TASKS``.
    side_range : (float, float)
        Least and largest side, ``0 < lo <= hi <= MAX_COORDINATE``.
    capacity : {'loose', 'tight'}, int or None
        Capacity policy (see :func:`resolve_capacity`).

    Raises
    ------
    InvalidProblemError
        For an argument of the wrong type or out of range, naming it.
    """
    w = "paper_world"
    _check_rng(w, rng)
    _check_count(w, "n_agents", n_agents, 1, MAX_AGENTS)
    if not (isinstance(task_range, (tuple, list, np.ndarray)) and len(task_range) == 2):
        raise InvalidProblemError(f"{w}: task_range must be a pair (lo, hi), got {task_range!r}")
    lo_t = _check_count(w, "task_range[0]", task_range[0], 0, MAX_TASKS)
    _check_count(w, "task_range[1]", task_range[1], lo_t, MAX_TASKS)
    if not (isinstance(side_range, (tuple, list, np.ndarray)) and len(side_range) == 2):
        raise InvalidProblemError(f"{w}: side_range must be a pair (lo, hi), got {side_range!r}")
    _check_side(w, side_range[0], "side_range[0]")
    if _check_side(w, side_range[1], "side_range[1]") < side_range[0]:
        raise InvalidProblemError(f"{w}: side_range must have lo <= hi, got {side_range!r}")
    _check_policy("paper_world", capacity)
    n_tasks = int(rng.integers(task_range[0], task_range[1] + 1))
    side = float(rng.uniform(*side_range))
    return _uniform_world(rng, n_agents, n_tasks, side, capacity)


def training_set(
    n_worlds: int = 1000, seed: Seed = TRAINING_SEED, capacity: CapacityPolicy = "loose"
) -> list[Problem]:
    """The paper's training set: 5 agents, 10-20 tasks, side in [25, 55].

    Parameters
    ----------
    n_worlds : int
        How many worlds, ``0 <= n_worlds <= MAX_WORLDS``.
    seed : int
        Seed of the set (an integer ``>= 0`` or a ``numpy.random.SeedSequence``;
        ``None`` draws fresh entropy).
    capacity : {'loose', 'tight'}, int or None
        Capacity policy (see :func:`resolve_capacity`).

    Raises
    ------
    InvalidProblemError
        For an argument of the wrong type or out of range, naming it.
    """
    n_worlds = _check_count("training_set", "n_worlds", n_worlds, 0, MAX_WORLDS)
    seed = _check_seed("training_set", seed)
    _check_policy("training_set", capacity)
    return [
        paper_world(_rng(seed, k), PAPER_TRAINING_AGENTS, PAPER_TRAINING_TASKS, capacity=capacity)
        for k in range(n_worlds)
    ]


def validation_set(
    n_agents: int,
    n_worlds: int = 1000,
    seed: Seed = None,
    capacity: CapacityPolicy = "loose",
) -> list[Problem]:
    """The paper's validation set for ``n_agents``: ``N_t`` uniform in ``[2 N_u, 4 N_u]``.

    The default seed depends on ``n_agents`` and differs from the training
    seed, so each set is independent of the others.

    Parameters
    ----------
    n_agents : int
        Swarm size, ``1 <= n_agents <= MAX_TASKS // 4`` (so that every
        world holds at most ``MAX_TASKS`` tasks).
    n_worlds : int
        How many worlds, ``0 <= n_worlds <= MAX_WORLDS``.
    seed : int, optional
        Seed of the set (an integer ``>= 0`` or a ``numpy.random.SeedSequence``);
        ``None``: the default seed of ``n_agents``.
    capacity : {'loose', 'tight'}, int or None
        Capacity policy (see :func:`resolve_capacity`).

    Raises
    ------
    InvalidProblemError
        For an argument of the wrong type or out of range, naming it.
    """
    n_agents = _check_count("validation_set", "n_agents", n_agents, 1, _MAX_SET_AGENTS)
    n_worlds = _check_count("validation_set", "n_worlds", n_worlds, 0, MAX_WORLDS)
    seed = _check_seed("validation_set", seed)
    _check_policy("validation_set", capacity)
    base = VALIDATION_SEED * 1000 + n_agents if seed is None else seed
    lo, hi = PAPER_TASKS_PER_AGENT
    return [
        paper_world(_rng(base, k), n_agents, (lo * n_agents, hi * n_agents), capacity=capacity)
        for k in range(n_worlds)
    ]


def _check_family(family: object) -> str:
    if not isinstance(family, str) or family not in WORLD_FAMILIES:
        raise InvalidProblemError(
            f"unknown world family {family!r}; known: {', '.join(WORLD_FAMILIES)}"
        )
    return family


def family_world(
    rng: np.random.Generator,
    family: str,
    n_agents: int,
    n_tasks: int,
    side: float,
    capacity: CapacityPolicy = "loose",
) -> Problem:
    """One world of a named family, at the area of a ``side x side`` square.

    ``uniform``
        Agents and tasks uniform in the square (the reference paper's worlds).
    ``clustered``
        Agents uniform in the square; tasks drawn from a Gaussian mixture of
        2-5 equally likely clusters, centred uniformly in the middle 70 % of
        the square, each with standard deviation ``0.06 * side``, clipped to
        the square.
    ``rectangular``
        Agents and tasks uniform in a 4:1 rectangle of the same area
        (``2 side x side / 2``).
    ``depot``
        Tasks uniform in the square; the agents start from 1-3 equally
        likely bases (depots), each uniform in the square, with standard
        deviation ``0.03 * side`` around their base, clipped to the square.
        Agents that start close together are the case where knowing one's
        own start says little about who should take a task.

    Raises
    ------
    InvalidProblemError
        For an unknown family, or an argument of the wrong type or out of
        range (``rng`` a ``numpy.random.Generator``, ``1 <= n_agents <=
        MAX_AGENTS``, ``0 <= n_tasks <= MAX_TASKS``, ``side`` positive and
        finite), naming it.
    """
    family = _check_family(family)
    _check_rng("family_world", rng)
    _check_count("family_world", "n_agents", n_agents, 1, MAX_AGENTS)
    _check_count("family_world", "n_tasks", n_tasks, 0, MAX_TASKS)
    _check_side("family_world", side)
    if family == "rectangular" and side * math.sqrt(_ASPECT) > MAX_COORDINATE:
        raise InvalidProblemError(
            f"family_world: side={side!r} makes the rectangular world "
            f"{math.sqrt(_ASPECT):g} x side wide, past {MAX_COORDINATE:g}"
        )
    _check_policy("family_world", capacity)
    if family == "uniform":
        return _uniform_world(rng, n_agents, n_tasks, side, capacity)
    if family == "clustered":
        agents = rng.uniform(0.0, side, size=(n_agents, 2))
        k = int(rng.integers(_CLUSTERS[0], _CLUSTERS[1] + 1))
        centres = rng.uniform(0.15 * side, 0.85 * side, size=(k, 2))
        which = rng.integers(0, k, size=n_tasks)
        tasks = centres[which] + rng.normal(0.0, _CLUSTER_STD * side, size=(n_tasks, 2))
        tasks = np.clip(tasks, 0.0, side)
    elif family == "rectangular":
        box = np.array([side * math.sqrt(_ASPECT), side / math.sqrt(_ASPECT)])
        agents = rng.uniform(0.0, 1.0, size=(n_agents, 2)) * box
        tasks = rng.uniform(0.0, 1.0, size=(n_tasks, 2)) * box
    else:
        k = int(rng.integers(_DEPOTS[0], _DEPOTS[1] + 1))
        bases = rng.uniform(0.0, side, size=(k, 2))
        which = rng.integers(0, k, size=n_agents)
        agents = bases[which] + rng.normal(0.0, _DEPOT_STD * side, size=(n_agents, 2))
        agents = np.clip(agents, 0.0, side)
        tasks = rng.uniform(0.0, side, size=(n_tasks, 2))
    return Problem(agents, tasks, resolve_capacity(capacity, n_agents, n_tasks))


def family_set(
    family: str,
    n_agents: int,
    n_worlds: int = 100,
    seed: Seed = None,
    capacity: CapacityPolicy = "loose",
) -> list[Problem]:
    """Worlds of a named family, sized as the paper's validation sets.

    ``N_t`` is uniform in ``[2 N_u, 4 N_u]`` and the area that of a square of
    side uniform in ``[25, 55]``, as in :func:`validation_set`; only the
    layout differs (see :func:`family_world`). The default seed depends on
    the family and ``n_agents`` and differs from the training and validation
    seeds, so these sets are never seen in training or selection. World
    ``k`` depends only on the seed and ``k``.

    Parameters
    ----------
    family : {'uniform', 'clustered', 'rectangular', 'depot'}
        The layout (:data:`WORLD_FAMILIES`).
    n_agents : int
        Swarm size, ``1 <= n_agents <= MAX_TASKS // 4`` (so that every world
        holds at most ``MAX_TASKS`` tasks).
    n_worlds : int
        How many worlds, ``0 <= n_worlds <= MAX_WORLDS``.
    seed : int, optional
        Seed of the set (an integer ``>= 0`` or a ``numpy.random.SeedSequence``);
        ``None``: the default seed of the family and ``n_agents``.
    capacity : {'loose', 'tight'}, int or None
        Capacity policy (see :func:`resolve_capacity`).

    Raises
    ------
    InvalidProblemError
        For an unknown family, or an argument of the wrong type or out of
        range, naming it.
    """
    family = _check_family(family)
    n_agents = _check_count("family_set", "n_agents", n_agents, 1, _MAX_SET_AGENTS)
    n_worlds = _check_count("family_set", "n_worlds", n_worlds, 0, MAX_WORLDS)
    seed = _check_seed("family_set", seed)
    _check_policy("family_set", capacity)
    index = WORLD_FAMILIES.index(family)
    base = (FAMILY_SEED * 10 + index) * 1000 + int(n_agents) if seed is None else seed
    lo, hi = PAPER_TASKS_PER_AGENT
    out = []
    for k in range(int(n_worlds)):
        rng = _rng(base, k)
        n_tasks = int(rng.integers(lo * n_agents, hi * n_agents + 1))
        side = float(rng.uniform(*PAPER_SIDE_RANGE))
        out.append(family_world(rng, family, int(n_agents), n_tasks, side, capacity))
    return out
