"""Running a study: option checks, resume keys, progress, the table and its files.

Resume
    Every finished row is appended to ``rows.jsonl`` (a journal, one JSON
    object a line) under a key of the world's content and the method's
    options by content: a networkx graph by its sorted node and edge lists,
    an array by its values, a trained model (``.pt`` path or shipped name)
    by the SHA-256 of its weight and record files. A world's content is its
    coordinates, capacity and per-agent capacities, and a row is served
    only to a world of the sizes it records (agents, tasks, route limit). A
    changed world, graph or model file therefore never gets an old row.
Corrupt journal lines
    See :mod:`mrta_opt.studies.journal`: a line that is not a complete row
    of the right kinds is reported, dropped and its row recomputed.
    ``results.parquet`` and ``results.csv`` are outputs only, rebuilt from
    the rows on every run; :func:`load_table` refuses a corrupt one by name.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import platform
import shlex
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mrta_opt.datasets import reference_cost
from mrta_opt.errors import DataFormatError, PathError
from mrta_opt.files import atomic_write, atomic_write_text, check_output_path
from mrta_opt.problem import Problem
from mrta_opt.studies.config import MethodEntry, StudyConfig, check_study
from mrta_opt.studies.figures import figure_names, write_figures
from mrta_opt.studies.journal import ROWS, read_journal
from mrta_opt.studies.worlds import World, study_worlds, world_seed

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["COLUMNS", "load_table", "run_study"]

COLUMNS: tuple[str, ...] = (
    "world", "block", "agents", "tasks", "capacity", "capacity_policy", "label", "variant",
    "method", "options", "cost", "optimum", "reference", "reference_kind", "bound", "eta",
    "rounds", "messages", "runtime_s", "status", "error",
)  # fmt: skip

OUTPUTS = ("results.csv", "results.parquet", "study.json")
def _prepare_output(cfg: StudyConfig, policies: set[str]) -> Path:
    """The output folder, made; every file the study writes checked before any solve
    (none may be a world file the study reads, even through a link)."""
    if not isinstance(cfg.out_dir, (str, os.PathLike)) or not os.fspath(cfg.out_dir):
        raise PathError(f"out_dir must name a folder, got {cfg.out_dir!r}")
    if "\0" in os.fspath(cfg.out_dir):
        raise PathError(f"out_dir {os.fspath(cfg.out_dir)!r} contains a NUL character")
    out = Path(cfg.out_dir)
    if (out.exists() or out.is_symlink()) and not out.is_dir():
        check_output_path(out)  # names a FIFO or device
        raise PathError(f"{out}: is a file; a study writes into a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PathError(f"{out}: cannot create the study folder: {exc.strerror}") from None
    names = [ROWS, *OUTPUTS, *(figure_names(sorted(policies)) if cfg.figures else [])]
    sources = [p for ws in cfg.worlds if ws.source == "files" for p in ws.paths]
    for name in names:
        check_output_path(out / name, sources=sources)
    return out


# -- resume keys ---------------------------------------------------------------------
def fingerprint(p: Problem) -> str:
    """A world's content key: its coordinates, capacity and per-agent capacities.

    A problem without per-agent capacities hashes exactly what it always
    has (its coordinates and capacity), so the journals of earlier runs stay
    valid; per-agent capacities, where given, are hashed after them.
    """
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(p.agents, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(p.tasks, dtype=np.float64).tobytes())
    h.update(str(p.capacity).encode())
    if p.capacities is not None:
        h.update(b"|capacities=")
        h.update(np.ascontiguousarray(p.capacities, dtype=np.int64).tobytes())
    return h.hexdigest()[:16]


def _options_json(options: dict[str, Any]) -> str:
    return json.dumps(options, sort_keys=True, default=str)


def _model_files(name: str) -> list[Path]:
    """The weight and record files a bidder option names, if it names a model."""
    from mrta_opt.bidders.shipped import shipped_models

    shipped = shipped_models()
    if name in shipped:
        pt = shipped[name]
    elif name.endswith((".pt", ".json")):
        pt = Path(name).with_suffix(".pt")
    else:
        return []
    return [f for f in (pt, pt.with_suffix(".json")) if f.is_file()]


def _sha256(path: Path) -> str:
    from mrta_opt.files import read_regular_bytes

    return hashlib.sha256(read_regular_bytes(path, "model")).hexdigest()


def _content(value: Any) -> Any:
    """An option value as what it means: a graph's edges, a model file's bytes."""
    if isinstance(value, dict):
        return {str(k): _content(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_content(v) for v in value]
    if isinstance(value, np.ndarray):
        return {"array": value.tolist(), "dtype": str(value.dtype)}
    if hasattr(value, "edges") and hasattr(value, "is_directed"):  # a networkx graph
        edges = [sorted((u, v), key=repr) for u, v in value.edges()]
        return {
            "graph": "directed" if value.is_directed() else "undirected",
            "nodes": sorted(value.nodes, key=repr),
            "edges": sorted(edges, key=repr),
            "weights": sorted(
                (repr(sorted((u, v), key=repr)), repr(w))
                for u, v, w in value.edges(data="weight", default=None)
            ),
        }
    if isinstance(value, str):
        files = _model_files(value)
        if files:
            return {"model": value, "sha256": [_sha256(f) for f in files]}
    return value


def resume_key(w: World, m: MethodEntry, opts: dict[str, Any]) -> str:
    """The journal key of one row: world content, label, method, options by content."""
    content = json.dumps(_content(opts), sort_keys=True, default=str)
    return f"{fingerprint(w.problem)}|{m.label}|{m.method}|{content}"


@dataclass(frozen=True)
class _Todo:
    world: World
    entry: MethodEntry
    variant: str
    options: dict[str, Any]
    key: str


def _plan(
    cfg: StudyConfig, worlds: Sequence[World], done: dict[str, dict[str, Any]]
) -> tuple[list[dict[str, Any]], list[_Todo]]:
    """Rows kept from the journal, and the solves still to run."""
    kept: list[dict[str, Any]] = []
    todo: list[_Todo] = []
    for w in worlds:
        p = w.problem
        sizes = {"agents": p.n_agents, "tasks": p.n_tasks, "capacity": p.max_route_length}
        for m in cfg.methods:
            for variant, opts in m.variants():
                key = resume_key(w, m, opts)
                row = done.get(key)
                if row is not None and all(row[k] == v for k, v in sizes.items()):
                    # what the current config and world say, over the journal's
                    kept.append({**row, "world": w.wid, "block": w.block,
                                 "label": m.label, "variant": variant,
                                 "capacity_policy": w.policy, "stored_optimum": w.optimum})
                else:
                    todo.append(_Todo(w, m, variant, opts, key))
    return kept, todo


# -- progress ------------------------------------------------------------------------
class _Progress:
    """A tqdm bar on a terminal, else a plain line per finished (block, variant)."""

    def __init__(self, todo: Sequence[_Todo], show: bool | None, log: Any) -> None:
        from tqdm import tqdm  # a terminal bar (tqdm.auto wants ipywidgets inside notebooks)

        if show is None:
            show = sys.stderr.isatty()
        self.bar = tqdm(total=len(todo), desc="study", disable=not show, leave=False)
        self.log = log
        self.total: dict[tuple[str, str], int] = {}
        for t in todo:
            b = (t.world.block, t.variant)
            self.total[b] = self.total.get(b, 0) + 1
        self.rows: dict[tuple[str, str], list[dict[str, Any]]] = {}

    def update(self, t: _Todo, row: dict[str, Any]) -> None:
        self.bar.update()
        b = (t.world.block, t.variant)
        self.rows.setdefault(b, []).append(row)
        if self.bar.disable and len(self.rows[b]) == self.total[b]:
            print(_block_line(b, self.rows[b]), file=self.log, flush=True)

    def close(self) -> None:
        self.bar.close()


def _block_line(b: tuple[str, str], rows: list[dict[str, Any]]) -> str:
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


# -- running -------------------------------------------------------------------------
def _solve(
    todo: Sequence[_Todo], cfg: StudyConfig, journal: Path, executor: Any, bar: _Progress
) -> list[dict[str, Any]]:
    """Solve ``todo``, appending each row to the journal as it arrives."""
    from mrta_opt.batch import Job, run_jobs
    from mrta_opt.errors import ProblemTooLargeError, SolverUnavailableError

    jobs = [Job(t.world.problem, t.entry.method, t.options) for t in todo]
    new_rows: list[dict[str, Any]] = []
    finished = run_jobs(
        jobs,
        executor=executor,
        workers=cfg.workers,
        skip=(ProblemTooLargeError, SolverUnavailableError),
    )
    try:
        check_output_path(journal)  # still a regular file (or none) before appending
        with journal.open("a", encoding="utf-8") as fh:
            for res in finished:
                t = todo[res.index]
                row = _row(t, res.solution, res.error)
                fh.write(json.dumps(row, default=str) + "\n")
                fh.flush()
                new_rows.append(row)
                bar.update(t, row)
    finally:
        bar.close()
        close = getattr(finished, "close", None)
        if close is not None:
            close()
    return new_rows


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
        The table (see :mod:`mrta_opt.studies` for its columns).

    Raises
    ------
    InvalidOptionError
        For an unknown method, an option it does not take, a bad graph
        option or repeated labels, before anything is solved.
    PathError
        When an output (the folder, ``rows.jsonl``, a table, ``study.json``,
        a figure) is a FIFO, device, socket or folder; it is left in place.
    """
    log = sys.stdout if log is None else log
    check_study(cfg)
    worlds = study_worlds(cfg)
    out = _prepare_output(cfg, {w.policy for w in worlds})
    journal = out / ROWS
    kept, todo = _plan(cfg, worlds, read_journal(journal, log))
    if kept:
        print(f"resuming: {len(kept)} row(s) already done, {len(todo)} to run", file=log)
    started = time.time()
    new_rows = _solve(todo, cfg, journal, executor, _Progress(todo, progress, log))
    order = [v for m in cfg.methods for v, _ in m.variants()]
    table = _table(kept + new_rows, worlds, order)
    _write_outputs(cfg, table, command, started, len(new_rows), len(kept))
    if cfg.figures:
        write_figures(table, out, training_runs=cfg.training_runs)
    return table


