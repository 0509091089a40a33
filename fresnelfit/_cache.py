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
* resolves the folder's path component by component (:func:`_resolve`) and uses it only when
  it is safe as ssh requires of its keys: every folder a name is looked up in on the way owned
  by the user or root and writable by nobody else (or sticky, as ``/tmp``), every symbolic
  link on the way the user's or root's (no one else can point it elsewhere after the check),
  and the cache folder and its ``plans/`` and ``programs/`` owned by the user and writable by
  nobody else.  JAX and fresnelfit are then handed the resolved path.  An unsafe folder is not
  used: a :class:`CacheWarning` says so once, naming the folder, what is wrong and what is not
  used (the whole cache, or only a subfolder), and the process compiles without it;
* makes a cache folder that others can enter private (JAX writes its entries with the umask's
  mode, 0666 under ``umask 000``): its group and other bits are cleared and the entries others
  could have written are removed (:func:`_private`); a folder that others can enter and that
  holds more than cache entries is not fresnelfit's to change, and is refused;
* refuses a folder it cannot write (one warning, instead of one from JAX per compilation);
* reads back only regular files owned by the user and writable by nobody else, opened without
  following a link (:func:`read_file`), and never unpickles anything: plans are ``.npz`` read
  with ``allow_pickle=False`` plus JSON, programs are ``jax.export``'s serialized form plus
  JSON; each file carries its own key and a checksum of its content, checked on reading, so a
  renamed, swapped or damaged file counts as absent and is made again.

Deleting the folder is always safe: it holds only compiled programs and plans, made again when
missing.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import re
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
            f"{path}, a folder on the way to it, is owned by user id {st.st_uid}, who could "
            "replace what it holds"
        )
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        if not own and st.st_mode & stat.S_ISVTX:
            return None  # sticky, as /tmp: no one else may move our entries
        who = "its group" if st.st_mode & stat.S_IWGRP else "others"
        where = "" if own else ", a folder on the way to it,"
        return (
            f"{path}{where} is writable by {who} (mode {_mode(st)}; `chmod go-w {path}` "
            "makes it private)"
        )
    return None


#: Symbolic links followed at most when resolving the cache folder's path (as the system's).
_MAX_LINKS = 40


def _resolve(path: Path) -> tuple[Path, str | None]:
    """``path`` resolved component by component as the system resolves it, and why it may not
    be trusted (``None`` if it may): every folder a name is looked up in must pass
    :func:`untrusted_reason` (the user's or root's, writable by nobody else unless sticky), and
    every symbolic link on the way must be the user's or root's, so that no one else can change
    where the path leads once it is checked.  A missing tail comes back as it would be made,
    inside the last folder that exists (checked)."""
    absolute = Path(path).absolute()
    parts = list(absolute.parts[1:])
    current = Path(absolute.anchor)
    links = 0
    while parts:
        part = parts.pop(0)
        if part in ("", "."):
            continue
        if part == "..":
            current = current.parent
            continue
        reason = untrusted_reason(current, own=False)
        if reason is not None:
            return current, reason
        step = current / part
        try:
            st = os.lstat(step)
        except FileNotFoundError:
            return Path(current, part, *parts), None
        except OSError as err:
            return step, f"{step} cannot be inspected ({err.strerror})"
        if not stat.S_ISLNK(st.st_mode):
            current = step
            continue
        if st.st_uid not in (0, os.geteuid()):
            return step, (
                f"{step}, on the way to it, is a symbolic link owned by user id {st.st_uid}, "
                "who could point it elsewhere"
            )
        links += 1
        if links > _MAX_LINKS:
            return step, f"{step}: too many symbolic links"
        target = Path(os.readlink(step))
        parts = [*(target.parts[1:] if target.is_absolute() else target.parts), *parts]
        if target.is_absolute():
            current = Path(target.anchor)
    return current, None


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


