"""Reading a file through one descriptor: each file is opened once, checked through that
descriptor (``fstat``) and read only from it, never again by name.

:func:`open_regular` opens a file a caller names (links followed), for the public readers.
:func:`open_inside` opens a file that must lie inside a folder, for
:func:`fresnelfit.io.dataset.read`: the path is resolved (every link followed) and checked, the
resolved path is opened without following a link at its end, and what was opened must be the
file that was checked (the same device and inode), a regular file and, where the system says
where an open file lies (Linux's ``/proc/self/fd``, macOS's ``F_GETPATH``), inside the folder.
A file, or a folder on the way to it, replaced between the check and the open is refused, not
read.
"""

from __future__ import annotations

import errno
import io
import os
import stat
from pathlib import Path
from typing import BinaryIO

import numpy as np

# O_NONBLOCK: opening a pipe never waits for a writer (it is then refused by fstat); no effect
# on a regular file's reads.
_FLAGS = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
_NOFOLLOW = _FLAGS | getattr(os, "O_NOFOLLOW", 0)


class Refused(ValueError):
    """A file :func:`open_inside` does not read; the message names it as the caller shows it
    (the caller adds the field)."""


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def _fdopen(fd: int, ok) -> BinaryIO:
    """The open file of ``fd`` if ``ok(fstat)`` raises nothing; ``fd`` closed otherwise."""
    try:
        ok(os.fstat(fd))
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def open_regular(path: Path) -> BinaryIO:
    """``path`` open for reading (links followed): ``FileNotFoundError`` for a missing file,
    ``ValueError`` for a folder, pipe or device (refused before it is opened, and checked again
    on the descriptor)."""
    try:
        mode = os.stat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        raise FileNotFoundError(f"{path}: no such file") from None
    if not stat.S_ISREG(mode):
        raise ValueError(f"{path}: not a file")

    def regular(st: os.stat_result) -> None:
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"{path}: not a file")

    return _fdopen(os.open(path, _FLAGS), regular)


def _opened_at(fd: int, st: os.stat_result) -> Path | None:
    """Where the open file ``fd`` lies, as the system says, or None where it cannot say."""
    try:
        where = os.readlink(f"/proc/self/fd/{fd}")
    except OSError:
        try:
            import fcntl

            where = os.fsdecode(fcntl.fcntl(fd, fcntl.F_GETPATH, bytes(1024)).rstrip(b"\0"))
        except (ImportError, AttributeError, OSError):
            return None
    if st.st_nlink == 0:  # removed since it was opened: Linux adds this to the name
        where = where.removesuffix(" (deleted)")
    return Path(where) if where.startswith("/") else None


def open_inside(
    folder: Path, path: Path, shown: str, *, missing_ok: bool = False
) -> tuple[Path, BinaryIO]:
    """``path`` resolved and open for reading, if it is a regular file inside ``folder`` (itself
    resolved); :class:`Refused` naming ``shown`` otherwise.  A missing file is refused too,
    unless ``missing_ok`` (``FileNotFoundError`` then, as a mesh reader expects).  The caller
    closes the file."""
    try:
        os.fsencode(path)
    except UnicodeError:
        raise Refused(
            f"{shown!r} is not a valid file name (it cannot be encoded for the file system)"
        ) from None
    try:
        base, real = Path(os.path.realpath(folder)), Path(os.path.realpath(path))
    except OSError as err:  # e.g. a link replaced while it was followed (EINVAL)
        raise Refused(f"cannot follow the links to {shown!r}: {err.strerror}") from None
    if not _inside(real, base):
        raise Refused(f"{shown!r} is outside the dataset folder (it resolves to {real})")
    try:
        checked = os.stat(real)
    except FileNotFoundError:
        if missing_ok:
            raise
        raise Refused(f"no file {shown!r} in {folder}") from None
    except OSError as err:
        raise Refused(f"cannot read {shown!r}: {err.strerror}") from None
    if not stat.S_ISREG(checked.st_mode):
        raise Refused(f"{shown!r} is not a regular file (a folder, pipe or device)")
    try:
        fd = os.open(real, _NOFOLLOW)
    except OSError as err:
        if err.errno == errno.ELOOP:
            raise Refused(
                f"{shown!r} was replaced by a symbolic link after it was checked"
            ) from None
        raise Refused(f"cannot read {shown!r}: {err.strerror}") from None

    def same(st: os.stat_result) -> None:
        if (st.st_dev, st.st_ino) != (checked.st_dev, checked.st_ino):
            raise Refused(f"{shown!r} was replaced after it was checked")
        where = _opened_at(fd, st)
        if where is not None and not _inside(where, base):
            raise Refused(f"{shown!r} is outside the dataset folder (it was opened at {where})")

    return real, _fdopen(fd, same)