def _row(t: _Todo, sol: Any, error: str | None) -> dict[str, Any]:
    p = t.world.problem
    row: dict[str, Any] = {
        "world": t.world.wid,
        "block": t.world.block,
        "agents": p.n_agents,
        "tasks": p.n_tasks,
        "capacity": p.max_route_length,
        "capacity_policy": t.world.policy,
        "label": t.entry.label,
        "variant": t.variant,
        "method": t.entry.method,
        "options": _options_json(t.options),
        "stored_optimum": t.world.optimum,
    }
    for k, v in t.options.items():
        if isinstance(v, (int, float, str, bool)) or v is None:
            row[f"opt_{k}"] = v
    if sol is None:
        row.update(status="skipped", error=error, cost=None, bound=None, rounds=None)
        row.update(messages=None, runtime_s=None)
    else:
        row.update(
            cost=sol.cost,
            bound=sol.bound,
            rounds=sol.iterations,
            messages=sol.messages,
            runtime_s=sol.runtime_s,
            status=sol.status.value,
            error=None,
        )
    row["_key"] = t.key
    return row


@dataclass(frozen=True)
class _Found:
    """A row's cost and status, as :func:`mrta_opt.datasets.reference_cost` reads them."""

    cost: float
    status: str


def _missing(x: Any) -> bool:
    return x is None or (isinstance(x, float) and math.isnan(x))


