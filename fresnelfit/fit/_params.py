"""Parameters, their bijections and the checking of a fit's inputs (for :mod:`fresnelfit.fit`).

A fitted leaf of a :class:`~fresnelfit.shading.Material` is a :class:`_Param`: where it lives
and the bijection between the unconstrained value the solver moves and the natural value the
shader sees.  The parameters are module-level objects, the same in every call, so that compiled
solver steps keyed on them are reused (``fresnelfit.fit._problem._Spec``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import fresnel as _fresnel
from .. import shading as _shading
from ..camera import Camera

# --------------------------------------------------------------------------------------------
# Parameters and their bijections


@dataclasses.dataclass(frozen=True)
class _Param:
    """A fitted leaf: where it is in a Material and its bijection ``x = lo + (hi - lo) s(u)``
    (``hi`` finite: logistic) or ``x = lo + e^u`` (``hi`` None)."""

    name: str
    where: Callable[[_shading.Material], Any]
    lo: Callable[[_shading.Material], Any]
    hi: float | None

    def __reduce__(self):
        # Pickled by its key in _BY_KEY (its accessors are lambdas): a later process's
        # compiled fit steps are found by a hash of their static arguments (fresnelfit._programs).
        key = next(k for k, p in _BY_KEY.items() if p is self)
        return (_param_named, (key,))

    def forward(self, u, m):
        lo = self.lo(m)
        if self.hi is None:
            return lo + jnp.exp(u)
        return lo + (self.hi - lo) * jax.nn.sigmoid(u)

    def derivative(self, u, m):
        lo = self.lo(m)
        if self.hi is None:
            return jnp.exp(u)
        s = jax.nn.sigmoid(u)
        return (self.hi - lo) * s * (1 - s)

    def inverse(self, x, m) -> np.ndarray:
        lo = np.asarray(self.lo(m), np.float64)
        x = np.asarray(x, np.float64)
        if self.hi is None:
            if np.any(x <= lo):
                raise ValueError(
                    f"the initial {self.name} must be > {lo.tolist()} (its valid range); got "
                    f"{x.tolist()}"
                )
            return np.log(x - lo)
        if np.any(x <= lo) or np.any(x >= self.hi):
            raise ValueError(
                f"the initial {self.name} must be strictly inside ({lo.tolist()}, {self.hi}) to "
                f"be fitted; got {x.tolist()}"
            )
        t = (x - lo) / (self.hi - lo)
        return np.log(t) - np.log1p(-t)


def _zero(m):
    return 0.0


# Module-level, so that a parameter is the same (hashable, equal) object in every call: the
# compiled solver steps are cached on them (see _Spec).
_KD = _Param("kd", lambda m: m.kd, _zero, 1.0)
_KS = _Param("ks", lambda m: m.ks, _zero, 1.0)
_EXPONENT = _Param("exponent", lambda m: m.exponent, _zero, None)
_IOR = _Param("ior", lambda m: m.fresnel.ior, lambda m: m.fresnel.ior_outside, None)
_R0 = _Param("r0", lambda m: m.fresnel.r0, _zero, 1.0)
# A conductor's IOR (the real part of its complex index) is only positive: e^u.
_CONDUCTOR_IOR = _Param("ior", lambda m: m.fresnel.ior, _zero, None)
_K = _Param("k", lambda m: m.fresnel.k, _zero, None)
_BY_KEY = {p.name: p for p in (_KD, _KS, _EXPONENT, _IOR, _R0, _K)}
_BY_KEY["conductor ior"] = _CONDUCTOR_IOR


def _param_named(key: str) -> _Param:
    return _BY_KEY[key]


def _params_of(material: _shading.Material) -> dict[str, _Param]:
    """The fittable leaves of ``material`` (by its Fresnel model)."""
    out = {"kd": _KD, "ks": _KS}
    if material.exponent is not None:
        out["exponent"] = _EXPONENT
    f = material.fresnel
    if isinstance(f, _fresnel.Dielectric | _fresnel.SchlickTransmitted):
        out["ior"] = _IOR
    elif isinstance(f, _fresnel.Schlick):
        out["r0"] = _R0
    elif isinstance(f, _fresnel.Conductor):
        out["ior"], out["k"] = _CONDUCTOR_IOR, _K
    return out


def _check_free(free, material) -> tuple[_Param, ...]:
    if isinstance(free, str):
        free = tuple(s.strip() for s in free.split(",") if s.strip())
    free = tuple(free)
    if not free:
        raise ValueError("free must name at least one parameter")
    available = _params_of(material)
    unknown = [n for n in free if n not in available]
    if unknown:
        what = type(material.fresnel).__name__
        hint = "" if material.exponent is not None else "; a mirror (exponent=None) has no exponent"
        raise ValueError(
            f"free names {unknown} that the material does not have: a Material with a {what} "
            f"has {sorted(available)}{hint}"
        )
    if len(set(free)) != len(free):
        raise ValueError(f"free names a parameter twice: {list(free)}")
    return tuple(available[n] for n in free)


def _with(material, params: Sequence[_Param], values: dict) -> _shading.Material:
    """``material`` with the leaves of ``params`` replaced by ``values`` (natural units)."""
    for p in params:
        old = p.where(material)
        material = eqx.tree_at(p.where, material, jnp.broadcast_to(values[p.name], jnp.shape(old)))
    return material


def _natural(u: dict, params, material) -> dict:
    return {p.name: p.forward(u[p.name], material) for p in params}


# --------------------------------------------------------------------------------------------
# Inputs


def _as_list(x, name: str) -> list:
    if isinstance(x, list | tuple):
        if not x:
            raise ValueError(f"{name} must not be empty")
        return list(x)
    return [x]


def _check_radiance(observed, name: str) -> np.ndarray:
    """``observed`` as float64, refused unless it holds floating-point radiance."""
    try:
        a = np.asarray(observed)
    except ValueError:  # ragged
        raise ValueError(f"{name} must be one array of images; got ragged lists") from None
    if a.dtype.kind != "f":
        hint = (
            " (an 8-bit image is display-encoded, not radiance: decode it to linear floats)"
            if a.dtype.kind in "ui"
            else ""
        )
        raise TypeError(f"{name} must hold floating-point radiance; got dtype {a.dtype}{hint}")
    return a.astype(np.float64)


def _check_mask(m, i: int):
    """A view's mask as bool: bool, or numbers that are all 0 or 1 (weights are ``weights``)."""
    if m is None or m.dtype == bool:
        return m
    if m.dtype.kind not in "uif":
        raise TypeError(f"mask[{i}] must be bool (or 0/1 numbers); got dtype {m.dtype}")
    bad = ~((m == 0) | (m == 1))
    if bad.any():
        r, c = (int(x) for x in np.argwhere(bad)[0])
        raise ValueError(
            f"mask[{i}] must be bool or hold only 0 and 1; {int(bad.sum())} values are neither "
            f"(first at row {r}, column {c}: {m[r, c]!r}); pass per-pixel weights as weights="
        )
    return m == 1


