"""File I/O: OpenEXR and Radiance ``.hdr`` images, environment-map layouts, PNG previews.

Images are ``[rows, columns, channels]`` float32 arrays, row 0 at the top of the file (the row
viewers show first). Every writer writes to a temporary name beside the target and renames it
(:func:`fresnelfit._files.atomic_path`), so a failed write leaves nothing behind and never
clobbers an existing file; a symbolic link is written through (its target is replaced, the link
stays), an existing file keeps its permission bits, and a read-only file is not replaced.  The
files of a multi-file layout are written all or nothing.  Readers check a header's size claim
against the file and the machine's memory before allocating (``ValueError``, or
:class:`fresnelfit._validate.RequestTooLargeError`, naming the file).

**Environment-map layouts** (``layout=`` of :func:`read_envmap` / :func:`write_envmap`):

=================== ======= =================================================================
layout              map     file(s)
=================== ======= =================================================================
``latlong``         LatLong one ``2N x N`` image in fresnelfit's convention (half-texel centres)
``openexr_latlong`` LatLong one ``2N x N`` image in OpenEXR's convention (``envmap`` attribute
                            ``ENVMAP_LATLONG``: pixel centres on the poles and the seam)
``cube_strip``      CubeMap ``N x 6N``: the GL faces +X, -X, +Y, -Y, +Z, -Z top to bottom, unflipped
``cube_vcross``     CubeMap ``3N x 4N`` vertical cross (see :data:`CROSS_CELLS`)
``cube_hcross``     CubeMap ``4N x 3N`` horizontal cross
``cube_faces``      CubeMap six ``N x N`` files; the path holds ``{face}`` -> px nx py ny pz nz
``openexr_cube``    CubeMap ``N x 6N`` in OpenEXR's convention (``envmap`` = ``ENVMAP_CUBE``)
``dual_paraboloid`` DualPar two ``N x N`` files; the path holds ``{half}`` -> front, back
``sphere``          Sphere  one ``N x N`` image
``hemisphere``      Hemisph one ``N x N`` image
=================== ======= =================================================================

Layouts without the ``openexr_`` prefix store the map's arrays exactly as fresnelfit holds them
(a float32 round trip is bit-exact) and record the layout in a ``fresnelfit_layout`` header
attribute. The ``openexr_`` layouts follow OpenEXR's ``ImfEnvmap`` definitions; reading and
writing them resamples (linear interpolation), so the same probe stored as OpenEXR lat-long and
OpenEXR cube reads into the same radiance field.

**Lat-long grid conventions.** A :class:`~fresnelfit.envmap.LatLong` holds fresnelfit's grid or
Mitsuba 3's or OpenEXR's (``convention=``).  ``read_envmap(path, convention="openexr")`` reads an
OpenEXR lat-long file's pixels unchanged (no resampling), ``convention="mitsuba"`` takes a lat-long
image that declares no grid as Mitsuba's ``envmap`` emitter reads it; :func:`write_envmap` records
a non-default grid in a ``fresnelfit_convention`` attribute (and, for an ``"openexr"`` map in an
``.exr``, OpenEXR's own ``envmap`` attribute), so reading the file back restores it.
:func:`latlong_regrid` converts an image between the grids.

**OpenEXR's conventions, and the conversion** (from ``ImfEnvmap.h``/``ImfEnvmap.cpp``):

* Lat-long: column ``x`` has longitude ``-2 pi (x / (W - 1) - 1/2)`` and row ``y`` latitude
  ``-pi (y / (H - 1) - 1/2)``; direction ``(sin lon cos lat, sin lat, cos lon cos lat)``.  In
  fresnelfit's terms that is ``u = x / (W - 1)``, ``v = y / (H - 1)``: the same orientation as
  :class:`~fresnelfit.envmap.LatLong`, with pixel centres on the poles and on the seam instead of
  at half-texel offsets.
* Cube: faces stacked top to bottom +X, -X, +Y, -Y, +Z, -Z, each ``N x N`` with pixel centres on
  the face edges (position ``k / (N - 1)``).  ``faceAndPixelPosition`` and ``pixelPosition`` give,
  with ``(a, b)`` the (column, row) position in a face as a fraction of ``N - 1`` and ``(s, t)``
  the GL face coordinates: ``a = 1 - s, b = t`` on the +X, -X, +Z and -Z faces and ``a = s,
  b = 1 - t`` on +Y and -Y.  OpenEXR's faces are GL's mirrored left-right (side faces) or
  top-bottom (+Y, -Y).

The code lives in :mod:`~fresnelfit.io.openexr` (OpenEXR files), :mod:`~fresnelfit.io.radiance`
(Radiance ``.hdr`` files), :mod:`~fresnelfit.io.layouts` (the layouts and the conversions above),
:mod:`~fresnelfit.io.maps` (reading and writing maps in any layout) and
:mod:`~fresnelfit.io.preview` (PNG previews); this package re-exports the public names.
"""

from ._common import EnvmapIOWarning, LayoutWarning, NegativeRadianceWarning, NonFinitePixelsWarning
from .layouts import (
    CROSS_CELLS,
    FACE_FILE_NAMES,
    LAYOUTS,
    cube_from_cross,
    cube_from_openexr,
    cube_from_strip,
    cube_to_cross,
    cube_to_openexr,
    cube_to_strip,
    latlong_from_openexr,
    latlong_regrid,
    latlong_to_openexr,
)
from .maps import EnvmapArrays, read_envmap, read_envmap_arrays, write_envmap, write_envmap_arrays
from .openexr import read_exr, write_exr
from .preview import write_png, write_preview
from .radiance import read_hdr, write_hdr

__all__ = [
    "CROSS_CELLS",
    "FACE_FILE_NAMES",
    "LAYOUTS",
    "EnvmapArrays",
    "EnvmapIOWarning",
    "LayoutWarning",
    "NegativeRadianceWarning",
    "NonFinitePixelsWarning",
    "cube_from_cross",
    "cube_from_openexr",
    "cube_from_strip",
    "cube_to_cross",
    "cube_to_openexr",
    "cube_to_strip",
    "latlong_from_openexr",
    "latlong_regrid",
    "latlong_to_openexr",
    "read_envmap",
    "read_envmap_arrays",
    "read_exr",
    "read_hdr",
    "write_envmap",
    "write_envmap_arrays",
    "write_exr",
    "write_hdr",
    "write_png",
    "write_preview",
]
