"""Crash-safe file output: write to a temporary name beside the target, then rename.

Every file fresnelfit writes goes through :func:`atomic_path`, which

* writes to a temporary name in the target's folder and renames it onto the target only when
  the writer succeeded, so a failed or interrupted write leaves nothing behind and never
  truncates an existing file;
* writes *through* a symbolic link: the temporary goes beside the link's final target and is
  renamed over that target, so the link stays a link (a :func:`transaction` given ``within``
  refuses a link that leads out of that folder, :func:`check_within`);
* keeps an existing target's permission bits (a new file gets the usual ``0666 & ~umask``) and,
  where it may, its owner and group;
* refuses to replace a file that is read-only (no write permission bit set, or not writable by
  the caller), a folder, or anything that is not a regular file (a device, a pipe).

:func:`transaction` groups writes: inside it every :func:`atomic_path` keeps its temporary
until the whole group succeeded, then renames them all; if anything in the group fails, every
temporary is removed and no target is touched.  Writers that produce several files (a cube as
six faces, a prefiltered chain and its index) use it to succeed whole or leave nothing.

Outputs beside untrusted files (``fresnelfit fit`` writes into a dataset folder by default) are
confined: :func:`check_not_inputs` refuses an output that is an input, :func:`check_within` one
that a symbolic link leads out of its output folder, :func:`link_inside` finds a link a folder
holds on the way to a path; ``transaction(protect=..., within=...)`` applies the first two to
every write of the group.  An :class:`OutputFolder` holds a folder open from before the work
until its files are in place: given as ``within``, its files are renamed into the folder that
was checked (through its descriptor), whatever is renamed or linked on its path meanwhile, and a
link that appeared on the way is refused when the group starts and again just before the renames.

Shared folders: :func:`resolve_target` (so every write) refuses to follow a symbolic link that
lies in a sticky folder anyone may write to (``/tmp``) and belongs to neither the caller nor the
folder's owner, the rule of the kernel's ``fs.protected_symlinks`` (which a rename onto the
link's target would not meet), and refuses to replace a file in a sticky folder that belongs to
neither the caller nor the folder's owner (renaming over it is not permitted, or for root, the
rule of ``fs.protected_regular``).  A commit keeps no backup it could not remove again.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import stat
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

__all__ = [
    "OutputFolder",
    "OutputIsInputError",
    "OutputLinkError",
    "OutputOutsideError",
    "atomic_path",
    "check_link_owners",
    "check_not_inputs",
    "check_within",
    "link_inside",
    "resolve_target",
    "transaction",
    "write_text_atomic",
]


class OutputIsInputError(ValueError):
    """An output path names one of the inputs (the same file, also through links)."""


class OutputOutsideError(ValueError):
    """An output path that a symbolic link leads out of the folder its writes are confined to."""


class OutputLinkError(PermissionError):
    """An output path through another user's symbolic link in a sticky shared folder."""


class _Transaction:
    def __init__(self, protect: tuple[Path, ...], within: tuple = ()):
        self.protect = protect
        self.within = within  # Paths and OutputFolders
        # (temporary, final target, the path as the caller named it), in order of writing
        self.pending: list[tuple[Path, Path, Path]] = []
        self.targets: dict[Path, Path] = {}
        self.held: list[OutputFolder] = []  # the held folders written into: checked at commit


_CURRENT: contextvars.ContextVar[_Transaction | None] = contextvars.ContextVar(
    "fresnelfit_file_transaction", default=None
)


_MAX_LINKS = 40  # the kernel's limit on the links one lookup follows (beyond it: ELOOP)


def _user(uid: int) -> str:
    try:
        import pwd

        return f"user {pwd.getpwuid(uid).pw_name} (id {uid})"
    except (ImportError, KeyError):
        return f"user id {uid}"


def _link_text(link: Path) -> str:
    try:
        return os.readlink(link)
    except OSError:
        return "?"


