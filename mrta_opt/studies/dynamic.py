"""Dynamic-mission studies: the scenario runner over many seeded worlds and event sequences."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from itertools import islice
from typing import TYPE_CHECKING, Any

from mrta_opt.errors import InvalidOptionError
from mrta_opt.problem import Problem, require_problem
from mrta_opt.registry import check_int
from mrta_opt.worlds import MAX_WORLDS

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["SCENARIOS", "dynamic_study"]

#: Event generators by name: ``"standard"`` (the benchmark's five events), ``"random"``.
SCENARIOS = ("standard", "random")
_DEFAULT_EVENTS = 10  # events of a "random" sequence unless n_events says otherwise
_SET_PER_RUN = ("world", "seed")  # simulate's labels, which the study sets itself
_W = "dynamic_study"


def _check_seeds(seeds: Any) -> list[int]:
    """``seeds`` as a list of distinct ints ``>= 0`` (a list or tuple of them), else named."""
    if not isinstance(seeds, (list, tuple)):
        raise InvalidOptionError(
            f"{_W}: seeds must be a list or tuple of integers >= 0, e.g. [0, 1, 2]; "
            f"got {type(seeds).__name__} {seeds!r:.60}"
        )
    if not seeds:
        raise InvalidOptionError(f"{_W}: seeds is empty; give at least one seed, e.g. [0]")
    out: list[int] = []
    for i, s in enumerate(seeds):
        seed = check_int(_W, f"seeds[{i}]", s, minimum=0)
        assert seed is not None
        if seed in out:
            raise InvalidOptionError(
                f"{_W}: seeds holds {seed} more than once (seeds[{out.index(seed)}] and "
                f"seeds[{i}]); each seed gives one run, give each once"
            )
        out.append(seed)
    return out


def _check_worlds(worlds: Any) -> list[Problem]:
    """``worlds`` as a list of problems (read once), at most ``MAX_WORLDS``, else named."""
    if isinstance(worlds, (Problem, str, bytes, Mapping)) or not isinstance(worlds, Iterable):
        raise InvalidOptionError(
            f"{_W}: worlds must be an iterable of mrta_opt.Problem (e.g. validation_set(10)); "
            f"got {type(worlds).__name__}"
        )
    out = list(islice(worlds, MAX_WORLDS + 1))
    if len(out) > MAX_WORLDS:
        raise InvalidOptionError(f"{_W}: worlds holds more than the limit of {MAX_WORLDS:,}")
    for i, p in enumerate(out):
        require_problem(f"{_W}: worlds[{i}]", p)
    return out


def dynamic_study(
    worlds: Iterable[Problem],
    *,
    scenario: str = "standard",
    seeds: Sequence[int] = (0,),
    policies: Sequence[str] = ("warm", "cold"),
    n_events: int | None = None,
    milp_options: dict[str, Any] | None = None,
    reference: bool = True,
    **options: Any,
) -> pd.DataFrame:
    """:func:`mrta_opt.dynamic.simulate` on every world and seed; one table.

    Every argument is checked, on every world, before anything is solved.

    Parameters
    ----------
    worlds : iterable of Problem
        E.g. ``validation_set(10, capacity="tight")[:20]`` (read once; at
        most :data:`mrta_opt.worlds.MAX_WORLDS`).
    scenario : {"standard", "random"}
        :func:`~mrta_opt.dynamic.standard_events` or
        :func:`~mrta_opt.dynamic.random_events` (``n_events`` events), seeded by
        each seed (worlds ``w`` and seed ``s`` give the sequence of seed ``1000 * w + s``).
    seeds : list or tuple of int
        Event sequences per world (also CBBA's message-loss seed): distinct
        integers ``>= 0``, at least one.
    policies, milp_options, reference, **options
        As :func:`~mrta_opt.dynamic.simulate` (``graph``, ``drop_prob``, ``bidder``, ...).
        ``world`` and ``seed``, which label the rows, are set by the study.
    n_events : int, optional
        Length of each ``"random"`` sequence (default 10); the
        ``"standard"`` scenario has its five events and refuses it.

    Returns
    -------
    pandas.DataFrame
        The rows of every run (``world`` is the world's position in ``worlds``),
        columns :data:`~mrta_opt.dynamic.SCENARIO_COLUMNS`.

    Raises
    ------
    InvalidOptionError
        For an unknown scenario, seeds that are not distinct integers
        ``>= 0`` in a list or tuple, ``n_events`` with the ``"standard"``
        scenario, ``world`` or ``seed`` among the options, or any argument
        :func:`~mrta_opt.dynamic.simulate` or
        :func:`~mrta_opt.dynamic.random_events` refuses, naming it.
    """
    from mrta_opt.dynamic import SCENARIO_COLUMNS, simulate, standard_events
    from mrta_opt.dynamic.scenario import check_simulate, random_events, random_events_args

    if not isinstance(scenario, str) or scenario not in SCENARIOS:
        raise InvalidOptionError(
            f"{_W}: unknown scenario {scenario!r}; accepted: {', '.join(SCENARIOS)}"
        )
    clash = [k for k in _SET_PER_RUN if k in options]
    if clash:
        raise InvalidOptionError(
            f"{_W}: option(s) {', '.join(clash)} are set by the study for each run (world: "
            "the world's position in worlds; seed: each of seeds); drop them"
        )
    seed_list = _check_seeds(seeds)
    if n_events is not None and scenario != "random":
        raise InvalidOptionError(
            f"{_W}: n_events={n_events!r} is read only by scenario='random'; "
            f"scenario={scenario!r} has its own events (drop n_events)"
        )
    length = _DEFAULT_EVENTS if n_events is None else n_events
    problems = _check_worlds(worlds)
    for w, problem in enumerate(problems):  # every check before the first solve
        where = f"{_W} (world {w})"
        check_simulate(
            problem, policies=policies, reference=reference, milp_options=milp_options,
            seed=seed_list[0], options=options, where=where,
        )  # fmt: skip
        if scenario == "random":
            random_events_args(problem, seed=1000 * w, n_events=length, where=where)
    frames = []
    for w, problem in enumerate(problems):
        for s in seed_list:
            key = 1000 * w + s
            if scenario == "standard":
                events = standard_events(problem, seed=key)
            else:
                events = random_events(problem, seed=key, n_events=length)
            table = simulate(
                problem, events, policies=policies, reference=reference,
                milp_options=milp_options, world=w, seed=s, **options,
            )  # fmt: skip
            frames.append(table)
    import pandas as pd

    if not frames:
        return pd.DataFrame(columns=list(SCENARIO_COLUMNS))
    return pd.concat(frames, ignore_index=True)
