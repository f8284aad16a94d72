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
from mrta_opt.worlds import MAX_WORLDS

__all__ = [
    "SOURCE_SETTINGS",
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


#: the settings each world source reads (``worlds`` is read by all); a source refuses the others
SOURCE_SETTINGS: dict[str, tuple[str, ...]] = {
    "validation": ("agents", "worlds", "capacity", "seed"),
    "training": ("worlds", "capacity", "seed"),
    "random": ("agents", "tasks", "worlds", "capacity", "seed"),
    "files": ("paths", "worlds"),
}
#: why a source does not read a setting, for its message
_UNREAD_WHY = {
    "validation": "validation worlds have 2-4 tasks per agent",
    "training": "the training distribution has 5 agents and 10-20 tasks",
    "random": "random worlds are generated, not read from files",
    "files": "the files' worlds keep their own agents, tasks and capacity",
}
#: worlds per generated block when ``worlds`` is not given
DEFAULT_WORLDS = 5


@dataclass
class WorldSet:
    """One family of worlds; each (agents, capacity) pair, or each file, is a block.

    A setting the source does not read (see :data:`SOURCE_SETTINGS`) is
    refused by name, not ignored; a setting left as ``None`` takes the
    source's default.

    Attributes
    ----------
    source : {'validation', 'training', 'random', 'files'}
        The paper's validation distribution (``N_t`` in ``[2 N_a, 4 N_a]``),
        its training distribution (5 agents, 10-20 tasks), uniform random
        worlds (``tasks`` per agent count), or dataset / problem files.
    agents : list of int
        Swarm sizes (validation, random), each >= 1 (default ``[5]``).
    tasks : list of int
        Task counts (random only): one for all entries of ``agents``, or
        one per entry.
    worlds : int
        Worlds per block, from 1 to :data:`mrta_opt.worlds.MAX_WORLDS`
        (default 5). For ``files``: every world of each file when not given,
        else the first ``worlds`` of each file (a file holding fewer is
        refused when it is read).
    capacity : list
        Capacity policies (generated sources): ``"loose"``, ``"tight"``,
        ``None`` or integers >= 1 (default ``["loose"]``).
    seed : int or None
        Seed of the generator (generated sources; None: the distribution's
        default seed).
    paths : list of str
        For ``files`` (and only there): problem or dataset JSON files (stored
        optima are used).
    """

    source: str = "validation"
    agents: list[int] | None = None
    tasks: list[int] | None = None
    worlds: int | None = None
    capacity: list[Any] | None = None
    seed: int | None = None
    paths: list[str] | None = None

    def __post_init__(self) -> None:
        if self.source not in WORLD_SOURCES:
            raise InvalidOptionError(
                f"unknown world source {self.source!r}; use one of {', '.join(WORLD_SOURCES)}"
            )
        reads = SOURCE_SETTINGS[self.source]
        unread = [
            name
            for name in ("agents", "tasks", "capacity", "seed", "paths")
            if name not in reads and getattr(self, name) is not None
        ]
        if unread:
            raise InvalidOptionError(
                f"world source {self.source!r} does not read {', '.join(unread)} "
                f"({_UNREAD_WHY[self.source]}); leave {'it' if len(unread) == 1 else 'them'} "
                f"out (it reads {', '.join(reads)})"
            )
        if self.worlds is not None:
            self.worlds = _check_int("worlds", self.worlds, 1)
            if self.worlds > MAX_WORLDS:
                raise InvalidOptionError(
                    f"worlds={self.worlds} is above the limit of {MAX_WORLDS:,} "
                    "(worlds are built in memory)"
                )
        if self.source == "files":
            self._check_paths()
            return
        if self.worlds is None:
            self.worlds = DEFAULT_WORLDS
        if self.seed is not None:
            self.seed = _check_int("seed", self.seed, 0)
        caps = ["loose"] if self.capacity is None else self.capacity
        caps = caps if isinstance(caps, list) else [caps]
        self.capacity = [capacity_policy(c, f"capacity[{k}]") for k, c in enumerate(caps)]
        _nonempty("capacity", self.capacity, "give capacity = ['loose'] or other policies")
        if self.source == "training":
            return
        self.agents = _int_list("agents", [5] if self.agents is None else self.agents, 1)
        _nonempty("agents", self.agents, f"world source {self.source!r} needs agents = [...]")
        if self.source == "random":
            if self.tasks is None:
                raise InvalidOptionError("world source 'random' needs tasks = [...]")
            self.tasks = _int_list("tasks", self.tasks, 0)
            _nonempty("tasks", self.tasks, "world source 'random' needs tasks = [...]")
            if len(self.tasks) not in (1, len(self.agents)):
                raise InvalidOptionError(
                    f"tasks has {len(self.tasks)} entries for {len(self.agents)} agent counts; "
                    "give one task count for all, or one per entry of agents"
                )

    def _check_paths(self) -> None:
        paths = self.paths
        if paths is None:
            raise InvalidOptionError("world source 'files' needs paths = [...]")
        if not isinstance(paths, list) or not all(
            isinstance(p, (str, os.PathLike)) and os.fspath(p) for p in paths
        ):
            raise InvalidOptionError(f"paths must be a list of file names, got {paths!r}")
        self.paths = [os.fspath(p) for p in paths]
        _nonempty("paths", self.paths, "world source 'files' needs paths = [...]")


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
            if key in self.options:
                raise InvalidOptionError(
                    f"{self.label}: {key!r} is both an option ({self.options[key]!r}) and "
                    f"swept ({values!r}); the sweep would replace the option: give it in one"
                )
            written: dict[str, Any] = {}
            for value in values:
                text = _tag_value(value)
                if text in written:
                    raise InvalidOptionError(
                        f"{self.label}: sweep {key!r} lists {written[text]!r} and {value!r}, "
                        f"both written {key}={text} in the variant name; give each value once"
                    )
                written[text] = value

    def variants(self) -> list[tuple[str, dict[str, Any]]]:
        """``(variant name, options)`` for every combination of the sweeps.

        A variant is named ``label[key=value,...]``, the swept keys sorted.
        """
        if not self.sweep:
            return [(self.label, dict(self.options))]
        keys = sorted(self.sweep)
        out = []
        for combo in itertools.product(*(self.sweep[k] for k in keys)):
            opts = {**self.options, **dict(zip(keys, combo))}
            tag = ",".join(f"{k}={_tag_value(v)}" for k, v in zip(keys, combo))
            out.append((f"{self.label}[{tag}]", opts))
        return out


def _tag_value(value: Any) -> str:
    """A swept value as the variant name writes it."""
    return str(value)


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


#: deepest nesting of lists and tables a study config may hold (one needs about 7: a
#: sweep of adjacency-matrix graphs); deeper ones are refused before anything recurses
MAX_CONFIG_DEPTH = 32


def _check_depth(doc: Any, where: str) -> None:
    """``doc`` nests lists and tables at most :data:`MAX_CONFIG_DEPTH` deep (walked without
    recursion), else :class:`DataFormatError`."""
    stack: list[tuple[Any, int]] = [(doc, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_CONFIG_DEPTH:
            raise DataFormatError(
                f"{where}: nested more than {MAX_CONFIG_DEPTH} levels deep; a study config is "
                "a few tables and lists"
            )
        items = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        stack.extend((item, depth + 1) for item in items if isinstance(item, (dict, list)))


def load_config(path: str | os.PathLike[str]) -> StudyConfig:
    """Read a study config from TOML (or JSON, by the ``.json`` suffix).

    Raises
    ------
    PathError
        If ``path`` is a folder, FIFO or device.
    DataFormatError
        For text that is not valid TOML / JSON, or nested more than
        :data:`MAX_CONFIG_DEPTH` levels deep.
    InvalidOptionError
        For a setting of the wrong type or value, naming it and the file.
    """
    from mrta_opt._toml import loads_toml
    from mrta_opt.files import read_regular_text

    text = read_regular_text(path, "study config")
    if Path(path).suffix == ".json":
        try:
            doc = json.loads(text)
        except ValueError as exc:  # JSONDecodeError, or an integer beyond Python's digit limit
            raise DataFormatError(f"{path}: not valid JSON: {exc}") from None
        except RecursionError:
            raise DataFormatError(f"{path}: not valid JSON: nested too deeply") from None
    else:
        doc = loads_toml(text, str(path))
    _check_depth(doc, str(path))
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
    """The methods and runs of a study, checked before any world is built or solved.

    Methods registered, options they take, graph options, labels and
    variant names distinct, training runs present. (Each world set checked
    its own settings when it was built; the blocks of all of them are
    checked together by :func:`mrta_opt.studies.worlds.study_blocks`.)

    Raises
    ------
    InvalidOptionError
        Naming the method, setting or world set at fault.
    """
    for k, m in enumerate(cfg.methods):
        where = f"methods[{k}] ({m.label})"
        check_method_options(m.method, [*m.options, *m.sweep], where)
        for variant, opts in m.variants():
            check_option_values(m.method, opts, variant)
    labels = [m.label for m in cfg.methods]
    if len(set(labels)) != len(labels):
        raise InvalidOptionError(f"method labels must differ, got {labels}; set label = '...'")
    named: dict[str, str] = {}
    for m in cfg.methods:
        for variant, _ in m.variants():
            if variant in named:
                raise InvalidOptionError(
                    f"methods {named[variant]!r} and {m.label!r} both make a variant named "
                    f"{variant!r}; set another label = '...' on one of them"
                )
            named[variant] = m.label
    for run in cfg.training_runs:
        if not Path(run).is_dir():
            raise InvalidOptionError(f"training_runs: {run} is not a folder (a learning/ run)")