def _followed_links(path: Path) -> Iterator[tuple[Path, Path]]:
    """Each symbolic link that resolving ``path`` follows, in order, with the (resolved) folder
    holding it; links in a link's target are followed too, as the system does."""
    absolute = Path(path).absolute()
    real, todo, hops = Path(absolute.anchor), list(reversed(absolute.parts[1:])), 0
    while todo:
        part = todo.pop()
        if part == "..":
            real = real.parent
            continue
        step = real / part
        if not step.is_symlink():
            real = step
            continue
        yield step, real
        hops += 1
        if hops > _MAX_LINKS:
            return  # a loop: resolving it fails on its own
        dest = Path(os.readlink(step))
        if dest.is_absolute():
            real = Path(dest.anchor)
        todo.extend(reversed(dest.parts[1:] if dest.is_absolute() else dest.parts))


def check_link_owners(path: str | Path) -> None:
    """Raise :class:`OutputLinkError` if resolving ``path`` follows a symbolic link that lies
    in a sticky folder anyone may write to (``/tmp``) and belongs to neither the caller nor
    that folder's owner: the kernel's ``fs.protected_symlinks`` rule, applied to every link on
    the way (another user may have planted it to make the caller replace a file of its own)."""
    if not hasattr(os, "geteuid"):
        return
    me = os.geteuid()
    for link, folder in _followed_links(Path(path)):
        try:
            owner, st = os.lstat(link).st_uid, os.stat(folder)
        except OSError:
            continue
        shared = st.st_mode & stat.S_ISVTX and st.st_mode & stat.S_IWOTH
        if shared and owner not in (me, st.st_uid):
            raise OutputLinkError(
                f"cannot write {path}: {link} is a symbolic link (to {_link_text(link)}) owned "
                f"by {_user(owner)} in {folder}, a sticky folder anyone may write to; "
                "fresnelfit does not follow another user's link there (the kernel's "
                "fs.protected_symlinks rule): remove the link or choose another output path"
            )


def _check_sticky(target: Path, st: os.stat_result, shown: str) -> None:
    """Refuse to replace ``target`` (``st``) in a sticky folder unless the caller owns it or
    the folder: only they may rename over it (for root, ``fs.protected_regular``'s rule)."""
    if not hasattr(os, "geteuid"):
        return
    folder = os.stat(target.parent)
    if folder.st_mode & stat.S_ISVTX and os.geteuid() not in (st.st_uid, folder.st_uid):
        raise PermissionError(
            f"cannot write {shown}: the file belongs to {_user(st.st_uid)} and lies in the "
            f"sticky folder {target.parent} (owned by {_user(folder.st_uid)}), where only the "
            "file's owner or the folder's may replace or remove it: remove it (as its owner) "
            "or choose another output path"
        )


def resolve_target(path: str | Path) -> Path:
    """The file a write to ``path`` replaces: ``path`` with every symbolic link followed.

    Raises ``FileNotFoundError`` when the folder it would go in does not exist, and
    ``IsADirectoryError``/``PermissionError``/``ValueError`` when the target exists but may not
    be replaced (a folder; a read-only file; not a regular file; another user's file in a
    sticky folder), and :class:`OutputLinkError` for a path through another user's link in a
    sticky shared folder (:func:`check_link_owners`).
    """
    path = Path(path)
    check_link_owners(path)
    target = Path(os.path.realpath(path))
    linked = path.is_symlink()
    shown = f"{path} (a link to {target})" if linked else f"{path}"
    if not target.parent.is_dir():
        raise FileNotFoundError(f"cannot write {shown}: folder {target.parent} does not exist")
    try:
        st = os.stat(target)
    except FileNotFoundError:
        return target
    if stat.S_ISDIR(st.st_mode):
        raise IsADirectoryError(f"cannot write {shown}: it is a folder")
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(
            f"cannot write {shown}: it exists and is not a regular file (a device, pipe or socket)"
        )
    # Root may write anything; a file with no write permission bit is still meant read-only.
    if not os.access(target, os.W_OK) or not st.st_mode & 0o222:
        raise PermissionError(
            f"cannot write {shown}: the file is read-only (mode {stat.S_IMODE(st.st_mode):04o}); "
            "make it writable (chmod u+w) or choose another output path"
        )
    _check_sticky(target, st, shown)
    return target


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (or cannot be examined): not the same file
        return False


