"""The worlds of a study: generated from a distribution, or read from files.

:func:`generate_worlds` and :func:`read_world_file` are the one place that
turns a world source into problems; ``mrta-opt generate`` and ``mrta-opt
compare`` use them too.

World ids
    A world's id is ``<block>/<k>``. A generated block is named after its
    source, sizes and capacity policy (``validation-10-tight``,
    ``random-5x12-loose``, ``training-loose``), a file's block after the file
    (``paper-validation-5`` for ``.../paper-validation-5.json``). Where two
    blocks of a study would share a name, each of them is told apart: a
    generated block by its seed (``random-5x12-loose-seed100``), a file by
    as many of its folders as it takes (``a-set`` and ``b-set`` for
    ``a/set.json`` and ``b/set.json``). The same worlds listed twice (one
    file named twice, two generated sets of one seed) are refused, as is a
    study that would generate more than :data:`mrta_opt.worlds.MAX_WORLDS`
    worlds; :func:`study_blocks` does both before any world is built.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from mrta_opt.datasets import Dataset
from mrta_opt.errors import DataFormatError, InvalidOptionError
from mrta_opt.files import same_file
from mrta_opt.problem import Problem
from mrta_opt.registry import check_int
from mrta_opt.studies.config import StudyConfig, WorldSet, capacity_policy
from mrta_opt.worlds import MAX_WORLDS

__all__ = [
    "Block",
    "generate_worlds",
    "read_world_file",
    "read_world_files",
    "study_blocks",
    "study_worlds",
]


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
    side: float | None = None,
) -> list[Problem]:
    """``n_worlds`` seeded worlds of one distribution.

    Parameters
    ----------
    source : {'training', 'validation', 'random'}
        The paper's training set (5 agents, 10-20 tasks), its validation set
        for ``agents``, or uniform random worlds of ``agents`` x ``tasks`` in
        a square of ``side``.
    n_worlds : int
        How many, from 0 to :data:`mrta_opt.worlds.MAX_WORLDS`.
    agents, tasks : int, optional
        Sizes: ``agents`` for validation and random, ``tasks`` for random
        only; a size the source does not read is refused.
    capacity : {'loose', 'tight'}, int or None
        Capacity policy (see :func:`mrta_opt.worlds.resolve_capacity`).
    seed : int, optional
        The distribution's default seed when None; for ``random``, world
        ``k`` uses ``seed + k`` (``k`` when None).
    side : float, optional
        Side of the square of random worlds (default 50); the paper's sets
        draw their own sides, so they refuse it.

    Raises
    ------
    InvalidOptionError
        For an unknown source, a size missing or not read by the source, or
        ``n_worlds`` out of range.
    InvalidProblemError
        For a size, seed, side or capacity the generator refuses.
    """
    from mrta_opt import worlds as gen

    count = check_int("generate_worlds", "n_worlds", n_worlds, minimum=0)
    assert count is not None
    if count > MAX_WORLDS:
        raise InvalidOptionError(
            f"generate_worlds: n_worlds={count} is above the limit of {MAX_WORLDS:,} "
            "(worlds are built in memory)"
        )
    reads = {"training": (), "validation": ("agents",), "random": ("agents", "tasks", "side")}
    if source not in reads:
        raise InvalidOptionError(
            f"generate_worlds: unknown source {source!r}; use one of {', '.join(reads)}"
        )
    given = {"agents": agents, "tasks": tasks, "side": side}
    unread = [k for k, v in given.items() if v is not None and k not in reads[source]]
    if unread:
        raise InvalidOptionError(
            f"generate_worlds: {source} worlds do not read {', '.join(unread)} "
            "(the paper's sets draw their own sizes and sides)"
        )
    missing = [k for k in reads[source] if k != "side" and given[k] is None]
    if missing:
        raise InvalidOptionError(f"{source} worlds need a number of {' and '.join(missing)}")
    if source == "training":
        kw = {} if seed is None else {"seed": seed}
        return gen.training_set(count, capacity=capacity, **kw)
    assert agents is not None
    if source == "validation":
        return gen.validation_set(agents, count, seed=seed, capacity=capacity)
    assert tasks is not None
    base = 0 if seed is None else seed
    side = 50.0 if side is None else side
    return [
        gen.random_problem(agents, tasks, side=side, seed=base + k, capacity=capacity)
        for k in range(count)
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


@dataclass(frozen=True)
class Block:
    """One block of a study: the worlds of one (source, agents, tasks, capacity), or of
    one file.

    ``name`` is the block's name in world ids (told apart from any other
    block of the study); ``where`` names the setting it comes from
    (``worlds[1]``, ``worlds[0].paths[2]``); ``worlds`` is how many (for a
    file: ``None``, every world of it); ``seed`` is the seed as given.
    """

    name: str
    where: str
    source: str
    worlds: int | None
    agents: int | None = None
    tasks: int | None = None
    capacity: Any = None
    seed: int | None = None
    path: str | None = None


def _set_blocks(k: int, ws: WorldSet) -> list[Block]:
    """The blocks of the world set ``cfg.worlds[k]``, named as if it were alone."""
    where = f"worlds[{k}]"
    if ws.source == "files":
        assert ws.paths is not None
        return [
            Block(Path(path).stem, f"{where}.paths[{j}]", "files", ws.worlds, path=path)
            for j, path in enumerate(ws.paths)
        ]
    assert ws.capacity is not None
    out = []
    for cap in ws.capacity:
        pol = policy_name(cap)
        if ws.source == "training":
            sizes: list[tuple[str, int | None, int | None]] = [(f"training-{pol}", None, None)]
        elif ws.source == "validation":
            assert ws.agents is not None
            sizes = [(f"validation-{n}-{pol}", n, None) for n in ws.agents]
        else:
            assert ws.agents is not None and ws.tasks is not None
            counts = ws.tasks if len(ws.tasks) > 1 else ws.tasks * len(ws.agents)
            sizes = [(f"random-{n}x{t}-{pol}", n, t) for n, t in zip(ws.agents, counts)]
        out.extend(
            Block(name, where, ws.source, ws.worlds, n, t, cap, ws.seed) for name, n, t in sizes
        )
    return out


def _block_seed(b: Block) -> int:
    """The seed a generated block is drawn from (the distribution's default spelled out)."""
    from mrta_opt import worlds as gen

    if b.seed is not None:
        return b.seed
    if b.source == "validation":
        assert b.agents is not None
        return gen.VALIDATION_SEED * 1000 + b.agents
    return gen.TRAINING_SEED if b.source == "training" else 0


def _seeds(first: int, last: int) -> str:
    return f"seed {first}" if first == last else f"seeds {first}-{last}"


def _refuse_repeats(a: Block, b: Block) -> None:
    """Two blocks of one name that hold the same worlds are refused by name."""
    if a.source == "files" and b.source == "files":
        assert a.path is not None and b.path is not None
        if same_file(a.path, b.path):
            raise InvalidOptionError(
                f"{a.where} and {b.where} name the same file {b.path}: its worlds would be in "
                "the study twice; list it once"
            )
        return
    if a.source == "files" or b.source == "files":
        return
    if a.where == b.where:  # one world set lists an agent count or capacity twice
        raise InvalidOptionError(
            f"{a.where} makes block {a.name!r} twice (the same worlds); list each agent count "
            "and capacity once"
        )
    sa, sb = _block_seed(a), _block_seed(b)
    if a.source == "random":  # world k of a random block has seed + k
        assert a.worlds is not None and b.worlds is not None
        lo, hi = max(sa, sb), min(sa + a.worlds, sb + b.worlds) - 1
        if lo <= hi:
            raise InvalidOptionError(
                f"{a.where} and {b.where} generate {a.name} worlds of "
                f"{_seeds(sa, sa + a.worlds - 1)} and {_seeds(sb, sb + b.worlds - 1)} (world k "
                f"of a random set has seed + k): the worlds of {_seeds(lo, hi)} would be in the "
                "study twice; give seeds further apart, or one world set"
            )
    elif sa == sb:
        raise InvalidOptionError(
            f"{a.where} and {b.where} generate {a.name} worlds from seed {sa}: the same worlds "
            "twice; drop one, or give one of them another seed"
        )


def _folder_names(blocks: Sequence[Block]) -> list[str]:
    """File blocks of one name told apart by their folders: as few as it takes.

    Two files of one name in one folder (``set.json``, ``set.JSON``) cannot
    be told apart so and are refused by name.
    """
    parents = [Path(b.path or "").resolve().parent.parts[1:] for b in blocks]
    names = [b.name for b in blocks]
    for depth in range(1, max((len(p) for p in parents), default=0) + 1):
        names = ["-".join([*p[-depth:], b.name]) for p, b in zip(parents, blocks)]
        if len(set(names)) == len(names):
            return names
    if len(set(names)) == len(names):  # none, or one file in the root folder
        return names
    for x, a in enumerate(blocks):
        for y in range(x + 1, len(blocks)):
            b = blocks[y]
            if parents[y] == parents[x]:
                raise InvalidOptionError(
                    f"{a.where} and {b.where} both make block {a.name!r} ({a.path}, {b.path}: "
                    "one folder, one name), so their worlds would share ids; rename one of "
                    "the files"
                )
    raise AssertionError("files of distinct folders are told apart")  # pragma: no cover


def study_blocks(cfg: StudyConfig) -> list[Block]:
    """Every block of the study, in order, each with a name no other block has.

    See the module's notes on world ids: blocks that would share a name
    are told apart by seed (generated) or by folder (files).

    Raises
    ------
    InvalidOptionError
        For the same worlds listed twice (one file named twice, two
        generated sets of one seed), blocks still of one name (files of one
        name in one folder), or more than :data:`mrta_opt.worlds.MAX_WORLDS`
        generated worlds in all.
    """
    blocks = [b for k, ws in enumerate(cfg.worlds) for b in _set_blocks(k, ws)]
    total = sum(b.worlds or 0 for b in blocks if b.source != "files")
    if total > MAX_WORLDS:
        raise InvalidOptionError(
            f"the study generates {total:,} worlds in all (worlds x blocks), above the limit of "
            f"{MAX_WORLDS:,} (worlds are built in memory)"
        )
    groups: dict[str, list[int]] = {}
    for i, b in enumerate(blocks):
        groups.setdefault(b.name, []).append(i)
    names = [b.name for b in blocks]
    for name, members in groups.items():
        if len(members) == 1:
            continue
        for x, i in enumerate(members):
            for j in members[x + 1 :]:
                _refuse_repeats(blocks[i], blocks[j])
        files = [i for i in members if blocks[i].source == "files"]
        for i, new in zip(files, _folder_names([blocks[i] for i in files])):
            names[i] = new
        for i in members:
            if blocks[i].source != "files":
                names[i] = f"{name}-seed{_block_seed(blocks[i])}"
    seen: dict[str, Block] = {}
    for b, name in zip(blocks, names):
        if name in seen:
            raise InvalidOptionError(
                f"{seen[name].where} and {b.where} both make block {name!r}, so their worlds "
                "would share ids; rename one of the files"
            )
        seen[name] = b
    return [replace(b, name=name) for b, name in zip(blocks, names)]


def _file_worlds(b: Block) -> list[World]:
    assert b.path is not None
    ds = read_world_file(b.path)
    if b.worlds is not None and len(ds.problems) < b.worlds:
        raise InvalidOptionError(
            f"{b.where}: {b.path} holds {len(ds.problems)} world(s), fewer than worlds = "
            f"{b.worlds}; leave worlds out to use every world of each file"
        )
    out = []
    for k, (p, o) in enumerate(zip(ds.problems[: b.worlds], ds.optimal_costs)):
        policy = _file_policy(ds.metadata.get("capacity"), Path(b.path).stem, p, b.path)
        out.append(World(f"{b.name}/{k}", b.name, p, policy, o))
    return out


def study_worlds(cfg: StudyConfig) -> list[World]:
    """Every world of the study, in block order, with stored optima where known.

    The blocks are checked (:func:`study_blocks`) before any world is built.
    """
    out: list[World] = []
    for b in study_blocks(cfg):
        if b.source == "files":
            out.extend(_file_worlds(b))
            continue
        assert b.worlds is not None
        probs = generate_worlds(
            b.source, b.worlds, agents=b.agents, tasks=b.tasks, capacity=b.capacity, seed=b.seed
        )
        policy = policy_name(b.capacity)
        out.extend(World(f"{b.name}/{k}", b.name, p, policy, None) for k, p in enumerate(probs))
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
