"""The worlds of a study: generated from a distribution, or read from files.

:func:`generate_worlds` and :func:`read_world_file` are the one place that
turns a world source into problems; ``mrta-opt generate`` and ``mrta-opt
compare`` use them too.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mrta_opt.datasets import Dataset
from mrta_opt.errors import DataFormatError, InvalidOptionError
from mrta_opt.problem import Problem
from mrta_opt.studies.config import StudyConfig, WorldSet, capacity_policy

__all__ = ["generate_worlds", "read_world_file", "read_world_files", "study_worlds"]


@dataclass(frozen=True)
class World:
    """One world of a study: its id ``<block>/<k>``, block, problem, capacity
    policy name and stored optimum (``None`` when not known)."""

    wid: str
    block: str
    problem: Problem
    policy: str
    optimum: float | None


def policy_name(c: Any) -> str:
    """The name of a capacity policy in block names and the table (``None``: ``"none"``)."""
    return "none" if c is None else str(c)


def is_policy_name(text: Any) -> bool:
    """``text`` is what :func:`policy_name` makes: ``loose``, ``tight``, ``none`` or digits
    (so it is safe in a file name: no separator, no ``..``)."""
    return isinstance(text, str) and re.fullmatch(r"loose|tight|none|[1-9][0-9]*", text) is not None


def _file_policy(stored: Any, name: str, p: Problem, path: str) -> str:
    """A file's capacity policy: the dataset's record, its ``-tight`` name, or the capacity."""
    if stored is not None:
        try:
            return policy_name(capacity_policy(stored))
        except InvalidOptionError:
            raise DataFormatError(
                f"{path}: metadata capacity {stored!r} is not a capacity policy ('loose', "
                "'tight', 'none' or an integer >= 1)"
            ) from None
    if name.endswith("-tight"):
        return "tight"
    if p.capacity is None or p.capacity >= p.n_tasks:
        return "loose"
    return str(p.capacity)


def generate_worlds(
    source: str,
    n_worlds: int,
    *,
    agents: int | None = None,
    tasks: int | None = None,
    capacity: Any = "loose",
    seed: int | None = None,
    side: float = 50.0,
) -> list[Problem]:
    """``n_worlds`` seeded worlds of one distribution.

    Parameters
    ----------
    source : {'training', 'validation', 'random'}
        The paper's training set (5 agents; ``agents`` is not read), its
        validation set for ``agents``, or uniform random worlds of
        ``agents`` x ``tasks`` in a square of ``side``.
    seed : int, optional
        The distribution's default seed when None; for ``random``, world
        ``k`` uses ``seed + k`` (``k`` when None).
    """
    from mrta_opt import worlds as gen

    if source == "training":
        kw = {} if seed is None else {"seed": seed}
        return gen.training_set(n_worlds, capacity=capacity, **kw)
    if agents is None:
        raise InvalidOptionError(f"{source} worlds need a number of agents")
    if source == "validation":
        return gen.validation_set(agents, n_worlds, seed=seed, capacity=capacity)
    if source != "random" or tasks is None:
        raise InvalidOptionError(f"world source {source!r} is not generated here (or no tasks)")
    base = 0 if seed is None else seed
    return [
        gen.random_problem(agents, tasks, side=side, seed=base + k, capacity=capacity)
        for k in range(n_worlds)
    ]


def read_world_file(path: str | os.PathLike[str]) -> Dataset:
    """The worlds of a problem, solved-instance or dataset file, as a dataset.

    A problem or solved instance gives one world without a stored optimum;
    a dataset gives its problems, optimal costs and metadata.

    Raises
    ------
    DataFormatError
        For a file that holds a solution alone (no problem to solve).
    """
    from mrta_opt.io import SolvedInstance, load

    obj = load(path)
    if isinstance(obj, Dataset):
        return obj
    if isinstance(obj, (Problem, SolvedInstance)):
        problem = obj if isinstance(obj, Problem) else obj.problem
        return Dataset(name=Path(path).stem, problems=[problem], optimal_costs=[None])
    raise DataFormatError(f"{path}: holds a solution alone; give problem or dataset files")


def read_world_files(paths: Sequence[str | os.PathLike[str]]) -> Dataset:
    """Every world of ``paths``, in order, as one dataset named after the files."""
    problems: list[Problem] = []
    optimal: list[float | None] = []
    for path in paths:
        ds = read_world_file(path)
        problems.extend(ds.problems)
        optimal.extend(ds.optimal_costs)
    name = "+".join(Path(p).name for p in paths)
    return Dataset(name=name, problems=problems, optimal_costs=optimal)


def _file_worlds(ws: WorldSet) -> list[World]:
    out = []
    for path in ws.paths:
        ds = read_world_file(path)
        block = Path(path).stem
        for k, (p, o) in enumerate(zip(ds.problems[: ws.worlds], ds.optimal_costs)):
            policy = _file_policy(ds.metadata.get("capacity"), block, p, path)
            out.append(World(f"{block}/{k}", block, p, policy, o))
    return out


def study_worlds(cfg: StudyConfig) -> list[World]:
    """Every world of the study, in block order, with stored optima where known."""
    out: list[World] = []
    for ws in cfg.worlds:
        if ws.source == "files":
            out.extend(_file_worlds(ws))
            continue
        for cap in ws.capacity:
            if ws.source == "training":
                blocks = [(f"training-{policy_name(cap)}", None, None)]
            elif ws.source == "validation":
                blocks = [(f"validation-{n}-{policy_name(cap)}", n, None) for n in ws.agents]
            else:
                counts = ws.tasks if len(ws.tasks) > 1 else ws.tasks * len(ws.agents)
                blocks = [
                    (f"random-{n}x{t}-{policy_name(cap)}", n, t) for n, t in zip(ws.agents, counts)
                ]
            for block, n_a, n_t in blocks:
                probs = generate_worlds(
                    ws.source, ws.worlds, agents=n_a, tasks=n_t, capacity=cap, seed=ws.seed
                )
                out.extend(
                    World(f"{block}/{k}", block, p, policy_name(cap), None)
                    for k, p in enumerate(probs)
                )
    return out


def world_seed(ws: WorldSet) -> Any:
    """The seed a world set was generated from (the distribution's default spelled out)."""
    from mrta_opt import worlds as gen

    if ws.seed is not None or ws.source == "files":
        return ws.seed
    if ws.source == "validation":
        return {str(n): gen.VALIDATION_SEED * 1000 + n for n in ws.agents}
    if ws.source == "training":
        return gen.TRAINING_SEED
    return 0