_FORCE_ADVICE = (
    "choose another output path (or pass --force on the command line to overwrite the input)"
)


def check_not_inputs(
    outputs: Iterable[str | Path], inputs: Iterable[str | Path], *, advice: str = _FORCE_ADVICE
) -> None:
    """Raise :class:`OutputIsInputError` if an output is one of the inputs.

    Compares files, not names (``os.path.samefile``): a symbolic link to the input, a hard link
    of it, or another spelling of its path all count as the input.  ``advice`` ends the message
    (by default: another path, or ``--force``).
    """
    inputs = [Path(p) for p in inputs]
    for out in outputs:
        out = Path(out)
        for inp in inputs:
            if _same_file(out, inp):
                also = "" if str(out) == str(inp) else f" (it is the same file as {inp})"
                raise OutputIsInputError(
                    f"output {out} would overwrite the input {inp}{also}; {advice}"
                )


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def _outermost_link(path: Path, folder: Path) -> Path | None:
    """The symbolic link nearest ``folder`` among ``path`` and its parents below ``folder``."""
    link = None
    for p in (path, *path.parents):
        if p == folder:
            break
        if p.is_symlink():
            link = p
    return link


def check_within(outputs: Iterable[str | Path], folder: str | Path) -> None:
    """Raise :class:`OutputOutsideError` if an output, every symbolic link followed, is not a
    file inside ``folder`` (itself resolved: a link the caller named as ``folder`` is followed).

    The message names the link that leads out.  Used where ``folder`` is one a dataset may have
    shipped links in (``fresnelfit fit``'s output folder), so that writing cannot replace a
    file elsewhere; ``transaction(within=folder)`` checks every write of its group.
    """
    folder = Path(folder)
    base = Path(os.path.realpath(folder))
    for out in outputs:
        out = Path(out)
        target = Path(os.path.realpath(out))
        if base in target.parents:
            continue
        link = _outermost_link(out, folder)
        how = (
            f"{link} is a symbolic link (to {os.readlink(link)}) that leads"
            if link is not None
            else "it resolves"
        )
        raise OutputOutsideError(
            f"cannot write {out}: {how} to {target}, outside the output folder {folder} (remove "
            "the link or choose another output folder)"
        )


def link_inside(path: str | Path, folder: str | Path) -> Path | None:
    """The first symbolic link that resolving ``path`` goes through and that lies inside
    ``folder`` (resolved), spelled as ``path`` (made absolute) spells it; ``None`` if none.

    Follows ``path`` component by component as the system does (``..`` after a link goes to
    the parent of the link's target), so no spelling of ``path`` hides a link.  A link outside
    ``folder`` (one to ``folder`` itself, say) is followed, not reported.
    """
    base = Path(os.path.realpath(folder))
    absolute = Path(path).absolute()
    real = spelled = Path(absolute.anchor)
    for part in absolute.parts[1:]:
        spelled = spelled / part
        if part == "..":
            real = real.parent
            continue
        step = real / part
        if step.is_symlink():
            if _inside(real, base):
                return spelled
            step = Path(os.path.realpath(step))
        real = step
    return None


