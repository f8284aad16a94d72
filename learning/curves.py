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

This is the across-seed summary of many runs; one run's own curves (train
and held-out eta, its ``curve.png``) are drawn by
:func:`mrta_opt.studies.plot_training_curves`.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import re
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

__all__ = ["Curves", "load_curves", "main", "plot_curves", "smoothed"]

#: the table each kind of run folder is read from, and the column that counts its progress
RUN_TABLES = (("eval.csv", "update"), ("log.csv", "iteration"))

_AXIS_LABELS = {"update": "PPO update", "iteration": "ES iteration"}
_SOURCES = {"update": "held-out", "iteration": "training-batch"}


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
    """

    axis: str
    runs: dict[str, dict[int, list[tuple[int, float]]]]


def _run_table(folder: Path) -> tuple[Path, str] | None:
    """The table a run folder is read from and its progress column, or None."""
    for name, axis in RUN_TABLES:
        path = folder / name
        if path.is_file():
            with path.open(encoding="utf-8", newline="") as fh:
                header = next(csv.reader(fh), [])
            if header[:1] == [axis]:
                return path, axis
    return None


def _points(path: Path, axis: str, column: str) -> list[tuple[int, float]]:
    """``[(progress, value), ...]`` of one run's table, sorted, blank cells skipped."""
    with path.open(encoding="utf-8", newline="") as fh:
        table = list(csv.DictReader(fh))
    if table and column not in table[0]:
        raise KeyError(f"{path} has no column {column!r}; it has {', '.join(table[0])}")
    points = {}
    for line, row in enumerate(table, start=2):
        if row[column] in ("", None):
            continue
        try:
            points[int(row[axis])] = float(row[column])
        except ValueError:
            raise ValueError(f"{path}, line {line}: {axis} {row[axis]!r} and {column} "
                             f"{row[column]!r} must be numbers") from None  # fmt: skip
    return sorted(points.items())


def load_curves(runs: Path, column: str = "mean_eta") -> Curves:
    """The ``column`` of every run folder ``runs/<name>-s<seed>/`` (other entries are skipped).

    Raises
    ------
    NotADirectoryError
        If ``runs`` is not a folder.
    KeyError
        Naming a run whose table has no such column.
    ValueError
        Naming a cell that is not a number, or if the folder mixes PPO and ES runs.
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
    out: dict[str, dict[int, list[tuple[int, float]]]] = defaultdict(dict)
    for (name, seed), (path, axis) in found.items():
        out[name][seed] = _points(path, axis, column)
    return Curves(next(iter(axes), "update"), dict(out))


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
    ax.set_ylabel(_LABELS.get(column, column))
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
    "median_delta": "median Δ eta vs warped, bids alone (points)",
    "pair_mean_delta": "portfolio's mean Δ vs warped (points)",
    "pair_median_delta": "portfolio's median Δ vs warped (points)",
}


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
    except (KeyError, ValueError, NotADirectoryError, PathError) as exc:
        print(exc.args[0], file=sys.stderr)
        return 2
    if not curves.runs:
        tables = " or ".join(name for name, _ in RUN_TABLES)
        print(f"no run folder NAME-sSEED with an {tables} under {args.runs}", file=sys.stderr)
        return 1
    plot_curves(curves, args.output, args.column, args.smooth)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
