"""The figures of a study table, one function each (usable from notebooks).

Each takes the table and an optional matplotlib ``ax``: :func:`plot_eta_boxes`
(the paper's main figure: eta against swarm size per method),
:func:`plot_rounds`, :func:`plot_runtime` (log-log), :func:`plot_eta_vs_loss`
(eta against the message-loss probability ``drop_prob``) and
:func:`plot_training_curves` (the ``log.csv`` / ``eval.csv`` of ``learning/``
runs). :func:`write_figures` saves every figure the table has data for,
through the atomic writer.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from mrta_opt.errors import DataFormatError
from mrta_opt.files import atomic_write
from mrta_opt.studies.worlds import is_policy_name

if TYPE_CHECKING:
    import pandas as pd
    from matplotlib.axes import Axes

__all__ = [
    "figure_names",
    "plot_eta_boxes",
    "plot_eta_vs_loss",
    "plot_rounds",
    "plot_runtime",
    "plot_training_curves",
    "write_figures",
]

FIXED_FIGURES = ("rounds-by-agents.png", "runtime-scaling.png", "eta-vs-loss.png",
                 "training-curves.png")  # fmt: skip


def figure_names(policies: Iterable[str]) -> list[str]:
    """Every PNG :func:`write_figures` may write for worlds of these capacity policies."""
    return [*(f"eta-by-agents-{p}.png" for p in policies), *FIXED_FIGURES]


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
    from mrta_opt.plotting import agent_color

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


def _labelled(ax: Axes, x: str, y: str, title: str, *, legend: bool) -> Axes:
    """Axis labels, title, grid, and the legend where lines were drawn."""
    ax.set_xlabel(x)
    ax.set_ylabel(y)
    ax.set_title(title)
    if legend:
        ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return ax


def _median_lines(
    ax: Axes, d: pd.DataFrame, x: str, y: str, *, by: str = "variant", band: bool = True
) -> list[str]:
    """One line of the median of ``y`` against ``x`` per value of ``by`` (p10-p90 band)."""
    from mrta_opt.plotting import agent_color

    drawn = []
    for k, v in enumerate(dict.fromkeys(d[by])):
        g = d[d[by] == v].dropna(subset=[y])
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
    drawn = _median_lines(ax, d, "agents", "rounds")
    return _labelled(ax, "swarm size (agents)", "rounds (consensus iterations)",
                     "Rounds against swarm size", legend=bool(drawn))  # fmt: skip


def plot_runtime(df: pd.DataFrame, ax: Axes | None = None) -> Axes:
    """Runtime against the number of tasks, log-log (median, p10-p90 band)."""
    ax = _axes(ax)
    d = _base_rows(_solved(df)).copy()
    d["runtime_s"] = d["runtime_s"].astype(float).clip(lower=1e-5)
    drawn = _median_lines(ax, d, "tasks", "runtime_s")
    ax.set_xscale("log")
    ax.set_yscale("log")
    return _labelled(ax, "tasks", "runtime (s)", "Runtime scaling", legend=bool(drawn))


def plot_eta_vs_loss(df: pd.DataFrame, ax: Axes | None = None) -> Axes:
    """Eta against the message-loss probability (``drop_prob``), per method label."""
    ax = _axes(ax)
    d = _solved(df)
    drawn: list[str] = []
    if "opt_drop_prob" in d.columns:
        d = d.dropna(subset=["opt_drop_prob"]).copy()
        d["opt_drop_prob"] = d["opt_drop_prob"].astype(float)
        drawn = _median_lines(ax, d, "opt_drop_prob", "eta", by="label")
    return _labelled(ax, "message-loss probability (drop_prob)", "eta: % of optimal",
                     "Optimality under message loss", legend=bool(drawn))  # fmt: skip


def _curve(path: Path, y: str) -> tuple[list[int], list[float]] | None:
    """``update`` and ``y`` of a run's CSV (rows without ``y`` left out); None if absent."""
    import csv
    import io

    from mrta_opt.files import read_regular_text

    if not (path.exists() or path.is_symlink()):
        return None
    reader = csv.DictReader(io.StringIO(read_regular_text(path, "training log")))
    xs: list[int] = []
    ys: list[float] = []
    for n, r in enumerate(reader, start=2):
        if r.get(y) in (None, ""):
            continue
        try:
            xs.append(int(r["update"]))
            ys.append(float(r[y]))
        except (KeyError, TypeError, ValueError):
            raise DataFormatError(
                f"{path}: line {n}: needs an integer 'update' and a number '{y}', "
                f"got {r.get('update')!r} and {r.get(y)!r}"
            ) from None
    return xs, ys


def plot_training_curves(
    runs: Iterable[str | os.PathLike[str]], ax: Axes | None = None
) -> Axes:
    """Training curves of ``learning/`` runs: train eta per update (``log.csv``) and
    held-out mean eta (``eval.csv``), one colour per run folder.

    Raises
    ------
    DataFormatError
        For a run folder with neither file, or a line that is not numbers.
    """
    from mrta_opt.plotting import agent_color

    ax = _axes(ax)
    for k, run in enumerate(runs):
        run = Path(run)
        color = agent_color(k)
        train = _curve(run / "log.csv", "train_eta")
        held = _curve(run / "eval.csv", "mean_eta")
        if train is None and held is None:
            raise DataFormatError(f"{run}: holds neither log.csv nor eval.csv (a learning/ run)")
        if train and train[0]:
            ax.plot(*train, color=color, alpha=0.5, lw=1, label=f"{run.name}: train")
        if held and held[0]:
            ax.plot(*held, color=color, marker="o", lw=2, label=f"{run.name}: held-out")
    legend = bool(ax.get_lines())
    return _labelled(ax, "PPO update", "mean eta (%)", "Training curves", legend=legend)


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
        try:
            ax.figure.tight_layout()
            atomic_write(out / name, lambda tmp: ax.figure.savefig(tmp, dpi=130, format="png"))
        finally:
            plt.close(ax.figure)
        written.append(out / name)

    d = _solved(df)
    if d.empty:
        return written
    for cap in sorted(d["capacity_policy"].dropna().unique()):
        if not is_policy_name(cap):  # names a file: never a path of its own
            raise DataFormatError(f"capacity_policy {cap!r} is not a capacity policy name")
        save(plot_eta_boxes(df, capacity=cap), f"eta-by-agents-{cap}.png")
    if d["rounds"].notna().any():
        save(plot_rounds(df), "rounds-by-agents.png")
    save(plot_runtime(df), "runtime-scaling.png")
    if "opt_drop_prob" in d.columns and d["opt_drop_prob"].astype(float).nunique() > 1:
        save(plot_eta_vs_loss(df), "eta-vs-loss.png")
    if training_runs:
        save(plot_training_curves(training_runs), "training-curves.png")
    return written
