"""The cross-check's comparisons (:mod:`fresnelfit.gl.crosscheck`): each group computes its
quantities with fresnelfit's JAX code and with the GL reference and adds one
:class:`~fresnelfit.gl.crosscheck.Check` per quantity to a :class:`_Collector`, bounded by the
tolerance set it is given (:mod:`fresnelfit.gl._tolerances`; the comments say why each bound
is what it is).  :data:`GROUPS` lists the groups in the order :func:`~fresnelfit.gl.crosscheck.run`
runs them."""

from __future__ import annotations

import math
from collections.abc import Callable

import jax.numpy as jnp
import numpy as np

from .. import camera, envmap, fresnel, lighting, mesh, raster, render, scenes, shading
from . import envmap as gle
from . import fresnel as glf
from . import raster as glr
from . import render as glrender
from . import shading as gls
from ._report import Check

__all__ = ["GROUPS"]


# --------------------------------------------------------------------------------------------
# Statistics


def _psnr(gl: np.ndarray, ref: np.ndarray) -> float:
    mse = float(np.mean((gl.astype(np.float64) - ref) ** 2))
    peak = float(np.max(np.abs(ref))) or 1.0
    return math.inf if mse == 0 else 10 * math.log10(peak * peak / mse)


def _pixel_error(gl: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``|GL - JAX|``, the largest over channels when the last axis is one."""
    d = np.abs(gl.astype(np.float64) - ref.astype(np.float64))
    return d.max(axis=-1) if d.ndim >= 3 else d


class _Collector:
    def __init__(self):
        self.checks: list[Check] = []
        self.failed_arrays: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def add(self, quantity, gl_path, jax, gl, ref, statistic, tolerance, *, mask=None, value=None):
        gl = np.asarray(gl, np.float64)
        ref = np.asarray(ref, np.float64)
        if gl.shape != ref.shape:
            raise AssertionError(f"{quantity}: GL shape {gl.shape} != JAX shape {ref.shape}")
        err = _pixel_error(gl, ref)
        scope = err if mask is None else err[mask]
        if value is None:
            value = _STATISTICS[statistic](scope)
        check = Check(
            quantity=quantity,
            gl_path=gl_path,
            jax=jax,
            max_abs_error=float(err.max()) if err.size else 0.0,
            psnr=_psnr(gl, ref),
            statistic=statistic,
            value=float(value),
            tolerance=float(tolerance),
        )
        self.checks.append(check)
        if not check.passed:
            self.failed_arrays[quantity] = (gl, ref)


def _share_over(threshold: float) -> Callable[[np.ndarray], float]:
    return lambda e: float(np.mean(e > threshold)) if e.size else 0.0


_STATISTICS: dict[str, Callable[[np.ndarray], float]] = {
    "max |d|": lambda e: float(e.max()) if e.size else 0.0,
    "p99 |d|": lambda e: float(np.quantile(e, 0.99)) if e.size else 0.0,
    "share |d| > 1e-3": _share_over(1e-3),
    "share |d| > 1e-2": _share_over(1e-2),
}


# --------------------------------------------------------------------------------------------
# The checks


def _check_fresnel(ctx, col: _Collector, tol: dict) -> None:
    cos = np.linspace(0.0, 1.0, 257, dtype=np.float32)[:, None]
    ior = np.linspace(1.05, 3.0, 40, dtype=np.float32)[None]
    # Glass (1.5) and water (1.33) to air: total internal reflection below the critical cosine.
    # Near it the reflectance has an infinite derivative (float32 is ill-conditioned there, see
    # tests/test_gl_fresnel.py), so the grid leaves out cosines within 2e-3 of it.
    inside = np.array([[1.5, 1.33]], np.float32)
    cos_c = np.sqrt(1 - (1 / inside) ** 2)
    far = np.abs(cos - cos_c) > 2e-3
    # Both sides follow the same formula operation for operation in float32 and agree to
    # ~3e-7 on llvmpipe; on GPUs 2e-6 (about 17 ulps of 1) leaves room for fused multiply-adds
    # and other roundings of sqrt and division (GLSL allows 2.5 ulp for division).
    for method in ("fragment", "transform_feedback"):
        path = f"fresnel.glsl ({method})"
        cases = [
            ("exact", (cos, ior, 1.0), fresnel.exact(jnp.asarray(cos), jnp.asarray(ior)), None),
            (
                "exact, glass/water to air",
                (cos, 1.0, inside),
                fresnel.exact(jnp.asarray(cos), 1.0, jnp.asarray(inside)),
                np.broadcast_to(far, (257, 2)),
            ),
            (
                "schlick",
                (cos, ior / 40),
                fresnel.schlick(jnp.asarray(cos), jnp.asarray(ior / 40)),
                None,
            ),
            (
                "conductor",
                (cos, ior / 2, ior, 1.0),
                fresnel.conductor(jnp.asarray(cos), jnp.asarray(ior / 2), jnp.asarray(ior)),
                None,
            ),
        ]
        for name, args, ref, mask in cases:
            fn = "exact" if name.startswith("exact") else name
            got = glf.evaluate(ctx, fn, *args, method=method)
            col.add(
                f"Fresnel {name} [{method}]",
                path,
                "fresnel",
                got,
                ref,
                "max |d|",
                tol[f"Fresnel {name}"],
                mask=mask,
            )
        rs_rp = glf.evaluate(ctx, "exact_sp", cos, ior, 1.0, method=method)
        ref = np.stack(
            [np.asarray(x) for x in fresnel.exact_sp(jnp.asarray(cos), jnp.asarray(ior))], -1
        )
        col.add(
            f"Fresnel s/p [{method}]",
            path,
            "fresnel.exact_sp",
            rs_rp[..., 0],
            ref[..., 0],
            "max |d|",
            tol["Fresnel s/p"],
        )


def _random_directions(n: int, seed: int) -> np.ndarray:
    d = np.random.default_rng(seed).normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _check_maps(ctx, col: _Collector, tol: dict, probe) -> None:
    d = _random_directions(8192, 1)
    dj = jnp.asarray(d, jnp.float32)
    sizes = {"latlong": (32, 64), "cube": 24, "dual_paraboloid": 32, "sphere": 32, "hemisphere": 32}
    for kind, res in sizes.items():
        m = envmap.resample(probe, kind, res)
        scale = float(np.max(np.abs(np.asarray(m.levels[0]))))
        mean = float(np.mean(np.abs(np.asarray(m.levels[0]))))
        for filt in ("nearest", "linear"):
            got = gle.sample_map(ctx, m, d, filter=filt)
            ref = np.asarray(m.sample(dj, filter=filt))
            q = f"{kind} lookups ({filt})"
            path = "samplerCube" if kind == "cube" else "sampler2DArray + GLSL texcoords"
            if filt == "nearest":
                # The same texel must be chosen, except for directions within float32 rounding
                # of a texel boundary (the two pipelines compute s, t with different roundings):
                # on GPUs at most 0.1% of the lookups may differ at all.
                t = tol["lookups (nearest)"]
                col.add(q, path, "envmap sample", got, ref, "share |d| > 1e-3", t)
            else:
                # Bilinear weights: float on llvmpipe (agreement ~1e-5 of the mean), 8-bit
                # fixed point on many GPUs: up to 2^-9 of the 2x2 footprint's range.  The worst
                # case (a footprint spanning the map's peak) is bounded by 2^-8 of the peak;
                # typical lookups (the 99th percentile) by 2e-3 of the mean texel, several
                # times what 2^-9 of a neighbour difference of this smooth probe gives.
                col.add(q, path, "envmap sample", got, ref, "max |d|", scale * tol[q])
                g, r, t = got / mean, ref / mean, tol[f"{q}, typical"]
                col.add(f"{q}, typical", path, "envmap sample", g, r, "p99 |d|", t)
    cube = envmap.resample(probe, "cube", 32).with_mipmaps(weighting="box")
    lod = np.random.default_rng(2).uniform(0.0, 5.0, d.shape[0])
    with gle.GLCubeMap(ctx, np.asarray(cube.faces), mipmaps="gl") as glc:
        got = glc.sample(d, lod=lod)
    ref = np.asarray(cube.sample(dj, lod=jnp.asarray(lod, jnp.float32)))
    peak = float(np.max(np.abs(np.asarray(cube.levels[0]))))
    # glGenerateMipmap box levels vs with_mipmaps("box"): the same averages (rounding); the
    # LOD blend weight is quantized on GPUs (8 bits typical) as the bilinear weights are.
    col.add(
        "cube trilinear lookups (GL mipmaps)",
        "samplerCube, glGenerateMipmap",
        "with_mipmaps(box) sample(lod)",
        got,
        ref,
        "max |d|",
        peak * tol["cube trilinear lookups (GL mipmaps)"],
    )
    mean = float(np.mean(np.abs(np.asarray(cube.levels[0]))))
    col.add(
        "cube trilinear lookups (GL mipmaps), typical",
        "samplerCube, glGenerateMipmap",
        "with_mipmaps(box) sample(lod)",
        got / mean,
        ref / mean,
        "p99 |d|",
        tol["cube trilinear lookups (GL mipmaps), typical"],
    )


def _check_raster(ctx, col: _Collector, tol: dict) -> None:
    cases = {
        "sphere": (mesh.uv_sphere(24, 48), ((0.4, 0.7, 2.6), (0, 0, 0)), (96, 128)),
        # (the same resolution as the sphere: the JAX rasterizer compiles once per size)
        "torus": (mesh.torus(1.0, 0.35, 24, 48), ((0.0, 2.2, 2.2), (0, 0, 0)), (96, 128)),
    }
    for name, (m, (eye, target), res) in cases.items():
        cam = camera.Camera(
            camera.look_at(eye, target, (0, 1, 0)),
            camera.perspective(0.9, res[1] / res[0], 0.1, 10),
        )
        clip = np.asarray(cam.project(m.vertices))
        normals = np.asarray(m.normals)
        g = glr.GLMeshRenderer(ctx, np.asarray(m.faces), res, channels=3)
        with g:
            out = g.render(clip, normals)
        frags = raster.rasterize(jnp.asarray(clip), m.faces, res)
        ids = np.asarray(frags.triangle_id)
        n_j = np.asarray(raster.interpolate(m.normals, frags, m.faces))
        cov_g, cov_j = out.coverage, ids >= 0
        # Coverage: only samples within rounding of a silhouette edge may differ (fill rules
        # and snapping differ; fresnelfit.gl.raster): on GPUs at most 0.5% of the covered pixels.
        union = max(1, int(np.sum(cov_g | cov_j)))
        share = float(np.sum(cov_g ^ cov_j)) / union
        col.add(
            f"{name} coverage",
            "FBO (R32I ids)",
            "raster.rasterize",
            cov_g.astype(np.float64),
            cov_j.astype(np.float64),
            "share |d| > 1e-3",
            tol["coverage"],
            value=share,
        )
        same = (out.triangle_id == ids) & cov_j
        # Depth and normals where both drew the same triangle: float32 rounding of the same
        # plane and barycentrics (2e-6 of depth in [0, 1]; 1e-4 of unit normals, which
        # perspective-correct interpolation conditions worse at grazing pixels).
        col.add(
            f"{name} depth",
            "DEPTH_COMPONENT32F",
            "Fragments.depth",
            out.depth,
            np.asarray(frags.depth),
            "max |d|",
            tol["depth"],
            mask=same,
        )
        col.add(
            f"{name} normals",
            "smooth varyings",
            "raster.interpolate",
            out.attributes,
            n_j,
            "max |d|",
            tol["normals"],
            mask=same,
        )


def _shaded_scenes(probe):
    """The demo's shading scenes: a glossy and a mirror sphere under the bundled probe."""
    cube = envmap.resample(probe, "cube", 32, supersample=2)
    env_mirror = lighting.Environment(cube)
    env_glossy = lighting.Environment(cube, specular=lighting.ChainPhong(5))
    sphere = mesh.uv_sphere(32, 64)
    kd = jnp.array([0.6, 0.35, 0.2])
    models = {
        "exact": fresnel.Dielectric(1.5),
        "Schlick": fresnel.Schlick.from_ior(1.5),
        "conductor": fresnel.Conductor(jnp.array([0.2, 0.9, 1.1]), jnp.array([3.9, 2.5, 2.3])),
    }
    shaded = {}
    # Exact Fresnel mirror and glossy, rendered; Schlick and the conductor glossy too, shaded
    # per pixel (their images differ from the exact glossy one only in the Fresnel function,
    # which that check and the Fresnel rows above compare).
    for fname, gloss, exponent, env in (
        ("exact", "mirror", None, env_mirror),
        ("exact", "glossy", 48.0, env_glossy),
        ("Schlick", "glossy", 48.0, env_glossy),
        ("conductor", "glossy", 48.0, env_glossy),
    ):
        material = shading.Material(kd, 1.0, exponent, models[fname])
        shaded[f"Coated {fname} {gloss}"] = render.Scene(sphere, shading.Coated(material, env))
    plastic = shading.Material(kd, 1.0, None, fresnel.Dielectric(1.49, 1.000277))
    shaded["Plastic exact mirror"] = render.Scene(sphere, shading.Plastic(plastic, env_mirror))
    return shaded, cube


#: The sphere's view in the shading checks and the dynamic reflection: (camera, shape,
#: supersample).  One view for both, so that the JAX rasterizer compiles it once.
def _sphere_view():
    cam = camera.Camera(
        camera.look_at((0.3, 0.5, 2.6), (0, 0, 0), (0, 1, 0)), camera.perspective(0.8, 1.0, 0.1, 10)
    )
    return cam, (64, 64), 2


def _check_shading(ctx, col: _Collector, tol: dict, probe) -> None:
    scenes, cube = _shaded_scenes(probe)
    cam, res, k = _sphere_view()
    for name in ("Coated exact mirror", "Coated exact glossy", "Plastic exact mirror"):
        scene = scenes[name]
        got = glrender.render(ctx, scene, cam, res, supersample=k, background=cube)
        ref = np.asarray(render.render(scene, cam, res, supersample=k, background=cube))
        mean = float(np.mean(np.abs(ref)))
        # Inside the silhouette both evaluate the same formulas in float32 and sample the
        # same textures (~1e-5 of the mean on llvmpipe); pixels on the silhouette may see
        # another triangle or the background.  Relative to the image's mean: 99% of pixels
        # within 2e-3 (texture-filter weights on GPUs, as the lookups above), at most 1%
        # (the silhouette) beyond 1e-2.
        q = f"{name} (supersample {k})"
        g, r = got / mean, ref / mean
        col.add(q, "shading.glsl", "render.render + shading", g, r, "p99 |d|", tol["rendered"])
        col.add(
            f"{q}, silhouette",
            "shading.glsl",
            "render.render + shading",
            g,
            r,
            "share |d| > 1e-2",
            tol["rendered, silhouette"],
        )
    # The per-pixel shading alone, away from rasterization: random normals and views.
    n = _random_directions(4096, 3)
    v = _random_directions(4096, 4)
    v = np.where(np.sum(n * v, -1, keepdims=True) < 0, -v, v)
    for name in (
        "Coated exact glossy",
        "Coated Schlick glossy",
        "Coated conductor glossy",
        "Plastic exact mirror",
    ):
        shader = scenes[name].shader
        got = gls.shade(ctx, shader, v, n)
        ref = np.asarray(shader.radiance(jnp.asarray(v, jnp.float32), jnp.asarray(n, jnp.float32)))
        mean = float(np.mean(np.abs(ref)))
        # No rasterization: every pixel is the same formula and the same texture reads; the
        # worst pixel within 2^-8 of the mean (GPU filter weights, as the lookups above).
        col.add(
            f"{name}: shade(v, n)",
            "shading.glsl",
            "shader.radiance(view, normal)",
            got / mean,
            ref / mean,
            "max |d|",
            tol[f"{name}: shade(v, n)"],
        )


def _check_reflection_maps(ctx, col: _Collector, tol: dict) -> None:
    room = scenes.room(tessellation=8)
    centre = (0.5, -0.5, 0.3)
    n = 64
    ref_cube = np.asarray(render.render_cube(room.scene, centre, n).faces)
    with glrender.GLRenderer(ctx, room.scene) as r:
        faces = {m: r.render_cube(centre, n, method=m) for m in glrender.METHODS}
        # Faces: texels whose ray runs within rounding of a box edge may see the other side
        # (on GPUs 1.5% of the texels beyond 1e-3 of the room's radiance 20; llvmpipe: 1 texel).
        for method, got in faces.items():
            for k, face in enumerate(("+X", "-X", "+Y", "-Y", "+Z", "-Z")):
                col.add(
                    f"room cube face {face} [{method}]",
                    f"cube {method}",
                    "render.render_cube",
                    got[k],
                    ref_cube[k],
                    "share |d| > 1e-3",
                    tol["room cube face"],
                )
        # The two GL methods draw the same pixels: identical texels.
        col.add(
            "room cube: FBO vs copy-to-texture",
            "cube fbo / copy",
            "(GL against GL)",
            faces["copy"],
            faces["fbo"],
            "max |d|",
            tol["room cube: FBO vs copy-to-texture"],
        )
        levels = r.render_cube(centre, 32, mipmaps=True)
        jax_levels = envmap.CubeMap(jnp.asarray(levels[0])).with_mipmaps(weighting="box")
        # glGenerateMipmap's 2x2 box averages against the JAX box chain of the same level 0:
        # float32 sums of 4 values in another order (a few ulps of the radiance 20).
        worst = max(
            float(np.max(np.abs(levels[l] - np.asarray(jax_levels.levels[l]))))
            for l in range(len(levels))  # noqa: E741
        )
        col.add(
            "room cube mip chain (glGenerateMipmap)",
            "glGenerateMipmap",
            "with_mipmaps(box)",
            np.array([worst]),
            np.zeros(1),
            "max |d|",
            tol["room cube mip chain (glGenerateMipmap)"],
        )
        halves = r.render_dual_paraboloid(centre, n)
        # The paraboloid transform per vertex: both pipelines bend the same straight edges.
        ref_p = np.asarray(render.render_dual_paraboloid(room.scene, centre, n).levels[0])
        for k, half in enumerate(("front", "back")):
            col.add(
                f"room dual paraboloid {half}",
                "paraboloid vertex shader + gl_ClipDistance",
                "render.render_dual_paraboloid",
                halves[k],
                ref_p[k],
                "share |d| > 1e-3",
                tol["room dual paraboloid"],
            )
        # Dynamic reflection: the GL-rendered cube sampled by GL's mirror shader, against JAX
        # sampling the same texels.
        tex = r.render_cube_texture(centre, n)
        try:
            env = lighting.Environment(envmap.CubeMap(jnp.asarray(faces["fbo"])))
            mirror = shading.Material(0.0, 1.0, None, fresnel.Schlick(1.0))
            scene = render.Scene(mesh.uv_sphere(32, 64), shading.Coated(mirror, env))
            # (the shading checks' sphere and view: their compiled rasterizer)
            cam, res, k = _sphere_view()
            with glrender.GLRenderer(ctx, scene, environment=tex) as mr:
                got = mr.render(cam, res, supersample=k)
        finally:
            tex.release()
        ref = np.asarray(render.render(scene, cam, res, supersample=k))
        col.add(
            "dynamic reflection (GL cube in GL shading)",
            "FBO cube -> samplerCube",
            "render.render + CubeMap",
            got / 20,
            ref / 20,
            "share |d| > 1e-2",
            tol["dynamic reflection (GL cube in GL shading)"],
        )


#: The groups of checks, in order: ``(name, function, needs the probe)``; each function is
#: called as ``function(ctx, collector, tolerances[, probe])``.
GROUPS: tuple[tuple[str, Callable, bool], ...] = (
    ("Fresnel", _check_fresnel, False),
    ("map lookups", _check_maps, True),
    ("rasterization", _check_raster, False),
    ("shading", _check_shading, True),
    ("reflection maps", _check_reflection_maps, False),
)
