"""Trained bidders on disk: ``NAME.pt`` (a state dict) beside ``NAME.json`` (its record).

The weights load with ``torch.load(weights_only=True)``: no pickled code. The
JSON holds what rebuilds the network and what it is: architecture and sizes,
observation version, bid form, the SHA-256 of the weight file, training
config, data (set names and content hashes), seeds, commit and its
evaluation table. Shipped models live in ``mrta_opt/models/``;
``bidder="lstm"`` names one of them, ``bidder="path/to/model.pt"`` any other.

What loading checks, each failure a :class:`~mrta_opt.errors.ModelFormatError`
naming the file and the field (or a :class:`~mrta_opt.errors.PathError`
for a path that is not a regular file):

- **Paths.** The record of ``dir/NAME.pt`` is ``dir/NAME.json``, beside the
  name given, even when ``NAME.pt`` is a symlink (whose target's bytes are
  read). Only regular files are opened: a FIFO, a folder, a device, a
  symlink loop or a NUL in the name is refused, never waited on.
- **Sizes.** A record is at most :data:`MAX_RECORD_BYTES`, a weight file
  (and its unpacked members) at most :data:`MAX_WEIGHT_BYTES`, and every
  size in ``net_config`` is checked against
  :data:`~mrta_opt.bidders.neural.nets.SIZE_LIMITS` before a network is
  built, so a small record cannot make the loader allocate gigabytes.
- **Fields.** ``format``, ``format_version`` (the integer 1), ``arch``,
  ``obs_version``, ``features`` (exactly the observation's columns),
  ``residual`` and ``warp`` (true or false), ``net_config``.
- **Integrity.** ``weights_sha256`` (written by :func:`save_model`) must be
  the SHA-256 of the weight file's bytes; the zip archive's CRCs must hold and
  every weight must be a dense, real floating-point tensor on the CPU (not
  sparse, meta, complex, integer or quantised) and finite. A record without
  ``weights_sha256`` (saved before mrta-opt wrote it) is accepted on the CRC
  and finiteness checks alone: they catch flipped bits in the stored floats,
  not weights replaced by other valid ones; save the model again to add the
  checksum.

A loaded network is cached by content (the SHA-256 of the weight bytes read
and the record's text): a file replaced in place is read again, and names
for the same bytes share one network. A network is only read by the
bidders that use it. Files are not read again while their identity (inode,
size, modification and change times) is unchanged and was already older
than two seconds when they were read, so a second write within one
timestamp tick is never missed (:func:`mrta_opt.files.settled_identity`).
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import threading
import zipfile
from collections import OrderedDict
from pathlib import Path
from typing import Any

import torch

from mrta_opt.bidders.neural.bidder import NeuralBidder
from mrta_opt.bidders.neural.nets import ARCHITECTURES, BidNet, build_net, check_net_config
from mrta_opt.bidders.neural.observation import OBS_VERSION, OBS_VERSIONS, features_of
from mrta_opt.bidders.shipped import model_aliases, shipped_models
from mrta_opt.errors import ModelFormatError
from mrta_opt.files import (
    atomic_write_bytes,
    atomic_write_text,
    read_regular_bytes,
    regular_file,
    settled_identity,
)

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "MAX_RECORD_BYTES",
    "MAX_WEIGHT_BYTES",
    "load_bidder",
    "load_net",
    "model_record",
    "save_model",
    "shipped_models",
]

FORMAT = "mrta-opt-bidder"
FORMAT_VERSION = 1
#: the largest model record read (shipped records are about 10 kB)
MAX_RECORD_BYTES = 4 * 2**20
#: the largest weight file read, and the most its zip members may unpack to
MAX_WEIGHT_BYTES = 256 * 2**20

_SHA256 = re.compile(r"[0-9a-f]{64}")
_CACHE_SIZE = 16


def _paths(path: str | os.PathLike[str]) -> tuple[Path, Path]:
    """The weight file and the record the user named (never resolved through links)."""
    if not isinstance(path, (str, os.PathLike)):
        raise ModelFormatError(f"a model path must be a str or path, got {type(path).__name__}")
    p = Path(path)
    if p.suffix == ".json":
        p = p.with_suffix(".pt")
    elif p.suffix != ".pt":
        p = p.with_name(p.name + ".pt")
    return p, p.with_suffix(".json")


def _read(path: Path, what: str, limit: int) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes."""
    try:
        size = os.stat(regular_file(path, what)).st_size
    except FileNotFoundError:
        if what == "model record":
            raise ModelFormatError(f"no model record {path} beside the weights") from None
        raise ModelFormatError(f"no weight file {path}") from None
    except OSError as exc:  # e.g. a permission denied on stat
        raise ModelFormatError(f"cannot read {what} {path}: {exc.strerror}") from None
    if size > limit:
        raise ModelFormatError(f"{path}: {what} of {size} bytes, more than the {limit} read")
    try:
        data = read_regular_bytes(path, what)
    except OSError as exc:
        raise ModelFormatError(f"cannot read {what} {path}: {exc.strerror}") from None
    if len(data) > limit:  # grown since the stat
        raise ModelFormatError(f"{path}: {what} of more than {limit} bytes")
    return data


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _weight_bytes(net: BidNet) -> bytes:
    buf = io.BytesIO()
    torch.save(net.state_dict(), buf)
    return buf.getvalue()


