"""Environment-map layouts: the layout names, the cube-face and cross tables, and the exact
and OpenEXR-convention array conversions between file images and fresnelfit's map arrays.

The layouts and OpenEXR's conventions are described in :mod:`fresnelfit.io`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._common import _as_float_image, _check_choice

# ---- layouts --------------------------------------------------------------------------------

#: Layout name -> the map kind it stores (a name of :data:`fresnelfit.envmap.KINDS`).
LAYOUTS: dict[str, str] = {
    "latlong": "latlong",
    "openexr_latlong": "latlong",
    "cube_strip": "cube",
    "cube_vcross": "cube",
    "cube_hcross": "cube",
    "cube_faces": "cube",
    "openexr_cube": "cube",
    "dual_paraboloid": "dual_paraboloid",
    "sphere": "sphere",
    "hemisphere": "hemisphere",
}

_DEFAULT_LAYOUT = {
    "latlong": "latlong",
    "cube": "cube_strip",
    "dual_paraboloid": "dual_paraboloid",
    "sphere": "sphere",
    "hemisphere": "hemisphere",
}

_LAYERS = {"latlong": 1, "cube": 6, "dual_paraboloid": 2, "sphere": 1, "hemisphere": 1}

#: File-name parts of the six faces for ``layout="cube_faces"`` (GL order).
FACE_FILE_NAMES = ("px", "nx", "py", "ny", "pz", "nz")
_FACE_LABELS = ("+X", "-X", "+Y", "-Y", "+Z", "-Z")
_HALVES = ("front", "back")

#: Cross layouts: face index (GL order) -> (cell row, cell column, rotated by 180 degrees).
#: Faces are fresnelfit's (GL) faces, unflipped, so every edge shared in the cross is an edge
#: of the cube: e.g. -X's right column meets +Z's left column, +Y's bottom row meets +Z's top
#: row.  In the vertical cross -Z hangs below -Y and is turned 180 degrees so that its edge
#: meets -Y's bottom row.
CROSS_CELLS: dict[str, dict[int, tuple[int, int, bool]]] = {
    "vertical": {
        2: (0, 1, False),
        1: (1, 0, False),
        4: (1, 1, False),
        0: (1, 2, False),
        3: (2, 1, False),
        5: (3, 1, True),
    },
    "horizontal": {
        2: (0, 1, False),
        1: (1, 0, False),
        4: (1, 1, False),
        0: (1, 2, False),
        5: (1, 3, False),
        3: (2, 1, False),
    },
}
_CROSS_GRID = {"vertical": (4, 3), "horizontal": (3, 4)}  # cells (rows, columns)


def _check_layout(layout) -> None:
    if layout is not None and (not isinstance(layout, str) or layout not in LAYOUTS):
        raise ValueError(f"layout must be None or one of {sorted(LAYOUTS)}; got {layout!r}")


# ---- array conversions: OpenEXR's conventions <-> fresnelfit's -------------------------------


def _interp_axis(x: np.ndarray, pos: np.ndarray, axis: int, *, period: int | None = None):
    """Linear interpolation of ``x`` along ``axis`` at fractional indices ``pos``.

    Without ``period`` the indices are clamped to ``[0, n - 1]``; with it they wrap.
    """
    n = x.shape[axis]
    pos = np.asarray(pos, dtype=np.float64)
    if period is None:
        pos = np.clip(pos, 0, n - 1)
    i0 = np.floor(pos).astype(np.int64)
    w = pos - i0
    if period is None:
        i0 = np.minimum(i0, n - 2) if n > 1 else np.zeros_like(i0)
        w = pos - i0
        i1 = np.minimum(i0 + 1, n - 1)
    else:
        i0, i1 = i0 % period, (i0 + 1) % period
    shape = [1] * x.ndim
    shape[axis] = len(pos)
    w = w.reshape(shape)
    a = np.take(x, i0, axis=axis).astype(np.float64)
    b = np.take(x, i1, axis=axis).astype(np.float64)
    return a * (1 - w) + b * w


def _openexr_positions(n: int) -> np.ndarray:
    """OpenEXR's pixel positions along an axis of ``n`` pixels as fractions of the axis:
    ``k / (n - 1)``, and ``1/2`` for a single pixel (``ImfEnvmap.cpp``: latitude and longitude
    0, or the face centre, when the data window is one pixel wide)."""
    return np.full(1, 0.5) if n == 1 else np.arange(n) / (n - 1)


def latlong_from_openexr(image) -> np.ndarray:
    """An OpenEXR lat-long image (``ENVMAP_LATLONG``) -> fresnelfit's ``LatLong`` image.

    Same size and orientation; OpenEXR's column ``x`` sits at ``u = x / (W - 1)`` and row ``y``
    at ``v = y / (H - 1)`` (on the seam and the poles; a single row is the equator and a single
    column ``u = 1/2``), fresnelfit's at ``(j + 1/2) / W`` and ``(i + 1/2) / H``: resampled by
    linear interpolation along each axis.  Any ``H x W`` (the usual ``2N x N`` included).
    """
    a = _as_float_image(image, "image")
    h, w = a.shape[:2]
    rows = (np.arange(h) + 0.5) / h * (h - 1)
    cols = (np.arange(w) + 0.5) / w * (w - 1)
    out = _interp_axis(_interp_axis(a, rows, 0), cols, 1)
    return out.astype(np.float32)


def latlong_to_openexr(image) -> np.ndarray:
    """fresnelfit's ``LatLong`` image -> OpenEXR's lat-long convention (same size).

    Linear interpolation, wrapping around in longitude; OpenEXR's pole rows (first and last)
    are the mean of fresnelfit's first and last rows, so they are constant, as a pole is one
    direction.  The first and last columns (both on the seam) are equal.  A one-row image is
    OpenEXR's equator and a one-column image its ``u = 1/2`` meridian.
    """
    a = _as_float_image(image, "image")
    h, w = a.shape[:2]
    cols = _openexr_positions(w) * w - 0.5
    if w > 1:
        cols[-1] = cols[0]  # the seam: exactly equal columns
    rows = _openexr_positions(h) * h - 0.5
    out = _interp_axis(_interp_axis(a, cols, 1, period=w), rows, 0)
    if h > 1:
        out[0] = a[0].astype(np.float64).mean(axis=0)
        out[-1] = a[-1].astype(np.float64).mean(axis=0)
    return out.astype(np.float32)


#: Lat-long texel grids (``fresnelfit.envmap.LatLong``'s conventions): (columns, rows), each
#: "centred" (half-texel offsets) or "nodal" (on the poles; OpenEXR's columns on the seam).
_LATLONG_GRIDS = {
    "fresnelfit": ("centred", "centred"),
    "mitsuba": ("centred", "nodal"),
    "openexr": ("nodal", "nodal"),
}


def _regrid_axis(a: np.ndarray, axis: int, src: str, dst: str) -> np.ndarray:
    """Linear interpolation of a lat-long image along one axis from one grid to the other
    (``axis`` 1: columns, periodic; 0: rows, clamped, a pole row the mean of the row next to
    it, as :func:`latlong_to_openexr` makes them)."""
    n = a.shape[axis]
    if src == dst:
        return a.astype(np.float64)
    if dst == "nodal":  # centred -> nodal: positions k / (n - 1), as texel indices k' + 1/2
        pos = _openexr_positions(n) * n - 0.5
        if axis == 1:
            if n > 1:
                pos[-1] = pos[0]  # the seam: exactly equal columns
            return _interp_axis(a, pos, 1, period=n)
        out = _interp_axis(a, pos, 0)
        if n > 1:
            out[0] = a[0].astype(np.float64).mean(axis=0)
            out[-1] = a[-1].astype(np.float64).mean(axis=0)
        return out
    pos = (np.arange(n) + 0.5) / n * (n - 1)  # nodal -> centred: clamped, no wrap needed
    return _interp_axis(a, pos, axis)


def latlong_regrid(image, src: str, dst: str) -> np.ndarray:
    """A lat-long image from one texel grid to another (same size and orientation).

    ``src``/``dst``: ``"fresnelfit"`` (half-texel centres), ``"mitsuba"`` (rows on the poles) or
    ``"openexr"`` (rows on the poles, columns on the seam), as
    :class:`fresnelfit.envmap.LatLong`'s ``convention``.  Each axis whose grid differs is
    resampled by linear interpolation; fresnelfit <-> openexr is :func:`latlong_from_openexr`
    / :func:`latlong_to_openexr`; the same grid is an exact copy.
    """
    _check_choice(src, "src", _LATLONG_GRIDS)
    _check_choice(dst, "dst", _LATLONG_GRIDS)
    a = _as_float_image(image, "image")
    if (src, dst) == ("openexr", "fresnelfit"):
        return latlong_from_openexr(a)
    if (src, dst) == ("fresnelfit", "openexr"):
        return latlong_to_openexr(a)
    if src == dst:
        return a.astype(np.float32)
    (sc, sr), (dc, dr) = _LATLONG_GRIDS[src], _LATLONG_GRIDS[dst]
    out = _regrid_axis(_regrid_axis(a, 1, sc, dc), 0, sr, dr)
    return out.astype(np.float32)


# GL face table: direction = MA[k] + sc * SC[k] + tc * TC[k] for face k, (sc, tc) in [-1, 1].
_GL_MA = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
_GL_SC = np.array([[0, 0, -1], [0, 0, 1], [1, 0, 0], [1, 0, 0], [1, 0, 0], [-1, 0, 0]], float)
_GL_TC = np.array([[0, -1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1], [0, -1, 0], [0, -1, 0]], float)
# OpenEXR's faces are GL's mirrored: columns reversed (+-X, +-Z) or rows reversed (+-Y).
_EXR_FLIP_AXIS = (1, 1, 0, 0, 1, 1)  # axis of the face array ([rows, cols, C]) that is reversed


def _check_cube(faces: np.ndarray, name: str) -> None:
    if faces.ndim != 4 or faces.shape[0] != 6 or faces.shape[1] != faces.shape[2]:
        raise ValueError(f"{name} must be [6, N, N, C] (GL face order); got shape {faces.shape}")


def cube_from_openexr(strip) -> np.ndarray:
    """An OpenEXR cube image (``ENVMAP_CUBE``, ``[6N, N, C]``) -> GL faces ``[6, N, N, C]``.

    Each OpenEXR face is mirrored into GL orientation (see :mod:`fresnelfit.io`) and
    resampled from OpenEXR's edge-centred pixel grid (``k / (N - 1)``) onto the half-texel grid
    (``(j + 1/2) / N``) by linear interpolation; every GL texel centre lies inside its face, so
    no texel of a neighbouring face is needed.
    """
    a = _as_float_image(strip, "strip")
    h, w = a.shape[:2]
    if h != 6 * w:
        raise ValueError(f"strip must be N wide and 6N tall; got {w} x {h}")
    n = w
    pos = (np.arange(n) + 0.5) / n * (n - 1)
    out = np.empty((6, n, n, a.shape[-1]), np.float32)
    for k in range(6):
        face = np.flip(a[k * n : (k + 1) * n], axis=_EXR_FLIP_AXIS[k])
        out[k] = _interp_axis(_interp_axis(face, pos, 0), pos, 1)
    return out


def cube_to_openexr(faces) -> np.ndarray:
    """GL faces ``[6, N, N, C]`` -> an OpenEXR cube image ``[6N, N, C]`` (``ENVMAP_CUBE``).

    Each face is mirrored into OpenEXR's orientation and interpolated linearly at OpenEXR's
    edge-centred positions ``k / (N - 1)``.  Those on a face edge lie half a texel beyond the
    outermost texel centres: each face's own estimate there (its edge texels, interpolated
    along the edge) is averaged with that of the face across the edge (and of the third face
    at a cube corner), so the pixels that faces share come out exactly equal, as OpenEXR's
    layout has them.  The result is the map's seamless bilinear lookup
    (:meth:`fresnelfit.envmap.CubeMap.sample`) at OpenEXR's pixel directions.
    """
    f = _as_float_image(faces, "faces", ndim=(4,))
    _check_cube(f, "faces")
    n = f.shape[1]
    if n == 1:
        # OpenEXR's one pixel per face is at the face centre, as fresnelfit's one texel is.
        return f.reshape(6, 1, f.shape[-1]).astype(np.float32)
    pos = np.arange(n) / (n - 1) * n - 0.5  # texel index of s = k / (N - 1), clamped at edges
    own = np.stack([_interp_axis(_interp_axis(f[k], pos, 0), pos, 1) for k in range(6)])
    # Points on face edges, keyed by their (unnormalised) direction on the cube's surface,
    # whose components are -1 + 2 m / (N - 1) for integers m in [0, N - 1].
    r, c = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    edge = (r == 0) | (r == n - 1) | (c == 0) | (c == n - 1)
    k_idx, r_idx, c_idx = (
        np.repeat(np.arange(6), edge.sum()),
        np.tile(r[edge], 6),
        np.tile(c[edge], 6),
    )
    sc, tc = 2 * c_idx / (n - 1) - 1, 2 * r_idx / (n - 1) - 1
    d = _GL_MA[k_idx] + sc[:, None] * _GL_SC[k_idx] + tc[:, None] * _GL_TC[k_idx]
    m = np.rint((d + 1) * (n - 1) / 2).astype(np.int64)
    key = (m[:, 0] * n + m[:, 1]) * n + m[:, 2]
    _, group = np.unique(key, return_inverse=True)
    group = group.ravel()
    vals = own[k_idx, r_idx, c_idx]
    sums = np.zeros((group.max() + 1, vals.shape[-1]))
    np.add.at(sums, group, vals)
    counts = np.bincount(group)[:, None]
    own[k_idx, r_idx, c_idx] = sums[group] / counts[group]
    out = np.empty((6 * n, n, f.shape[-1]), np.float32)
    for k in range(6):
        out[k * n : (k + 1) * n] = np.flip(own[k], axis=_EXR_FLIP_AXIS[k])
    return out


def cube_to_strip(faces) -> np.ndarray:
    """GL faces ``[6, N, N, C]`` -> a ``[6N, N, C]`` strip, +X at the top (exact, unflipped)."""
    f = _as_float_image(faces, "faces", ndim=(4,))
    _check_cube(f, "faces")
    return f.reshape(6 * f.shape[1], f.shape[2], f.shape[3]).copy()


def cube_from_strip(strip) -> np.ndarray:
    """A ``[6N, N, C]`` strip of GL faces -> ``[6, N, N, C]`` (exact)."""
    a = _as_float_image(strip, "strip")
    h, w = a.shape[:2]
    if h != 6 * w:
        raise ValueError(f"strip must be N wide and 6N tall; got {w} x {h}")
    return a.reshape(6, w, w, a.shape[-1]).copy()


def _check_cross_kind(kind) -> None:
    _check_choice(kind, "kind", CROSS_CELLS)


def cube_to_cross(faces, kind: str = "vertical") -> np.ndarray:
    """GL faces ``[6, N, N, C]`` -> a cross image; unused cells are 0 (exact).

    ``kind="vertical"``: ``[4N, 3N, C]`` (+Y above +Z; -X, +Z, +X in the second row; -Y below
    +Z, and -Z below -Y turned 180 degrees); ``"horizontal"``: ``[3N, 4N, C]`` (-X, +Z, +X, -Z
    in the middle row, +Y above and -Y below +Z).  See :data:`CROSS_CELLS`.
    """
    _check_cross_kind(kind)
    f = _as_float_image(faces, "faces", ndim=(4,))
    _check_cube(f, "faces")
    n = f.shape[1]
    rows, cols = _CROSS_GRID[kind]
    out = np.zeros((rows * n, cols * n, f.shape[-1]), f.dtype)
    for k, (r, c, rot) in CROSS_CELLS[kind].items():
        out[r * n : (r + 1) * n, c * n : (c + 1) * n] = f[k, ::-1, ::-1] if rot else f[k]
    return out


def cube_from_cross(image, kind: str = "vertical") -> np.ndarray:
    """A cross image (see :func:`cube_to_cross`) -> GL faces ``[6, N, N, C]`` (exact)."""
    _check_cross_kind(kind)
    a = _as_float_image(image, "image")
    rows, cols = _CROSS_GRID[kind]
    h, w = a.shape[:2]
    if h % rows or w % cols or h // rows != w // cols:
        raise ValueError(f"a {kind} cross must be {cols}N wide and {rows}N tall; got {w} x {h}")
    n = h // rows
    out = np.empty((6, n, n, a.shape[-1]), a.dtype)
    for k, (r, c, rot) in CROSS_CELLS[kind].items():
        cell = a[r * n : (r + 1) * n, c * n : (c + 1) * n]
        out[k] = cell[::-1, ::-1] if rot else cell
    return out


def _cross_mask(kind: str, n: int) -> np.ndarray:
    rows, cols = _CROSS_GRID[kind]
    mask = np.zeros((rows * n, cols * n), bool)
    for r, c, _ in CROSS_CELLS[kind].values():
        mask[r * n : (r + 1) * n, c * n : (c + 1) * n] = True
    return mask


# ---- reading and writing environment maps ---------------------------------------------------

_ASPECTS = "2:1 -> latlong, 1:6 -> cube_strip, 3:4 -> cube_vcross, 4:3 -> cube_hcross"


def _layout_from_aspect(path: Path, shape: tuple[int, ...]) -> str:
    h, w = shape[:2]
    if w == 2 * h:
        return "latlong"
    if h == 6 * w:
        return "cube_strip"
    if 4 * w == 3 * h:
        return "cube_vcross"
    if 3 * w == 4 * h:
        return "cube_hcross"
    extra = (
        "; a square image may be a sphere map, a hemisphere or a paraboloid half: pass "
        "layout='sphere' or 'hemisphere', or a path with {half} for 'dual_paraboloid'"
        if w == h
        else ""
    )
    raise ValueError(
        f"{path}: cannot infer the environment-map layout of a {w} x {h} image: the header has "
        f"no 'envmap' or 'fresnelfit_layout' attribute and the aspect ratio fits none of "
        f"{_ASPECTS}{extra}; pass layout=... (one of {sorted(LAYOUTS)})"
    )


def _check_aspect(path: Path, layout: str, shape: tuple[int, ...], declared: bool = False) -> None:
    """Raise unless a ``W x H`` image can hold ``layout``.

    A lat-long image may have any size when the file's header declares it (fresnelfit writes
    every LatLong, e.g. the 1 x 3 last level of a chain of a 3 x 6 map, and OpenEXR's envmap
    attribute allows any size); read without that declaration it must be 2:1, so that another
    layout is not mistaken for one.
    """
    h, w = shape[:2]
    ok, want = True, ""
    if layout in ("latlong", "openexr_latlong"):
        ok = declared or w == 2 * h
        want = (
            "2:1 (W = 2 H; a lat-long file of another size is read when its header declares "
            "the layout, as fresnelfit's and OpenEXR's do)"
        )
    elif layout in ("cube_strip", "openexr_cube"):
        ok, want = (h == 6 * w), "1:6 (N wide, 6N tall)"
    elif layout == "cube_vcross":
        ok, want = (w % 3 == 0 and h % 4 == 0 and w // 3 == h // 4), "3:4 (3N x 4N)"
    elif layout == "cube_hcross":
        ok, want = (w % 4 == 0 and h % 3 == 0 and w // 4 == h // 3), "4:3 (4N x 3N)"
    else:
        ok, want = (w == h), "1:1 (square)"
    if not ok:
        raise ValueError(
            f"{path}: a {w} x {h} image does not fit layout {layout!r}, which needs {want}"
        )


def _template(path: Path, key: str) -> str:
    s = str(path)
    if "{" + key + "}" not in s:
        return ""
    return s


def _expand(template: str, key: str, value: str) -> Path:
    return Path(template.replace("{" + key + "}", value))


def _declared(attrs: dict) -> str | None:
    if attrs.get("fresnelfit_layout") in LAYOUTS:
        return attrs["fresnelfit_layout"]
    if attrs.get("envmap") == "latlong":
        return "openexr_latlong"
    if attrs.get("envmap") == "cube":
        return "openexr_cube"
    return None
