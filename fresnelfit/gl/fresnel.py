"""Fresnel reflectance evaluated in GLSL on the GPU: the OpenGL reference for fresnelfit.fresnel.

The GLSL functions of ``shaders/fresnel.glsl`` mirror :mod:`fresnelfit.fresnel` operation for
operation.  They are evaluated by one of two paths (``method=``):

* ``"transform_feedback"`` (the default): each input element becomes one point whose vertex
  shader calls the GLSL function and writes the result to an ``out`` varying, which GL captures
  into a buffer; nothing is rasterized;
* ``"fragment"``: the arguments go into a float32 RGBA texture (one texel per element, up to
  four arguments), one full-screen triangle is drawn into a float32 framebuffer of the same
  size, and each fragment calls the function on its own texel (``texelFetch``): the path a
  shading fragment shader takes.  The results are what a shader using the
same functions would compute on this driver, so comparing them with the JAX versions checks both
the GLSL port and the JAX code.

    ctx = fresnelfit.gl.create_context()
    r = fresnelfit.gl.fresnel.exact(ctx, cos_theta, 1.5)  # numpy float32, broadcast shape

All inputs broadcast together (NumPy rules), are validated as in :mod:`fresnelfit.fresnel`
(``ValueError`` for values out of range, ``TypeError`` for non-real input) and are converted to
float32, the precision of GLSL ``float``.  Results are NumPy float32 arrays.

Each evaluation binds a 1x1 framebuffer first (a standalone context has none, and transform
feedback fails without one), checks ``ctx.error`` before and after (raising
:class:`~fresnelfit.gl.context.GLError`), and releases every GL object it created.
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from .._validate import check_range
from ._gl import _check_context, _transform_feedback, fragment_pass
from .shaders import assemble_shader, load_shader_source

if TYPE_CHECKING:
    import moderngl

__all__ = [
    "FUNCTIONS",
    "METHODS",
    "GLSLFunction",
    "Param",
    "assemble_shader",
    "conductor",
    "evaluate",
    "exact",
    "exact_sp",
    "load_shader_source",
    "schlick",
]

#: Evaluation paths of :func:`evaluate`; the first is the default.
METHODS = ("transform_feedback", "fragment")

# A cosine computed in float32 can come out a few ulps outside [0, 1]; as fresnelfit.fresnel,
# accept 8 float32 ulps and let the shader clamp.
_COS_TOL = 8.0 * float(np.finfo(np.float32).eps)


# --------------------------------------------------------------------------------------------
# The functions that can be evaluated


@dataclasses.dataclass(frozen=True)
class Param:
    """One float argument of a GLSL function: its name and the range accepted (as the JAX API)."""

    name: str
    meaning: str
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    tol: float = 0.0

    def check(self, value) -> None:
        check_range(
            value,
            self.name,
            lo=self.lo,
            hi=self.hi,
            lo_open=self.lo_open,
            tol=self.tol,
            meaning=self.meaning,
        )


@dataclasses.dataclass(frozen=True)
class GLSLFunction:
    """A GLSL function of ``fresnel.glsl`` with float arguments and a float or vecN result."""

    glsl_name: str
    params: tuple[Param, ...]
    components: int = 1  # 1: float result, 2..4: vecN

    @property
    def out_type(self) -> str:
        return "float" if self.components == 1 else f"vec{self.components}"


_COS = Param("cos_theta", "cosine of the angle of incidence", lo=0.0, hi=1.0, tol=_COS_TOL)
_IOR = Param("ior", "a refractive index", lo=0.0, lo_open=True)
_IOR_OUT = Param("ior_outside", "a refractive index", lo=0.0, lo_open=True)

#: The functions :func:`evaluate` knows, by name (the names of :mod:`fresnelfit.fresnel`).
FUNCTIONS: types.MappingProxyType[str, GLSLFunction] = types.MappingProxyType(
    {
        "exact": GLSLFunction("fresnel_exact", (_COS, _IOR, _IOR_OUT)),
        "exact_sp": GLSLFunction("fresnel_exact_sp", (_COS, _IOR, _IOR_OUT), components=2),
        "schlick": GLSLFunction(
            "fresnel_schlick",
            (_COS, Param("r0", "reflectance at normal incidence", lo=0.0, hi=1.0)),
        ),
        "conductor": GLSLFunction(
            "fresnel_conductor",
            (
                _COS,
                Param("ior", "a refractive index", lo=0.0, lo_open=True),
                Param("k", "extinction coefficient", lo=0.0),
                _IOR_OUT,
            ),
        ),
    }
)


def _lookup(function_name) -> GLSLFunction:
    if not isinstance(function_name, str):
        raise TypeError(f"function_name must be a str; got {type(function_name).__name__}")
    try:
        return FUNCTIONS[function_name]
    except KeyError:
        raise ValueError(
            f"function_name must be one of {sorted(FUNCTIONS)}; got {function_name!r}"
        ) from None


def _evaluation_shader(fn: GLSLFunction) -> str:
    """Vertex shader: one ``in float in_<param>`` per argument, result in ``out_value``."""
    decls = "".join(f"in float in_{p.name};\n" for p in fn.params)
    args = ", ".join(f"in_{p.name}" for p in fn.params)
    body = (
        f"{decls}out {fn.out_type} out_value;\n"
        f"void main() {{\n    out_value = {fn.glsl_name}({args});\n}}\n"
    )
    return assemble_shader(body, includes=("fresnel.glsl",))


# --------------------------------------------------------------------------------------------
# Inputs


def _float32_input(param: Param, value) -> np.ndarray:
    param.check(value)  # TypeError for non-real, ValueError for non-finite / out of range
    with np.errstate(over="ignore"):  # reported below, by name
        arr = np.asarray(value, dtype=np.float32)
    if not np.isfinite(arr).all():
        raise ValueError(f"{param.name} must be representable in float32; it overflows")
    return arr


def _broadcast(fn: GLSLFunction, arrays: Sequence[np.ndarray]) -> tuple[int, ...]:
    try:
        return np.broadcast_shapes(*(a.shape for a in arrays))
    except ValueError:
        shapes = ", ".join(f"{p.name} {a.shape}" for p, a in zip(fn.params, arrays, strict=True))
        raise ValueError(f"the arguments must broadcast together; got shapes {shapes}") from None


# --------------------------------------------------------------------------------------------
# Public API


def _fragment_shader(fn: GLSLFunction) -> str:
    """Fragment shader: the arguments from the texel's channels, the result into out_value."""
    args = ", ".join(f"a.{'xyzw'[i]}" for i in range(len(fn.params)))
    pad = {1: "{}, 0.0, 0.0, 0.0", 2: "{}, 0.0, 0.0"}.get(fn.components, "{}")
    body = (
        "uniform sampler2D input0;\nout vec4 out_value;\nvoid main() {\n"
        "    vec4 a = texelFetch(input0, ivec2(gl_FragCoord.xy), 0);\n"
        f"    out_value = vec4({pad.format(f'{fn.glsl_name}({args})')});\n}}\n"
    )
    return assemble_shader(body, includes=("fresnel.glsl",))


