"""fresnelfit.shading's ``Coated`` and ``Plastic`` in GLSL: the GL reference for shading.

:class:`GLShading` turns a :mod:`fresnelfit.shading` shader (a ``Coated`` or ``Plastic`` Module)
into what a fragment shader needs: the GLSL of ``shaders/shading.glsl`` with its defines (the
shading model, the Fresnel model, mirror or prefiltered chain), its uniforms (``kd``, ``ks``, the
Fresnel parameters, the chain's exponents, Gauss-Legendre nodes) and its textures (the
environment as a seamless ``samplerCube``; the chain's levels in the mip levels of one cube
texture).  :func:`fresnelfit.gl.render.render` draws scenes with it; :func:`shade` evaluates it
at given view directions and normals, pixel by pixel, as ``shader.radiance(view, normal)``
does in JAX.

    ctx = fresnelfit.gl.create_context()
    values = fresnelfit.gl.shading.shade(ctx, shader, views, normals)  # [..., C] float32

**What GL supports.**  The environment map must be a :class:`~fresnelfit.envmap.CubeMap`
(any rotation; 1 to 4 channels), its irradiance ``SHIrradiance(bands)`` with at most 8 bands
(the map's SH coefficients, projected by JAX, go into a uniform block; the Funk-Hecke factors
of the cosine kernel, or of ``(1 - F) cos`` for ``Plastic``, are integrated in GLSL by 64-point
Gauss-Legendre quadrature, once per shader in a pass of their own), and its specular term a
mirror (``exponent=None``) or ``specular=ChainPhong()`` (the exact per-texel sum has no GL
counterpart here: it costs a loop over every texel per pixel).  The Fresnel model must be
``Dielectric``, ``Schlick`` or ``Conductor`` (``shaders/fresnel.glsl``).  Anything else raises
``ValueError`` naming it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .. import envmap as _envmap
from .. import fresnel as _fresnel
from .. import lighting as _lighting
from .. import shading as _shading
from ._cubemap import GLCubeMap
from ._gl import Releasable, _check_context, _is_live, fragment_pass
from .shaders import assemble_shader, load_shader_source

if TYPE_CHECKING:
    import moderngl

__all__ = ["INCLUDES", "MAX_BANDS", "GLShading", "shade"]

#: The highest SH band the GLSL irradiance supports.
MAX_BANDS = 8
#: The GLSL libraries a shading fragment shader includes, in order (after its defines).
INCLUDES = ("fresnel.glsl", "sh.glsl", "shading.glsl")
#: The Fresnel models shaders/fresnel.glsl evaluates (FRESNEL_MODEL), by their names in
#: fresnelfit.fresnel.MODELS; the GLSL function takes the model's parameters in order.
_FRESNEL_MODELS = {"dielectric": 0, "schlick": 1, "conductor": 2}
_QUAD_NODES = 64  # as fresnelfit.shading's zonal factors (and shading.glsl)


def _channels4(x, name: str, channels: int, pad: float) -> np.ndarray:
    """A scalar or ``[C]`` leaf as 4 float32 (unused channels ``pad``)."""
    a = np.asarray(x, np.float64).reshape(-1)
    if a.size not in (1, channels):
        raise ValueError(f"{name} must be a scalar or have {channels} channels; got {a.size}")
    out = np.full(4, pad, np.float32)
    out[:channels] = np.broadcast_to(a, (channels,))
    return out


@dataclass
class _Program:
    """The defines and uniform values of one shader (built once, applied per draw)."""

    defines: str
    uniforms: dict = field(default_factory=dict)
    sh_block: bytes = b""


class GLShading(Releasable):
    """A :mod:`fresnelfit.shading` shader's GLSL, uniforms and textures on a GL context.

    **Arguments:** ``ctx``; ``shader``: a :class:`~fresnelfit.shading.Coated` or
    :class:`~fresnelfit.shading.Plastic` (see the module docstring for what GL supports);
    ``environment``: optional ``moderngl.TextureCube`` to sample instead of uploading the
    shader's map (for instance a cube map GL has just rendered: the lecture's dynamic
    reflections; a mirror only: the specular term reads this texture, while the diffuse term
    keeps the SH coefficients of the shader's own Environment).

    :attr:`source` is the GLSL to paste before a fragment shader's ``main`` (it declares
    ``vec4 shade(vec3 n, vec3 v)``); :meth:`apply` sets a program's uniforms and binds the
    texture to unit ``unit``; :attr:`textures` are the textures it samples (for the
    feedback-loop check).  Release with :meth:`release` or use as a context manager.
    """

    def __init__(self, ctx: moderngl.Context, shader, *, environment=None):
        _check_context(ctx)
        if not isinstance(shader, _shading.Coated | _shading.Plastic):
            raise TypeError(
                "shader must be a fresnelfit.shading.Coated or Plastic (GL has no counterpart of "
                f"other shaders); got {type(shader).__name__}"
            )
        env: _lighting.Environment = shader.environment
        material: _shading.Material = shader.material
        if not isinstance(env.map, _envmap.CubeMap):
            raise ValueError(
                "GL shading samples the environment as a samplerCube: its map must be a "
                f"CubeMap (envmap.resample(map, 'cube', N)); got {type(env.map).__name__}"
            )
        irradiance = env.irradiance_strategy
        if not isinstance(irradiance, _lighting.SHIrradiance) or irradiance.bands > MAX_BANDS:
            raise ValueError(
                f"GL shading takes irradiance from SH coefficients, at most {MAX_BANDS} bands: "
                f"the Environment needs irradiance=SHIrradiance(bands) with bands <= "
                f"{MAX_BANDS}; got irradiance={irradiance!r}"
            )
        bands = irradiance.bands
        mirror = material.exponent is None
        if not mirror and not isinstance(env.specular_strategy, _lighting.ChainPhong):
            raise ValueError(
                "GL shading reads a glossy specular term from the prefiltered chain in mip "
                "levels: the Environment needs specular=ChainPhong() (the exact per-texel sum "
                "has no GL counterpart)"
            )
        if environment is not None and not mirror:
            raise ValueError("environment= replaces the map of a mirror (exponent=None) only")
        f = material.fresnel
        model = _FRESNEL_MODELS.get(f.name)
        if model is None or _fresnel.MODELS[f.name] is not type(f):
            raise ValueError(
                "GL shading supports Dielectric, Schlick and Conductor Fresnel models; got "
                f"{type(material.fresnel).__name__}"
            )
        self.ctx, self.channels = ctx, env.channels
        c = self.channels
        if not 1 <= c <= 4:
            raise ValueError(f"GL shading needs 1 to 4 channels; the environment has {c}")
        params = (*f.values(), 1.0, 1.0)[:3]  # padded: the GLSL function takes three
        uniforms = {
            "kd": _channels4(material.kd, "kd", c, 0.0),
            "ks": _channels4(material.ks, "ks", c, 0.0),
            **{
                f"fresnel_{n}": _channels4(p, f"fresnel parameter {n}", c, 1.0)
                for n, p in zip("abc", params, strict=True)
            },
            "sh_bands": bands,
        }
        t, w = np.polynomial.legendre.leggauss(_QUAD_NODES)
        uniforms["quad_nodes"] = (0.5 * (t + 1)).astype(np.float32)
        uniforms["quad_weights"] = (0.5 * w).astype(np.float32)
        rotation = np.asarray(env.map.rotation, np.float64)
        uniforms["world_to_map"] = rotation.T  # d_map = R^T d (fresnelfit.envmap's frames)
        defines = [
            f"#define SHADING_MODEL {1 if isinstance(shader, _shading.Plastic) else 0}",
            f"#define FRESNEL_MODEL {model}",
            f"#define SPECULAR {0 if mirror else 1}",
            f"#define SH_MAX_BANDS {bands}",
        ]
        self._owned: list = []
        if mirror:
            if environment is None:
                self._cube = GLCubeMap(ctx, np.asarray(env.map.faces))
                self._owned.append(self._cube)
                self.texture = self._cube._texture
            else:
                if not _is_live(environment):
                    raise ValueError("environment has been released")
                self.texture = environment
        else:
            chain = env.specular_state
            levels = [np.asarray(m.levels[0]) for m in chain.maps]
            self._cube = GLCubeMap(ctx, levels[0], mipmaps=levels[1:] or None)
            self._owned.append(self._cube)
            self.texture = self._cube._texture
            defines.append(f"#define CHAIN_LEVELS {max(2, len(levels))}")
            log2 = np.log2(np.asarray(chain.exponents, np.float64)).astype(np.float32)
            if len(levels) == 1:  # one level: a two-entry ladder that always reads it
                log2 = np.array([log2[0], log2[0] - 1], np.float32)
            uniforms["chain_log2"] = log2
            uniforms["exponent"] = float(np.asarray(material.exponent))
        coeffs = np.zeros((env.irradiance_state.shape[0], 4), np.float32)
        coeffs[:, :c] = np.asarray(env.irradiance_state, np.float32)
        self._program = _Program("\n".join(defines) + "\n", uniforms, coeffs.tobytes())
        self._sh_buffer = ctx.buffer(self._program.sh_block)
        self._owned.append(self._sh_buffer)
        self.textures = (self.texture,)
        # The band factors are the same at every pixel: GLSL integrates them once, here.
        table = np.zeros((bands + 1, 4), np.float32)
        table[:, 0] = np.arange(bands + 1)
        factors = fragment_pass(
            ctx,
            self.fragment_shader(_FRAGMENT_FACTORS),
            [table],
            "integrating the SH band factors",
            setup=self.apply,
        )
        self._program.uniforms["sh_factors"] = factors

    @property
    def source(self) -> str:
        """The defines; assemble with :data:`INCLUDES` after them (see :meth:`fragment_shader`)."""
        return self._program.defines

    def fragment_shader(self, body: str) -> str:
        """A complete fragment shader: the defines, :data:`INCLUDES`, then ``body``."""
        libraries = "\n".join(load_shader_source(name) for name in INCLUDES)
        return assemble_shader(self._program.defines + libraries + "\n" + body)

    def apply(self, program: moderngl.Program, unit: int = 0) -> None:
        """Set ``program``'s shading uniforms and bind the environment texture to ``unit``."""
        for name, value in self._program.uniforms.items():
            if name not in program:
                continue  # optimized away by the GLSL compiler
            if name == "world_to_map":
                # column-major: the bytes of M^T, row by row
                program[name].write(np.asarray(value, np.float32).T.tobytes())
            elif isinstance(value, np.ndarray):
                program[name].write(value.astype(np.float32).tobytes())
            else:
                program[name].value = value
        if "environment" in program:
            program["environment"].value = unit
        self.texture.use(unit)
        if "ShadingSH" in program:
            program["ShadingSH"].binding = 0
            self._sh_buffer.bind_to_uniform_block(0)

    def release(self) -> None:
        """Release the textures and buffers this object made (idempotent)."""
        while self._owned:
            obj = self._owned.pop()
            obj.release()