def _table(
    rows: list[dict[str, Any]], worlds: Sequence[World], variants: Sequence[str] = ()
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
        so = stored.get(wid)
        found = [
            _Found(float(c), s) for c, s in zip(g["cost"], g["status"]) if not _missing(c)
        ]
        ref, kind = reference_cost(None if _missing(so) else float(so), found)  # type: ignore[arg-type]
        refs[wid], kinds[wid] = ref, kind
        optima[wid] = ref if kind == "optimal" else None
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


# -- output --------------------------------------------------------------------------
def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("mrta-opt", "numpy", "pandas", "highspy", "torch", "matplotlib"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def _write_outputs(
    cfg: StudyConfig,
    table: pd.DataFrame,
    command: str | None,
    started: float,
    n_new: int,
    n_kept: int,
) -> None:
    out = Path(cfg.out_dir)
    atomic_write_text(out / "results.csv", table.to_csv(index=False))
    parquet = table.astype({"options": str})
    atomic_write(out / "results.parquet", lambda tmp: parquet.to_parquet(tmp, index=False))
    seeds: dict[str, Any] = {f"worlds[{k}]": world_seed(ws) for k, ws in enumerate(cfg.worlds)}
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
    """The table a study wrote (``results.parquet``, else ``results.csv``).

    Raises
    ------
    FileNotFoundError
        When the folder holds neither.
    DataFormatError
        For a table file that cannot be read (naming it); running the study
        again rebuilds both from ``rows.jsonl``.
    """
    import pandas as pd

    from mrta_opt.files import read_regular_bytes

    folder = Path(folder)
    for name in ("results.parquet", "results.csv"):
        path = folder / name
        if not (path.exists() or path.is_symlink()):
            continue
        data = read_regular_bytes(path, "study table")
        try:
            if name.endswith(".parquet"):
                return pd.read_parquet(io.BytesIO(data))
            return pd.read_csv(io.BytesIO(data))
        except Exception as exc:  # pyarrow and pandas raise many kinds
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise DataFormatError(
                f"{path}: not a readable study table ({first}); running the study again "
                "rebuilds it from rows.jsonl"
            ) from None
    raise FileNotFoundError(f"{folder}: holds no results.parquet or results.csv")
