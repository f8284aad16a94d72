"""Studies: methods x worlds x options -> one tidy table (pandas) and its figures.

A study is a :class:`StudyConfig`: sets of worlds (the paper's
distributions, random worlds, or dataset files with their stored optima),
methods with options (and option sweeps), and where to write. :func:`run_study`
solves every (world, method, options) through :func:`mrta_opt.batch.run_jobs`
(in this process, a local process pool, or a Dask ``distributed.Client``)
and returns the table, one row per (world, method, options):

========================  ==================================================
column                    meaning
========================  ==================================================
``world``                 world id: ``<block>/<k>`` (e.g. ``validation-10-tight/3``)
``block``                 the world set the row belongs to
``agents``, ``tasks``     ``N_a``, ``N_t``
``capacity``              ``L_t`` (tasks per route; ``N_t`` when unlimited)
``capacity_policy``       ``loose``, ``tight``, ``none`` or the integer given
``label``                 the method's name in figures (default: the method)
``variant``               ``label`` plus the swept options' values
``method``, ``options``   the registered method and its options (JSON)
``opt_<key>``             each scalar option as its own column (``opt_drop_prob``)
``cost``                  the solution's total distance
``optimum``               the proven optimum where known (stored, or any row's
                          ``optimal`` solution of that world), else empty
``reference``             the lowest known cost of the world (optimum or best found)
``reference_kind``        ``optimal`` or ``best``: what ``reference`` is
``bound``                 the method's own lower bound, where it has one
``eta``                   ``100 * reference / cost`` (percent of optimal)
``rounds``, ``messages``  CBBA rounds and messages (consensus methods)
``runtime_s``, ``status`` wall time of the solve; ``optimal``, ``feasible``, ...,
                          or ``skipped`` (``error`` says why)
========================  ==================================================

Written to ``out_dir``: ``results.csv``, ``results.parquet``,
``study.json`` (the command, the config, versions, seeds, row count) and,
by :func:`write_figures`, one PNG per figure. Every finished row is also
appended to ``rows.jsonl`` as it arrives; running the same study again
skips those rows (resume after an interruption), keyed by the world's
content and the method's options.

Figures, one function each, usable from notebooks (each takes the table and
an optional matplotlib ``ax``): :func:`plot_eta_boxes` (the paper's main
figure: eta against swarm size per method), :func:`plot_rounds`,
:func:`plot_runtime` (log-log), :func:`plot_eta_vs_loss` (eta against the
message-loss probability ``drop_prob``) and :func:`plot_training_curves`
(the ``log.csv`` / ``eval.csv`` of ``learning/`` runs).
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import platform
import shlex
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mrta_opt.datasets import COST_RTOL, Dataset
from mrta_opt.errors import InvalidOptionError, MrtaError
from mrta_opt.problem import Problem

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.axes import Axes

__all__ = [
    "COLUMNS",
    "MethodEntry",
    "StudyConfig",
    "WorldSet",
    "add_study_parser",
    "load_config",
    "load_table",
    "plot_eta_boxes",
    "plot_eta_vs_loss",
    "plot_rounds",
    "plot_runtime",
    "plot_training_curves",
    "run_study",
    "study_worlds",
    "write_figures",
]

COLUMNS: tuple[str, ...] = (
    "world", "block", "agents", "tasks", "capacity", "capacity_policy", "label", "variant",
    "method", "options", "cost", "optimum", "reference", "reference_kind", "bound", "eta",
    "rounds", "messages", "runtime_s", "status", "error",
)  # fmt: skip

WORLD_SOURCES = ("validation", "training", "random", "files")


# -- configuration -------------------------------------------------------------------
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
        Swarm sizes (validation, random).
    tasks : list of int
        Task counts for ``random``, one per entry of ``agents`` (or one for all).
    worlds : int
        Worlds per block.
    capacity : list
        Capacity policies: ``"loose"``, ``"tight"``, ``None`` or integers.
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
        if isinstance(self.agents, int):
            self.agents = [self.agents]
        if isinstance(self.tasks, int):
            self.tasks = [self.tasks]
        if not isinstance(self.capacity, list):
            self.capacity = [self.capacity]
        self.capacity = [
            None if str(c).lower() in ("none", "unlimited") else c for c in self.capacity
        ]
        if self.worlds < 1:
            raise InvalidOptionError(f"worlds must be >= 1, got {self.worlds}")
        if self.source == "files" and not self.paths:
            raise InvalidOptionError("world source 'files' needs paths = [...]")
        if self.source == "random" and not self.tasks:
            raise InvalidOptionError("world source 'random' needs tasks = [...]")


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
        self.label = self.label or self.method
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


@dataclass
class StudyConfig:
    """What a study runs and where it writes (see the module docstring).

    ``reference`` names a method label whose rows count as the reference
    when no stored optimum exists (default: the lowest cost of any row,
    optimal when a proven optimum attains it).
    """

    name: str = "study"
    worlds: list[WorldSet] = field(default_factory=lambda: [WorldSet()])
    methods: list[MethodEntry] = field(default_factory=lambda: [MethodEntry("greedy")])
    out_dir: str = "study-out"
    workers: int = 1
    figures: bool = True
    training_runs: list[str] = field(default_factory=list)

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> StudyConfig:
        """Build from a TOML/JSON document (``[[worlds]]`` and ``[[methods]]`` tables)."""
        doc = dict(doc)
        known = {f for f in cls.__dataclass_fields__}
        unknown = set(doc) - known
        if unknown:
            raise InvalidOptionError(
                f"unknown study setting(s) {sorted(unknown)}; known: {sorted(known)}"
            )
        ws = doc.pop("worlds", None)
        ms = doc.pop("methods", None)
        try:
            worlds = [WorldSet(**w) for w in ([ws] if isinstance(ws, dict) else ws or [{}])]
            methods = [MethodEntry(**m) for m in (ms or [{"method": "greedy"}])]
        except TypeError as exc:
            raise InvalidOptionError(f"study config: {exc}") from None
        return cls(worlds=worlds, methods=methods, **doc)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready copy."""
        return asdict(self)