class OutputFolder:
    """A folder held open (its descriptor) from before the work until its files are written.

    Given as ``transaction(within=...)``, each write must resolve to a file directly in the
    folder as opened, and is made and renamed through the descriptor (``/proc/self/fd``; where
    that is missing, by path after the checks): what is renamed, removed or linked on the
    folder's path meanwhile cannot send a file elsewhere.  :meth:`verify` (when opened, when the
    group starts, and just before its renames) refuses the folder once its path no longer leads
    to it, leads through another user's link in a sticky shared folder, or (``no_links_in``)
    through a symbolic link inside that folder (``named`` in the message).  A context manager.
    """

    def __init__(self, path: str | Path, *, no_links_in: str | Path | None = None, named: str = ""):
        self.path = Path(path)
        self.no_links_in = None if no_links_in is None else Path(no_links_in)
        self.named = named or (f"{self.no_links_in}" if no_links_in is not None else "")
        flags = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | getattr(os, "O_CLOEXEC", 0)
        self.fd = os.open(self.path, flags)
        try:
            self.real = Path(os.path.realpath(self.path))
            self.verify()
            proc = Path(f"/proc/self/fd/{self.fd}")
            self.base = proc if _same_inode(proc, os.fstat(self.fd)) else self.real
        except BaseException:
            os.close(self.fd)
            raise

    def verify(self, *, later: bool = False) -> None:
        """Raise :class:`OutputOutsideError` (or :class:`OutputLinkError`) unless the folder's
        path still leads, without a forbidden link, to the folder held open; ``later``: say that
        this changed after the folder was checked."""
        since = ", made after the folder was checked" if later else ""
        check_link_owners(self.path)
        if self.no_links_in is not None:
            link = link_inside(self.path, self.no_links_in)
            if link is not None:
                raise OutputOutsideError(
                    f"cannot write into {self.path}: {link} is a symbolic link inside "
                    f"{self.named} (to {_link_text(link)}){since}; nothing is written through "
                    "a link there, and nothing was written: remove it or choose another output "
                    "folder"
                )
        if not _same_inode(self.path, os.fstat(self.fd)):
            raise OutputOutsideError(
                f"cannot write into {self.path}: it no longer leads to the folder {self.real} "
                "checked before the work (it was removed, replaced or linked elsewhere); nothing "
                "was written"
            )

    def entry(self, path: Path, target: Path) -> Path:
        """Where a write to ``path`` (resolved: ``target``) goes: its name in the held folder."""
        if target.parent != self.real:
            raise OutputOutsideError(
                f"cannot write {path}: it resolves to {target}, not to a file directly in the "
                f"output folder {self.path} ({self.real}, held open since it was checked)"
            )
        return self.base / target.name

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1

    def __enter__(self) -> OutputFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _same_inode(path: Path, st: os.stat_result) -> bool:
    try:
        now = os.stat(path)
    except OSError:
        return False
    return (now.st_dev, now.st_ino) == (st.st_dev, st.st_ino)


def _may_remove(path: Path) -> bool:
    """Whether this process may remove ``path`` again: its folder is not sticky, or the caller
    owns the file or the folder (or is root)."""
    try:
        st, folder = os.lstat(path), os.stat(path.parent)
    except OSError:
        return False
    if not folder.st_mode & stat.S_ISVTX or not hasattr(os, "geteuid"):
        return True
    return os.geteuid() in (0, st.st_uid, folder.st_uid)


def _make_temp(target: Path) -> Path:
    fd, tmp = tempfile.mkstemp(
        prefix=f".{target.stem}.", suffix=f".tmp{target.suffix}", dir=target.parent
    )
    os.close(fd)
    tmp = Path(tmp)
    try:
        try:
            st = os.stat(target)
        except FileNotFoundError:
            # mkstemp creates the file owner-only (0600); give it the mode a plain open() would.
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)
        else:
            os.chmod(tmp, stat.S_IMODE(st.st_mode) & 0o777)
            if (st.st_uid, st.st_gid) != (os.getuid(), os.getgid()):
                with contextlib.suppress(OSError):  # only root may give files away
                    os.chown(tmp, st.st_uid, st.st_gid)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return tmp


