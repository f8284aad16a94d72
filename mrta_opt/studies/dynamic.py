"""Dynamic-mission studies: the scenario runner over many seeded worlds and event sequences."""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING, Any

from mrta_opt.problem import Problem

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["SCENARIOS", "dynamic_study"]

#: Event generators by name: ``"standard"`` (the benchmark's five events), ``"random"``.
SCENARIOS = ("standard", "random")


def dynamic_study(
    worlds: Iterable[Problem],
    *,
    scenario: str = "standard",
    seeds: Sequence[int] = (0,),
    policies: Sequence[str] = ("warm", "cold"),
    n_events: int = 10,
    milp_options: dict[str, Any] | None = None,
    reference: bool = True,
    **options: Any,
) -> pd.DataFrame:
    """:func:`mrta_opt.dynamic.simulate` on every world and seed; one table.

    Parameters
    ----------
    worlds : iterable of Problem
        E.g. ``validation_set(10, capacity="tight")[:20]``.
    scenario : {"standard", "random"}
        :func:`~mrta_opt.dynamic.standard_events` or
        :func:`~mrta_opt.dynamic.random_events` (``n_events`` events), seeded by
        each seed (worlds ``w`` and seed ``s`` give the sequence of seed ``1000 * w + s``).
    seeds : sequence of int
        Event sequences per world (also CBBA's message-loss seed).
    policies, milp_options, reference, **options
        As :func:`~mrta_opt.dynamic.simulate` (``graph``, ``drop_prob``, ``bidder``, ...).

    Returns
    -------
    pandas.DataFrame
        The rows of every run (``world`` is the world's position in ``worlds``).
    """
    from mrta_opt.dynamic import random_events, simulate, standard_events
    from mrta_opt.errors import InvalidOptionError

    if scenario not in SCENARIOS:
        raise InvalidOptionError(
            f"dynamic_study: unknown scenario {scenario!r}; accepted: {', '.join(SCENARIOS)}"
        )
    frames = []
    for w, problem in enumerate(worlds):
        for s in seeds:
            key = 1000 * w + int(s)
            if scenario == "standard":
                events = standard_events(problem, seed=key)
            else:
                events = random_events(problem, seed=key, n_events=n_events)
            table = simulate(
                problem, events, policies=policies, reference=reference,
                milp_options=milp_options, world=w, seed=int(s), **options,
            )  # fmt: skip
            frames.append(table)
    import pandas as pd

    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
