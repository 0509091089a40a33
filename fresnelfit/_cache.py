"""fresnelfit's cache folder: JAX's persistent compilation cache, the fast prefilter's plans and
fresnelfit's own kept programs, in a per-user folder that only its owner can write.

Every new Python process or Jupyter kernel would otherwise compile fresnelfit's programs again
(seconds each on a laptop CPU).  Importing fresnelfit points JAX's persistent cache at
``$FRESNELFIT_CACHE_DIR``, else ``$XDG_CACHE_HOME/fresnelfit/jax``, else
``~/.cache/fresnelfit/jax``, and caches every compilation (JAX's default skips short ones, but
fresnelfit's first calls are made of many short ones; ``benchmarks/RESULTS.md`` measures what
caching them saves); a later process then loads the compiled programs instead of compiling
them (a warm first call).

* ``FRESNELFIT_CACHE_DIR=/some/folder`` moves the cache; ``FRESNELFIT_CACHE_DIR=off`` (or ``0``,
  ``none``, an empty string) leaves JAX's configuration untouched and keeps nothing.
* A cache folder that the user already gave JAX (``jax.config.update("jax_compilation_cache_dir",
  ...)`` before importing fresnelfit, or ``JAX_COMPILATION_CACHE_DIR``) is kept as it is.
* The plans of the fast Phong prefiltering (``plans/``: NumPy work that a warm first call would
  otherwise repeat) are kept there too, and so are the serialized programs of fresnelfit's own
  compiled functions (``programs/``, :mod:`fresnelfit._programs`), which spare a new process
  the tracing and lowering that JAX's cache does not.

**The folder is a trust boundary.**  JAX's cache holds machine code that a later process runs,
so whoever can write the folder can run code as its user.  fresnelfit therefore

* creates every folder it makes with mode ``0700`` (whatever the umask);
* uses a folder only when it, and each folder above it, is safe as ssh requires of its keys:
  the cache folder and its ``plans/`` and ``programs/`` owned by the user and writable by
  nobody else, and every folder above owned by the user or root and writable by nobody else
  (or sticky, as ``/tmp``: then no one else can move the cache folder away).  An unsafe folder
  is not used at all, neither by JAX nor by fresnelfit: a :class:`CacheWarning` says so once,
  naming the folder and what is wrong, and the process compiles without a cache;
* reads back only regular files owned by the user and writable by nobody else, opened without
  following a link (:func:`read_file`), and never unpickles anything: plans are ``.npz`` read
  with ``allow_pickle=False`` plus JSON, programs are ``jax.export``'s serialized form plus
  JSON; each file carries its own key and a checksum of its content, checked on reading, so a
  renamed, swapped or damaged file counts as absent and is made again.

Deleting the folder is always safe: it holds only compiled programs and plans, made again when
missing.
"""

from __future__ import annotations

import functools
import hashlib
import os
import stat
import tempfile
import warnings
from pathlib import Path

import jax

__all__ = [
    "DISABLED",
    "MIN_COMPILE_SECONDS",
    "CacheWarning",
    "cache_dir",
    "checksum",
    "enable",
    "folder",
    "plan_dir",
    "program_dir",
    "read_file",
    "untrusted_reason",
    "write_file",
]

#: The values of FRESNELFIT_CACHE_DIR that turn the cache off.
DISABLED = ("", "0", "off", "none", "false", "no")
#: Compilations faster than this are not written to the cache (JAX's default is 1 s; 0 caches
#: every one: the many short compilations of a first render add up to seconds).
MIN_COMPILE_SECONDS = 0.0
#: The most bytes :func:`read_file` reads (a larger file is not one fresnelfit wrote).
MAX_FILE_BYTES = 1 << 31


class CacheWarning(UserWarning):
    """fresnelfit's cache folder is not used: the message names the folder and the reason."""


