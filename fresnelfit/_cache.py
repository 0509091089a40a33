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
  ``none``, an empty string) leaves JAX's configuration untouched and keeps nothing.  A relative
  value is taken from the working folder at import, once: a later ``os.chdir`` (into a
  downloaded dataset, say) does not move ``plans/`` or ``programs/``.
* A relative ``XDG_CACHE_HOME`` is ignored (as the XDG Base Directory specification says); a
  home folder (``$HOME``, else the system's record) that is not an absolute path turns the
  default cache off, with one :class:`CacheWarning`.
* A cache folder that the user already gave JAX (``jax.config.update("jax_compilation_cache_dir",
  ...)`` before importing fresnelfit, or ``JAX_COMPILATION_CACHE_DIR``) is kept as it is (a
  relative one made absolute) if it passes the checks below, made 0700 when missing and made
  private as fresnelfit's own.  If not, fresnelfit sets ``jax_compilation_cache_dir`` to
  ``None`` and nothing else (``plans/`` and ``programs/`` stay in fresnelfit's folder), and a
  :class:`CacheWarning` says why.  A URL (``gs://...``) is kept unchecked.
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
  nobody else.  Missing folders are made one at a time, each inside a checked folder and
  checked in turn (one someone else made first, in a race, is checked like any other; a ``..``
  in the missing part leads back into checked folders only).  JAX and fresnelfit are then
  handed the resolved path.  An unsafe folder is not used: a :class:`CacheWarning` says so
  once, naming the folder, what is wrong and what is not used (the whole cache, or only a
  subfolder), and the process compiles without it;
* makes a cache folder that others can enter private (JAX writes its entries with the umask's
  mode, 0666 under ``umask 000``): its group and other bits are cleared and the entries others
  could have written are removed (:func:`_private`); a folder that others can enter and that
  holds more than cache entries is not fresnelfit's to change, and is refused;
* refuses a folder it cannot write (one warning, instead of one from JAX per compilation);
* reads back only regular files owned by the user and writable by nobody else, opened without
  following a link (:func:`read_file`), and never unpickles anything: plans are ``.npz`` read
  with ``allow_pickle=False`` plus JSON, programs are ``jax.export``'s serialized form plus
  JSON; each file carries its own key and a checksum of its content, checked on reading, so a
  renamed, swapped or damaged file counts as absent and is made again;
* removes, when imported, the JAX entries in its own folder that JAX could not read (cut short
  or damaged, :func:`_heal`), which JAX would never replace and warn about at every run; one
  :class:`CacheWarning` names the folder.  Damage the compression does not reveal is left to
  JAX's own warning.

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

from ._cache_entries import remove_unreadable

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
    """fresnelfit's cache folder (or one given to JAX) is not used, or held damaged entries
    that were removed: the message names the folder and the reason."""


#: The working folder when fresnelfit was imported: a relative cache folder is taken from it,
#: so that a later os.chdir cannot move the cache (``None``: the folder had been removed).
try:
    _START: str | None = os.getcwd()
except OSError:
    _START = None


def _home() -> tuple[str | None, str]:
    """The user's home folder ($HOME, else the system's record), or ``None`` and why not."""
    home = os.environ.get("HOME")
    why = f"HOME is {home!r}, not an absolute path"
    if home is None:  # the password database
        home, why = os.path.expanduser("~"), "HOME is not set and the system knows no home"
    return (home, "") if os.path.isabs(home) else (None, why)


def _absolute(value: str) -> tuple[Path | None, str]:
    """A folder's name as given (``FRESNELFIT_CACHE_DIR``, a folder given to JAX) as an absolute
    path: ``~`` expanded, a relative path taken from the working folder at import; or ``None``
    and why it cannot be."""
    if value == "~" or value.startswith("~/"):
        home, why = _home()
        if home is None:
            return None, why
        value = home + value[1:]
    elif value.startswith("~"):
        expanded = os.path.expanduser(value)
        if expanded == value:
            return None, f"the user {value[1:].split('/')[0]!r} is unknown"
        value = expanded
    if not os.path.isabs(value):
        if _START is None:
            return None, "it is relative, and the folder fresnelfit was imported in is gone"
        value = os.path.join(_START, value)
    return Path(value), ""


def cache_dir() -> Path | None:
    """The folder fresnelfit uses for JAX's compilation cache, as an absolute path, or ``None``
    when it is off (module docstring; a home folder that cannot be used says so once)."""
    env = os.environ.get("FRESNELFIT_CACHE_DIR")
    if env is not None:
        if env.strip().lower() in DISABLED:
            return None
        path, why = _absolute(env)
    else:
        xdg = os.environ.get("XDG_CACHE_HOME", "")
        if os.path.isabs(xdg):
            return Path(xdg, "fresnelfit", "jax")
        env = "~/.cache/fresnelfit/jax"
        path, why = _absolute(env)
    if path is None:
        _warn_once(env, why, None)
    return path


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
        where = "" if own else ", a folder on the way to it,"
        bits = st.st_mode & (stat.S_IWGRP | stat.S_IWOTH)
        who = {stat.S_IWGRP: "its group", stat.S_IWOTH: "others"}.get(bits, "its group and others")
        return (
            f"{path}{where} is writable by {who} (mode {_mode(st)}; `chmod go-w {path}` makes "
            "it private)"
        )
    return None


#: Symbolic links followed at most when resolving the cache folder's path (as the system's).
_MAX_LINKS = 40


def _make_one(path: Path) -> os.stat_result:
    """Make the folder ``path`` with mode 0700 (whatever the umask) inside a folder already
    checked; one that someone else made first (a race) is left as it is, to be checked like
    any existing folder."""
    try:
        os.mkdir(path, 0o700)
    except FileExistsError:
        pass
    else:
        os.chmod(path, 0o700)  # mkdir's mode is masked by the umask only downwards; be exact
    return os.lstat(path)


def _resolve(path: Path, *, make: bool = False) -> tuple[Path, str | None]:
    """``path`` resolved component by component as the system resolves it, and why it may not
    be trusted (``None`` if it may): every folder a name is looked up in must pass
    :func:`untrusted_reason` (the user's or root's, writable by nobody else unless sticky), and
    every symbolic link on the way must be the user's or root's, so that no one else can change
    where the path leads once it is checked.  A missing tail comes back as it would be made,
    inside the last folder that exists (checked), its ``..`` taken lexically (one that leaves
    it goes on through existing folders, checked).  ``make`` makes each missing folder in turn
    (:func:`_make_one`, its errors raised) and goes on through it as through any other."""
    absolute = Path(path).absolute()
    parts = list(absolute.parts[1:])
    current = Path(absolute.anchor)
    missing: list[str] = []  # the names below ``current`` that do not exist yet
    links = 0
    while parts:
        part = parts.pop(0)
        if part in ("", "."):
            continue
        if part == "..":
            if missing:
                missing.pop()
            else:
                current = current.parent
            continue
        if missing:
            missing.append(part)
            continue
        reason = untrusted_reason(current, own=False)
        if reason is not None:
            return current, reason
        step = current / part
        try:
            st = os.lstat(step)
        except FileNotFoundError:
            if not make:
                missing.append(part)
                continue
            st = _make_one(step)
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
    return Path(current, *missing), None


#: What a cache folder holds: JAX's entries and lock file, fresnelfit's subfolders and mark.
_CACHE_ENTRY = re.compile(r".+-(cache|atime)|\.lockfile|plans|programs|\.fresnelfit-checked")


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


def _usable(target: Path, *, sub: bool) -> str | None:
    """Why the existing folder ``target`` (the cache folder, or ``sub``: a subfolder) cannot
    hold the cache, or ``None`` once it is made private (:func:`_private`)."""
    reason = untrusted_reason(target)
    if reason is None and target not in _PRIVATE:
        reason = _private(target, sub=sub)
        if reason is None:
            _PRIVATE.add(target)
    if reason is None and not _writable(target):
        reason = "it is read-only (nothing compiled could be kept)"
    return reason


def _root(typed: Path, *, create: bool) -> tuple[Path | None, str | None]:
    """The cache folder ``typed`` resolved (:func:`_resolve`), made when missing and
    ``create``, and checked: ``(folder, None)``; ``(None, None)`` when it is missing and not
    made; ``(None, why)`` when it cannot be used."""
    root, reason = _resolve(typed)
    if reason is None and not os.path.lexists(root):
        if not create:
            return None, None
        try:  # resolved and checked again, each missing folder as it is made
            root, reason = _resolve(root, make=True)
        except OSError as err:
            return None, f"it cannot be made ({err.strerror})"
    if reason is None:
        reason = _usable(root, sub=False)
    return (None, reason) if reason is not None else (root, None)


def folder(sub: str | None = None, *, create: bool = True) -> Path | None:
    """The cache folder (``sub``: its subfolder ``plans`` or ``programs``) as a resolved path,
    made with mode 0700 when missing and ``create``; ``None`` when the cache is off, the
    folder is missing and not ``create``-d, or it cannot be made, written or trusted (module
    docstring; then a :class:`CacheWarning`, once per folder and reason)."""
    typed = cache_dir()
    if typed is None:
        return None
    root, reason = _root(typed, create=create)
    if reason is not None:
        _warn_once(str(typed), reason, None)
    if root is None or sub is None:
        return root
    # The subfolder of a checked cache folder (nothing is made inside an unsafe one).
    target = root / sub
    if not os.path.lexists(target):
        if not create:
            return None
        try:
            _make_one(target)
        except OSError as err:
            _warn_once(str(target), f"it cannot be made ({err.strerror})", sub)
            return None
    reason = _usable(target, sub=True)
    if reason is not None:
        _warn_once(str(target), reason, sub)
        return None
    return target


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


# ---- JAX's configuration -------------------------------------------------------------------


def _given_to_jax(given: str) -> Path | None:
    """Check the cache folder the user gave JAX as fresnelfit's own (module docstring): the
    folder in use, or ``None`` once JAX's persistent cache is off (the folder is unsafe; one
    :class:`CacheWarning`).  A relative name is made absolute, anything else left as given."""
    if "://" in given:
        return Path(given)  # not a local folder (etils' epath): nothing fresnelfit can check
    path, reason = _absolute(given)
    root, reason = (None, reason) if path is None else _root(path, create=True)
    if root is not None:
        if not os.path.isabs(given):
            jax.config.update("jax_compilation_cache_dir", str(root))
        return root
    jax.config.update("jax_compilation_cache_dir", None)
    with contextlib.suppress(ImportError, AttributeError):  # a cache JAX already opened
        from jax.experimental.compilation_cache import compilation_cache

        compilation_cache.reset_cache()
    warnings.warn(
        f"fresnelfit turned JAX's persistent compilation cache off: the folder given to JAX "
        f"(jax_compilation_cache_dir or JAX_COMPILATION_CACHE_DIR), {given}, is not safe: "
        f"{reason}. Nothing compiled is read from or written to it (give JAX a private "
        "folder, or unset it to use fresnelfit's own)",
        CacheWarning,
        stacklevel=3,
    )
    return None


def _heal(path: Path) -> int:
    """Remove the JAX entries in ``path`` JAX could not read
    (:func:`fresnelfit._cache_entries.remove_unreadable`); one :class:`CacheWarning` names the
    folder.  Returns the number removed."""
    removed = remove_unreadable(path)
    if removed:
        warnings.warn(
            f"fresnelfit's cache folder {path} held {removed} JAX "
            f"entr{'y' if removed == 1 else 'ies'} that JAX could not read (damaged or cut "
            "short); they are removed, and compiled and written again when next needed",
            CacheWarning,
            stacklevel=3,
        )
    return removed


def enable() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`cache_dir` (module docstring), unless
    it is off or unsafe, or check the cache folder the user gave JAX already; returns the
    folder in use (or ``None``).  Called once when fresnelfit is imported."""
    current = jax.config.jax_compilation_cache_dir
    if current:
        return _given_to_jax(str(current))
    path = folder()
    if path is None:
        return None
    _heal(path)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return path