def load_config(path: str | os.PathLike[str]) -> StudyConfig:
    """Read a study config from TOML (or JSON)."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".json":
        doc = json.loads(text)
    else:
        try:
            import tomllib
        except ModuleNotFoundError:  # pragma: no cover - Python 3.10
            import tomli as tomllib  # type: ignore[no-redef]
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise MrtaError(f"{path}: not valid TOML: {exc}") from None
    return StudyConfig.from_dict(doc)


# -- worlds --------------------------------------------------------------------------
@dataclass(frozen=True)
class _World:
    wid: str
    block: str
    problem: Problem
    policy: str
    optimum: float | None


def _policy_name(c: Any) -> str:
    return "none" if c is None else str(c)


def _file_policy(stored: Any, name: str, p: Problem) -> str:
    """A file's capacity policy: the dataset's record, its ``-tight`` name, or the capacity."""
    if stored is not None:
        return _policy_name(stored)
    if name.endswith("-tight"):
        return "tight"
    if p.capacity is None or p.capacity >= p.n_tasks:
        return "loose"
    return str(p.capacity)


def study_worlds(cfg: StudyConfig) -> list[_World]:
    """Every world of the study, in block order, with stored optima where known."""
    from mrta_opt import worlds as gen
    from mrta_opt.io import SolvedInstance, load

    out: list[_World] = []
    for ws in cfg.worlds:
        if ws.source == "files":
            for path in ws.paths:
                obj = load(path)
                if isinstance(obj, Dataset):
                    probs, opts = obj.problems, list(obj.optimal_costs)
                elif isinstance(obj, SolvedInstance):
                    probs, opts = [obj.problem], [None]
                elif isinstance(obj, Problem):
                    probs, opts = [obj], [None]
                else:
                    raise MrtaError(f"{path}: holds a solution alone; give problem/dataset files")
                block = Path(path).stem
                meta = obj.metadata if isinstance(obj, Dataset) else {}
                for k, (p, o) in enumerate(zip(probs[: ws.worlds], opts)):
                    policy = _file_policy(meta.get("capacity"), block, p)
                    out.append(_World(f"{block}/{k}", block, p, policy, o))
            continue
        for cap in ws.capacity:
            if ws.source == "training":
                kw = {} if ws.seed is None else {"seed": ws.seed}
                probs = gen.training_set(ws.worlds, capacity=cap, **kw)
                block = f"training-{_policy_name(cap)}"
                for k, p in enumerate(probs):
                    out.append(_World(f"{block}/{k}", block, p, _policy_name(cap), None))
                continue
            for i, n_a in enumerate(ws.agents):
                if ws.source == "validation":
                    probs = gen.validation_set(n_a, ws.worlds, seed=ws.seed, capacity=cap)
                    block = f"validation-{n_a}-{_policy_name(cap)}"
                else:
                    n_t = ws.tasks[i] if len(ws.tasks) > 1 else ws.tasks[0]
                    base = 0 if ws.seed is None else ws.seed
                    probs = [
                        gen.random_problem(n_a, n_t, seed=base + k, capacity=cap)
                        for k in range(ws.worlds)
                    ]
                    block = f"random-{n_a}x{n_t}-{_policy_name(cap)}"
                for k, p in enumerate(probs):
                    out.append(_World(f"{block}/{k}", block, p, _policy_name(cap), None))
    return out


def _fingerprint(p: Problem) -> str:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(p.agents, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(p.tasks, dtype=np.float64).tobytes())
    h.update(str(p.capacity).encode())
    return h.hexdigest()[:16]


def _options_json(options: dict[str, Any]) -> str:
    return json.dumps(options, sort_keys=True, default=str)


# -- running -------------------------------------------------------------------------
def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("mrta-opt", "numpy", "pandas", "highspy", "torch", "matplotlib"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def _read_rows(path: Path) -> list[dict[str, Any]]:
    rows = []
    if not path.exists():
        return rows
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # a line cut by a kill: recompute it
            continue
    return rows


def _progress(total: int, show: bool | None) -> Any:
    from tqdm import tqdm  # a terminal bar (tqdm.auto wants ipywidgets inside notebooks)

    if show is None:
        show = sys.stderr.isatty()
    return tqdm(total=total, desc="study", disable=not show, leave=False)


def run_study(
    cfg: StudyConfig,
    *,
    executor: Any = None,
    progress: bool | None = None,
    command: str | None = None,
    log: Any = None,
) -> pd.DataFrame:
    """Run (or resume) the study and write its table, metadata and figures.

    Parameters
    ----------
    cfg : StudyConfig
        What to run; ``cfg.out_dir`` receives the files.
    executor : concurrent.futures.Executor or distributed.Client, optional
        Where to solve (default: ``cfg.workers`` local processes, or this
        process when 1).
    progress : bool, optional
        A progress bar (default: when stderr is a terminal). Without it a
        plain line is printed per finished block (a world set x method
        variant) to ``log`` (default stdout).
    command : str, optional
        The command recorded in ``study.json`` (default: ``sys.argv``).

    Returns
    -------
    pandas.DataFrame
        The table (see the module docstring for its columns).
    """
    from mrta_opt.algorithms import method_specs
    from mrta_opt.batch import Job, run_jobs
    from mrta_opt.errors import ProblemTooLargeError, SolverUnavailableError

    log = sys.stdout if log is None else log
    out = Path(cfg.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    specs = {s.name: s for s in method_specs()}
    for m in cfg.methods:
        if m.method not in specs:
            raise InvalidOptionError(
                f"unknown method {m.method!r} in the study; available: {', '.join(sorted(specs))}"
            )
        for _, opts in m.variants():
            bad = sorted(set(opts) - set(specs[m.method].options))
            if bad:
                raise InvalidOptionError(
                    f"{m.label}: method {m.method!r} does not take option(s) {bad}; its options "
                    f"are: {', '.join(sorted(specs[m.method].options)) or 'none'}"
                )
    labels = [m.label for m in cfg.methods]
    if len(set(labels)) != len(labels):
        raise InvalidOptionError(f"method labels must differ, got {labels}; set label = '...'")

    worlds = study_worlds(cfg)
    rows_path = out / "rows.jsonl"
    done = {r["_key"]: r for r in _read_rows(rows_path)}
    todo: list[tuple[_World, MethodEntry, str, dict[str, Any], str]] = []
    kept: list[dict[str, Any]] = []
    for w in worlds:
        fp = _fingerprint(w.problem)
        for m in cfg.methods:
            for variant, opts in m.variants():
                key = f"{fp}|{m.label}|{m.method}|{_options_json(opts)}"
                if key in done:
                    kept.append({**done[key], "world": w.wid, "block": w.block})
                else:
                    todo.append((w, m, variant, opts, key))
    block_total: dict[tuple[str, str], int] = {}
    for w, _, variant, _, _ in todo:
        block_total[(w.block, variant)] = block_total.get((w.block, variant), 0) + 1
    if kept:
        print(f"resuming: {len(kept)} row(s) already done, {len(todo)} to run", file=log)

    jobs = [Job(w.problem, m.method, opts) for w, m, _, opts, _ in todo]
    bar = _progress(len(jobs), progress)
    show_lines = bar.disable
    block_rows: dict[tuple[str, str], list[dict[str, Any]]] = {}
    new_rows: list[dict[str, Any]] = []
    started = time.time()
    finished = run_jobs(
        jobs,
        executor=executor,
        workers=cfg.workers,
        skip=(ProblemTooLargeError, SolverUnavailableError),
    )
    try:
        with rows_path.open("a", encoding="utf-8") as fh, bar:
            for res in finished:
                w, m, variant, opts, key = todo[res.index]
                row = _row(w, m, variant, opts, res.solution, res.error)
                row["_key"] = key
                fh.write(json.dumps(row, default=str) + "\n")
                fh.flush()
                new_rows.append(row)
                bar.update()
                b = (w.block, variant)
                block_rows.setdefault(b, []).append(row)
                if show_lines and len(block_rows[b]) == block_total[b]:
                    print(_block_line(b, block_rows[b], worlds), file=log, flush=True)
    finally:
        close = getattr(finished, "close", None)
        if close is not None:
            close()
    order = [v for m in cfg.methods for v, _ in m.variants()]
    table = _table(kept + new_rows, worlds, order)
    _write_outputs(cfg, table, command, started, len(new_rows), len(kept))
    if cfg.figures:
        write_figures(table, out, training_runs=cfg.training_runs)
    return table


def _row(
    w: _World,
    m: MethodEntry,
    variant: str,
    opts: dict[str, Any],
    sol: Any,
    error: str | None,
) -> dict[str, Any]:
    p = w.problem
    row: dict[str, Any] = {
        "world": w.wid,
        "block": w.block,
        "agents": p.n_agents,
        "tasks": p.n_tasks,
        "capacity": p.max_route_length,
        "capacity_policy": w.policy,
        "label": m.label,
        "variant": variant,
        "method": m.method,
        "options": _options_json(opts),
        "stored_optimum": w.optimum,
    }
    for k, v in opts.items():
        if isinstance(v, (int, float, str, bool)) or v is None:
            row[f"opt_{k}"] = v
    if sol is None:
        row.update(status="skipped", error=error, cost=None, bound=None, rounds=None)
        row.update(messages=None, runtime_s=None)
        return row
    row.update(
        cost=sol.cost,
        bound=sol.bound,
        rounds=sol.iterations,
        messages=sol.messages,
        runtime_s=sol.runtime_s,
        status=sol.status.value,
        error=None,
    )
    return row


def _table(
    rows: list[dict[str, Any]], worlds: Sequence[_World], variants: Sequence[str] = ()
) -> pd.DataFrame:
    """The tidy table, with the per-world optimum, reference and eta filled in."""
    import pandas as pd

    df = pd.DataFrame(rows)
    if df.empty:
        return pd.DataFrame(columns=list(COLUMNS))
    order = {w.wid: k for k, w in enumerate(worlds)}
    df["_order"] = df["world"].map(order)
    df["_variant"] = df["variant"].map({v: k for k, v in enumerate(variants)})
    stored = df.groupby("world")["stored_optimum"].first()
    refs, kinds, optima = {}, {}, {}
    for wid, g in df.groupby("world"):
        proven = list(g.loc[g["status"] == "optimal", "cost"].dropna())
        so = stored.get(wid)
        if so is not None and not (isinstance(so, float) and math.isnan(so)):
            proven.append(float(so))
        costs = proven + list(g["cost"].dropna())
        if not costs:
            refs[wid], kinds[wid], optima[wid] = None, "none", None
            continue
        ref = min(costs)
        ok = bool(proven) and min(proven) <= ref * (1 + COST_RTOL)
        refs[wid], kinds[wid] = ref, ("optimal" if ok else "best")
        optima[wid] = ref if ok else None
    df["reference"] = df["world"].map(refs).astype(float)
    df["reference_kind"] = df["world"].map(kinds)
    df["optimum"] = df["world"].map(optima).astype(float)
    cost = df["cost"].astype(float)
    df["eta"] = np.where(cost > 0, 100.0 * df["reference"] / cost, 100.0)
    df.loc[cost.isna(), "eta"] = np.nan
    df = df.sort_values(["_order", "_variant"], kind="stable").reset_index(drop=True)
    opt_cols = sorted(c for c in df.columns if c.startswith("opt_"))
    cols = [*COLUMNS, *opt_cols]
    for c in cols:
        if c not in df.columns:
            df[c] = None
    return df[cols]


def _block_line(b: tuple[str, str], rows: list[dict[str, Any]], worlds: Sequence[_World]) -> str:
    costs = [r["cost"] for r in rows if r["cost"] is not None]
    times = [r["runtime_s"] for r in rows if r["runtime_s"] is not None]
    skipped = sum(r["status"] == "skipped" for r in rows)
    parts = [f"done {b[0]} / {b[1]}: {len(rows)} world(s)"]
    if costs:
        parts.append(f"median cost {float(np.median(costs)):.3f}")
        parts.append(f"median {float(np.median(times)):.3f} s")
    if skipped:
        parts.append(f"{skipped} skipped")
    return ", ".join(parts)


def _world_seed(ws: WorldSet) -> Any:
    """The seed a world set was generated from (the distribution's default spelled out)."""
    from mrta_opt import worlds as gen

    if ws.seed is not None or ws.source == "files":
        return ws.seed
    if ws.source == "validation":
        return {str(n): gen.VALIDATION_SEED * 1000 + n for n in ws.agents}
    if ws.source == "training":
        return gen.TRAINING_SEED
    return 0


def _write_outputs(
    cfg: StudyConfig,
    table: pd.DataFrame,
    command: str | None,
    started: float,
    n_new: int,
    n_kept: int,
) -> None:
    from mrta_opt.io import atomic_write_text

    out = Path(cfg.out_dir)
    csv_text = table.to_csv(index=False)
    atomic_write_text(out / "results.csv", csv_text)
    tmp = out / ".results.parquet.tmp"
    table.astype({"options": str}).to_parquet(tmp, index=False)
    os.replace(tmp, out / "results.parquet")
    seeds: dict[str, Any] = {f"worlds[{k}]": _world_seed(ws) for k, ws in enumerate(cfg.worlds)}
    seeds |= {m.label: m.options.get("seed", m.sweep.get("seed")) for m in cfg.methods}
    meta = {
        "command": command if command is not None else shlex.join(sys.argv),
        "cwd": os.getcwd(),
        "config": cfg.to_dict(),
        "versions": _versions(),
        "seeds": seeds,
        "rows": len(table),
        "rows_new": n_new,
        "rows_resumed": n_kept,
        "wall_s": round(time.time() - started, 3),
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "eta": "100 * reference / cost; reference = proven optimum, else the best cost found",
    }
    atomic_write_text(out / "study.json", json.dumps(meta, indent=2, default=str))


def load_table(folder: str | os.PathLike[str]) -> pd.DataFrame:
    """The table a study wrote (``results.parquet``, else ``results.csv``)."""
    import pandas as pd

    folder = Path(folder)
    if (folder / "results.parquet").exists():
        return pd.read_parquet(folder / "results.parquet")
    return pd.read_csv(folder / "results.csv")


# -- figures -------------------------------------------------------------------------
def _axes(ax: Axes | None, size: tuple[float, float] = (6.4, 4.0)) -> Axes:
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=size)
    return ax


