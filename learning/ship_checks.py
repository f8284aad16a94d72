"""What ``learning.ship`` refuses before it writes: a model name, and ``--extra`` fields.

A name must be a plain file name (:func:`model_name`); it is refused when
it is an alias of the models folder's ``aliases.json`` or the model an alias
names, and when it is shipped already unless ``--replace`` is given
(:func:`name_refusal`; the reasons are in :mod:`learning.ship`'s docstring).
The ``--extra`` file must be a JSON object (:func:`read_extra`) that adds
only new fields (:func:`check_extra`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from mrta_opt.bidders.shipped import LEARNED
from mrta_opt.files import read_regular_bytes

__all__ = [
    "FORMAT_FIELDS",
    "SHIP_FIELDS",
    "aliases",
    "check_extra",
    "model_name",
    "name_refusal",
    "read_extra",
]

#: the fields of a record that the model format writes (:func:`mrta_opt.bidders.neural.save_model`)
FORMAT_FIELDS = ("format", "format_version", "arch", "net_config", "obs_version", "features",
                 "residual", "warp", "weights_sha256")  # fmt: skip
#: the fields ship and reship write
SHIP_FIELDS = ("training", "check", "evaluation", "observation_change")


def model_name(ap: argparse.ArgumentParser, name: str) -> str:
    """``name`` if it can name a model file in the package's models folder."""
    if not name or name != Path(name).name or name.startswith(".") or name.endswith(".pt"):
        ap.error(f"model name {name!r}: give a plain name such as lstm-mine (no folder, no "
                 "suffix, not hidden)")  # fmt: skip
    return name


def aliases(models: Path) -> dict[str, str | None]:
    """``alias -> the model it names`` in ``models/aliases.json`` (every entry, whether
    its model is shipped or not), with :data:`LEARNED` always an alias."""
    path = models / "aliases.json"
    try:
        doc = json.loads(path.read_text("utf-8")) if path.is_file() else {}
    except (OSError, ValueError):
        doc = {}
    out: dict[str, str | None] = {LEARNED: None}
    for alias, target in doc.items() if isinstance(doc, dict) else ():
        model = target.get("model") if isinstance(target, dict) else None
        out[str(alias)] = model if isinstance(model, str) else None
    return out


def name_refusal(name: str, replace: bool, models: Path) -> str | None:
    """Why ``name`` may not be shipped under into the models folder ``models`` (see
    :mod:`learning.ship`'s docstring), or None."""
    named = aliases(models)
    if name in named:
        target = f" of {named[name]}" if named[name] else ""
        return (f"{name}: an alias{target} ({models / 'aliases.json'}); a model under that name "
                "would shadow it: ship under a model name, then point the alias at it in "
                "aliases.json")  # fmt: skip
    named_by = sorted(a for a, target in named.items() if target == name)
    if named_by:
        return (f"{name}: the model of alias {', '.join(named_by)}, which pins its weights' "
                "hash: new weights under this name would make the alias stale (refused as "
                f"bidder={named_by[0]!r}); ship under a new name, then point the alias at it "
                "in aliases.json")  # fmt: skip
    there = [p.name for p in (models / f"{name}.pt", models / f"{name}.json")
             if p.exists() or p.is_symlink()]  # fmt: skip
    if there and not replace:
        return (f"{name}: already shipped ({', '.join(there)} in {models}); give another name, "
                "or --replace to replace that model")  # fmt: skip
    return None


def check_extra(extra: dict[str, Any], record: dict[str, Any], path: Path) -> None:
    """Refuse extra fields that the record holds already (see :mod:`learning.ship`)."""
    own = sorted(k for k in extra if k in (*FORMAT_FIELDS, *SHIP_FIELDS) or k in record)
    if own:
        raise ValueError(f"--extra {path}: {', '.join(map(repr, own))} "
                         f"{'is a field' if len(own) == 1 else 'are fields'} of the model's own "
                         "record (the model format's, ship's or the run's); extra fields may "
                         "only add new ones")  # fmt: skip


def read_extra(path: Path) -> dict[str, Any]:
    """The fields of the ``--extra`` file ``path``: a JSON object."""
    try:
        extra = json.loads(read_regular_bytes(path, "extra fields"))
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not JSON ({exc.msg}, line {exc.lineno})") from None
    if not isinstance(extra, dict):
        raise ValueError(f"{path}: extra fields must be a JSON object")
    return extra