_FRAGMENT_FACTORS = """
uniform sampler2D input0;  // x: the band
out vec4 out_value;
void main() {
    out_value = shading_band_factor(int(texelFetch(input0, ivec2(gl_FragCoord.xy), 0).x));
}
"""

_FRAGMENT_SHADE = """
uniform sampler2D input0;  // normals
uniform sampler2D input1;  // views
out vec4 out_value;
void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    out_value = shade(normalize(texelFetch(input0, p, 0).xyz),
                      normalize(texelFetch(input1, p, 0).xyz));
}
"""


def _unit_rows(x, name: str) -> np.ndarray:
    a = np.asarray(x, np.float64)
    if a.ndim < 1 or a.shape[-1] != 3:
        raise ValueError(f"{name} must have shape [..., 3]; got {a.shape}")
    n = np.linalg.norm(a, axis=-1)
    if not np.all(np.isfinite(a)) or np.any(n == 0):
        raise ValueError(f"{name} must be finite, non-zero directions")
    return a


def shade(ctx: moderngl.Context, shader, views, normals) -> np.ndarray:
    """``shader.radiance(views, normals)`` evaluated by GLSL, one fragment per direction pair
    (the same ``(view, normal)`` order).

    **Arguments:** ``shader`` a ``Coated`` or ``Plastic`` (module docstring); ``views`` and
    ``normals`` real ``[..., 3]`` (broadcast together; normalized in GLSL).

    **Returns:** float32 ``[..., C]``, one fragment per pair
    (:func:`fresnelfit.gl._gl.fragment_pass`).
    """
    v = _unit_rows(views, "views")
    n = _unit_rows(normals, "normals")
    try:
        n, v = np.broadcast_arrays(n, v)
    except ValueError:
        raise ValueError(
            f"views and normals must broadcast together; got {v.shape} and {n.shape}"
        ) from None
    batch = n.shape[:-1]
    count = int(np.prod(batch))

    def packed(a):
        out = np.zeros((count, 4), np.float32)
        out[:, :3] = a.reshape(-1, 3)
        return out

    with GLShading(ctx, shader) as gls:
        values = fragment_pass(
            ctx,
            gls.fragment_shader(_FRAGMENT_SHADE),
            [packed(n), packed(v)],
            f"shading {count} pixels",
            setup=lambda program: gls.apply(program, unit=0),
        )
    return values[:, : gls.channels].reshape(*batch, gls.channels)