#: What a cache folder holds: JAX's entries and lock file, fresnelfit's subfolders.
_CACHE_ENTRY = re.compile(r".+-(cache|atime)|\.lockfile|plans|programs")


def _private(path: Path, *, sub: bool) -> str | None:
    """Make the cache folder ``path`` (the user's own, writable by nobody else) private, or
    say why it cannot be used (module docstring).  A folder others can enter has its group and
    other bits cleared, if it holds nothing but cache entries (a subfolder: always), and the
    entries others could have written, or that are not the user's regular files, are removed
    (deleting cache entries is always safe)."""
    st = os.stat(path)
    if not stat.S_IMODE(st.st_mode) & 0o077:
        return None
    names = os.listdir(path)
    if not sub and not all(_CACHE_ENTRY.fullmatch(n) for n in names):
        return (
            f"{path} can be entered by others (mode {_mode(st)}) and holds more than "
            f"compiled programs (`chmod 700 {path}` makes it private)"
        )
    os.chmod(path, 0o700)
    for name in names:
        entry = path / name
        try:
            est = os.lstat(entry)
        except OSError:
            continue
        if stat.S_ISDIR(est.st_mode):
            continue  # plans/, programs/: checked as folders of their own
        if not (
            stat.S_ISREG(est.st_mode)
            and est.st_uid == os.geteuid()
            and not est.st_mode & (stat.S_IWGRP | stat.S_IWOTH)
        ):
            with contextlib.suppress(OSError):
                os.unlink(entry)
    return None


@functools.cache
def _warn_once(path: str, reason: str, sub: str | None) -> None:
    if sub is None:
        what = (
            f"fresnelfit does not use the cache folder {path}: {reason}. Compiled programs "
            "and plans are neither read from nor written to it, JAX's included"
        )
    else:
        what = (
            f"fresnelfit does not use {path}: {reason}. Its {sub} are neither read from nor "
            "written to it (JAX's compilation cache in the folder above is used as before)"
        )
    warnings.warn(
        f"{what} (set FRESNELFIT_CACHE_DIR to a private folder, or to 'off')",
        CacheWarning,
        stacklevel=3,
    )


def _writable(path: Path) -> bool:
    """Whether the user may, and means to, write in ``path``: its owner's write bit is set (a
    folder made read-only is respected, by root too) and the system allows it."""
    return bool(os.stat(path).st_mode & stat.S_IWUSR) and os.access(path, os.W_OK | os.X_OK)


#: Cache folders made private in this process (:func:`_private` runs once per folder).
_PRIVATE: set[Path] = set()


def folder(sub: str | None = None, *, create: bool = True) -> Path | None:
    """The cache folder (``sub``: its subfolder ``plans`` or ``programs``) as a resolved path,
    made with mode 0700 when missing and ``create``; ``None`` when the cache is off, the
    folder is missing and not ``create``-d, or it cannot be made, written or trusted (module
    docstring; then a :class:`CacheWarning`, once per folder and reason)."""
    typed = cache_dir()
    if typed is None:
        return None
    root, reason = _resolve(typed)
    if reason is not None:
        _warn_once(str(typed), reason, None)
        return None
    # The cache folder first (nothing is made inside an unsafe one), then the subfolder.
    steps = [(root, None)] + ([] if sub is None else [(root / sub, sub)])
    for target, name in steps:
        if not os.path.lexists(target):
            if not create:
                return None
            try:
                _make_private(target)
            except OSError as err:
                _warn_once(str(target), f"it cannot be made ({err.strerror})", name)
                return None
        reason = untrusted_reason(target)
        if reason is None and target not in _PRIVATE:
            reason = _private(target, sub=name is not None)
            if reason is None:
                _PRIVATE.add(target)
        if reason is None and not _writable(target):
            reason = "it is read-only (nothing compiled could be kept)"
        if reason is not None:
            _warn_once(str(target), reason, name)
            return None
    return steps[-1][0]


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