def save_model(
    net: BidNet,
    path: str | os.PathLike[str],
    *,
    residual: bool = True,
    warp: bool = True,
    obs_version: str = OBS_VERSION,
    record: dict[str, Any] | None = None,
) -> tuple[Path, Path]:
    """Write ``net``'s weights and its JSON record, each atomically; returns both paths.

    The record holds ``weights_sha256``, the SHA-256 of the weight file,
    which loading checks.

    Parameters
    ----------
    net : BidNet
        The network.
    path : path-like
        ``NAME.pt``, ``NAME.json`` or ``NAME``: both files are written.
    residual, warp : bool
        The bid form stored in the record.
    obs_version : str
        The observation the network reads.
    record : dict, optional
        Extra fields (training config, data, seeds, commit, evaluation); they
        cannot replace the fields above.

    Raises
    ------
    PathError
        If either output is not a regular file or a new name.
    """
    names = features_of(obs_version)
    pt, js = _paths(path)
    data = _weight_bytes(net)
    doc = {
        **(record or {}),
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "arch": net.arch,
        "net_config": net.config,
        "obs_version": obs_version,
        "features": list(names),
        "residual": residual,
        "warp": warp,
        "weights_sha256": _sha256(data),
    }
    text = json.dumps(doc, indent=2, sort_keys=True) + "\n"
    atomic_write_bytes(pt, data)
    atomic_write_text(js, text)
    return pt, js


def _check_record(doc: Any, js: Path) -> dict[str, Any]:
    """``doc`` if it is a well-formed record, else :class:`ModelFormatError` naming the field."""
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise ModelFormatError(f"{js} is not a {FORMAT} record")
    version = doc.get("format_version")
    if type(version) is not int or version != FORMAT_VERSION:
        raise ModelFormatError(
            f"{js}: format_version {version!r}, this code reads {FORMAT_VERSION}"
        )
    arch = doc.get("arch")
    if not isinstance(arch, str) or arch not in ARCHITECTURES:
        raise ModelFormatError(
            f"{js}: unknown architecture {arch!r}; known: {', '.join(ARCHITECTURES)}"
        )
    obs = doc.get("obs_version")
    if not isinstance(obs, str) or obs not in OBS_VERSIONS:
        raise ModelFormatError(
            f"{js}: observation version {obs!r}, this code computes "
            f"{', '.join(map(repr, OBS_VERSIONS))}; retrain the model or use a matching "
            "mrta-opt version"
        )
    for key in ("residual", "warp"):
        if key not in doc:
            raise ModelFormatError(f"{js}: missing field {key!r} (true or false)")
        if not isinstance(doc[key], bool):
            raise ModelFormatError(f"{js}: {key} must be true or false, got {doc[key]!r}")
    config = doc.get("net_config")
    if not isinstance(config, dict):
        raise ModelFormatError(f"{js}: net_config must be an object")
    expected = len(features_of(obs))
    n_features = config.get("n_features", expected)
    if n_features != expected or type(n_features) is not int:
        raise ModelFormatError(f"{js}: {n_features!r} features, {obs} has {expected}")
    sizes = {k: v for k, v in config.items() if k != "n_features"}
    try:
        check_net_config(arch, n_features, sizes)
    except ValueError as exc:
        raise ModelFormatError(f"{js}: net_config: {exc}") from None
    features = doc.get("features")
    if features != list(features_of(obs)):
        raise ModelFormatError(
            f"{js}: features {features!r} are not the columns of observation {obs!r} "
            f"({', '.join(features_of(obs))})"
        )
    digest = doc.get("weights_sha256")
    if digest is not None and not (isinstance(digest, str) and _SHA256.fullmatch(digest)):
        raise ModelFormatError(f"{js}: weights_sha256 must be 64 hex digits, got {digest!r}")
    return doc


