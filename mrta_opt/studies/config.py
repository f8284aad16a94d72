"""What a study runs: world sets, methods with option sweeps, where it writes.

Every setting is checked when the dataclass is built (from Python or from a
TOML/JSON file), so a wrong type, an empty list or an unknown name is
refused by name before any world is generated.
"""

from __future__ import annotations

import itertools
import json
import numbers
import os
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

from mrta_opt.errors import DataFormatError, InvalidOptionError

__all__ = [
    "WORLD_SOURCES",
    "MethodEntry",
    "StudyConfig",
    "WorldSet",
    "check_method_options",
    "check_option_values",
    "check_study",
    "load_config",
]

WORLD_SOURCES = ("validation", "training", "random", "files")
CAPACITY_NAMES = ("loose", "tight")


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _check_int(where: str, value: Any, minimum: int) -> int:
    if not _is_int(value) or value < minimum:
        raise InvalidOptionError(f"{where} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _int_list(where: str, value: Any, minimum: int) -> list[int]:
    values = [value] if _is_int(value) else value
    if not isinstance(values, list):
        raise InvalidOptionError(f"{where} must be a list of integers, got {value!r}")
    return [_check_int(f"{where}[{k}]", v, minimum) for k, v in enumerate(values)]


def capacity_policy(value: Any, where: str = "capacity") -> Any:
    """A capacity policy: ``"loose"``, ``"tight"``, ``None`` (also ``"none"``,
    ``"unlimited"``) or an integer >= 1; anything else is refused naming ``where``."""
    if value is None or (isinstance(value, str) and value.lower() in ("none", "unlimited")):
        return None
    if value in CAPACITY_NAMES or (_is_int(value) and value >= 1):
        return value
    raise InvalidOptionError(
        f"{where}: capacity policy must be 'loose', 'tight', 'none' or an integer >= 1, "
        f"got {value!r}"
    )


def _nonempty(where: str, values: list[Any], hint: str) -> None:
    if not values:
        raise InvalidOptionError(f"{where} = [] names nothing to run; {hint}")


@dataclass
class WorldSet:
    """One family of worlds; each (agents, capacity) pair is a block.

    Attributes
    ----------
    source : {'validation', 'training', 'random', 'files'}
        The paper's validation distribution (``N_t`` in ``[2 N_a, 4 N_a]``),
        its training distribution (5 agents, 10-20 tasks), uniform random
        worlds (``tasks`` per agent count), or dataset / problem files.
    agents : list of int
        Swarm sizes (validation, random), each >= 1.
    tasks : list of int
        Task counts for ``random``: one for all entries of ``agents``, or
        one per entry.
    worlds : int
        Worlds per block (an integer >= 1).
    capacity : list
        Capacity policies: ``"loose"``, ``"tight"``, ``None`` or integers >= 1.
    seed : int or None
        Seed of the generator (None: the distribution's default seed).
    paths : list of str
        For ``files``: problem or dataset JSON files (stored optima are used).
    """

    source: str = "validation"
    agents: list[int] = field(default_factory=lambda: [5])
    tasks: list[int] = field(default_factory=list)
    worlds: int = 5
    capacity: list[Any] = field(default_factory=lambda: ["loose"])
    seed: int | None = None
    paths: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.source not in WORLD_SOURCES:
            raise InvalidOptionError(
                f"unknown world source {self.source!r}; use one of {', '.join(WORLD_SOURCES)}"
            )
        self.agents = _int_list("agents", self.agents, 1)
        self.tasks = _int_list("tasks", self.tasks, 0)
        self.worlds = _check_int("worlds", self.worlds, 1)
        if self.seed is not None:
            self.seed = _check_int("seed", self.seed, 0)
        caps = self.capacity if isinstance(self.capacity, list) else [self.capacity]
        self.capacity = [capacity_policy(c, f"capacity[{k}]") for k, c in enumerate(caps)]
        if not isinstance(self.paths, list) or not all(
            isinstance(p, (str, os.PathLike)) and os.fspath(p) for p in self.paths
        ):
            raise InvalidOptionError(f"paths must be a list of file names, got {self.paths!r}")
        self.paths = [os.fspath(p) for p in self.paths]
        if self.source == "files":
            _nonempty("paths", self.paths, "world source 'files' needs paths = [...]")
            return
        _nonempty("capacity", self.capacity, "give capacity = ['loose'] or other policies")
        if self.source == "training":
            return
        _nonempty("agents", self.agents, f"world source {self.source!r} needs agents = [...]")
        if self.source == "random":
            _nonempty("tasks", self.tasks, "world source 'random' needs tasks = [...]")
            if len(self.tasks) not in (1, len(self.agents)):
                raise InvalidOptionError(
                    f"tasks has {len(self.tasks)} entries for {len(self.agents)} agent counts; "
                    "give one task count for all, or one per entry of agents"
                )


@dataclass
class MethodEntry:
    """A method in the study, with fixed options and optional sweeps.

    ``sweep`` maps an option to a list of values; every combination is run
    (e.g. ``{"drop_prob": [0.0, 0.1, 0.3]}``).
    """

    method: str
    label: str = ""
    options: dict[str, Any] = field(default_factory=dict)
    sweep: dict[str, list[Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.method, str) or not self.method:
            raise InvalidOptionError(f"method must be a method name, got {self.method!r}")
        if not isinstance(self.label, str):
            raise InvalidOptionError(f"{self.method}: label must be text, got {self.label!r}")
        self.label = self.label or self.method
        for what in ("options", "sweep"):
            table = getattr(self, what)
            if not isinstance(table, dict) or not all(isinstance(k, str) for k in table):
                raise InvalidOptionError(
                    f"{self.label}: {what} must be a table of named values, got {table!r}"
                )
        for key, values in self.sweep.items():
            if not isinstance(values, list) or not values:
                raise InvalidOptionError(f"{self.label}: sweep {key!r} must be a non-empty list")

    def variants(self) -> list[tuple[str, dict[str, Any]]]:
        """``(variant name, options)`` for every combination of the sweeps."""
        if not self.sweep:
            return [(self.label, dict(self.options))]
        keys = sorted(self.sweep)
        out = []
        for combo in itertools.product(*(self.sweep[k] for k in keys)):
            opts = {**self.options, **dict(zip(keys, combo))}
            tag = ",".join(f"{k}={v}" for k, v in zip(keys, combo))
            out.append((f"{self.label}[{tag}]", opts))
        return out


def _entries(doc: dict[str, Any], key: str, cls: type, default: list[Any]) -> list[Any]:
    """``[[worlds]]`` / ``[[methods]]``: tables, at least one; absent gives the default."""
    if key not in doc:
        return default
    raw = doc[key]
    items = [raw] if isinstance(raw, dict) else raw
    if not isinstance(items, list):
        raise InvalidOptionError(f"{key} must be a list of tables ([[{key}]]), got {raw!r}")
    _nonempty(key, items, f"give at least one [[{key}]] table, or leave {key} out")
    known = {f.name for f in fields(cls)}
    out = []
    for k, item in enumerate(items):
        if not isinstance(item, dict):
            raise InvalidOptionError(f"{key}[{k}] must be a table of settings, got {item!r}")
        unknown = sorted(set(item) - known)
        if unknown:
            raise InvalidOptionError(
                f"{key}[{k}]: unknown setting(s) {unknown}; known: {sorted(known)}"
            )
        try:
            out.append(cls(**item))
        except TypeError as exc:  # a required setting missing
            raise InvalidOptionError(f"{key}[{k}]: {exc}") from None
    return out


@dataclass
class StudyConfig:
    """What a study runs and where it writes (see :mod:`mrta_opt.studies`).

    ``workers`` is an integer >= 1, ``figures`` a boolean, ``worlds`` and
    ``methods`` non-empty lists.
    """

    name: str = "study"
    worlds: list[WorldSet] = field(default_factory=lambda: [WorldSet()])
    methods: list[MethodEntry] = field(default_factory=lambda: [MethodEntry("greedy")])
    out_dir: str = "study-out"
    workers: int = 1
    figures: bool = True
    training_runs: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise InvalidOptionError(f"name must be text, got {self.name!r}")
        for key, cls in (("worlds", WorldSet), ("methods", MethodEntry)):
            items = getattr(self, key)
            if not isinstance(items, list) or not all(isinstance(x, cls) for x in items):
                raise InvalidOptionError(f"{key} must be a list of {cls.__name__}, got {items!r}")
            _nonempty(key, items, f"give at least one {cls.__name__}")
        if not isinstance(self.out_dir, (str, os.PathLike)) or not os.fspath(self.out_dir):
            raise InvalidOptionError(f"out_dir must name a folder, got {self.out_dir!r}")
        self.out_dir = os.fspath(self.out_dir)
        self.workers = _check_int("workers", self.workers, 1)
        if not isinstance(self.figures, bool):
            raise InvalidOptionError(f"figures must be true or false, got {self.figures!r}")
        runs = self.training_runs
        if not isinstance(runs, list) or not all(isinstance(r, (str, os.PathLike)) for r in runs):
            raise InvalidOptionError(f"training_runs must be a list of folders, got {runs!r}")
        self.training_runs = [os.fspath(r) for r in runs]

    @classmethod
    def from_dict(cls, doc: Any) -> StudyConfig:
        """Build from a TOML/JSON document (``[[worlds]]`` and ``[[methods]]`` tables)."""
        if not isinstance(doc, dict):
            raise InvalidOptionError(
                f"a study config is a table of settings, got {type(doc).__name__}"
            )
        doc = dict(doc)
        known = {f.name for f in fields(cls)}
        unknown = set(doc) - known
        if unknown:
            raise InvalidOptionError(
                f"unknown study setting(s) {sorted(unknown)}; known: {sorted(known)}"
            )
        worlds = _entries(doc, "worlds", WorldSet, [WorldSet()])
        methods = _entries(doc, "methods", MethodEntry, [MethodEntry("greedy")])
        doc.pop("worlds", None)
        doc.pop("methods", None)
        return cls(worlds=worlds, methods=methods, **doc)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready copy."""
        return asdict(self)


def load_config(path: str | os.PathLike[str]) -> StudyConfig:
    """Read a study config from TOML (or JSON, by the ``.json`` suffix).

    Raises
    ------
    PathError
        If ``path`` is a folder, FIFO or device.
    DataFormatError
        For text that is not valid TOML / JSON.
    InvalidOptionError
        For a setting of the wrong type or value, naming it and the file.
    """
    from mrta_opt._toml import loads_toml
    from mrta_opt.files import read_regular_text

    text = read_regular_text(path, "study config")
    if Path(path).suffix == ".json":
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as exc:
            raise DataFormatError(f"{path}: not valid JSON: {exc}") from None
    else:
        doc = loads_toml(text, str(path))
    try:
        return StudyConfig.from_dict(doc)
    except InvalidOptionError as exc:
        raise InvalidOptionError(f"{path}: {exc}") from None


def check_method_options(method: Any, names: Iterable[str], where: str) -> None:
    """``method`` is registered and takes every option in ``names``.

    Raises
    ------
    InvalidOptionError
        Naming ``where``, the method, and the registered methods or the
        options the method takes.
    """
    from mrta_opt.algorithms import method_specs

    specs = {s.name: s for s in method_specs()}
    if method not in specs:
        raise InvalidOptionError(
            f"{where}: unknown method {method!r}; available methods: {', '.join(sorted(specs))}"
        )
    specs[method].check_option_names(names, where)


def check_option_values(method: str, options: Mapping[str, Any], where: str) -> None:
    """What can be checked of the option values before any world: the ``graph`` of a
    consensus method and its ``comm_range`` (see
    :func:`mrta_opt.consensus.graphs.check_graph_options`)."""
    if "graph" not in options and "comm_range" not in options:
        return
    from mrta_opt.algorithms import get_method
    from mrta_opt.consensus.graphs import check_graph_options

    if "graph" not in get_method(method).options:
        return
    try:
        check_graph_options(options.get("graph"), options.get("comm_range"))
    except InvalidOptionError as exc:
        raise InvalidOptionError(f"{where}: {exc}") from None


def check_study(cfg: StudyConfig) -> None:
    """Methods registered, options they take, graph options, labels distinct, runs present."""
    for k, m in enumerate(cfg.methods):
        where = f"methods[{k}] ({m.label})"
        check_method_options(m.method, [*m.options, *m.sweep], where)
        for variant, opts in m.variants():
            check_option_values(m.method, opts, variant)
    labels = [m.label for m in cfg.methods]
    if len(set(labels)) != len(labels):
        raise InvalidOptionError(f"method labels must differ, got {labels}; set label = '...'")
    for run in cfg.training_runs:
        if not Path(run).is_dir():
            raise InvalidOptionError(f"training_runs: {run} is not a folder (a learning/ run)")
