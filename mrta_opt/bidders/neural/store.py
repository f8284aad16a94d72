"""Trained bidders on disk: ``NAME.pt`` (a state dict) beside ``NAME.json`` (its record).

The weights load with ``torch.load(weights_only=True)``: no pickled code. The
JSON holds what rebuilds the network and what it is: architecture and sizes,
observation version, bid form, training config, data, seeds, commit and its
evaluation table. Shipped models live in ``mrta_opt/models/``;
``bidder="lstm"`` names one of them, ``bidder="path/to/model.pt"`` any other.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path
from typing import Any

import torch

from mrta_opt.bidders.neural.bidder import NeuralBidder
from mrta_opt.bidders.neural.nets import ARCHITECTURES, BidNet, build_net
from mrta_opt.bidders.neural.observation import OBS_VERSION, OBS_VERSIONS, features_of
from mrta_opt.bidders.shipped import shipped_models
from mrta_opt.errors import ModelFormatError

__all__ = ["FORMAT", "load_bidder", "load_net", "model_record", "save_model", "shipped_models"]

FORMAT = "mrta-opt-bidder"
FORMAT_VERSION = 1


def _paths(path: str | os.PathLike[str]) -> tuple[Path, Path]:
    p = Path(path)
    if p.suffix == ".json":
        p = p.with_suffix(".pt")
    elif p.suffix != ".pt":
        p = p.with_name(p.name + ".pt")
    return p, p.with_suffix(".json")


def save_model(
    net: BidNet,
    path: str | os.PathLike[str],
    *,
    residual: bool = True,
    warp: bool = True,
    obs_version: str = OBS_VERSION,
    record: dict[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write ``net``'s weights and its JSON record; returns both paths.

    Parameters
    ----------
    obs_version : str
        The observation the network reads.
    record : dict, optional
        Extra fields (training config, data, seeds, commit, evaluation).
    """
    names = features_of(obs_version)
    pt, js = _paths(path)
    pt.parent.mkdir(parents=True, exist_ok=True)
    doc = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "arch": net.arch,
        "net_config": net.config,
        "obs_version": obs_version,
        "features": list(names),
        "residual": residual,
        "warp": warp,
        **(record or {}),
    }
    tmp = pt.with_name(pt.name + ".tmp")
    torch.save(net.state_dict(), tmp)
    os.replace(tmp, pt)
    tmp_js = js.with_name(js.name + ".tmp")
    tmp_js.write_text(json.dumps(doc, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp_js, js)
    return pt, js


def model_record(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The JSON record beside a weight file, checked.

    Raises
    ------
    ModelFormatError
        Missing or corrupt record, another format, an unknown architecture or
        an observation version this code does not compute.
    """
    _, js = _paths(path)
    try:
        doc = json.loads(js.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ModelFormatError(f"no model record {js} beside the weights") from None
    except (OSError, ValueError, RecursionError) as exc:
        raise ModelFormatError(f"corrupt model record {js}: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ModelFormatError(f"{js} is not a {FORMAT} record")
    if doc.get("format_version") != FORMAT_VERSION:
        raise ModelFormatError(
            f"{js}: format_version {doc.get('format_version')!r}, this code reads {FORMAT_VERSION}"
        )
    if doc.get("arch") not in ARCHITECTURES:
        raise ModelFormatError(
            f"{js}: unknown architecture {doc.get('arch')!r}; known: {', '.join(ARCHITECTURES)}"
        )
    if not isinstance(doc.get("obs_version"), str) or doc["obs_version"] not in OBS_VERSIONS:
        raise ModelFormatError(
            f"{js}: observation version {doc.get('obs_version')!r}, this code computes "
            f"{', '.join(map(repr, OBS_VERSIONS))}; retrain the model or use a matching "
            "mrta-opt version"
        )
    if not isinstance(doc.get("net_config"), dict):
        raise ModelFormatError(f"{js}: net_config must be an object")
    return doc


def load_net(path: str | os.PathLike[str]) -> tuple[BidNet, dict[str, Any]]:
    """The network of a saved model and its record.

    Raises
    ------
    ModelFormatError
        As :func:`model_record`, or weights that do not fit the architecture.
    """
    pt, _ = _paths(path)
    doc = model_record(pt)
    config = dict(doc["net_config"])
    version = doc["obs_version"]
    expected = len(features_of(version))
    n_features = config.pop("n_features", expected)
    if n_features != expected:
        raise ModelFormatError(f"{pt}: {n_features} features, {version} has {expected}")
    try:
        net = build_net(doc["arch"], n_features, **config)
    except (TypeError, ValueError) as exc:
        raise ModelFormatError(f"{pt}: bad net_config for {doc['arch']!r}: {exc}") from None
    try:
        state = torch.load(pt, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ModelFormatError(f"no weight file {pt}") from None
    except Exception as exc:  # torch raises several types for corrupt or pickled files
        raise ModelFormatError(f"cannot read weights {pt}: {exc}") from None
    try:
        net.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError) as exc:
        raise ModelFormatError(
            f"{pt}: weights do not fit architecture {doc['arch']!r}: {exc}"
        ) from None
    return net.eval(), doc


def _stamp(pt: Path, js: Path) -> tuple[int, int, bytes]:
    """What identifies a model's version: the weight file's time and size, the record's text
    (a record edited within one timestamp tick is still read again)."""
    try:
        st = pt.stat()
        return st.st_mtime_ns, st.st_size, js.read_bytes()
    except OSError:
        return -1, -1, b""  # load_net names the problem


@functools.lru_cache(maxsize=16)
def _load_cached(path: str, stamp: tuple[int, int, bytes]) -> tuple[BidNet, dict[str, Any]]:
    """``load_net`` once per file version: a network is only read, never changed, by
    the bidders that share it (each bidder keeps its own per-world state)."""
    return load_net(path)


def load_bidder(
    spec: str | os.PathLike[str], *, warp: bool | None = None, residual: bool | None = None
) -> NeuralBidder:
    """A :class:`NeuralBidder` from a shipped model name or a path to ``.pt``.

    Parameters
    ----------
    spec : str or path
        A name of :func:`shipped_models` or a weight file path.
    warp, residual : bool, optional
        Override the saved bid form (``warp=False`` shows the paper's timeouts).
    """
    shipped = shipped_models()
    path = shipped[spec] if isinstance(spec, str) and spec in shipped else Path(spec)
    pt, js = _paths(path)
    net, doc = _load_cached(str(pt.resolve()), _stamp(pt, js))
    name = str(spec) if isinstance(spec, str) and spec in shipped else Path(path).stem
    return NeuralBidder(
        net,
        residual=doc["residual"] if residual is None else residual,
        warp=doc["warp"] if warp is None else warp,
        name=name,
        metadata=doc,
        obs_version=doc["obs_version"],
    )
