"""Damaged JAX entries in fresnelfit's cache folder (:mod:`fresnelfit._cache`): entries JAX
could not read are found and removed, so that they are compiled and written again instead of
warned about on every run."""

from __future__ import annotations

import contextlib
import importlib
import os
import stat
import time
import zlib
from pathlib import Path

# ---- damaged JAX entries -------------------------------------------------------------------

#: In fresnelfit's cache folder: its modification time is when JAX's entries were last checked.
_CHECKED = ".fresnelfit-checked"
#: Entries changed up to this long before the last check are checked again (file systems'
#: clocks are coarse, a network file system's may differ from this machine's).
_CHECK_MARGIN_NS = 10 * 10**9
_ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"


def _intact(data: bytes) -> bool | None:
    """Whether JAX could decompress its cache entry ``data`` (zlib: its stream complete and its
    checksum right; zstd, which JAX uses when it is installed: as far as its frame is checked),
    ``None`` for a format this process cannot check."""
    if data.startswith(_ZSTD_MAGIC):
        for name in ("compression.zstd", "zstandard"):  # Python 3.14's, or the package
            with contextlib.suppress(ImportError):
                try:
                    importlib.import_module(name).decompress(data)
                except Exception:  # the module's own error type: damaged
                    return False
                return True
        return None
    if len(data) < 2 or data[0] & 0x0F != 8 or (data[0] << 8 | data[1]) % 31:
        return False if not data else None  # an empty entry is cut short; other: not zlib
    stream = zlib.decompressobj()
    try:
        while data and not stream.eof:  # output thrown away a MiB at a time
            stream.decompress(data, 1 << 20)
            data = stream.unconsumed_tail
        stream.flush()
    except zlib.error:
        return False
    return stream.eof


def _unreadable(path: str, st: os.stat_result) -> bool:
    """Whether the JAX entry ``path`` (of status ``st``) is damaged; an entry that changes
    while it is read (being written by another process) is not judged."""
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    try:
        with open(os.open(path, flags), "rb") as fh:
            data = fh.read()
        if _intact(data) is not False:
            return False
        now = os.lstat(path)
    except OSError:
        return False
    return now.st_size == st.st_size == len(data) and now.st_mtime_ns == st.st_mtime_ns


def _since(path: Path) -> int:
    """When the entries in ``path`` were last checked (nanoseconds; 0: never)."""
    try:
        st = os.lstat(path / _CHECKED)
    except OSError:
        return 0
    return st.st_mtime_ns if stat.S_ISREG(st.st_mode) and st.st_uid == os.geteuid() else 0


def _mark(path: Path, when: int) -> None:
    """Record ``when`` as the time the entries in ``path`` were checked."""
    with contextlib.suppress(OSError):
        fd = os.open(path / _CHECKED, os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW, 0o600)
        with open(fd, "wb"):
            os.utime(fd, ns=(when, when))


def remove_unreadable(path: Path) -> int:
    """Remove the JAX entries in fresnelfit's cache folder ``path`` that JAX could not read
    (changed or cut short since they were written), so that JAX compiles and writes them
    again instead of warning about each at every run (JAX never replaces an entry that
    exists).  Only the entries changed since the last check are read.  Returns the number
    removed."""
    start = time.time_ns()
    since = _since(path) - _CHECK_MARGIN_NS
    removed = 0
    try:
        entries = list(os.scandir(path))
    except OSError:
        return 0
    for entry in entries:
        if not entry.name.endswith("-cache"):
            continue
        try:
            st = entry.stat(follow_symlinks=False)
        except OSError:
            continue
        if st.st_mtime_ns >= since and stat.S_ISREG(st.st_mode) and _unreadable(entry.path, st):
            with contextlib.suppress(OSError):
                os.unlink(entry.path)
                removed += 1
    _mark(path, start)
    return removed
