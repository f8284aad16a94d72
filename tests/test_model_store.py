"""Saved models on disk: paths and links, the cache, integrity and hostile records.

- A record belongs to the path the user named: ``link.pt -> base.pt`` reads
  ``link.json``, and a network is cached by the content read, so a weight
  file replaced in place (same size, same time) is never served stale.
- A record holds the SHA-256 of its weights; flipped bits fail that check,
  and the zip CRCs catch them in records saved before the checksum.
- Every size in a record is checked before a network is built, every field
  is named when wrong, and only regular files are opened.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import threading
import time
import zipfile
from pathlib import Path

import pytest
import torch

import mrta_opt
from mrta_opt import worlds
from mrta_opt.bidders.neural import N_FEATURES, build_net, load_bidder, load_net, save_model
from mrta_opt.bidders.neural.store import MAX_RECORD_BYTES
from mrta_opt.bidders.shipped import shipped_models
from mrta_opt.errors import ModelFormatError, PathError

PROBLEM = worlds.random_problem(4, 10, seed=2, capacity="tight")


def _net(arch: str = "lstm", seed: int = 1) -> torch.nn.Module:
    net = build_net(arch, N_FEATURES, hidden=8)
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=gen) * 0.4)
    return net


def _routes(spec) -> tuple:
    return mrta_opt.solve(PROBLEM, "cbba", bidder=spec, improve="none").routes


def _rewrite(js: Path, **changes) -> None:
    doc = json.loads(js.read_text())
    for key, value in changes.items():
        if value is _DROP:
            doc.pop(key, None)
        else:
            doc[key] = value
    js.write_text(json.dumps(doc))


_DROP = object()


# -- paths, links and the cache -------------------------------------------------
def test_a_link_with_its_own_record_uses_that_record(tmp_path):
    base_pt, base_js = save_model(_net(), tmp_path / "base")
    link = tmp_path / "link.pt"
    link.symlink_to(base_pt)
    shutil.copyfile(base_js, tmp_path / "link.json")
    _rewrite(tmp_path / "link.json", warp=False, note="the link's own")
    b = load_bidder(link)
    assert b.warp is False and b.metadata["note"] == "the link's own" and b.name == "link"
    assert load_bidder(base_pt).warp is True


def test_a_link_without_a_record_is_refused_naming_its_record(tmp_path):
    base_pt, _ = save_model(_net(), tmp_path / "base")
    (tmp_path / "link.pt").symlink_to(base_pt)
    with pytest.raises(ModelFormatError, match=r"no model record .*link\.json"):
        load_bidder(tmp_path / "link.pt")


def test_weights_replaced_in_place_are_read_again(tmp_path):
    """Same size, same mtime, a record without a checksum: the cache still sees new bytes."""
    pt, js = save_model(_net(seed=1), tmp_path / "m")
    _rewrite(js, weights_sha256=_DROP)  # as saved by an older mrta-opt
    link = tmp_path / "link.pt"
    link.symlink_to(pt)
    shutil.copyfile(js, tmp_path / "link.json")
    first, via_link = _routes(str(pt)), _routes(str(link))
    other = tmp_path / "other"
    other_pt, _ = save_model(_net(seed=2), other)
    assert other_pt.stat().st_size == pt.stat().st_size
    st = pt.stat()
    shutil.copyfile(other_pt, pt)
    os.utime(pt, ns=(st.st_atime_ns, st.st_mtime_ns))
    expected = _routes(str(other_pt))
    assert expected != first  # the two networks route this world differently
    assert _routes(str(pt)) == expected
    assert _routes(str(link)) == expected and via_link == first


def test_loaded_records_are_copies(tmp_path):
    pt, _ = save_model(_net(), tmp_path / "m", record={"training": {"seed": 1}})
    a = load_bidder(pt)
    a.metadata["training"]["seed"] = 99
    assert load_bidder(pt).metadata["training"]["seed"] == 1


# -- integrity -----------------------------------------------------------------
def _flip_float_bits(pt: Path) -> None:
    """Flip bits inside a stored tensor (not in the zip headers)."""
    data = bytearray(pt.read_bytes())
    with zipfile.ZipFile(pt) as zf:
        info = max(zf.infolist(), key=lambda i: i.file_size)  # the largest tensor
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    for k in range(start + 8, start + 40, 4):
        data[k] ^= 0x40
    pt.write_bytes(bytes(data))


def test_save_model_records_the_weights_checksum(tmp_path):
    pt, js = save_model(_net(), tmp_path / "m")
    assert (
        json.loads(js.read_text())["weights_sha256"] == hashlib.sha256(pt.read_bytes()).hexdigest()
    )


def test_flipped_bits_in_the_shipped_weights_are_refused(tmp_path):
    shipped = shipped_models()["lstm"]
    pt = tmp_path / "lstm.pt"
    shutil.copyfile(shipped, pt)
    shutil.copyfile(shipped.with_suffix(".json"), tmp_path / "lstm.json")
    _flip_float_bits(pt)
    with zipfile.ZipFile(pt) as zf:
        assert zf.testzip() is not None  # the archive's own CRC sees it
    with pytest.raises(ModelFormatError, match="lstm.pt"):
        mrta_opt.solve(PROBLEM, "cbba", bidder=str(pt))


def test_the_checksum_then_the_crcs_catch_flipped_bits(tmp_path):
    net, doc = load_net(shipped_models()["lstm"])
    pt, js = save_model(net, tmp_path / "lstm", obs_version=doc["obs_version"])
    _flip_float_bits(pt)
    with pytest.raises(ModelFormatError, match="SHA-256"):
        load_bidder(pt)
    _rewrite(js, weights_sha256=_DROP)  # a record saved before the checksum: CRCs only
    with pytest.raises(ModelFormatError, match="CRC"):
        load_bidder(pt)


def test_records_without_a_checksum_still_load(tmp_path):
    pt, js = save_model(_net(), tmp_path / "m")
    routes = _routes(str(pt))
    _rewrite(js, weights_sha256=_DROP)
    assert _routes(str(pt)) == routes


def test_nan_weights_are_refused(tmp_path):
    net = _net()
    with torch.no_grad():
        next(net.parameters())[0] = float("nan")
    pt, _ = save_model(net, tmp_path / "m")
    with pytest.raises(ModelFormatError, match="NaN or infinite"):
        load_net(pt)


def test_weights_that_are_not_a_zip_are_refused(tmp_path):
    pt, js = save_model(_net(), tmp_path / "m")
    pt.write_bytes(b"not a zip at all" * 10)
    _rewrite(js, weights_sha256=_DROP)
    with pytest.raises(ModelFormatError, match="not a torch zip archive"):
        load_net(pt)


def test_save_model_writes_through_the_atomic_writer(tmp_path):
    folder = tmp_path / "m.pt"
    folder.mkdir()
    with pytest.raises(PathError, match="folder"):
        save_model(_net(), folder)
    assert not any(p.name.endswith(".tmp") for p in tmp_path.iterdir())
    target = tmp_path / "real.json"
    save_model(_net(), tmp_path / "real")
    (tmp_path / "alias.json").symlink_to(target)
    save_model(_net(seed=3), tmp_path / "alias")  # a symlinked record: its target replaced
    assert (tmp_path / "alias.json").is_symlink()
    assert (
        json.loads(target.read_text())["weights_sha256"]
        == json.loads((tmp_path / "alias.json").read_text())["weights_sha256"]
    )


# -- hostile records -------------------------------------------------------------
def test_an_oversized_network_is_refused_before_it_is_built(tmp_path):
    pt, js = save_model(_net(), tmp_path / "m")
    doc = json.loads(js.read_text())
    doc["net_config"]["hidden"] = 8000
    js.write_text(json.dumps(doc))
    t = time.perf_counter()
    with pytest.raises(ModelFormatError, match="hidden must be between 1 and 512, got 8000"):
        load_bidder(pt)
    assert time.perf_counter() - t < 1.0


@pytest.mark.parametrize(
    ("arch", "change", "message"),
    [
        ("lstm", {"residual": _DROP}, "missing field 'residual'"),
        ("lstm", {"warp": _DROP}, "missing field 'warp'"),
        ("lstm", {"warp": 1}, "warp must be true or false, got 1"),
        ("lstm", {"residual": "yes"}, "residual must be true or false"),
        ("lstm", {"format_version": True}, "format_version True"),
        ("lstm", {"format_version": 2}, "format_version 2"),
        ("lstm", {"arch": ["lstm"]}, "unknown architecture"),
        ("lstm", {"net_config": {"hidden": -1}}, "hidden must be between 1 and 512, got -1"),
        ("lstm", {"net_config": {"hidden": 8.0}}, "hidden must be an integer"),
        ("lstm", {"net_config": {"hidden": 8, "depth": 3}}, "takes no size 'depth'"),
        ("lstm", {"net_config": {"hidden": 8, "n_features": "21"}}, "features, phi-v3 has 21"),
        ("set_transformer", {"net_config": {"hidden": 8, "heads": 5}}, r"heads \(5\) must divide"),
        ("set_transformer", {"net_config": {"hidden": 8, "blocks": 10**6}}, "blocks must be"),
        ("nam", {"net_config": {"hidden": 8, "unit": "tanh"}}, "unit must be 'relu' or 'exu'"),
        ("lstm", {"features": ["insertion_cost"]}, "features .* are not the columns"),
        ("lstm", {"features": _DROP}, "features None are not the columns"),
        ("lstm", {"weights_sha256": "abc"}, "weights_sha256 must be 64 hex digits"),
        ("lstm", {"obs_version": 3}, "observation version 3"),
    ],
)
def test_bad_record_fields_are_named(tmp_path, arch, change, message):
    net = build_net(
        arch, N_FEATURES, hidden=8, **({"heads": 4} if arch == "set_transformer" else {})
    )
    pt, js = save_model(net, tmp_path / "m")
    _rewrite(js, **change)
    with pytest.raises(ModelFormatError, match=message):
        load_bidder(pt)


def test_an_oversized_record_is_refused(tmp_path):
    pt, js = save_model(_net(), tmp_path / "m")
    with js.open("a") as fh:
        fh.write(" " * (MAX_RECORD_BYTES + 1))
    with pytest.raises(ModelFormatError, match="more than"):
        load_bidder(pt)


def _fails_without_blocking(fifo: Path, load) -> BaseException | None:
    """What ``load()`` raises, failing the test if it blocks on ``fifo``."""
    out: list[BaseException | None] = []

    def run() -> None:
        try:
            load()
            out.append(None)
        except BaseException as exc:
            out.append(exc)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(20)
    if t.is_alive():  # give a blocked reader an end of file, so the thread may end
        try:
            os.close(os.open(fifo, os.O_WRONLY | os.O_NONBLOCK))
        except OSError:  # no reader has it open right now
            pass
        pytest.fail(f"loading blocks on the FIFO {fifo.name}")
    return out[0]


def test_a_fifo_record_does_not_hang(tmp_path):
    pt, js = save_model(_net(), tmp_path / "m")
    js.unlink()
    os.mkfifo(js)
    exc = _fails_without_blocking(js, lambda: mrta_opt.solve(PROBLEM, "cbba", bidder=str(pt)))
    assert isinstance(exc, PathError) and "FIFO" in str(exc)


def test_a_fifo_weight_file_does_not_hang(tmp_path):
    pt, _ = save_model(_net(), tmp_path / "m")
    pt.unlink()
    os.mkfifo(pt)
    exc = _fails_without_blocking(pt, lambda: load_bidder(pt))
    assert isinstance(exc, PathError) and "FIFO" in str(exc)


def test_symlink_loops_and_nul_paths_are_path_errors(tmp_path):
    _, js = save_model(_net(), tmp_path / "m")
    (tmp_path / "a.pt").symlink_to(tmp_path / "b.pt")
    (tmp_path / "b.pt").symlink_to(tmp_path / "a.pt")
    shutil.copyfile(js, tmp_path / "a.json")
    with pytest.raises(PathError, match="symlink"):
        load_bidder(tmp_path / "a.pt")
    (tmp_path / "c.json").symlink_to(tmp_path / "c.json")
    with pytest.raises(PathError, match="symlink"):
        load_bidder(tmp_path / "c.pt")
    with pytest.raises(PathError, match="NUL"):
        load_bidder(str(tmp_path / "m\x00.pt"))
    with pytest.raises(PathError, match="NUL"):
        mrta_opt.solve(PROBLEM, "cbba", bidder="x\x00.pt")
    (tmp_path / "d.json").mkdir()
    with pytest.raises(PathError, match="folder"):
        load_bidder(tmp_path / "d.pt")


def test_a_settled_model_is_not_read_again_until_it_changes(tmp_path, monkeypatch):
    """The cache trusts an unchanged file identity; a rewrite is read anew."""
    from mrta_opt import files
    from mrta_opt.bidders.neural import store

    monkeypatch.setattr(files, "SETTLE_NS", -1)
    reads = []
    real_read = store._read_model
    monkeypatch.setattr(store, "_read_model", lambda p: reads.append(p) or real_read(p))
    pt, js = save_model(_net(seed=1), tmp_path / "m")
    first = _routes(str(pt))
    assert _routes(str(pt)) == first and len(reads) == 1
    other_pt, other_js = save_model(_net(seed=2), tmp_path / "other")
    old = pt.stat().st_mtime_ns
    shutil.copyfile(other_pt, pt)  # same size, new bytes: the identity changes
    shutil.copyfile(other_js, js)
    os.utime(pt, ns=(old - 10**9, old - 10**9))  # distinct, even where timestamps are coarse
    assert _routes(str(pt)) == _routes(str(other_pt)) != first
    assert len(reads) == 3


def test_a_just_written_model_is_read_every_time(tmp_path, monkeypatch):
    """Within the settle time the identity is not trusted: a second write in the same
    timestamp tick could not be told apart."""
    from mrta_opt import files
    from mrta_opt.bidders.neural import store

    monkeypatch.setattr(files, "SETTLE_NS", 3600 * 10**9)
    reads = []
    real_read = store._read_model
    monkeypatch.setattr(store, "_read_model", lambda p: reads.append(p) or real_read(p))
    pt, _ = save_model(_net(seed=1), tmp_path / "m")
    load_bidder(pt)
    load_bidder(pt)
    assert len(reads) == 2