def _read_inside(folder: Path, path: Path, shown: str) -> tuple[Path, bytes]:
    """:func:`open_inside` (a missing file: ``FileNotFoundError``), then all of the file."""
    real, f = open_inside(folder, path, shown, missing_ok=True)
    try:
        with f:
            return real, f.read()
    except OSError as err:
        raise Refused(f"cannot read {shown!r}: {err.strerror or err}") from None


def confined_resolver(folder: Path, start: Path, files: list):
    """A trimesh resolver for the files a mesh in the folder ``start`` names (an OBJ's
    ``mtllib`` and textures, glTF buffers and images, a PLY's texture), each read by
    :func:`open_inside` ``folder`` and its resolved path added to ``files``; and the list of
    its refusals (trimesh drops a resolver's errors for materials: the caller raises them)."""
    from trimesh.resolvers import Resolver

    refused: list[Refused] = []

    class Confined(Resolver):
        def __init__(self, here: Path):
            self.here = here

        def get(self, name):
            name = str(name).strip()
            try:
                real, data = _read_inside(folder, self.here / name, name)
            except Refused as err:
                refused.append(err)
                raise
            files.append(real)
            return data

        def write(self, name, data):
            raise PermissionError(f"reading a dataset writes nothing ({name!r})")

        def namespaced(self, namespace):
            return Confined(self.here / namespace)

        def keys(self):
            return iter(())

    return Confined(start), refused


def load_mesh(f: BinaryIO, path: Path, resolver):
    """:func:`fresnelfit.mesh.load` (``process=False``) of the mesh file ``path`` read from its
    open file ``f``: the same steps, trimesh reading the stream instead of opening ``path``."""
    import trimesh

    from .. import mesh as _mesh

    ext = path.suffix.lower()
    if ext not in _mesh.LOAD_FORMATS:
        raise ValueError(
            f"cannot load {str(path)!r}: unsupported extension {ext or '(none)'!r}; "
            f"supported: {', '.join(_mesh.LOAD_FORMATS)}"
        )
    try:
        # Its bytes, not ``f``: trimesh takes a file object's ``name`` for a path (here the fd).
        data = io.BytesIO(f.read())
        tm = trimesh.load(data, file_type=ext[1:], force="mesh", process=False, resolver=resolver)
    except Exception as err:  # trimesh raises many kinds for malformed files
        raise ValueError(f"could not read mesh {str(path)!r}: {type(err).__name__}: {err}") from err
    if not isinstance(tm, trimesh.Trimesh) or len(tm.vertices) == 0 or len(tm.faces) == 0:
        raise ValueError(f"mesh file {str(path)!r} holds no triangles")
    vertices, uvs = np.asarray(tm.vertices, np.float32), None
    visual = tm.visual
    if isinstance(visual, trimesh.visual.TextureVisuals) and visual.uv is not None:
        uv = np.asarray(visual.uv, np.float64)
        if uv.ndim == 2 and uv.shape[0] == len(vertices) and uv.shape[1] >= 2:
            uvs = np.stack([uv[:, 0], 1 - uv[:, 1]], -1).astype(np.float32)
    return _mesh.Mesh(vertices, np.asarray(tm.faces, np.int64), None, uvs)
