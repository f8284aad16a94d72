"""Training curves: a held-out figure against PPO updates, mean ± std over seeds.

``python -m learning.curves RUNS_DIR -o docs/figures/training-curves.png``
reads every ``RUNS_DIR/<arch>-s<seed>/eval.csv`` and draws one line per
architecture (the mean over its seeds, with a ±1 std band where there are
several), beside a dashed line: warped CBBA (0) for a paired difference,
else the start (update 0: warped CBBA for an untrained network, the
starting model's figure for a run with ``init_from``).
``--column`` picks the figure: ``mean_eta`` (default, bids alone),
``mean_eta_trade`` (after Phase 3) or a paired difference against warped
CBBA such as ``mean_delta_trade``.

This is the across-seed summary of many runs; one run's own curves (train
and held-out eta, its ``curve.png``) are drawn by
:func:`mrta_opt.studies.plot_training_curves`.
"""

from __future__ import annotations

import argparse
import csv
import re
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

__all__ = ["load_curves", "main", "plot_curves"]


def load_curves(runs: Path, column: str = "mean_eta") -> dict[str, dict[int, list[float]]]:
    """``{arch: {seed: [(update, value), ...]}}`` of ``column`` from every run folder.

    Raises
    ------
    KeyError
        Naming a run whose ``eval.csv`` has no such column.
    """
    out: dict[str, dict[int, list[tuple[int, float]]]] = defaultdict(dict)
    for folder in sorted(runs.iterdir()):
        m = re.fullmatch(r"(.+)-s(\d+)", folder.name)
        path = folder / "eval.csv"
        if not m or not path.is_file():
            continue
        with path.open(encoding="utf-8") as fh:
            table = list(csv.DictReader(fh))
        if table and column not in table[0]:
            raise KeyError(f"{path} has no column {column!r}; it has {', '.join(table[0])}")
        rows = [(int(r["update"]), float(r[column])) for r in table if r[column] != ""]
        out[m.group(1)][int(m.group(2))] = sorted(dict(rows).items())
    return dict(out)


def plot_curves(curves: dict, path: Path, column: str = "mean_eta") -> None:
    """Mean ± std of the held-out ``column`` per architecture against updates."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    start = None
    for arch, seeds in sorted(curves.items()):
        common = sorted(set.intersection(*(set(u for u, _ in s) for s in seeds.values())))
        if not common:
            continue
        table = np.array([[dict(s)[u] for u in common] for s in seeds.values()])
        mean, std = table.mean(axis=0), table.std(axis=0)
        line = ax.plot(common, mean, label=f"{arch} ({len(seeds)} seed{'s' * (len(seeds) > 1)})")
        if len(seeds) > 1:
            ax.fill_between(common, mean - std, mean + std, alpha=0.2, color=line[0].get_color())
        start = mean[0] if common[0] == 0 else start
    if column.startswith("mean_delta"):
        ax.axhline(0.0, ls="--", color="grey", lw=1, label="warped CBBA (Δ = 0)")
    elif start is not None:
        ax.axhline(start, ls="--", color="grey", lw=1, label="update 0 (the start)")
    ax.set_xlabel("PPO update")
    ax.set_ylabel(_LABELS.get(column, f"held-out {column}"))
    ax.set_title("Learned bidders: held-out figures during training")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    from mrta_opt.files import atomic_write

    fmt = Path(path).suffix[1:].lower() or "png"
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=130, format=fmt))
    plt.close(fig)


_LABELS = {
    "mean_eta": "held-out mean eta, bids alone (%)",
    "mean_eta_trade": "held-out mean eta, bids + trade (%)",
    "mean_delta": "mean Δ eta vs warped, bids alone (points)",
    "mean_delta_trade": "mean Δ eta vs warped, bids + trade (points)",
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m learning.curves", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("runs", type=Path)
    ap.add_argument("-o", "--output", type=Path, default=Path("training-curves.png"))
    ap.add_argument("--column", default="mean_eta", help="the eval.csv column to draw")
    args = ap.parse_args(argv)
    try:
        curves = load_curves(args.runs, args.column)
    except KeyError as exc:
        print(exc.args[0], file=sys.stderr)
        return 2
    if not curves:
        print(f"no run with an eval.csv under {args.runs}", file=sys.stderr)
        return 1
    plot_curves(curves, args.output, args.column)
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