def _fragment_evaluation(ctx, fn: GLSLFunction, data: np.ndarray, what: str) -> np.ndarray:
    """Evaluate ``fn`` on the rows of ``data`` (``[n, len(params)]`` float32) per fragment."""
    packed = np.zeros((data.shape[0], 4), np.float32)
    packed[:, : data.shape[1]] = data
    return fragment_pass(ctx, _fragment_shader(fn), [packed], what)[:, : fn.components]


def evaluate(
    ctx: moderngl.Context,
    function_name: str,
    cos_theta,
    *params,
    method: str = "transform_feedback",
) -> np.ndarray:
    """Evaluate the GLSL version of ``fresnelfit.fresnel.<function_name>`` on the GPU.

    **Arguments:** ``ctx``: a context from :func:`fresnelfit.gl.create_context`;
    ``function_name``: a key of :data:`FUNCTIONS` (``"exact"``, ``"exact_sp"``, ``"schlick"``,
    ``"conductor"``); ``cos_theta`` and ``params``: every argument of the GLSL function, in
    order, no defaults (``exact``: ``ior, ior_outside``; ``schlick``: ``r0``; ``conductor``:
    ``eta, k, ior_outside``), array-like and broadcasting together to ``batch``.

    **Returns:** float32 of shape ``batch`` for a float result, ``(*batch, N)`` for a vecN
    result (``exact_sp``: ``[..., 0]`` = rs, ``[..., 1]`` = rp).  ``method``: a
    :data:`METHODS` entry (module docstring); both give the same values on llvmpipe.

    **Raises:** ``ValueError`` for an unknown name or method, values out of range or shapes
    that do not broadcast; ``TypeError`` for a wrong number of arguments or non-real input;
    :class:`~fresnelfit.gl.context.GLError` if GL reports an error.
    """
    fn = _lookup(function_name)
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}; got {method!r}")
    args = (cos_theta, *params)
    if len(args) != len(fn.params):
        expected = ", ".join(p.name for p in fn.params)
        raise TypeError(
            f"{function_name} takes {len(fn.params)} arguments after ctx and the name "
            f"({expected}); got {len(args)}"
        )
    _check_context(ctx)
    arrays = [_float32_input(p, a) for p, a in zip(fn.params, args, strict=True)]
    shape = _broadcast(fn, arrays)
    out_shape = shape if fn.components == 1 else (*shape, fn.components)
    count = int(np.prod(shape, dtype=np.int64))
    if count == 0:
        return np.zeros(out_shape, dtype=np.float32)
    data = np.stack([np.broadcast_to(a, shape).ravel() for a in arrays], axis=-1)
    what = f"evaluating {fn.glsl_name} at {count} points ({method})"
    if method == "fragment":
        return _fragment_evaluation(ctx, fn, data, what).reshape(out_shape)
    values = _transform_feedback(
        ctx,
        _evaluation_shader(fn),
        [p.name for p in fn.params],
        data,
        fn.components,
        what=what,
    )
    return values.reshape(out_shape)


def exact(ctx: moderngl.Context, cos_theta, ior, ior_outside=1.0) -> np.ndarray:
    """GLSL :func:`fresnelfit.fresnel.exact`: unpolarized dielectric reflectance, float32."""
    return evaluate(ctx, "exact", cos_theta, ior, ior_outside)


def exact_sp(
    ctx: moderngl.Context, cos_theta, ior, ior_outside=1.0
) -> tuple[np.ndarray, np.ndarray]:
    """GLSL :func:`fresnelfit.fresnel.exact_sp`: ``(rs, rp)``, each float32 of shape batch."""
    sp = evaluate(ctx, "exact_sp", cos_theta, ior, ior_outside)
    return sp[..., 0].copy(), sp[..., 1].copy()


def schlick(ctx: moderngl.Context, cos_theta, r0) -> np.ndarray:
    """GLSL :func:`fresnelfit.fresnel.schlick`: ``r0 + (1 - r0)(1 - cos)^5``, float32."""
    return evaluate(ctx, "schlick", cos_theta, r0)


def conductor(ctx: moderngl.Context, cos_theta, eta, k, ior_outside=1.0) -> np.ndarray:
    """GLSL :func:`fresnelfit.fresnel.conductor`: reflectance for IOR ``eta + i k``, float32."""
    return evaluate(ctx, "conductor", cos_theta, eta, k, ior_outside)
