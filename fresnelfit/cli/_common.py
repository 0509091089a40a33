"""What the commands share: reading the input map, checking outputs and inputs before any
work, memory estimates, converting and writing maps, and the folders a command makes (removed
again, when still empty, if it fails)."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

_FORMATS = ("markdown", "csv", "json")
_LAYER_COUNT = {"latlong": 1, "cube": 6, "dual_paraboloid": 2, "sphere": 1, "hemisphere": 1}
# Copies of a map that writing it may hold at once (the host copy, float32 and layout copies,
# per-channel buffers, the codec's), for the memory estimates.
_WRITE_COPIES = 6


def _read_input(args):
    """The input map, read as the flags ask; io's hints are given in the CLI's own terms."""
    from .. import io

    try:
        return io.read_envmap(args.input, args.input_layout, nonfinite=args.nonfinite)
    except ValueError as e:
        text = str(e)
        if "pass nonfinite='clean'" not in text:
            raise
        raise ValueError(text.replace("pass nonfinite='clean'", "pass --nonfinite clean")) from e


# ---- checks before any work ------------------------------------------------------------------


def _check_study_memory(n_samples: int, flag: str = "--samples") -> None:
    from .._validate import check_memory

    # A lower bound: the study holds, per sample of a piece, its angle, the exact and model
    # reflectance, their difference and the relative error (float64 each) at once.
    check_memory(n_samples * 5 * 8, f"a study with {flag} {n_samples}", hint=f"lower {flag}")


def _texels(kind: str, shape: tuple[int, int]) -> int:
    return _LAYER_COUNT[kind] * shape[0] * shape[1]


def _shape_of(kind: str, resolution) -> tuple[int, int]:
    """``(H, W)`` of a ``kind`` map at ``resolution`` (an int N, or ``(H, W)`` for lat-long)."""
    from ..envmap import map_class
    from ..envmap.convert import _shape

    return _shape(map_class(kind), resolution)


def _resample_bytes(kind: str, shape, channels: int, supersample: int) -> int:
    """A lower bound on resampling into ``kind`` at ``shape`` (as envmap.convert estimates)."""
    texels = _texels(kind, shape)
    return texels * supersample**2 * (3 + channels) * 4 + texels * channels * 4


def _outputs(path: Path, kind: str, layout, channels: int, exposure) -> list[Path]:
    """The files writing a ``kind`` map to ``path`` makes (checked: nothing is written)."""
    from .._files import resolve_target
    from ..io.maps import _output_paths

    resolve_target(path)  # a folder, a device, a read-only file: said as such
    if path.suffix.lower() == ".png":
        if layout is not None:
            raise ValueError(f"--layout does not apply to the .png preview {path}")
        return [path]
    if exposure is not None:
        raise ValueError(f"--exposure applies to .png previews only; the output is {path}")
    return _output_paths(path, kind, layout, channels=channels)[1]


def _check_out_folder(out: Path, flag: str = "--out") -> None:
    """Refuse, before any work, an output folder that cannot be made or written: a symbolic link
    to nothing (itself or a folder on the way: making it would fail after the work), something
    that is not a folder, or a path through another user's link in a sticky shared folder."""
    from .._files import check_link_owners

    for p in (out, *out.parents):
        if p.is_symlink() and not p.exists():
            what = f"{flag} {out} is" if p == out else f"{flag} {out}: {p} is"
            raise FileNotFoundError(
                f"{what} a symbolic link to {os.readlink(p)}, which does not exist: make that "
                f"folder, or choose another {flag}"
            )
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{flag} {out} exists and is not a folder")
    check_link_owners(out)


def _check_outputs(*paths: Path | None) -> None:
    """Refuse, before any work, an output file that may not be written (resolve_target)."""
    from .._files import resolve_target

    for path in paths:
        if path is not None:
            resolve_target(path)


def _guard_inputs(args, outputs: list[Path]) -> list[Path]:
    """The input files of the command; raises if an output is one of them (unless --force)."""
    from .._files import check_not_inputs
    from ..io.maps import _input_paths

    inputs = _input_paths(args.input, args.input_layout)
    if not args.force:
        check_not_inputs(outputs, inputs)
    return [] if args.force else inputs


def _convert_map(src, kind: str, resolution: int | None, supersample: int):
    from .. import envmap

    cls = envmap.map_class(kind)
    if resolution is None:
        resolution = src.resolution[0]
    return envmap.resample(src, cls, resolution, supersample=supersample)


def _write_map(path: Path, m, layout, exposure) -> list[Path]:
    from .. import io

    if path.suffix.lower() == ".png":
        return [io.write_preview(path, m, exposure=exposure or 0.0)]
    return io.write_envmap(path, m, layout)


# Folders the running command made (removed again, when still empty, if it fails).
_MADE_DIRS: list[Path] = []


def _mkdir(folder: Path) -> None:
    """Make ``folder`` and any missing parents, remembering which ones this command made."""
    missing = []
    p = folder
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    folder.mkdir(parents=True, exist_ok=True)
    _MADE_DIRS.extend(reversed(missing))


def _remove_made_dirs() -> None:
    for d in reversed(_MADE_DIRS):
        with contextlib.suppress(OSError):
            d.rmdir()  # only if empty: never removes anything that was there
    _MADE_DIRS.clear()