def _solved(df: pd.DataFrame) -> pd.DataFrame:
    return df[df["status"] != "skipped"]


def _base_rows(df: pd.DataFrame) -> pd.DataFrame:
    """Rows without message loss (where the option exists): the box plots' setting."""
    if "opt_drop_prob" in df.columns:
        drop = df["opt_drop_prob"].astype(float).fillna(0.0)
        return df[drop == 0.0]
    return df


def plot_eta_boxes(
    df: pd.DataFrame, ax: Axes | None = None, *, capacity: str | None = None
) -> Axes:
    """Box plots of eta against swarm size, one box per method variant (the paper's figure).

    ``capacity`` keeps one capacity policy (``"loose"``, ``"tight"``).
    Rows with message loss are left out (see :func:`plot_eta_vs_loss`).
    """
    from mrta_opt.solution import agent_color

    ax = _axes(ax)
    d = _base_rows(_solved(df))
    if capacity is not None:
        d = d[d["capacity_policy"] == capacity]
    sizes = sorted(d["agents"].unique())
    variants = list(dict.fromkeys(d["variant"]))
    width = 0.8 / max(1, len(variants))
    handles = []
    for k, v in enumerate(variants):
        data = [d[(d["variant"] == v) & (d["agents"] == n)]["eta"].dropna() for n in sizes]
        pos = [i + (k - (len(variants) - 1) / 2) * width for i in range(len(sizes))]
        keep = [(p, x) for p, x in zip(pos, data) if len(x)]
        if not keep:
            continue
        color = agent_color(k)
        bp = ax.boxplot(
            [x for _, x in keep],
            positions=[p for p, _ in keep],
            widths=width * 0.85,
            patch_artist=True,
            manage_ticks=False,
            flierprops={"markersize": 3, "markeredgecolor": color},
            medianprops={"color": "k"},
        )
        for box in bp["boxes"]:
            box.set_facecolor(color)
            box.set_alpha(0.75)
        handles.append((bp["boxes"][0], v))
    ax.set_xticks(range(len(sizes)))
    ax.set_xticklabels([str(n) for n in sizes])
    ax.set_xlabel("swarm size (agents)")
    ax.set_ylabel("eta: % of optimal (100 D*/D)")
    title = "Optimality against swarm size"
    ax.set_title(title + (f" ({capacity} capacity)" if capacity else ""))
    if handles:
        ax.legend([h for h, _ in handles], [v for _, v in handles], fontsize=8, loc="best")
    ax.grid(axis="y", alpha=0.3)
    return ax