def _check_images(observed, cameras, environment, mask, weights):
    images = _as_list(observed, "observed")
    if len(images) == 1 and np.ndim(images[0]) == 4:
        images = list(images[0])
    cams = _as_list(cameras, "cameras")
    if len(cams) != len(images):
        raise ValueError(
            f"observed has {len(images)} images and cameras {len(cams)}: give one camera per image"
        )
    for i, c in enumerate(cams):
        if not isinstance(c, Camera):
            raise TypeError(
                f"cameras[{i}] must be a fresnelfit.camera.Camera; got {type(c).__name__}"
            )
    channels = environment.channels
    out = []
    for i, img in enumerate(images):
        a = _check_radiance(img, f"observed[{i}]")
        if a.ndim != 3 or a.shape[-1] != channels:
            raise ValueError(
                f"observed[{i}] must be an image [H, W, C] with C = {channels} (the "
                f"environment's channels); got shape {list(a.shape)}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"observed[{i}] has {int(np.sum(~np.isfinite(a)))} NaN or Inf values")
        if a.shape != np.shape(images[0]):
            raise ValueError(
                f"observed[{i}] has shape {list(a.shape)}; observed[0] has "
                f"{list(np.shape(images[0]))}: every view must have the same size"
            )
        out.append(a)
    h, w = out[0].shape[:2]

    def per_view(x, name, shapes):
        if x is None:
            return [None] * len(out)
        xs = _as_list(x, name)
        if len(xs) == 1 and len(out) > 1:
            xs = xs * len(out)
        if len(xs) != len(out):
            raise ValueError(
                f"{name} must be one array or one per image ({len(out)}); got {len(xs)}"
            )
        arrays = []
        for i, a in enumerate(xs):
            if a is None:  # this view keeps the default
                arrays.append(None)
                continue
            a = np.asarray(a)
            if a.shape not in shapes:
                raise ValueError(
                    f"{name}[{i}] must have shape {' or '.join(str(list(s)) for s in shapes)}; got "
                    f"{list(a.shape)}"
                )
            arrays.append(a)
        return arrays

    masks = [_check_mask(m, i) for i, m in enumerate(per_view(mask, "mask", [(h, w)]))]
    wts = per_view(weights, "weights", [(h, w), (h, w, channels)])
    for i, wt in enumerate(wts):
        if wt is None:
            continue
        if wt.dtype.kind not in "buif":
            raise TypeError(f"weights[{i}] must be numbers (>= 0); got dtype {wt.dtype}")
        if not np.all(np.isfinite(wt)) or np.any(wt < 0):
            raise ValueError(f"weights[{i}] must be finite and >= 0")
    dtype = _fit_dtype()
    return [a.astype(dtype) for a in out], cams, masks, wts


def _fit_dtype():
    """The fit's precision: float64 when JAX's 64-bit mode is on (optimistix's damped solves
    then make float64 constants, which a float32 fit cannot take), else float32."""
    return np.float64 if jax.config.jax_enable_x64 else np.float32