def _parse_record(data: bytes, js: Path) -> dict[str, Any]:
    try:
        doc = json.loads(data.decode("utf-8"))
    except (ValueError, RecursionError) as exc:
        raise ModelFormatError(f"corrupt model record {js}: {exc}") from None
    return _check_record(doc, js)


def model_record(path: str | os.PathLike[str]) -> dict[str, Any]:
    """The JSON record beside a weight file, checked.

    Raises
    ------
    ModelFormatError
        Missing, oversized or corrupt record, another format, an unknown
        architecture, an observation version this code does not compute, or
        a field that is missing or out of its limits (named in the message).
    PathError
        If the record is not a regular file (a FIFO, a folder, a symlink
        loop) or the path holds a NUL.
    """
    _, js = _paths(path)
    return _parse_record(_read(js, "model record", MAX_RECORD_BYTES), js)


def _check_weights(data: bytes, doc: dict[str, Any], pt: Path) -> None:
    """The weight bytes match the record's checksum and the zip's CRCs."""
    digest = doc.get("weights_sha256")
    if digest is not None and _sha256(data) != digest:
        raise ModelFormatError(
            f"{pt}: the weights' SHA-256 is not the record's weights_sha256: the file is "
            "corrupt or is not the one the record describes"
        )
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            unpacked = sum(info.file_size for info in zf.infolist())
            bad = None if unpacked > MAX_WEIGHT_BYTES else zf.testzip()
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, ValueError, EOFError) as exc:
        raise ModelFormatError(
            f"cannot read weights {pt}: not a torch zip archive ({exc})"
        ) from None
    if unpacked > MAX_WEIGHT_BYTES:
        raise ModelFormatError(
            f"{pt}: the weights unpack to {unpacked} bytes, more than {MAX_WEIGHT_BYTES}"
        )
    if bad is not None:
        raise ModelFormatError(f"{pt}: corrupt weights: the CRC check of {bad!r} fails")


def _not_plain(tensor: torch.Tensor) -> str | None:
    """What keeps ``tensor`` from being a model weight (``None``: a dense, real
    floating-point tensor on the CPU, which loading copies exactly)."""
    if tensor.layout != torch.strided or tensor.is_nested:
        return f"a {str(tensor.layout).removeprefix('torch.')} tensor, not a dense one"
    if tensor.device.type != "cpu":
        return f"a tensor on device {tensor.device.type!r}, not on the CPU"
    if tensor.is_quantized or not tensor.is_floating_point():
        return f"of type {str(tensor.dtype).removeprefix('torch.')}, not real floating point"
    return None


def _build(doc: dict[str, Any], data: bytes, pt: Path) -> BidNet:
    """The network a checked record describes, with the weights ``data``."""
    _check_weights(data, doc, pt)
    config = dict(doc["net_config"])
    n_features = config.pop("n_features", len(features_of(doc["obs_version"])))
    try:
        state = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for corrupt or pickled files
        raise ModelFormatError(f"cannot read weights {pt}: {exc}") from None
    if not isinstance(state, dict) or not all(isinstance(t, torch.Tensor) for t in state.values()):
        raise ModelFormatError(f"{pt}: the weights are not a state dict of tensors")
    for key, tensor in state.items():
        what = _not_plain(tensor)
        if what is not None:
            raise ModelFormatError(
                f"{pt}: weight {key!r} is {what}; a model's weights are dense real "
                "floating-point tensors on the CPU"
            )
        if not bool(torch.isfinite(tensor).all()):
            raise ModelFormatError(f"{pt}: weight {key!r} holds NaN or infinite values")
    try:
        net = build_net(doc["arch"], n_features, **config)
    except (TypeError, ValueError) as exc:
        raise ModelFormatError(f"{pt}: bad net_config for {doc['arch']!r}: {exc}") from None
    try:
        net.load_state_dict(state)
    except (RuntimeError, TypeError, AttributeError, KeyError) as exc:
        raise ModelFormatError(
            f"{pt}: weights do not fit architecture {doc['arch']!r}: {exc}"
        ) from None
    return net.eval()