def _median_lines(
    ax: Axes, d: pd.DataFrame, x: str, y: str, *, band: bool = True
) -> list[str]:
    from mrta_opt.solution import agent_color

    drawn = []
    for k, v in enumerate(dict.fromkeys(d["variant"])):
        g = d[d["variant"] == v].dropna(subset=[y])
        if g.empty:
            continue
        stats = g.groupby(x)[y].agg(
            median="median", lo=lambda s: s.quantile(0.1), hi=lambda s: s.quantile(0.9)
        )
        color = agent_color(k)
        ax.plot(stats.index, stats["median"], marker="o", color=color, label=v)
        if band and len(stats) > 1:
            ax.fill_between(stats.index, stats["lo"], stats["hi"], color=color, alpha=0.15)
        drawn.append(v)
    return drawn


def plot_rounds(df: pd.DataFrame, ax: Axes | None = None) -> Axes:
    """CBBA rounds to convergence against swarm size (median, p10-p90 band)."""
    ax = _axes(ax)
    d = _base_rows(_solved(df)).copy()
    d["rounds"] = d["rounds"].astype(float)
    if _median_lines(ax, d, "agents", "rounds"):
        ax.legend(fontsize=8)
    ax.set_xlabel("swarm size (agents)")
    ax.set_ylabel("rounds (consensus iterations)")
    ax.set_title("Rounds against swarm size")
    ax.grid(alpha=0.3)
    return ax