def _commit(pending: list[tuple[Path, Path, Path]]) -> None:
    """Rename every temporary onto its target; if one rename fails, undo those already done.

    Before a target is replaced, the old file is kept under a hard link (no copy), so a failure
    half-way through can put every replaced file back; only where that link could be removed
    again (not another user's file in a sticky folder: such a link would stay behind).
    """
    done: list[tuple[Path, Path | None]] = []  # (target, its old file's backup, or None)
    backups: list[Path] = []
    try:
        for tmp, target, _ in pending:
            backup = None
            if os.path.lexists(target) and _may_remove(target):
                backup = target.with_name(f".{target.name}.{os.getpid()}.{len(done)}.bak")
                try:
                    backup.unlink(missing_ok=True)
                    os.link(target, backup, follow_symlinks=False)
                    backups.append(backup)
                except OSError:  # no hard links here: this file cannot be rolled back
                    backup = None
            os.replace(tmp, target)
            done.append((target, backup))
    except BaseException:
        for target, backup in reversed(done):
            with contextlib.suppress(OSError):
                if backup is not None:
                    os.replace(backup, target)
                else:
                    target.unlink()
        raise
    finally:
        for backup in backups:
            with contextlib.suppress(OSError):
                backup.unlink(missing_ok=True)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path for ``path``; rename it onto ``path`` if the block succeeds.

    The temporary file keeps ``path``'s suffix (writers that pick a format from the extension
    still work) and is removed if the block raises.  See the module docstring for symbolic
    links, permissions and :func:`transaction`.
    """
    path = Path(path)
    txn = _CURRENT.get()
    within = () if txn is None else txn.within
    for folder in within:
        # before resolve_target: the link is what to say
        check_within([path], folder.path if isinstance(folder, OutputFolder) else folder)
    resolved = target = resolve_target(path)
    for folder in within:
        if isinstance(folder, OutputFolder):
            target = folder.entry(path, resolved)
            if folder not in txn.held:
                txn.held.append(folder)
    if txn is not None:
        if target in txn.targets:
            raise ValueError(
                f"cannot write {path}: the same file is written twice in one operation (also "
                f"as {txn.targets[target]})"
            )
        check_not_inputs([path], txn.protect)
    tmp = _make_temp(target)
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if txn is not None:
        txn.pending.append((tmp, target, path))
        txn.targets[target] = path
        return
    try:
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)


def _folder(within: str | Path | OutputFolder) -> Path | OutputFolder:
    return within if isinstance(within, OutputFolder) else Path(within)


@contextlib.contextmanager
def transaction(
    protect: Iterable[str | Path] = (), *, within: str | Path | OutputFolder | None = None
) -> Iterator[None]:
    """Group every :func:`atomic_path` write in the block: all are renamed into place when the
    block succeeds; if it raises, every temporary is removed and no target is touched.

    ``protect``: files that no write in the block may replace (the inputs of a command); a write
    to one of them raises :class:`OutputIsInputError` before anything is written.  ``within``:
    a folder every write in the block must stay in with every symbolic link followed
    (:func:`check_within`; :class:`OutputOutsideError` otherwise); an :class:`OutputFolder`
    also confines them to the folder it holds open, checked again (:meth:`OutputFolder.verify`)
    when the block starts and just before the renames.  A transaction opened inside another
    joins it (its ``protect`` and ``within`` are added for its block).
    """
    protect = tuple(Path(p) for p in protect)
    within_ = () if within is None else (_folder(within),)
    for folder in within_:
        if isinstance(folder, OutputFolder):
            folder.verify(later=True)  # before any temporary is made in it
    outer = _CURRENT.get()
    if outer is not None:
        saved = outer.protect, outer.within
        outer.protect, outer.within = saved[0] + protect, saved[1] + within_
        try:
            yield
        finally:
            outer.protect, outer.within = saved
        return
    txn = _Transaction(protect, within_)
    token = _CURRENT.set(txn)
    try:
        yield
        _CURRENT.reset(token)
        token = None
        for folder in txn.held:
            folder.verify(later=True)  # just before the renames
        _commit(txn.pending)
    finally:
        if token is not None:
            _CURRENT.reset(token)
        for tmp, _, _ in txn.pending:
            tmp.unlink(missing_ok=True)


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns ``path``."""
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return path