def cache_dir() -> Path | None:
    """The folder fresnelfit uses for JAX's compilation cache, or ``None`` when it is off."""
    env = os.environ.get("FRESNELFIT_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in DISABLED else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fresnelfit" / "jax"


def plan_dir() -> Path | None:
    """Where fresnelfit keeps the plans of its fast Phong prefiltering: ``plans/`` in
    :func:`cache_dir`, or ``None`` when the cache is off.  (A name only: :func:`folder`
    checks it before anything is read or written there.)"""
    root = cache_dir()
    return None if root is None else root / "plans"


def program_dir() -> Path | None:
    """Where fresnelfit keeps the serialized programs of its compiled functions
    (:mod:`fresnelfit._programs`): ``programs/`` in :func:`cache_dir`, or ``None`` when the
    cache is off.  (A name only, as :func:`plan_dir`.)"""
    root = cache_dir()
    return None if root is None else root / "programs"


# ---- trust ---------------------------------------------------------------------------------


def _mode(st: os.stat_result) -> str:
    return oct(stat.S_IMODE(st.st_mode))


def untrusted_reason(path: Path, *, own: bool = True) -> str | None:
    """Why ``path`` (an existing folder) may not hold fresnelfit's cache, or ``None`` if it
    may (module docstring): ``own`` asks that it be the user's own folder (the cache folder and
    its subfolders), otherwise the user's or root's (a folder above it)."""
    uid = os.geteuid()
    try:
        st = os.lstat(path)
    except OSError as err:
        return f"{path} cannot be inspected ({err.strerror})"
    if stat.S_ISLNK(st.st_mode):
        return f"{path} is a symbolic link"
    if not stat.S_ISDIR(st.st_mode):
        return f"{path} is not a folder"
    if own and st.st_uid != uid:
        return f"{path} is owned by user id {st.st_uid}, not by you ({uid})"
    if not own and st.st_uid not in (0, uid):
        return (
            f"{path}, a folder above it, is owned by user id {st.st_uid}, who could replace "
            "the cache folder"
        )
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        if not own and st.st_mode & stat.S_ISVTX:
            return None  # sticky, as /tmp: no one else may move our entries
        return (
            f"{path} is writable by {'its group' if st.st_mode & stat.S_IWGRP else 'others'} "
            f"(mode {_mode(st)}; `chmod go-w {path}` makes it private)"
        )
    return None


def _chain_reason(path: Path) -> str | None:
    """:func:`untrusted_reason` for ``path`` and every folder above it (its real path)."""
    real = Path(os.path.realpath(path))
    reason = untrusted_reason(real)
    if reason is not None:
        return reason
    for parent in real.parents:
        reason = untrusted_reason(parent, own=False)
        if reason is not None:
            return reason
    return None


def _make_private(path: Path) -> None:
    """Create ``path`` and the folders missing above it, each with mode 0700."""
    missing = []
    p = path
    while not os.path.lexists(p):
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    for p in reversed(missing):
        try:
            os.mkdir(p, 0o700)
        except FileExistsError:
            continue  # another process made it: checked below like any existing folder
        os.chmod(p, 0o700)  # mkdir's mode is masked by the umask only downwards; be exact


@functools.cache
def _warn_once(path: str, reason: str) -> None:
    warnings.warn(
        f"fresnelfit does not use the cache folder {path}: {reason}. Compiled programs and "
        "plans are neither read from nor written to it (set FRESNELFIT_CACHE_DIR to a private "
        "folder, or to 'off')",
        CacheWarning,
        stacklevel=3,
    )


#: Folders found safe in this process (by path): a kept program or plan checks its folder
#: once, not at every call.
_SAFE: set[str] = set()


def folder(sub: str | None = None, *, create: bool = True) -> Path | None:
    """The cache folder (``sub``: its subfolder ``plans`` or ``programs``), made with mode
    0700 when missing and ``create``; ``None`` when the cache is off, the folder is missing
    and not ``create``-d, it cannot be made, or it is not safe (then a :class:`CacheWarning`,
    once per folder and reason)."""
    root = cache_dir()
    if root is None:
        return None
    path = root if sub is None else root / sub
    key = str(path)
    if key in _SAFE:
        if os.path.isdir(path):
            return path
        _SAFE.discard(key)  # deleted since (always allowed): checked again when made anew
    # The cache folder and those above it first: nothing is made inside an unsafe one.
    for target, check in ((root, _chain_reason), (path, untrusted_reason)):
        if not os.path.lexists(target):
            if not create:
                return None
            try:
                _make_private(target)
            except OSError:  # a read-only home: run without the cache rather than fail
                return None
        reason = check(target)
        if reason is not None:
            _warn_once(str(root), reason)
            return None
    _SAFE.add(key)
    return path


def read_file(directory: Path, name: str) -> bytes | None:
    """The bytes of file ``name`` in ``directory`` (a folder from :func:`folder`), or ``None``
    when it is missing or not to be trusted: a link, not a regular file, not owned by the
    user, writable by others, or larger than :data:`MAX_FILE_BYTES`."""
    flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0)
    try:
        fd = os.open(directory / name, flags)
    except OSError:  # missing, or a link (O_NOFOLLOW)
        return None
    try:
        st = os.fstat(fd)
        if (
            not stat.S_ISREG(st.st_mode)
            or st.st_uid != os.geteuid()
            or st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)
            or st.st_size > MAX_FILE_BYTES
        ):
            return None
        with os.fdopen(fd, "rb", closefd=False) as fh:
            return fh.read()
    except OSError:
        return None
    finally:
        os.close(fd)


def write_file(directory: Path, name: str, data: bytes) -> bool:
    """Write ``data`` to ``directory/name`` under a temporary name (mode 0600) and rename it,
    so a reader sees the whole file or none; ``False`` (nothing left behind) when it cannot
    be written."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".tmp", dir=directory)
    except OSError:
        return False
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, directory / name)
    except BaseException as err:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(err, OSError):  # a full disk: run on without keeping it
            return False
        raise
    return True


def checksum(*parts: bytes) -> str:
    """The SHA-256 of ``parts``, each length-prefixed (so no two splittings collide)."""
    h = hashlib.sha256()
    for part in parts:
        h.update(len(part).to_bytes(8, "little"))
        h.update(part)
    return h.hexdigest()


def enable() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`cache_dir` (module docstring), unless
    it is off or unsafe or the user configured a cache folder already; returns the folder in
    use (or ``None``).  Called once when fresnelfit is imported."""
    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    path = folder()
    if path is None:
        return None
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return path
