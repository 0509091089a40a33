"""Reading and writing environment maps: :func:`read_envmap` / :func:`write_envmap` (and their
plain-array forms), in any layout of :data:`~fresnelfit.io.LAYOUTS`, one file or a set of them,
OpenEXR or Radiance ``.hdr``."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .._files import atomic_path, transaction
from .._validate import check_finite_array
from ._common import (
    LayoutWarning,
    NegativeRadianceWarning,
    NonFinitePixelsWarning,
    _as_float_image,
    _as_path,
    _check_choice,
    _check_rotation,
)
from ._images import _read_any, _write_any
from ._open import open_regular
from .layouts import (
    _CROSS_GRID,
    _DEFAULT_LAYOUT,
    _FACE_LABELS,
    _HALVES,
    _LATLONG_GRIDS,
    _LAYERS,
    FACE_FILE_NAMES,
    LAYOUTS,
    _check_aspect,
    _check_layout,
    _cross_mask,
    _declared,
    _expand,
    _layout_from_aspect,
    _template,
    cube_from_cross,
    cube_from_openexr,
    cube_from_strip,
    cube_to_cross,
    cube_to_openexr,
    cube_to_strip,
    latlong_regrid,
)
from .openexr import (
    _DEFAULT_CHANNELS,
    _compression,
    _float_dtype,
    _tile_size,
)
from .radiance import _HDR_EXTENSIONS


class EnvmapArrays(NamedTuple):
    """An environment map as plain arrays, in fresnelfit's conventions.

    ``kind``: a map kind ("latlong", "cube", "dual_paraboloid", "sphere", "hemisphere");
    ``layers``: float32 ``[L, H, W, C]`` (1 layer, 6 cube faces in GL order, or the front and
    back paraboloid halves); ``rotation``: the map-to-world 3x3 rotation stored in the file, or
    ``None``; ``layout``: the file layout it was read from; ``convention``: the texel grid of a
    lat-long map's ``layers`` (``"fresnelfit"``, ``"mitsuba"`` or ``"openexr"``, see
    :class:`fresnelfit.envmap.LatLong`; ``"fresnelfit"`` for the other kinds).
    """

    kind: str
    layers: np.ndarray
    rotation: np.ndarray | None
    layout: str
    convention: str = "fresnelfit"


# ---- reading and writing environment maps ---------------------------------------------------


def _handle_pixels(path: Path, image: np.ndarray, nonfinite: str, mask=None) -> np.ndarray:
    """Reject or clean NaN/Inf pixels; warn about negative values."""
    region = image if mask is None else image[mask]
    bad = ~np.isfinite(region)
    if bad.any():
        full = ~np.isfinite(image) if mask is None else (~np.isfinite(image)) & mask[..., None]
        idx = tuple(int(i) for i in np.argwhere(full)[0])
        where = f"first at (row {idx[0]}, column {idx[1]}, channel {idx[2]}): {image[idx]}"
        if nonfinite == "raise":
            raise ValueError(
                f"{path}: {int(bad.sum())} NaN or Inf pixel values, {where}; pass "
                "nonfinite='clean' to replace them with 0"
            )
        warnings.warn(
            f"{path}: replaced {int(bad.sum())} NaN or Inf pixel values with 0, {where}",
            NonFinitePixelsWarning,
            stacklevel=4,
        )
        image = np.where(full, np.float32(0), image)
        region = image if mask is None else image[mask]
    neg = region < 0
    if neg.any():
        warnings.warn(
            f"{path}: {int(neg.sum())} negative pixel values (minimum {float(region.min()):.6g});"
            " kept as they are",
            NegativeRadianceWarning,
            stacklevel=4,
        )
    return image


def _check_templates(layout, path, face_t, half_t) -> None:
    """The multi-file layouts need their placeholder in the path."""
    if layout == "cube_faces" and not face_t:
        raise ValueError(
            f"layout 'cube_faces' needs a path with {{face}} (px, nx, ...); got {path}"
        )
    if layout == "dual_paraboloid" and not half_t:
        raise ValueError(
            f"layout 'dual_paraboloid' needs a path with {{half}} (front, back); got {path}"
        )


def _check_convention(convention) -> None:
    if convention is not None:
        _check_choice(convention, "convention", _LATLONG_GRIDS)


def _file_convention(path: Path, attrs: dict) -> str | None:
    """The ``fresnelfit_convention`` a file records (the written map's grid), or None."""
    value = attrs.get("fresnelfit_convention")
    if value is None:
        return None
    if value not in _LATLONG_GRIDS:
        raise ValueError(
            f"{path}: bad fresnelfit_convention attribute {value!r} (one of "
            f"{sorted(_LATLONG_GRIDS)})"
        )
    return value


def read_envmap_arrays(
    path,
    layout: str | None = None,
    *,
    nonfinite: str = "raise",
    channels=None,
    convention: str | None = None,
) -> EnvmapArrays:
    """Read an environment map into plain arrays in fresnelfit's conventions (a lat-long
    map's texel grid: ``convention``).

    See :func:`read_envmap` for the arguments; returns :class:`EnvmapArrays`.
    """
    return _read_arrays(path, layout, nonfinite, channels, convention, open_regular)


def _read_arrays(path, layout, nonfinite, channels, convention, open_file) -> EnvmapArrays:
    """:func:`read_envmap_arrays`, each file read from the one binary file ``open_file(p)``
    gives for it (:func:`fresnelfit.io.dataset.read` hands over the files it opened)."""
    path = _as_path(path)
    _check_layout(layout)
    _check_choice(nonfinite, "nonfinite", ("raise", "clean"))
    _check_convention(convention)
    face_t, half_t = _template(path, "face"), _template(path, "half")
    if face_t and half_t:
        raise ValueError(f"path must not hold both {{face}} and {{half}}; got {path}")
    if layout is None:
        layout = "cube_faces" if face_t else "dual_paraboloid" if half_t else None
    _check_templates(layout, path, face_t, half_t)
    if layout in ("cube_faces", "dual_paraboloid"):
        key, names, template = (
            ("face", FACE_FILE_NAMES, face_t)
            if layout == "cube_faces"
            else ("half", _HALVES, half_t)
        )
        files = [_expand(template, key, nm) for nm in names]
        missing = [str(p) for p in files if not p.exists()]
        if missing:
            raise FileNotFoundError(
                f"layout {layout!r} needs {len(files)} files; missing: {', '.join(missing)}"
            )
        layers, rotation = [], None
        for p in files:
            image, attrs, _ = _read_any(p, channels, open_file)
            _check_aspect(p, layout, image.shape)
            layers.append(_handle_pixels(p, image, nonfinite))
            if rotation is None:
                rotation = attrs.get("fresnelfit_rotation")
        shapes = {a.shape for a in layers}
        if len(shapes) != 1:
            raise ValueError(
                f"the {len(files)} files of {template} differ in shape: "
                + ", ".join(f"{p.name} {a.shape}" for p, a in zip(files, layers, strict=True))
            )
        _check_kind_convention(path, LAYOUTS[layout], convention)
        return EnvmapArrays(LAYOUTS[layout], np.stack(layers), rotation, layout)

    image, attrs, _ = _read_any(path, channels, open_file)
    declared = _declared(attrs)
    if layout is None:
        layout = declared or _layout_from_aspect(path, image.shape)
        if layout in ("cube_faces", "dual_paraboloid"):
            raise ValueError(
                f"{path}: the file is one {'face' if layout == 'cube_faces' else 'half'} of a "
                f"{layout!r} map; read it with a path holding "
                f"{{{'face' if layout == 'cube_faces' else 'half'}}}"
            )
    elif declared is not None and declared != layout:
        warnings.warn(
            f"{path}: the header declares layout {declared!r} but layout={layout!r} was "
            "asked for; reading it as asked",
            LayoutWarning,
            stacklevel=3,
        )
    _check_aspect(path, layout, image.shape, declared=layout == declared)
    _check_kind_convention(path, LAYOUTS[layout], convention)
    rotation = attrs.get("fresnelfit_rotation")
    h = image.shape[0]
    if layout in ("cube_vcross", "cube_hcross"):
        kind = "vertical" if layout == "cube_vcross" else "horizontal"
        mask = _cross_mask(kind, h // _CROSS_GRID[kind][0])
        image = _handle_pixels(path, image, nonfinite, mask)
        layers = cube_from_cross(image, kind)
    else:
        image = _handle_pixels(path, image, nonfinite)
        if LAYOUTS[layout] == "latlong":
            # The map's grid: as asked, else the one the file records, else fresnelfit's.  The
            # pixels' grid: OpenEXR's in its layout, else the recorded one, else (a file that
            # declares none) the map's: its pixels are taken as they are.
            recorded = _file_convention(path, attrs)
            target = convention or recorded or "fresnelfit"
            source = "openexr" if layout == "openexr_latlong" else recorded or target
            layers = latlong_regrid(image, source, target)[None]
            return EnvmapArrays("latlong", np.ascontiguousarray(layers), rotation, layout, target)
        if layout == "openexr_cube":
            layers = cube_from_openexr(image)
        elif layout == "cube_strip":
            layers = cube_from_strip(image)
        else:
            layers = image[None]
    return EnvmapArrays(LAYOUTS[layout], np.ascontiguousarray(layers), rotation, layout)


def _check_kind_convention(path: Path, kind: str, convention) -> None:
    if convention not in (None, "fresnelfit") and kind != "latlong":
        raise ValueError(
            f"{path}: convention={convention!r} applies to lat-long maps only; the file holds a "
            f"{kind} map"
        )


def _envmap():
    try:
        from .. import envmap
    except ImportError as e:  # pragma: no cover - only while fresnelfit.envmap is missing
        raise ImportError("reading and writing map objects needs fresnelfit.envmap") from e
    return envmap


def read_envmap(
    path,
    layout: str | None = None,
    *,
    nonfinite: str = "raise",
    channels=None,
    convention: str | None = None,
):
    """Read an environment map from an OpenEXR or Radiance ``.hdr`` file (or several).

    ``layout``: one of :data:`LAYOUTS` (see :mod:`fresnelfit.io`), or ``None`` to take it from
    the header (``fresnelfit_layout``, or OpenEXR's ``envmap`` attribute, read in OpenEXR's
    conventions), a ``{face}``/``{half}`` placeholder in ``path``, or the aspect ratio
    (2:1 latlong, 1:6 cube_strip, 3:4 cube_vcross, 4:3 cube_hcross).  An explicit layout that
    contradicts the header is followed, with a :class:`LayoutWarning`.

    ``nonfinite``: "raise" (default) rejects NaN or Inf pixels with a ``ValueError`` naming
    the count and the first; "clean" replaces them with 0 and warns
    (:class:`NonFinitePixelsWarning`).  Negative values are kept and reported with a
    :class:`NegativeRadianceWarning` (count and minimum).  ``channels``: OpenEXR channels to
    read (see :func:`read_exr`).  A rotation stored by :func:`write_envmap` is restored.

    ``convention``: the texel grid of a lat-long map (:class:`fresnelfit.envmap.LatLong`'s
    ``"fresnelfit"``, ``"mitsuba"`` or ``"openexr"``).  A file whose header declares its grid
    (OpenEXR's ``envmap`` attribute: OpenEXR's; a ``fresnelfit_convention`` attribute, written
    by :func:`write_envmap`: that one) is read natively when it is the one asked for, and
    resampled into it (linear interpolation along each axis whose grid differs) otherwise; so
    ``convention="openexr"`` gives an OpenEXR lat-long file's pixels unchanged, and the default
    (None) gives the recorded grid or, for OpenEXR's files, fresnelfit's as before.  A file
    that declares no grid (e.g. a 2:1 ``.hdr``) is taken as it is, in the grid asked for: a
    lat-long image made for Mitsuba 3 reads natively with ``convention="mitsuba"`` (to take
    an OpenEXR-declared file's pixels as Mitsuba would, pass ``layout="latlong"`` too).  A
    convention other than None or "fresnelfit" for another kind raises ``ValueError``.

    Returns a :mod:`fresnelfit.envmap` map (``LatLong``, ``CubeMap``, ``DualParaboloid``,
    ``SphereMap`` or ``Hemisphere``).
    """
    data = read_envmap_arrays(
        path, layout, nonfinite=nonfinite, channels=channels, convention=convention
    )
    return _build_map(data.kind, data.layers, data.rotation, data.convention)


def _build_map(kind: str, layers: np.ndarray, rotation, convention: str = "fresnelfit"):
    envmap = _envmap()
    cls = envmap.map_class(kind)
    if kind == "cube":
        return cls(layers, rotation=rotation)
    if kind == "dual_paraboloid":
        return cls(layers[0], layers[1], rotation=rotation)
    if kind == "latlong":
        return cls(layers[0], rotation=rotation, convention=convention)
    return cls(layers[0], rotation=rotation)


def _map_arrays(m) -> tuple[str, np.ndarray, np.ndarray | None]:
    envmap = _envmap()
    if not isinstance(m, envmap.AbstractEnvMap):
        raise TypeError(
            f"envmap must be a fresnelfit.envmap map (LatLong, CubeMap, ...); got "
            f"{type(m).__name__}"
        )
    layers = np.asarray(m.levels[0], dtype=np.float32)
    rotation = np.asarray(m.rotation, dtype=np.float32)
    if np.array_equal(rotation, np.eye(3, dtype=np.float32)):
        rotation = None
    return type(m).kind, layers, rotation


def _write_opts(dtype, compression, tiled, tile_size) -> dict:
    _float_dtype(dtype)
    _compression(compression)
    _tile_size(tiled, tile_size)
    return {"dtype": dtype, "compression": compression, "tiled": tiled, "tile_size": tile_size}


def write_envmap_arrays(
    path,
    kind: str,
    layers,
    layout: str | None = None,
    *,
    rotation=None,
    dtype="float32",
    compression="zip",
    tiled: bool = False,
    tile_size: int | tuple[int, int] = 64,
    convention: str | None = None,
) -> list[Path]:
    """Write a map given as arrays (``kind``, ``layers [L, H, W, C]``, a lat-long map's grid
    ``convention``, None for fresnelfit's); see :func:`write_envmap`."""
    path = _as_path(path)
    _check_choice(kind, "kind", _LAYERS)
    _check_layout(layout)
    _check_convention(convention)
    if convention not in (None, "fresnelfit") and kind != "latlong":
        raise ValueError(f"convention applies to latlong maps only; got {convention!r} for {kind}")
    a = _as_float_image(layers, "layers", ndim=(4,))
    if a.shape[0] != _LAYERS[kind]:
        raise ValueError(
            f"layers of a {kind} map must have {_LAYERS[kind]} layer(s); got shape {a.shape}"
        )
    if kind != "latlong" and a.shape[1] != a.shape[2]:
        raise ValueError(f"layers of a {kind} map must be square; got shape {a.shape}")
    a = a.astype(np.float32)
    check_finite_array(
        a, "environment-map files must be finite", index="(layer, row, column, channel)"
    )
    opts = _write_opts(dtype, compression, tiled, tile_size)
    nch = a.shape[-1]
    if nch not in _DEFAULT_CHANNELS:
        # Names that OpenEXR's readers (and read_exr's default order) keep in this order.
        opts["channels"] = [f"C{k:0{len(str(nch - 1))}d}" for k in range(nch)]
    if rotation is not None:
        rotation = _check_rotation(rotation)
    layout, paths = _output_paths(path, kind, layout, channels=nch)
    base: dict[str, Any] = {}
    if rotation is not None:
        base["fresnelfit_rotation"] = rotation
    grid = convention or "fresnelfit"
    if grid != "fresnelfit":
        base["fresnelfit_convention"] = grid
    files: list[tuple[Path, Any, dict]] = []
    if layout == "cube_faces":
        for k, p in enumerate(paths):
            attrs = dict(base, fresnelfit_layout=layout, fresnelfit_face=_FACE_LABELS[k])
            files.append((p, a[k], attrs))
    elif layout == "dual_paraboloid":
        for k, p in enumerate(paths):
            attrs = dict(base, fresnelfit_layout=layout, fresnelfit_half=_HALVES[k])
            files.append((p, a[k], attrs))
    elif layout == "openexr_latlong":
        files.append((path, latlong_regrid(a[0], grid, "openexr"), dict(base, envmap="latlong")))
    elif layout == "openexr_cube":
        files.append((path, cube_to_openexr(a), dict(base, envmap="cube")))
    else:
        if layout == "cube_strip":
            image = cube_to_strip(a)
        elif layout in ("cube_vcross", "cube_hcross"):
            image = cube_to_cross(a, "vertical" if layout == "cube_vcross" else "horizontal")
        else:
            image = a[0]
        attrs = dict(base, fresnelfit_layout=layout)
        if grid == "openexr" and path.suffix.lower() == ".exr":
            attrs["envmap"] = "latlong"  # the pixels are in OpenEXR's grid: say so, natively
        files.append((path, image, attrs))
    # All files go to temporary names first and are renamed only when every one was written
    # (inside a caller's transaction, when the caller's whole group was).
    with transaction():
        for p, image, attrs in files:
            with atomic_path(p) as tmp:
                _write_any(tmp, p, image, attrs, opts)
    return [p for p, _, _ in files]


def _output_paths(
    path, kind: str, layout: str | None = None, *, channels: int | None = None
) -> tuple[str, list[Path]]:
    """The layout :func:`write_envmap` uses for a ``kind`` map at ``path``, and the files it
    writes; raises (writing nothing) for every problem it can see before any pixel is made:
    a layout of another kind, a missing or misplaced ``{face}``/``{half}``, an unknown file
    type, OpenEXR's layouts in a ``.hdr`` file, ``channels`` a ``.hdr`` cannot store, a
    folder that does not exist, an output that may not be replaced (read-only, a folder)."""
    from .._files import resolve_target

    path = _as_path(path)
    _check_choice(kind, "kind", _LAYERS)
    _check_layout(layout)
    face_t, half_t = _template(path, "face"), _template(path, "half")
    if face_t and half_t:
        raise ValueError(f"path must not hold both {{face}} and {{half}}; got {path}")
    if layout is None:
        layout = _DEFAULT_LAYOUT[kind]
        if kind == "cube" and face_t:
            layout = "cube_faces"
    if LAYOUTS[layout] != kind:
        raise ValueError(
            f"layout {layout!r} stores a {LAYOUTS[layout]} map; got a {kind} map (convert it "
            f"with fresnelfit.envmap.resample(map, {LAYOUTS[layout]!r}, resolution) first)"
        )
    _check_templates(layout, path, face_t, half_t)
    if layout not in ("cube_faces", "dual_paraboloid") and (face_t or half_t):
        raise ValueError(f"layout {layout!r} writes one file; path must not hold {{face}}/{{half}}")
    if layout == "cube_faces":
        paths = [_expand(face_t, "face", nm) for nm in FACE_FILE_NAMES]
    elif layout == "dual_paraboloid":
        paths = [_expand(half_t, "half", nm) for nm in _HALVES]
    else:
        paths = [path]
    for p in paths:
        resolve_target(p)  # a folder, a device, a read-only file: said as such
        suffix = p.suffix.lower()
        if suffix not in (".exr", *_HDR_EXTENSIONS):
            raise ValueError(f"cannot write {p}: unknown file type {p.suffix!r} (use .exr or .hdr)")
        if suffix in _HDR_EXTENSIONS and layout.startswith("openexr_"):
            raise ValueError(f"cannot write {p}: OpenEXR's envmap layouts need an .exr file")
        if suffix in _HDR_EXTENSIONS and channels is not None and channels not in (1, 3):
            raise ValueError(
                f"cannot write {p}: .hdr stores 1 or 3 channels; the map has {channels} (use an "
                ".exr file)"
            )
    return layout, paths


def _input_paths(path, layout: str | None = None) -> list[Path]:
    """The files :func:`read_envmap` reads for ``path`` and ``layout`` (six for ``{face}``,
    two for ``{half}``, else ``path``)."""
    path = _as_path(path)
    _check_layout(layout)
    face_t, half_t = _template(path, "face"), _template(path, "half")
    if face_t and layout in (None, "cube_faces"):
        return [_expand(face_t, "face", nm) for nm in FACE_FILE_NAMES]
    if half_t and layout in (None, "dual_paraboloid"):
        return [_expand(half_t, "half", nm) for nm in _HALVES]
    return [path]


def write_envmap(
    path,
    envmap,
    layout: str | None = None,
    *,
    dtype="float32",
    compression="zip",
    tiled: bool = False,
    tile_size: int | tuple[int, int] = 64,
) -> list[Path]:
    """Write a :mod:`fresnelfit.envmap` map to ``path`` (.exr, or .hdr for 1 or 3 channels).

    ``layout``: one of :data:`LAYOUTS` that stores the map's kind (see :mod:`fresnelfit.io`);
    by default ``latlong``, ``cube_strip`` (``cube_faces`` for a path with ``{face}``),
    ``dual_paraboloid`` (the path needs ``{half}``), ``sphere`` or ``hemisphere``.  Level 0 is
    written; a rotation other than the identity is stored in a ``fresnelfit_rotation``
    attribute.  ``dtype``, ``compression``, ``tiled``, ``tile_size``: as :func:`write_exr`.
    Multi-file layouts are written all or nothing.  Returns the paths written.

    A ``LatLong`` in another grid convention than fresnelfit's records it in a
    ``fresnelfit_convention`` attribute, so :func:`read_envmap` restores it; layout
    ``latlong`` stores its pixels as they are (an ``"openexr"`` map in an ``.exr`` also gets
    OpenEXR's own ``envmap`` = ``ENVMAP_LATLONG`` attribute), ``openexr_latlong`` resamples
    them into OpenEXR's grid (none for an ``"openexr"`` map).
    """
    kind, layers, rotation = _map_arrays(envmap)
    return write_envmap_arrays(
        path,
        kind,
        layers,
        layout,
        rotation=rotation,
        dtype=dtype,
        compression=compression,
        tiled=tiled,
        tile_size=tile_size,
        convention=getattr(envmap, "convention", None),
    )
