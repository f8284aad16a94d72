"""Training curves: a figure against training progress, mean ± std over seeds.

``python -m learning.curves RUNS_DIR -o docs/figures/training-curves.png``
reads every run folder ``RUNS_DIR/<name>-s<seed>/`` and draws one line per
name (the mean over its seeds, with a ±1 std band where there are
several), beside a dashed line: warped CBBA (0) for a paired difference,
else the start (the first point: warped CBBA for an untrained network, the
starting model's figure for a run with ``init_from``).

A run folder is read from one table:

- a PPO run (``learning.train``): its ``eval.csv``, the held-out
  evaluations, against the PPO update;
- an evolution-strategies run (``learning.es``): its ``log.csv``, the
  figures of each iteration's batch of training worlds, against the ES
  iteration (the batch is drawn afresh every iteration, so ``--smooth``
  helps read it).

One figure holds one kind of run. ``--column`` picks the figure:
``mean_eta`` (default, bids alone), ``mean_eta_trade`` (after Phase 3) or a
paired difference against warped CBBA such as ``mean_delta_trade`` (PPO),
``median_delta`` or ``pair_median_delta`` (ES). ``--smooth K`` draws each
seed's trailing mean over its last ``K`` points.

An ES run's figures are those of the allocation its fitness reads: bids
alone, or after Phase-3 trade for a run made with ``--improve trade``. Each
run's mode is read from its record (``run.json``, else its latest
``iter-K/best.json``: ``training.es.improve``, ``"none"`` in records made
before the option), and the axis says which. One figure holds one mode: a
folder whose runs differ, or where some runs have no record and others do,
is refused naming them. Where no run has a record, the axis names neither
and a note on standard error says so.

Every cell drawn must be a finite number: a cell that is not a number, NaN
or infinite is refused naming its file, line and column (a figure that
quietly left it out would hide a broken measurement), as is a table that is
not UTF-8 text or whose cell is larger than the CSV reader takes. Blank
cells (a figure a run did not measure) are skipped.

This is the across-seed summary of many runs; one run's own curves (train
and held-out eta, its ``curve.png``) are drawn by
:func:`mrta_opt.studies.plot_training_curves`.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import math
import re
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

__all__ = ["Curves", "axis_label", "es_improve", "load_curves", "main", "plot_curves",
           "smoothed"]

#: the table each kind of run folder is read from, and the column that counts its progress
RUN_TABLES = (("eval.csv", "update"), ("log.csv", "iteration"))

_AXIS_LABELS = {"update": "PPO update", "iteration": "ES iteration"}
_SOURCES = {"update": "held-out", "iteration": "training-batch"}
#: how an ES run's figures are labelled by its improve mode
_IMPROVE_LABELS = {"none": "bids alone", "trade": "bids + trade"}
#: an ES run's record (learning.es writes it before the first iteration)
_ES_RECORD = "run.json"


@dataclasses.dataclass(frozen=True)
class Curves:
    """The curves of a folder of runs.

    Attributes
    ----------
    axis : str
        What the points count: ``"update"`` (PPO runs, held-out
        ``eval.csv``) or ``"iteration"`` (ES runs, ``log.csv``).
    runs : dict
        ``{name: {seed: [(progress, value), ...]}}``, each list sorted by progress.
    improve : str or None
        For ES runs, what their fitness read, the same for every run:
        ``"none"`` (bids alone) or ``"trade"`` (after Phase 3); ``None`` for
        PPO runs and for ES runs without a record.
    """

    axis: str
    runs: dict[str, dict[int, list[tuple[int, float]]]]
    improve: str | None = None


def _read_table(path: Path, *, header_only: bool = False) -> list[list[str]]:
    """The rows of a CSV table (only the first with ``header_only``), or ValueError naming
    the file: not a regular file of UTF-8 text, or a cell larger than the CSV reader takes."""
    from mrta_opt.files import read_regular_text

    reader = csv.reader(io.StringIO(read_regular_text(path, "table"), newline=""))
    rows: list[list[str]] = []
    try:
        for row in reader:
            rows.append(row)
            if header_only:
                break
    except csv.Error as exc:
        raise ValueError(f"{path}, line {reader.line_num}: not a readable CSV row "
                         f"({exc})") from None  # fmt: skip
    return rows


def _run_table(folder: Path) -> tuple[Path, str] | None:
    """The table a run folder is read from and its progress column, or None."""
    for name, axis in RUN_TABLES:
        path = folder / name
        if path.is_file():
            header = next(iter(_read_table(path, header_only=True)), [])
            if header[:1] == [axis]:
                return path, axis
    return None


def _points(path: Path, axis: str, column: str) -> list[tuple[int, float]]:
    """``[(progress, value), ...]`` of one run's table, sorted, blank cells skipped; a cell
    that is not a finite number is refused."""
    header, *rows = _read_table(path) or [[]]
    if rows and column not in header:
        raise KeyError(f"{path} has no column {column!r}; it has {', '.join(header)}")
    if not rows:
        return []
    at, progress = header.index(column), header.index(axis)
    points = {}
    for line, row in enumerate(rows, start=2):
        if not row:
            continue
        cell = row[at] if at < len(row) else ""
        if cell == "":
            continue
        try:
            step, value = int(row[progress]), float(cell)
        except ValueError:
            raise ValueError(f"{path}, line {line}: {axis} {row[progress]!r} and {column} "
                             f"{cell!r} must be numbers") from None  # fmt: skip
        if not math.isfinite(value):
            raise ValueError(f"{path}, line {line}: {column} {cell!r} is not a finite number; "
                             "mend or blank the cell to draw the run")  # fmt: skip
        points[step] = value
    return sorted(points.items())


def es_improve(folder: Path) -> str | None:
    """What an ES run folder's fitness read: ``"none"`` (bids alone) or ``"trade"``.

    Read from the run's ``run.json``, else from its latest snapshot
    ``iter-K/best.json`` (``training.es.improve``; a record without it was
    made before the option, with bids alone).

    Parameters
    ----------
    folder : path
        An ES run folder.

    Returns
    -------
    str or None
        The mode, or ``None`` where the folder holds no record.

    Raises
    ------
    ValueError
        Naming a record that is not JSON or not an ES run's.
    """
    path = folder / _ES_RECORD
    if not path.is_file():
        snapshots = [(int(m.group(1)), f) for f in folder.glob("iter-*/best.json")
                     if (m := re.fullmatch(r"iter-(\d+)", f.parent.name))]  # fmt: skip
        if not snapshots:
            return None
        path = max(snapshots)[1]
    from mrta_opt.files import read_regular_text

    try:
        doc = json.loads(read_regular_text(path, "ES run record"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not a JSON record ({exc.msg}, line {exc.lineno})") from None
    training = doc.get("training") if isinstance(doc, dict) else None
    es = training.get("es") if isinstance(training, dict) else None
    mode = es.get("improve", "none") if isinstance(es, dict) else None
    if mode not in _IMPROVE_LABELS:
        raise ValueError(f"{path}: not the record of an ES run (training.es.improve "
                         f"{mode!r}, expected one of {', '.join(_IMPROVE_LABELS)})")  # fmt: skip
    return str(mode)


def _one_improve(found: dict[tuple[str, int], Path]) -> str | None:
    """The improve mode shared by every ES run folder in ``found``, or ValueError naming
    the runs of each mode (and those without a record) where they differ."""
    modes: dict[str | None, list[str]] = defaultdict(list)
    for folder in found.values():
        modes[es_improve(folder)].append(folder.name)
    if len(modes) > 1:
        kinds = "; ".join(
            f"{_IMPROVE_LABELS[m] if m else 'no record'}: {', '.join(names)}"
            for m, names in sorted(modes.items(), key=lambda kv: kv[0] or "")
        )
        raise ValueError(f"runs fitted for different allocations ({kinds}): draw each improve "
                         "mode in its own figure")  # fmt: skip
    return next(iter(modes), None)


def load_curves(runs: Path, column: str = "mean_eta") -> Curves:
    """The ``column`` of every run folder ``runs/<name>-s<seed>/`` (other entries are skipped).

    Raises
    ------
    NotADirectoryError
        If ``runs`` is not a folder.
    KeyError
        Naming a run whose table has no such column.
    ValueError
        Naming a cell that is not a finite number or a table that cannot be
        read, or if the folder mixes PPO and ES runs, or ES runs of different
        improve modes (see the module docstring).
    """
    runs = Path(runs)
    if not runs.is_dir():
        raise NotADirectoryError(f"{runs} is not a folder of run folders")
    found = {}
    for folder in sorted(runs.iterdir()):
        m = re.fullmatch(r"(.+)-s(\d+)", folder.name)
        table = _run_table(folder) if m and folder.is_dir() else None
        if table is not None:
            found[(m.group(1), int(m.group(2)))] = table
    axes = {axis: path.parent for path, axis in reversed(found.values())}
    if len(axes) > 1:
        kinds = " and ".join(f"{folder} ({_AXIS_LABELS[a]})" for a, folder in axes.items())
        raise ValueError(f"{runs} mixes kinds of run, {kinds}: draw each kind in its own figure")
    axis = next(iter(axes), "update")
    improve = None
    if axis == "iteration":
        improve = _one_improve({key: path.parent for key, (path, _) in found.items()})
    out: dict[str, dict[int, list[tuple[int, float]]]] = defaultdict(dict)
    for (name, seed), (path, table_axis) in found.items():
        out[name][seed] = _points(path, table_axis, column)
    return Curves(axis, dict(out), improve)


def smoothed(points: list[tuple[int, float]], window: int) -> list[tuple[int, float]]:
    """Each point's value replaced by the mean of the last ``window`` values up to it."""
    values = np.array([v for _, v in points], dtype=float)
    sums = np.concatenate([[0.0], np.cumsum(values)])
    k = np.arange(1, len(values) + 1)
    means = (sums[k] - sums[np.maximum(k - window, 0)]) / np.minimum(k, window)
    return [(u, float(v)) for (u, _), v in zip(points, means, strict=True)]