def plot_runtime(df: pd.DataFrame, ax: Axes | None = None) -> Axes:
    """Runtime against the number of tasks, log-log (median, p10-p90 band)."""
    ax = _axes(ax)
    d = _base_rows(_solved(df)).copy()
    d["runtime_s"] = d["runtime_s"].astype(float).clip(lower=1e-5)
    if _median_lines(ax, d, "tasks", "runtime_s"):
        ax.legend(fontsize=8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("tasks")
    ax.set_ylabel("runtime (s)")
    ax.set_title("Runtime scaling")
    ax.grid(alpha=0.3)
    return ax


def plot_eta_vs_loss(df: pd.DataFrame, ax: Axes | None = None) -> Axes:
    """Eta against the message-loss probability (``drop_prob``), per method label."""
    from mrta_opt.solution import agent_color

    ax = _axes(ax)
    d = _solved(df)
    if "opt_drop_prob" in d.columns:
        d = d.dropna(subset=["opt_drop_prob"]).copy()
        d["opt_drop_prob"] = d["opt_drop_prob"].astype(float)
        for k, label in enumerate(dict.fromkeys(d["label"])):
            g = d[d["label"] == label]
            stats = g.groupby("opt_drop_prob")["eta"].agg(
                median="median", lo=lambda s: s.quantile(0.1), hi=lambda s: s.quantile(0.9)
            )
            color = agent_color(k)
            ax.plot(stats.index, stats["median"], marker="o", color=color, label=label)
            ax.fill_between(stats.index, stats["lo"], stats["hi"], color=color, alpha=0.15)
        if len(d):
            ax.legend(fontsize=8)
    ax.set_xlabel("message-loss probability (drop_prob)")
    ax.set_ylabel("eta: % of optimal")
    ax.set_title("Optimality under message loss")
    ax.grid(alpha=0.3)
    return ax


def plot_training_curves(
    runs: Iterable[str | os.PathLike[str]], ax: Axes | None = None
) -> Axes:
    """Training curves of ``learning/`` runs: train eta per update (``log.csv``) and
    held-out mean eta (``eval.csv``), one colour per run folder."""
    import csv

    from mrta_opt.solution import agent_color

    ax = _axes(ax)
    for k, run in enumerate(runs):
        run = Path(run)
        color = agent_color(k)
        log = run / "log.csv"
        if log.exists():
            with log.open(encoding="utf-8") as fh:
                rows = [r for r in csv.DictReader(fh) if r.get("train_eta") not in (None, "")]
            if rows:
                ax.plot(
                    [int(r["update"]) for r in rows],
                    [float(r["train_eta"]) for r in rows],
                    color=color, alpha=0.5, lw=1, label=f"{run.name}: train",
                )  # fmt: skip
        ev = run / "eval.csv"
        if ev.exists():
            with ev.open(encoding="utf-8") as fh:
                rows = list(csv.DictReader(fh))
            if rows:
                ax.plot(
                    [int(r["update"]) for r in rows],
                    [float(r["mean_eta"]) for r in rows],
                    color=color, marker="o", lw=2, label=f"{run.name}: held-out",
                )  # fmt: skip
    ax.set_xlabel("PPO update")
    ax.set_ylabel("mean eta (%)")
    ax.set_title("Training curves")
    if ax.get_lines():
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return ax


def write_figures(
    df: pd.DataFrame,
    out_dir: str | os.PathLike[str],
    *,
    training_runs: Sequence[str | os.PathLike[str]] = (),
) -> list[Path]:
    """Save every figure that the table has data for; returns the PNG paths."""
    import matplotlib

    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def save(ax: Axes, name: str) -> None:
        ax.figure.tight_layout()
        ax.figure.savefig(out / name, dpi=130)
        plt.close(ax.figure)
        written.append(out / name)

    d = _solved(df)
    if d.empty:
        return written
    for cap in sorted(d["capacity_policy"].dropna().unique()):
        save(plot_eta_boxes(df, capacity=cap), f"eta-by-agents-{cap}.png")
    if d["rounds"].notna().any():
        save(plot_rounds(df), "rounds-by-agents.png")
    save(plot_runtime(df), "runtime-scaling.png")
    if "opt_drop_prob" in d.columns and d["opt_drop_prob"].astype(float).nunique() > 1:
        save(plot_eta_vs_loss(df), "eta-vs-loss.png")
    if training_runs:
        save(plot_training_curves(training_runs), "training-curves.png")
    return written


# -- command line --------------------------------------------------------------------
def _csv_list(text: str, kind: type = str) -> list[Any]:
    return [kind(t.strip()) for t in text.split(",") if t.strip()]


def add_study_parser(sub: Any) -> None:
    """Add ``mrta-opt study`` to the CLI's subparsers."""
    p = sub.add_parser(
        "study",
        help="methods x worlds -> results table (CSV + Parquet) and figures in one folder",
        description=(
            "Run a study from CONFIG.toml, or from flags (ignored where the config sets them). "
            "Writes results.csv, results.parquet, study.json and PNG figures into --output; "
            "running it again resumes (finished rows are not recomputed)."
        ),
    )
    p.add_argument("config", nargs="?", help="study TOML (see docs: [[worlds]], [[methods]])")
    p.add_argument("-o", "--output", help="output folder (default: the config's out_dir)")
    p.add_argument("--methods", default="greedy,cbba,milp", help="comma-separated methods")
    p.add_argument(
        "--paper", choices=["validation", "training"], default="validation", help="world set"
    )
    p.add_argument("--agents", default="5,10", help="comma-separated swarm sizes")
    p.add_argument("--worlds", type=int, default=5, help="worlds per (agents, capacity) block")
    p.add_argument("--capacity", default="loose,tight", help="comma-separated capacity policies")
    p.add_argument("--seed", type=int, default=None, help="world seed (default: the paper's)")
    p.add_argument(
        "-O",
        "--option",
        action="append",
        help="METHOD.KEY=VALUE (a JSON list sweeps it: cbba.drop_prob=[0,0.1,0.3])",
    )
    p.add_argument(
        "-j", "--jobs", type=int, default=None, help="worker processes (default: the config's, 1)"
    )
    p.add_argument("--scheduler", help="address of a Dask scheduler (instead of local workers)")
    p.add_argument("--no-figures", action="store_true", help="write the table only")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_study)


