"""Safe file access: the one atomic writer and the regular-file readers.

Every file the toolkit writes goes through :func:`atomic_write` (or its text
and bytes forms): the content is written to a temporary file in the target's
folder, flushed, and renamed over the target, so a reader never sees half a
file and a crash leaves the old file whole. The writer refuses, naming the
path, anything that is not a regular file or a new name: a folder, a FIFO, a
device or socket, a path under a regular file, an empty name, a NUL in the
name, and the file being read (``sources``). A symlink is kept and its
target is replaced, as ``open(path, "w")`` would write through it.

The readers open only regular files, so a FIFO or a device given as an
input is refused instead of blocking or streaming forever.

:func:`settled_identity` lets a cache skip reading a file again while it is
unchanged.
"""

from __future__ import annotations

import os
import stat
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from mrta_opt.errors import DataFormatError, PathError

__all__ = [
    "atomic_write",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_output_path",
    "check_sources",
    "read_regular_bytes",
    "read_regular_text",
    "regular_file",
    "same_file",
    "settled_identity",
]

PathLike = str | os.PathLike[str]

#: a file changed less than this long ago (ns) may change again within one timestamp
#: tick unseen, so :func:`settled_identity` does not vouch for it
SETTLE_NS = 2_000_000_000


def _as_path(path: PathLike, role: str) -> Path:
    if not isinstance(path, (str, os.PathLike)):
        raise PathError(f"{role} path must be a str or path-like, got {type(path).__name__}")
    text = os.fspath(path)
    if isinstance(text, bytes):
        raise PathError(f"{role} path must be text, got bytes {text!r}")
    if text == "":
        raise PathError(f"{role} path is empty; give a file name")
    if "\x00" in text:
        raise PathError(f"{role} path {text!r} contains a NUL character")
    return Path(text)


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _resolve_target(path: Path) -> Path:
    """Where a write to ``path`` lands: the final target of a symlink chain."""
    try:
        link = path.is_symlink()
    except OSError as exc:  # a name too long for the file system, say
        raise PathError(f"{str(path)[:80]}: cannot use this path: {exc.strerror}") from None
    if not link:
        return path
    try:
        return Path(os.path.realpath(path, strict=True))
    except OSError:
        # a dangling link (or a loop): name what is wrong
        try:
            resolved = Path(os.path.realpath(path))
        except OSError as exc:  # pragma: no cover - realpath(strict=False) rarely raises
            raise PathError(f"{path}: cannot resolve the symlink: {exc}") from None
        if resolved.is_symlink() or resolved == path:
            raise PathError(f"{path}: is a symlink loop") from None
        return resolved


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether ``a`` and ``b`` name one file: the same real path (links and ``..``
    resolved, whether or not it exists yet), or the same file where both exist (a hard
    link)."""
    if os.path.realpath(a) == os.path.realpath(b):
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # either is not there: only equal real paths are one file
        return False


def check_output_path(path: PathLike, *, sources: Iterable[PathLike] = ()) -> Path:
    """The real file a write to ``path`` replaces, or :class:`PathError` naming why not.

    Parameters
    ----------
    path : path-like
        The output the user named.
    sources : iterable of path-like
        Files being read for this write; writing over one of them is refused.

    Returns
    -------
    Path
        The target (a symlink resolved to the file it points to).
    """
    given = _as_path(path, "output")
    sources = check_sources(given, sources)
    target = _resolve_target(given)
    try:
        mode = os.stat(target).st_mode
    except FileNotFoundError:
        mode = None
    except NotADirectoryError:
        raise PathError(f"{given}: a parent of this path is a file, not a folder") from None
    except OSError as exc:
        raise PathError(f"{given}: cannot inspect the output path: {exc.strerror}") from None
    if mode is not None and not stat.S_ISREG(mode):
        what = _kind(mode)
        hint = "; give a file name to write to" if what == "a folder" else ""
        raise PathError(f"{given}: is {what}; refusing to replace it{hint}")
    for src_path in sources:
        if mode is not None and same_file(target, src_path):
            raise PathError(
                f"{given}: is the input file {src_path}; writing would destroy it "
                "(give another output name)"
            )
    parent = target.parent
    for up in (parent, *parent.parents):
        if up.exists() or up.is_symlink():
            if not up.is_dir():
                raise PathError(f"{given}: {up} is not a folder, so nothing can be written in it")
            break
    return target


def check_sources(path: PathLike, sources: Any) -> list[Path]:
    """The files read for a write to ``path``, as a list, or :class:`PathError` naming them.

    Every writer normalises its ``sources`` here, once, before it checks or
    writes anything: a single path (a str is not a list of paths), ``None``
    or an entry that is not a path would otherwise protect nothing.

    Parameters
    ----------
    path : path-like
        The output, named in the message.
    sources : iterable of path-like
        What the caller gave as the files read.

    Returns
    -------
    list of Path
    """
    if isinstance(sources, (str, bytes, os.PathLike)) or not isinstance(sources, Iterable):
        raise PathError(f"{path}: sources must be a list of the files read, got {sources!r}")
    out = []
    for src in sources:
        text = os.fspath(src) if isinstance(src, (str, os.PathLike)) else None
        if not isinstance(text, str) or text == "" or "\x00" in text:
            raise PathError(
                f"{path}: sources must be a list of the files read; entry {src!r} is not "
                "a file name"
            )
        out.append(Path(text))
    return out


def atomic_write(
    path: PathLike,
    write: Callable[[Path], object],
    *,
    sources: Iterable[PathLike] = (),
) -> Path:
    """Write a file atomically through ``write(temporary_path)``.

    ``write`` creates the content at the temporary path it is given, a
    hidden name ending in ``.tmp`` (so a crash never leaves a file that a
    glob for the target's kind, such as ``*.json``, would pick up; a writer
    that picks its format by the suffix must be told the format). The
    temporary file is then flushed to disk and renamed over the target.
    Parent folders are created.

    Parameters
    ----------
    path : path-like
        The output.
    write : callable
        ``write(tmp)`` writes the whole content to the file ``tmp``.
    sources : iterable of path-like
        Input files of this write; an output that is one of them is refused.

    Returns
    -------
    Path
        The file written (a symlink's target).

    Raises
    ------
    PathError
        If the output is a folder, FIFO, device or socket, lies under a
        regular file, is empty or holds a NUL, or is one of ``sources``.
    """
    sources = check_sources(path, sources)  # checked twice below: a list, not an iterator
    target = check_output_path(path, sources=sources)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise PathError(f"{path}: cannot create its folder: {exc.strerror}") from None
    try:
        fd, tmp_name = tempfile.mkstemp(
            dir=target.parent, prefix=f".{target.name}.", suffix=".tmp"
        )
    except OSError as exc:
        raise PathError(f"{path}: cannot write in {target.parent}: {exc.strerror}") from None
    tmp = Path(tmp_name)
    umask = os.umask(0)
    os.umask(umask)
    try:
        os.fchmod(fd, 0o666 & ~umask)
        os.close(fd)
        write(tmp)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        # the target may have changed kind while the content was written
        check_output_path(path, sources=sources)
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return target


def atomic_write_text(path: PathLike, text: str, *, sources: Iterable[PathLike] = ()) -> Path:
    """Write ``text`` (UTF-8) atomically; see :func:`atomic_write`."""
    return atomic_write(path, lambda tmp: tmp.write_text(text, encoding="utf-8"), sources=sources)


def atomic_write_bytes(path: PathLike, data: bytes, *, sources: Iterable[PathLike] = ()) -> Path:
    """Write ``data`` atomically; see :func:`atomic_write`."""
    return atomic_write(path, lambda tmp: tmp.write_bytes(data), sources=sources)


def regular_file(path: PathLike, role: str = "input") -> Path:
    """``path`` if it names a regular file (through symlinks), else an error naming it.

    Raises
    ------
    FileNotFoundError
        If nothing is there.
    PathError
        If it is a folder, FIFO, device or socket, a symlink loop, or the
        name is empty or holds a NUL.
    """
    p = _as_path(path, role)
    try:
        mode = os.stat(p).st_mode
    except FileNotFoundError:
        if p.is_symlink():
            raise PathError(f"{p}: is a dangling symlink") from None
        raise FileNotFoundError(f"{p}: no such file") from None
    except OSError as exc:
        if p.is_symlink():
            raise PathError(f"{p}: cannot follow the symlink: {exc.strerror}") from None
        raise PathError(f"{p}: cannot read: {exc.strerror}") from None
    if not stat.S_ISREG(mode):
        raise PathError(f"{p}: cannot read: is {_kind(mode)}, not a regular file")
    return p


def read_regular_bytes(path: PathLike, role: str = "input") -> bytes:
    """The bytes of a regular file; see :func:`regular_file` for what is refused."""
    p = regular_file(path, role)
    # O_NONBLOCK: a file swapped for a FIFO after the check must not block the open
    fd = os.open(p, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    with os.fdopen(fd, "rb") as fh:
        if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
            raise PathError(f"{p}: cannot read: is not a regular file")
        return fh.read()


def read_regular_text(path: PathLike, role: str = "input") -> str:
    """The UTF-8 text of a regular file; see :func:`regular_file` for what is refused.

    Raises
    ------
    DataFormatError
        When the bytes are not UTF-8 (and :class:`PathError`, a subclass,
        for what :func:`regular_file` refuses).
    """
    data = read_regular_bytes(path, role)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DataFormatError(f"{path}: cannot read: not UTF-8 text ({exc})") from None


def settled_identity(path: PathLike, *, folder: bool = False) -> tuple[int, ...] | None:
    """What changes when a file is written or replaced (device, inode, size, mtime and
    ctime; for a folder, when its entries change), or ``None`` where it cannot vouch:
    nothing there, not a regular file (not a folder, with ``folder=True``), or changed
    within the last :data:`SETTLE_NS`, where a second write in the same timestamp tick
    could go unseen (git's "racy" index entries). A cache may skip reading again
    while the identity it read with is unchanged and not ``None``."""
    try:
        st = os.stat(path)
    except (OSError, ValueError, TypeError):
        return None
    kind_ok = stat.S_ISDIR(st.st_mode) if folder else stat.S_ISREG(st.st_mode)
    if not kind_ok or time.time_ns() - max(st.st_mtime_ns, st.st_ctime_ns) <= SETTLE_NS:
        return None
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