def _read_model(path: str | os.PathLike[str]) -> tuple[Path, bytes, bytes, dict[str, Any]]:
    """The named weight file, its bytes, the record's bytes and the checked record."""
    pt, js = _paths(path)
    record = _read(js, "model record", MAX_RECORD_BYTES)
    doc = _parse_record(record, js)
    data = _read(pt, "weight file", MAX_WEIGHT_BYTES)
    return pt, data, record, doc


def load_net(path: str | os.PathLike[str]) -> tuple[BidNet, dict[str, Any]]:
    """The network of a saved model and its record (read and built anew).

    Raises
    ------
    ModelFormatError
        As :func:`model_record`; a missing, oversized or corrupt weight file
        (checksum, CRC, NaN weights); weights that do not fit the architecture.
    PathError
        For a path that is not a regular file.
    """
    pt, data, _, doc = _read_model(path)
    return _build(doc, data, pt), doc


_cache: OrderedDict[tuple[str, bytes], tuple[BidNet, dict[str, Any]]] = OrderedDict()
_cache_lock = threading.Lock()
#: (weight path, record path) -> (their file identities, the content key of _cache)
_seen: dict[tuple[str, str], tuple[tuple[tuple[int, ...], ...], tuple[str, bytes]]] = {}


def _load_cached(path: str | os.PathLike[str]) -> tuple[BidNet, dict[str, Any]]:
    """``load_net`` once per content: the key is the SHA-256 of the weight bytes read and
    the record's text, so a replaced file is read again and never served stale.

    Files whose identity (:func:`mrta_opt.files.settled_identity`) is unchanged
    since they were read are not read again: any write or replace changes it,
    and a file changed within the last two seconds is always read.

    The record is shared by every bidder of that content: callers must not
    change it (:class:`NeuralBidder` copies it on first access).
    """
    pt, js = _paths(path)
    names = (str(pt), str(js))
    ids = (settled_identity(pt), settled_identity(js))
    with _cache_lock:
        seen = _seen.get(names)
        trusted = seen is not None and None not in ids and seen[0] == ids
        hit = _cache.get(seen[1]) if trusted else None  # type: ignore[index]
        if hit is not None:
            _cache.move_to_end(seen[1])  # type: ignore[index]
            return hit
    pt, data, record, doc = _read_model(path)
    key = (_sha256(data), record)
    with _cache_lock:
        hit = _cache.get(key)
        if hit is not None:
            _cache.move_to_end(key)
    if hit is None:
        hit = (_build(doc, data, pt), doc)
        with _cache_lock:
            _cache[key] = hit
            while len(_cache) > _CACHE_SIZE:
                _cache.popitem(last=False)
    with _cache_lock:
        if None not in ids:
            _seen[names] = (ids, key)  # type: ignore[assignment]
            while len(_seen) > 4 * _CACHE_SIZE:
                _seen.pop(next(iter(_seen)))
    return hit


def load_bidder(
    spec: str | os.PathLike[str], *, warp: bool | None = None, residual: bool | None = None
) -> NeuralBidder:
    """A :class:`NeuralBidder` from a shipped model name or a path to ``.pt``.

    The bidder is shareable across threads and runs (the engine bids with a
    per-run copy, :meth:`NeuralBidder.for_run`).

    Parameters
    ----------
    spec : str or path
        A name of :func:`shipped_models` or a weight file path; its record is
        the ``.json`` beside the name given.
    warp, residual : bool, optional
        Override the saved bid form (``warp=False`` shows the paper's timeouts).

    Raises
    ------
    ModelFormatError
        As :func:`load_net`.
    PathError
        For a path that is not a regular file (a FIFO, a folder, a symlink
        loop) or holds a NUL.
    """
    shipped = shipped_models()
    is_shipped = isinstance(spec, str) and spec in shipped
    path = shipped[spec] if is_shipped else spec
    net, doc = _load_cached(path)
    pt, _ = _paths(path)
    alias = model_aliases().get(spec) if is_shipped else None
    if alias is not None and alias["weights_sha256"] != doc.get("weights_sha256"):
        raise ModelFormatError(
            f"bidder {spec!r} names model {alias['model']!r} with weights "
            f"{alias['weights_sha256'][:12] or '(none)'}, but {pt.name} holds "
            f"{str(doc.get('weights_sha256'))[:12]}: the alias is stale (models/aliases.json)"
        )
    return NeuralBidder(
        net,
        residual=doc["residual"] if residual is None else residual,
        warp=doc["warp"] if warp is None else warp,
        name=str(spec) if is_shipped else pt.stem,
        metadata=doc,
        obs_version=doc["obs_version"],
    )