def config_from_flags(args: Any) -> StudyConfig:
    """The study that the flags of ``mrta-opt study`` (without a config) describe."""
    methods = {m: MethodEntry(m) for m in _csv_list(args.methods)}
    for text in args.option or []:
        key, sep, raw = text.partition("=")
        method, dot, name = key.partition(".")
        if not sep or not dot:
            raise InvalidOptionError(f"study options are METHOD.KEY=VALUE, got {text!r}")
        if method not in methods:
            raise InvalidOptionError(
                f"-O {key}: {method!r} is not in this study's methods: {', '.join(methods)}"
            )
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        if isinstance(value, list):
            methods[method].sweep[name] = value
        else:
            methods[method].options[name] = value
    caps: list[Any] = []
    for c in _csv_list(args.capacity):
        caps.append(int(c) if c.isdigit() else c)
    ws = WorldSet(
        source=args.paper,
        agents=_csv_list(args.agents, int),
        worlds=args.worlds,
        capacity=caps,
        seed=args.seed,
    )
    return StudyConfig(
        name="cli", worlds=[ws], methods=list(methods.values()), out_dir=args.output or "study-out"
    )


def _cmd_study(args: Any) -> int:
    cfg = load_config(args.config) if args.config else config_from_flags(args)
    if args.output:
        cfg.out_dir = args.output
    if args.jobs is not None:
        if args.jobs < 1:
            raise MrtaError(f"--jobs must be an integer >= 1, got {args.jobs}")
        cfg.workers = args.jobs
    if args.no_figures:
        cfg.figures = False
    client = None
    if args.scheduler:
        from distributed import Client

        client = Client(args.scheduler)
    try:
        table = run_study(
            cfg,
            executor=client,
            progress=False if args.quiet else None,
            command=shlex.join(["mrta-opt", *getattr(args, "argv", sys.argv[1:])]),
        )
    finally:
        if client is not None:
            client.close()
    solved = table[table["status"] != "skipped"]
    summary = solved.groupby("variant")["eta"].median().round(2).to_dict() if len(solved) else {}
    print(f"{len(table)} rows -> {cfg.out_dir}/results.csv, results.parquet, study.json")
    medians = ", ".join(f"{k} {v}" for k, v in summary.items())
    print(f"median eta (% of optimal) per method: {medians}")
    return 0
