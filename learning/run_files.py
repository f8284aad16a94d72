"""The files of a training run: CSV logs, checkpoints, the resume record, the curve plot.

Every file is written atomically (:mod:`mrta_opt.files`); :mod:`learning.train`
decides what goes in them.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import json
import pickle
import subprocess
import sys
import tempfile
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import torch

from mrta_opt.bidders.neural import BidNet, save_model
from mrta_opt.errors import DataFormatError, MrtaError
from mrta_opt.files import (
    atomic_write,
    atomic_write_bytes,
    atomic_write_text,
    read_regular_bytes,
    read_regular_text,
)

__all__ = [
    "CHECKPOINT_KEYS",
    "CheckpointError",
    "add_settings_options",
    "append_csv",
    "csv_text",
    "git_commit",
    "load_checkpoint",
    "new_run_folder",
    "plot_run",
    "read_csv",
    "record_resume",
    "recorded_config",
    "run_model_command",
    "save_best",
    "settings_from_options",
    "tensorboard_writer",
    "trim_csv",
]

#: a checkpoint holds these
CHECKPOINT_KEYS = ("actor", "critic", "opt", "rng", "torch_rng", "update", "env_steps",
                    "wall_s", "best")  # fmt: skip


class CheckpointError(DataFormatError):
    """A ``checkpoint.pt`` that cannot be resumed from (truncated or damaged)."""



#: what a command reports in one line with exit status 2 (bad input), not as a traceback
COMMAND_ERRORS = (MrtaError, ValueError, KeyError, OSError)


def error_message(exc: BaseException) -> str:
    """The message of one of :data:`COMMAND_ERRORS` (a KeyError's without its quotes)."""
    return str(exc.args[0] if isinstance(exc, KeyError) and exc.args else exc)


def report_command_error(prog: str, exc: BaseException) -> int:
    """Print ``prog: error: MESSAGE`` to stderr for one of :data:`COMMAND_ERRORS`;
    returns the exit status, 2."""
    print(f"{prog}: error: {error_message(exc)}", file=sys.stderr)
    return 2


def new_run_folder(path: str | Path) -> Path:
    """``path`` as a run folder that holds nothing yet (a run never writes over another's).

    Raises
    ------
    ValueError
        If ``path`` exists and is not an empty folder, or a parent of it is a file.
    """
    out = Path(path)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ValueError(f"{out}: exists and is not an empty folder; give a new run folder")
    for up in out.parents:
        if up.exists():
            if not up.is_dir():
                raise ValueError(f"{out}: {up} is not a folder, so no run folder can be made in it")
            break
    return out


def save_best(run_dir: Path, net: BidNet, *, residual: bool, warp: bool, obs_version: str,
              record: dict[str, Any]) -> None:  # fmt: skip
    """``run_dir/best.pt`` and ``best.json``: the model format, each file replaced atomically."""
    with tempfile.TemporaryDirectory(dir=run_dir, prefix=".best-") as tmp:
        pt, js = save_model(net, Path(tmp) / "best.pt", residual=residual, warp=warp,
                            obs_version=obs_version, record=record)  # fmt: skip
        atomic_write_bytes(run_dir / "best.pt", pt.read_bytes())
        atomic_write_bytes(run_dir / "best.json", js.read_bytes())


Settings = TypeVar("Settings")


def _numbers(text: str) -> tuple[float, ...]:
    """A comma-separated list of numbers, for an option whose default is a tuple."""
    try:
        return tuple(float(part) for part in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}") from None  # fmt: skip


def add_settings_options(parser: argparse.ArgumentParser, settings: type[Any]) -> None:
    """A ``--name`` option for every field of the dataclass ``settings``, with its default
    (a tuple field reads comma-separated numbers)."""
    defaults = settings()
    for field in dataclasses.fields(settings):
        default = getattr(defaults, field.name)
        kind = _numbers if isinstance(default, tuple) else type(default)
        parser.add_argument(f"--{field.name.replace('_', '-')}", type=kind,
                            default=default)  # fmt: skip


def settings_from_options(args: argparse.Namespace, settings: type[Settings]) -> Settings:
    """The dataclass ``settings`` built from the options of :func:`add_settings_options`."""
    return settings(**{f.name: getattr(args, f.name) for f in dataclasses.fields(settings)})  # type: ignore[call-arg]


def run_model_command(
    argv: list[str] | None, *, prog: str, description: str, model: tuple[str, str],
    config_help: str, settings: type[Settings],
    run: Callable[[str, str, str, Settings, str | None], Path], done: Callable[[Path], str],
) -> int:  # fmt: skip
    """The command line of a run that takes a config, a trained model and a new run folder.

    ``model`` is the option's name and help (``("--teacher", ...)``); every
    field of ``settings`` gets its own option. ``run(config, model, out_dir,
    settings, data_dir)`` makes the run folder and ``done`` says what was
    written; bad input is reported in one line with exit status 2.
    """
    ap = argparse.ArgumentParser(prog=prog, description=description,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    ap.add_argument("--config", required=True, help=config_help)
    ap.add_argument(model[0], required=True, dest="model", help=model[1])
    ap.add_argument("--out-dir", required=True, help="a new run folder")
    ap.add_argument("--data-dir", help="the solved training sets (default: the config's)")
    add_settings_options(ap, settings)
    args = ap.parse_args(argv)
    try:
        chosen = settings_from_options(args, settings)
        folder = run(args.config, args.model, args.out_dir, chosen, args.data_dir)
    except COMMAND_ERRORS as exc:
        return report_command_error(prog, exc)
    print(done(folder))
    return 0


def git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
            cwd=Path(__file__).resolve().parent,
        )  # fmt: skip
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def tensorboard_writer(run_dir: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # tensorboard is optional: the CSV log always exists
        return None
    return SummaryWriter(str(run_dir / "tb"))


def read_csv(path: Path) -> list[dict[str, str]]:
    if not path.exists():
        return []
    return list(csv.DictReader(io.StringIO(read_regular_text(path, "log"))))


def csv_text(fields: tuple[str, ...], rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\r\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: row.get(k) for k in fields})
    return buf.getvalue()


def append_csv(path: Path, fields: tuple[str, ...], row: dict[str, Any]) -> None:
    """Add ``row`` to the CSV file ``path`` (written whole, atomically).

    A file with other columns (written by an older version, or for other
    held-out groups) is rewritten with ``fields``, its rows kept (a column it
    lacked stays empty).
    """
    if path.exists():
        text = read_regular_text(path, "log")
        if tuple(next(csv.reader(io.StringIO(text)), [])) != tuple(fields):
            atomic_write_text(path, csv_text(fields, [*read_csv(path), row]))
            return
        buf = io.StringIO()
        csv.DictWriter(buf, fieldnames=fields, lineterminator="\r\n").writerow(
            {k: row.get(k) for k in fields}
        )
        atomic_write_text(path, text + buf.getvalue())
    else:
        atomic_write_text(path, csv_text(fields, [row]))


def trim_csv(path: Path, fields: tuple[str, ...], last_update: int) -> None:
    """Drop the rows of ``path`` after update ``last_update`` (written after a checkpoint)."""
    rows = read_csv(path)
    keep = []
    for line, row in enumerate(rows, start=2):
        try:
            update = int(row["update"])
        except (KeyError, TypeError, ValueError):
            raise DataFormatError(f"{path}, line {line}: the update {row.get('update')!r} "
                                  "is not a whole number; mend the row or use --fresh") from None
        if update <= last_update:
            keep.append(row)
    if len(keep) < len(rows):
        atomic_write_text(path, csv_text(fields, keep))


def plot_run(run_dir: Path) -> None:
    """``curve.png``: the run's training curves (:func:`mrta_opt.studies.plot_training_curves`)."""
    import matplotlib

    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mrta_opt.studies import plot_training_curves

    ax = plot_training_curves([run_dir])
    ax.set_title(run_dir.name)
    fig = ax.figure
    fig.tight_layout()
    atomic_write(run_dir / "curve.png", lambda tmp: fig.savefig(tmp, dpi=120, format="png"))
    plt.close(fig)


def load_checkpoint(path: Path) -> dict[str, Any]:
    """The checkpoint at ``path``, or :class:`CheckpointError` pointing to ``--fresh``."""
    try:
        state = torch.load(io.BytesIO(read_regular_bytes(path, "checkpoint")), weights_only=True)
        missing = [k for k in CHECKPOINT_KEYS if k not in state]
    except (RuntimeError, EOFError, OSError, ValueError, TypeError, pickle.UnpicklingError,
            zipfile.BadZipFile) as exc:  # fmt: skip
        raise CheckpointError(
            f"{path}: cannot resume: the checkpoint is truncated or damaged ({exc}); "
            "start over with --fresh (resume=False), or delete it"
        ) from None
    if missing:
        raise CheckpointError(
            f"{path}: cannot resume: the checkpoint lacks {', '.join(missing)}; "
            "start over with --fresh (resume=False), or delete it"
        )
    return state


def recorded_config(state: dict[str, Any], run_dir: Path) -> dict[str, Any]:
    """The config the checkpoint was written with (older checkpoints: ``config.json``)."""
    if "config" in state:
        return json.loads(state["config"])
    path = run_dir / "config.json"
    return json.loads(read_regular_text(path, "config")) if path.exists() else {}



def record_resume(run_dir: Path, update: int, changes: dict[str, tuple[Any, Any]]) -> None:
    """Add one line to ``resumes.jsonl``: the update resumed from and what changed."""
    path = run_dir / "resumes.jsonl"
    old = read_regular_text(path, "log") if path.exists() else ""
    line = {"update": update, "changed": {k: list(v) for k, v in changes.items()}}
    atomic_write_text(path, old + json.dumps(line) + "\n")
    if changes:
        what = ", ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in changes.items())
        print(f"{run_dir}: resumed at update {update}; changed: {what}", file=sys.stderr)