def plot_curves(curves: Curves, path: Path, column: str = "mean_eta", smooth: int = 1) -> None:
    """Mean ± std of ``column`` per run name against progress (``smooth``: trailing mean)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    start = None
    for name, seeds in sorted(curves.runs.items()):
        seeds = {seed: smoothed(points, smooth) for seed, points in seeds.items() if points}
        if not seeds:
            continue
        common = sorted(set.intersection(*(set(u for u, _ in s) for s in seeds.values())))
        if not common:
            continue
        table = np.array([[dict(s)[u] for u in common] for s in seeds.values()])
        mean, std = table.mean(axis=0), table.std(axis=0)
        line = ax.plot(common, mean, label=f"{name} ({len(seeds)} seed{'s' * (len(seeds) > 1)})")
        if len(seeds) > 1:
            ax.fill_between(common, mean - std, mean + std, alpha=0.2, color=line[0].get_color())
        start = mean[0] if start is None else start
    if "delta" in column:
        ax.axhline(0.0, ls="--", color="grey", lw=1, label="warped CBBA (Δ = 0)")
    elif start is not None:
        ax.axhline(start, ls="--", color="grey", lw=1, label="the start")
    source = _SOURCES[curves.axis]
    ax.set_xlabel(_AXIS_LABELS[curves.axis])
    ax.set_ylabel(axis_label(curves, column))
    window = f", trailing mean of {smooth}" if smooth > 1 else ""
    ax.set_title(f"Learned bidders: {source} figures during training{window}", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    from mrta_opt.files import atomic_write

    fmt = Path(path).suffix[1:].lower() or "png"
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=130, format=fmt))
    plt.close(fig)


_LABELS = {
    "mean_eta": "mean eta, bids alone (%)",
    "mean_eta_trade": "mean eta, bids + trade (%)",
    "mean_delta": "mean Δ eta vs warped, bids alone (points)",
    "mean_delta_trade": "mean Δ eta vs warped, bids + trade (points)",
}

#: the ES columns, labelled with what the run's fitness read ({} is filled in)
_ES_LABELS = {
    "fitness": "fitness, mean tanh(Δ / T){}",
    "mean_delta": "mean Δ eta vs warped{} (points)",
    "median_delta": "median Δ eta vs warped{} (points)",
    "pair_mean_delta": "portfolio's mean Δ vs warped{} (points)",
    "pair_median_delta": "portfolio's median Δ vs warped{} (points)",
}


def axis_label(curves: Curves, column: str) -> str:
    """The y-axis label of ``column``: an ES run's figures say which allocation they
    measure (its ``improve`` mode; neither where unknown).

    Parameters
    ----------
    curves : Curves
        The curves drawn.
    column : str
        The column drawn.

    Returns
    -------
    str
    """
    if curves.axis == "iteration" and column in _ES_LABELS:
        mode = _IMPROVE_LABELS.get(curves.improve or "")
        return _ES_LABELS[column].format(f", {mode}" if mode else "")
    return _LABELS.get(column, column)


def _window(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a whole number of points, at least 1: {text!r}")
    return value


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m learning.curves", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("runs", type=Path)
    ap.add_argument("-o", "--output", type=Path, default=Path("training-curves.png"))
    ap.add_argument("--column", default="mean_eta", help="the column to draw")
    ap.add_argument(
        "--smooth",
        type=_window,
        default=1,
        help="draw each seed's trailing mean over this many points (default 1)",
    )
    args = ap.parse_args(argv)
    from matplotlib.backend_bases import FigureCanvasBase

    from mrta_opt.errors import PathError
    from mrta_opt.files import check_output_path

    formats = sorted(FigureCanvasBase.get_supported_filetypes())
    fmt = args.output.suffix[1:].lower() or "png"
    if fmt not in formats:
        print(f"{args.output}: cannot draw a .{fmt} figure; use one of .{', .'.join(formats)}",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        check_output_path(args.output, sources=[args.runs])
        curves = load_curves(args.runs, args.column)
    except (KeyError, ValueError, OSError, PathError) as exc:
        print(exc.args[0] if isinstance(exc, KeyError) else str(exc), file=sys.stderr)
        return 2
    if not curves.runs:
        tables = " or ".join(name for name, _ in RUN_TABLES)
        print(f"no run folder NAME-sSEED with an {tables} under {args.runs}", file=sys.stderr)
        return 1
    if curves.axis == "iteration" and curves.improve is None and args.column in _ES_LABELS:
        print(f"note: no ES run under {args.runs} has a record ({_ES_RECORD} or "
              "iter-K/best.json) saying whether its fitness read bids alone or after trade; "
              "the axis names neither", file=sys.stderr)  # fmt: skip
    plot_curves(curves, args.output, args.column, args.smooth)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
