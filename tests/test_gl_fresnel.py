"""The GLSL Fresnel functions (fresnelfit.gl) against JAX float32 and a float64 NumPy reference.

Accuracy criterion (every comparison below): a float32 result ``y`` at inputs ``x`` is accepted
when

    |y - R(x)| <= ATOL + max over s in {-1, +1}^m of |R(x * (1 + s * RHO)) - R(x)|,

with ``R`` the float64 reference, ``ATOL = 4e-7`` and ``RHO = 4 eps32`` (about 5e-7) a relative
perturbation of each of the ``m`` inputs: the cosine and the *relative* index (``ior /
ior_outside``; for conductors its real and imaginary parts) -- the reflectance depends on the two
IORs only through their ratio, which float32 code rounds once, into ``eta``.  That is a mixed
forward-backward error bound: the result must be within a few float32 ulps of the exact value at
inputs off by a few float32 roundings.  Its second term is a condition-number-scaled tolerance
(to first order ``RHO * sum_i |x_i dR/dx_i|``) taken from the reference itself; it is used
instead of cutting a band around the critical angle out of the test, so the critical region is
tested too (``cos_grid`` puts 2001 extra points within 1e-3 of it).

Why not a fixed tolerance: near the critical angle ``R ~ 1 - C sqrt(cos - cos_c)`` has an
infinite derivative, so float32 is ill-conditioned there: rounding ``g^2 = 1 - eta^2 sin^2``
alone moves the result by ~eps32 eta^2 / g.  One 1e-4 grid step past the critical angle several
correct float32 formulas (GLSL on llvmpipe, JAX, NumPy float32) differ from float64 by 3e-6 to
1e-4, depending on the IOR, and by up to 1.3e-3 at this grid's points a few ulps from it;
everywhere else they agree to ~3e-7.  The criterion keeps the tolerance at most 2e-6 farther
than 0.1 from the critical cosine (asserted below, so it cannot silently become vacuous; 4e-7
to 1.6e-6 observed) and widens it only as much as the conditioning does.  Cosines and IORs are
rounded to float32 *before* the reference sees them, so input rounding is not counted as error.

The constants, from llvmpipe (Mesa 22.3, LLVM 15, 256-bit) and JAX 0.10 on CPU: every case
passes with RHO = 1 eps32 (most with 0.5, conductors and Schlick with 0), and ATOL = 4e-7 is
the smallest round value that passes with RHO <= 1 eps32 (worst well-conditioned error:
3.3e-7, Cook-Torrance form at ior 1.33; ~5 float32 ulps just below 1).  RHO = 4 eps32 leaves a
factor 4 for GPUs that contract multiply-adds to FMA or round sqrt and division differently.
"""

from __future__ import annotations

import itertools
import re
import subprocess
import sys

import numpy as np
import pytest

from fresnelfit import fresnel as jfresnel
from fresnelfit.gl import (
    GLError,
    GLUnavailableError,
    assemble_shader,
    context,
    create_context,
    evaluate,
    gl_info,
    load_shader_source,
)
from fresnelfit.gl import fresnel as glf

EPS32 = float(np.finfo(np.float32).eps)
RHO = 4 * EPS32
ATOL = 4e-7

# Relative IORs on both sides of the interface: (ior, ior_outside).
DIELECTRICS = [
    (1.33, 1.0),
    (1.5, 1.0),
    (2.4, 1.0),
    (1 / 1.33, 1.0),
    (1 / 1.5, 1.0),
    (1 / 2.4, 1.0),
    (1.0, 1.5),  # glass to air, written with ior_outside
    (1.5, 1.33),  # water to glass
    (1.33, 1.5),  # glass to water
]
# (eta, k, ior_outside): gold, copper, aluminium, silver (k >> eta: the case where the textbook
# a^2 = (a2b2 + t0) / 2 cancels), a lossy dielectric, k = 0, TIR through the conductor formula,
# and gold under water.
CONDUCTORS = [
    (0.18, 3.42, 1.0),
    (0.27, 3.41, 1.0),
    (1.2, 7.26, 1.0),
    (0.05, 4.2, 1.0),
    (2.0, 0.5, 1.0),
    (1.5, 0.0, 1.0),
    (1 / 1.5, 0.0, 1.0),
    (0.18, 3.42, 1.33),
]


# --------------------------------------------------------------------------------------------
# Independent float64 reference: the complex-amplitude Fresnel equations


def reference_sp(cos_i, n_t, n_i):
    """``(Rs, Rp)`` in float64 from the amplitude equations; ``n_t`` may be complex.

    ``r_s = (n_i cos_i - n_t cos_t) / (n_i cos_i + n_t cos_t)``,
    ``r_p = (n_t cos_i - n_i cos_t) / (n_t cos_i + n_i cos_t)``, with the complex
    ``cos_t = sqrt(1 - (n_i / n_t)^2 sin^2)``: beyond the critical angle ``cos_t`` is imaginary
    and ``|r| = 1``.  The branch is the physical one, ``Im(n_t cos_t) >= 0`` (the transmitted
    wave decays), which is what makes the formula right for absorbing media; for a real ``n_t``
    the principal root already is.  ``r_p`` is multiplied through by ``n_t`` to use ``n_t
    cos_t`` only.
    """
    cos_i = np.asarray(cos_i, np.float64)
    n_t = np.asarray(n_t, np.complex128)
    n_i = np.asarray(n_i, np.float64)
    sin2 = 1.0 - cos_i * cos_i
    cos_t = np.sqrt(1.0 - (n_i / n_t) ** 2 * sin2 + 0j)
    nt_cos_t = n_t * cos_t
    nt_cos_t = np.where(nt_cos_t.imag < 0, -nt_cos_t, nt_cos_t)
    r_s = (n_i * cos_i - nt_cos_t) / (n_i * cos_i + nt_cos_t)
    r_p = (n_t * n_t * cos_i - n_i * nt_cos_t) / (n_t * n_t * cos_i + n_i * nt_cos_t)
    return np.abs(r_s) ** 2, np.abs(r_p) ** 2


# The reference reflectances as functions of (cos, relative index): the arguments perturbed by
# tolerance().  ``rel = ior / ior_outside``; for conductors ``(eta + i k) / ior_outside``.


def ref_exact(cos, rel):
    rs, rp = reference_sp(cos, rel, 1.0)
    return 0.5 * (rs + rp)


def ref_rs(cos, rel):
    return reference_sp(cos, rel, 1.0)[0]


def ref_rp(cos, rel):
    return reference_sp(cos, rel, 1.0)[1]


def ref_conductor(cos, eta_rel, k_rel):
    rs, rp = reference_sp(cos, np.asarray(eta_rel) + 1j * np.asarray(k_rel), 1.0)
    return 0.5 * (rs + rp)


def ref_schlick(cos, r0):
    cos, r0 = np.asarray(cos, np.float64), np.asarray(r0, np.float64)
    return r0 + (1.0 - r0) * np.power(1.0 - cos, 5)


def rel64(x, ior_outside) -> float:
    """The float64 ratio of two float32-rounded values (what the reference is evaluated at)."""
    return float(f32(x)) / float(f32(ior_outside))


def tolerance(ref, args):
    """``ATOL`` + the spread of ``ref`` over all sign corners of a relative ``RHO`` perturbation.

    ``args[0]`` is the cosine, kept in [0, 1].  Shapes: every arg broadcasts to the result.
    """
    args = [np.asarray(a, np.float64) for a in args]
    center = ref(*args)
    spread = np.zeros_like(center)
    for signs in itertools.product((-1.0, 1.0), repeat=len(args)):
        moved = [a * (1.0 + s * RHO) for a, s in zip(args, signs, strict=True)]
        moved[0] = np.clip(moved[0], 0.0, 1.0)
        spread = np.maximum(spread, np.abs(ref(*moved) - center))
    return ATOL + spread


def assert_within(name, got, ref, args):
    """Assert ``got`` (float32) is within :func:`tolerance` of ``ref(*args)``; report the worst."""
    want = ref(*args)
    tol = tolerance(ref, args)
    err = np.abs(np.asarray(got, np.float64) - want)
    bad = err > tol
    if bad.any():
        i = int(np.argmax(err / tol))
        raise AssertionError(
            f"{name}: {int(bad.sum())} of {err.size} values outside tolerance; worst at "
            f"cos={float(args[0][i]):.9g}: got {float(got[i]):.9g}, want {want[i]:.9g}, "
            f"|err| {err[i]:.3g} > tol {tol[i]:.3g}"
        )
    return err, tol


# --------------------------------------------------------------------------------------------
# Inputs


def cos_grid(*critical_cos: float) -> np.ndarray:
    """float32 cosines: 16385 uniform in [0, 1], plus 2001 within 1e-3 of each critical cosine.

    The extra points (spacing 1e-6, about 17 float32 ulps at cos ~ 0.7) land on both sides of
    the critical angle and within a few ulps of it, where float32 is worst conditioned.
    """
    parts = [np.linspace(0.0, 1.0, 2**14 + 1)]
    for c in critical_cos:
        if c > 0:
            parts.append(np.clip(c + np.linspace(-1e-3, 1e-3, 2001), 0.0, 1.0))
    return np.unique(np.concatenate(parts).astype(np.float32))


def f32(x) -> np.float32:
    return np.float32(x)


def critical(ior, ior_outside) -> float:
    """The critical cosine for the float32-rounded IORs; 0 where there is none."""
    rel = rel64(ior, ior_outside)
    return float(np.sqrt(1 - rel * rel)) if rel < 1 else 0.0


# --------------------------------------------------------------------------------------------
# Fixture


# ``ctx``: the module-scoped headless GL context fixture of tests/conftest.py.


# --------------------------------------------------------------------------------------------
# Accuracy


def assert_tight_away_from_critical(tol, cos, cos_c):
    """The tolerance is not vacuous: <= 2e-6 everywhere farther than 0.1 from the critical cos."""
    far = np.abs(cos.astype(np.float64) - cos_c) > 0.1 if cos_c > 0 else np.ones(cos.shape, bool)
    assert tol[far].max() <= 2e-6, f"tolerance {tol[far].max():.3g} far from the critical angle"


@pytest.mark.gl
@pytest.mark.parametrize(("ior", "ior_outside"), DIELECTRICS)
def test_exact_matches_reference_and_jax(ctx, ior, ior_outside):
    cos_c = critical(ior, ior_outside)
    cos = cos_grid(cos_c)
    nt, ni = f32(ior), f32(ior_outside)
    args = (cos, rel64(ior, ior_outside))
    name = f"exact({ior:.4g}, {ior_outside:.4g})"
    got = glf.exact(ctx, cos, nt, ni)
    assert got.dtype == np.float32 and got.shape == cos.shape
    _, tol = assert_within(f"GLSL {name}", got, ref_exact, args)
    jax_r = np.asarray(jfresnel.exact(cos, nt, ni))
    assert_within(f"JAX {name}", jax_r, ref_exact, args)
    # Both are float32 evaluations of the same operation sequence (bit-identical on llvmpipe);
    # a driver that fuses multiply-adds may differ by a few ulps, far inside tol.
    np.testing.assert_array_less(np.abs(got.astype(np.float64) - jax_r), tol)
    assert_tight_away_from_critical(tol, cos, cos_c)


@pytest.mark.gl
@pytest.mark.parametrize(("ior", "ior_outside"), DIELECTRICS)
def test_exact_sp_matches_reference_and_jax(ctx, ior, ior_outside):
    cos_c = critical(ior, ior_outside)
    cos = cos_grid(cos_c)
    nt, ni = f32(ior), f32(ior_outside)
    args = (cos, rel64(ior, ior_outside))
    rs, rp = glf.exact_sp(ctx, cos, nt, ni)
    assert rs.shape == rp.shape == cos.shape
    jrs, jrp = (np.asarray(a) for a in jfresnel.exact_sp(cos, nt, ni))
    for pol, got, want_jax, ref in (("rs", rs, jrs, ref_rs), ("rp", rp, jrp, ref_rp)):
        name = f"{pol}({ior:.4g}, {ior_outside:.4g})"
        _, tol = assert_within(f"GLSL {name}", got, ref, args)
        assert_within(f"JAX {name}", want_jax, ref, args)
        np.testing.assert_array_less(np.abs(got.astype(np.float64) - want_jax), tol)
        assert_tight_away_from_critical(tol, cos, cos_c)
    # Their mean is the unpolarized reflectance of exact() (a different float32 formula, so up
    # to both their errors apart).
    r = glf.exact(ctx, cos, nt, ni)
    mean = 0.5 * (rs.astype(np.float64) + rp)
    np.testing.assert_array_less(np.abs(mean - r), 2 * tolerance(ref_exact, args))


@pytest.mark.gl
@pytest.mark.parametrize(("eta", "k", "ior_outside"), CONDUCTORS)
def test_conductor_matches_reference_and_jax(ctx, eta, k, ior_outside):
    e, kk, ni = f32(eta), f32(k), f32(ior_outside)
    cos_c = critical(eta, ior_outside) if k == 0 else 0.0
    cos = cos_grid(cos_c)
    args = (cos, rel64(eta, ior_outside), rel64(k, ior_outside))
    name = f"conductor({eta:.4g}, {k:.4g}, {ior_outside:.4g})"
    got = glf.conductor(ctx, cos, e, kk, ni)
    _, tol = assert_within(f"GLSL {name}", got, ref_conductor, args)
    jax_r = np.asarray(jfresnel.conductor(cos, e, kk, ni))
    assert_within(f"JAX {name}", jax_r, ref_conductor, args)
    np.testing.assert_array_less(np.abs(got.astype(np.float64) - jax_r), tol)
    assert_tight_away_from_critical(tol, cos, cos_c)


@pytest.mark.gl
def test_conductor_with_k0_equals_exact(ctx):
    cos = cos_grid()
    for eta in (1.33, 1.5, 2.4):
        c = glf.conductor(ctx, cos, eta, 0.0)
        d = glf.exact(ctx, cos, eta)
        np.testing.assert_allclose(c, d, rtol=0, atol=1e-6)


@pytest.mark.gl
@pytest.mark.parametrize("r0", [0.0, 0.02, 0.04, 0.5, 0.9, 1.0])
def test_schlick_matches_reference_and_jax(ctx, r0):
    cos = cos_grid()
    r = f32(r0)
    got = glf.schlick(ctx, cos, r)
    _, tol = assert_within(f"GLSL schlick({r0})", got, ref_schlick, (cos, r))
    jax_r = np.asarray(jfresnel.schlick(cos, r))
    assert_within(f"JAX schlick({r0})", jax_r, ref_schlick, (cos, r))
    np.testing.assert_array_less(np.abs(got.astype(np.float64) - jax_r), tol)
    assert_tight_away_from_critical(tol, cos, 0.0)
    assert got[-1] == r and got[0] == 1.0  # cos = 1 gives r0, grazing gives 1, exactly


@pytest.mark.gl
def test_special_values_are_exact(ctx):
    cos = np.array([0.0, 0.3, 1.0], np.float32)
    np.testing.assert_array_equal(glf.exact(ctx, cos, 1.0), 0.0)  # no interface
    np.testing.assert_array_equal(glf.exact(ctx, cos, 1.5, 1.5), 0.0)
    np.testing.assert_array_equal(glf.exact(ctx, [0.0, 0.3], 1 / 1.5), 1.0)  # TIR
    rs, rp = glf.exact_sp(ctx, [0.0, 0.3], 1 / 1.5)
    np.testing.assert_array_equal(rs, 1.0)
    np.testing.assert_array_equal(rp, 1.0)
    np.testing.assert_array_equal(glf.conductor(ctx, cos, 1.0, 0.0), 0.0)  # vacuum
    assert glf.exact(ctx, 0.0, 1.5) == 1.0  # grazing
    # Brewster's angle: rp vanishes (to float32 rounding of the angle).
    cb = np.float32(jfresnel.brewster_cos(1.5))
    assert glf.exact_sp(ctx, cb, 1.5)[1] < 1e-12


# --------------------------------------------------------------------------------------------
# GL state and errors


@pytest.mark.gl
def test_gl_error_flag_is_clean_after_evaluations(ctx):
    cos = np.linspace(0, 1, 101, dtype=np.float32)
    glf.exact(ctx, cos, 1.5)
    glf.exact_sp(ctx, cos, 1.5)
    glf.schlick(ctx, cos, 0.04)
    glf.conductor(ctx, cos, 0.18, 3.42)
    assert ctx.error == "GL_NO_ERROR"
    # The framebuffer binding is left valid: creating another framebuffer raises no error.
    rbo = ctx.renderbuffer((1, 1))
    fbo = ctx.framebuffer(color_attachments=[rbo])
    assert ctx.error == "GL_NO_ERROR"
    fbo.release()
    rbo.release()


@pytest.mark.gl
def test_caller_framebuffer_is_restored(ctx):
    fbo = ctx.simple_framebuffer((4, 4))
    fbo.use()
    glf.schlick(ctx, [0.5], 0.04)
    assert ctx.fbo is fbo
    fbo.release()  # a released framebuffer left bound does not break the next evaluation
    np.testing.assert_allclose(glf.schlick(ctx, [1.0], 0.04), 0.04, rtol=1e-6)
    assert ctx.error == "GL_NO_ERROR"


@pytest.mark.gl
def test_transform_feedback_without_framebuffer_fails_silently(ctx):
    """The pitfall evaluate() guards against, and its pending-error check."""
    import moderngl

    ctx.detect_framebuffer(0).use()  # a standalone context's (missing) default framebuffer
    prog = ctx.program(
        vertex_shader="#version 330 core\nin float x; out float y; void main() { y = 2.0 * x; }",
        varyings=["y"],
    )
    vbo = ctx.buffer(np.ones(4, np.float32).tobytes())
    vao = ctx.vertex_array(prog, [(vbo, "1f", "x")])
    out = ctx.buffer(reserve=16)
    vao.transform(out, mode=moderngl.POINTS, vertices=4)
    assert np.all(np.frombuffer(out.read(), np.float32) == 0)  # nothing was written
    for obj in (vao, prog, vbo, out):
        obj.release()
    # The error is still pending: evaluate() refuses to run on top of it, naming it ...
    with pytest.raises(GLError, match=r"GL_INVALID_FRAMEBUFFER_OPERATION.*pending"):
        glf.schlick(ctx, [0.5], 0.04)
    # ... and, the flag being read (so cleared), the next evaluation works.
    np.testing.assert_allclose(glf.schlick(ctx, [1.0], 0.25), 0.25)
    assert ctx.error == "GL_NO_ERROR"


@pytest.mark.gl
def test_broadcasting_and_shapes(ctx):
    cos = np.linspace(0.1, 1, 3, dtype=np.float32)[:, None]
    ior = np.array([1.2, 1.5, 2.0, 2.4], np.float32)
    r = glf.exact(ctx, cos, ior)
    assert r.shape == (3, 4)
    np.testing.assert_allclose(r[:, 2], glf.exact(ctx, cos[:, 0], 2.0), rtol=0, atol=0)
    assert glf.exact(ctx, 0.5, 1.5).shape == ()
    assert evaluate(ctx, "exact_sp", cos, ior, 1.0).shape == (3, 4, 2)
    assert glf.exact(ctx, np.zeros((0, 3)), 1.5).shape == (0, 3)
    rs, rp = glf.exact_sp(ctx, np.zeros((2, 0)), 1.5)
    assert rs.shape == rp.shape == (2, 0)


@pytest.mark.gl
def test_evaluate_matches_wrappers(ctx):
    cos = np.linspace(0, 1, 11, dtype=np.float32)
    np.testing.assert_array_equal(evaluate(ctx, "exact", cos, 1.5, 1.0), glf.exact(ctx, cos, 1.5))
    np.testing.assert_array_equal(
        evaluate(ctx, "conductor", cos, 0.18, 3.42, 1.0), glf.conductor(ctx, cos, 0.18, 3.42)
    )


@pytest.mark.gl
def test_fragment_path_equals_transform_feedback(ctx):
    """The fragment-shader path runs the same GLSL on the same float32 inputs: on llvmpipe the
    two stages round identically here, so the values are equal (shape and padding included:
    3001 elements fill two 2048-wide rows, the second partly)."""
    cos = np.linspace(0, 1, 3001, dtype=np.float32)
    for name, params in (
        ("exact", (1.5, 1.0)),
        ("exact", (1.0, 1.33)),  # total internal reflection
        ("exact_sp", (1.7, 1.0)),
        ("schlick", (0.04,)),
        ("conductor", (0.18, 3.42, 1.0)),
    ):
        a = evaluate(ctx, name, cos, *params, method="fragment")
        b = evaluate(ctx, name, cos, *params)
        assert a.shape == b.shape
        np.testing.assert_array_equal(a, b, err_msg=name)
    with pytest.raises(ValueError, match="method must be one of"):
        evaluate(ctx, "exact", cos, 1.5, 1.0, method="compute")


@pytest.mark.gl
def test_bad_function_name_raises(ctx):
    with pytest.raises(ValueError, match="function_name must be one of"):
        evaluate(ctx, "fresnel_exact", 0.5, 1.5, 1.0)
    with pytest.raises(TypeError, match="function_name must be a str"):
        evaluate(ctx, None, 0.5, 1.5, 1.0)


@pytest.mark.gl
def test_mismatched_shapes_raise(ctx):
    with pytest.raises(ValueError, match=r"broadcast.*cos_theta \(3,\).*ior \(4,\)"):
        glf.exact(ctx, np.zeros(3), np.ones(4) * 1.5)
    with pytest.raises(ValueError, match="broadcast"):
        glf.conductor(ctx, np.zeros((2, 3)), 0.2, np.ones(2))


@pytest.mark.gl
def test_bad_arguments_raise(ctx):
    with pytest.raises(TypeError, match="takes 3 arguments"):
        evaluate(ctx, "exact", 0.5, 1.5)
    with pytest.raises(ValueError, match="cos_theta"):
        glf.exact(ctx, [0.5, 1.5], 1.5)
    with pytest.raises(ValueError, match="ior_outside"):
        glf.exact(ctx, 0.5, 1.5, 0.0)
    with pytest.raises(ValueError, match="r0"):
        glf.schlick(ctx, 0.5, -0.1)
    with pytest.raises(ValueError, match="k "):
        glf.conductor(ctx, 0.5, 0.2, -1.0)
    with pytest.raises(ValueError, match="finite"):
        glf.exact(ctx, np.nan, 1.5)
    with pytest.raises(ValueError, match="float32"):
        glf.exact(ctx, 0.5, 1e300)
    with pytest.raises(TypeError, match="real"):
        glf.exact(ctx, 0.5 + 0j, 1.5)
    with pytest.raises(TypeError, match=r"moderngl\.Context"):
        glf.exact(object(), 0.5, 1.5)
    # A cosine a few ulps above 1 (a float32 dot product) is accepted and clamped.
    assert glf.exact(ctx, np.float32(1) + 4 * EPS32, 1.5) == glf.exact(ctx, 1.0, 1.5)
    assert ctx.error == "GL_NO_ERROR"


@pytest.mark.gl
def test_gl_info(ctx):
    info = gl_info(ctx)
    assert set(info) == {"renderer", "vendor", "version", "version_code"}
    assert info["version_code"] >= 330
    assert all(isinstance(info[key], str) and info[key] for key in ("renderer", "vendor"))


# --------------------------------------------------------------------------------------------
# No GL needed


def test_unavailable_error_names_cause_and_fix(monkeypatch):
    import moderngl

    def broken(**kwargs):
        raise Exception("libEGL.so: cannot open shared object file")

    monkeypatch.setattr(moderngl, "create_standalone_context", broken)
    with pytest.raises(GLUnavailableError) as info:
        create_context()
    message = str(info.value)
    assert "libEGL.so: cannot open shared object file" in message
    assert "apt-get install libegl1 libgl1-mesa-dri libegl-mesa0" in message
    assert isinstance(info.value, RuntimeError)


def test_create_context_checks_require():
    with pytest.raises(ValueError, match="require must be >= 330"):
        create_context(require=210)
    with pytest.raises(TypeError, match="require"):
        create_context(require="330")
    assert context.MIN_GL_VERSION == 330


def test_importing_gl_does_not_import_moderngl():
    code = "import sys, fresnelfit.gl; assert 'moderngl' not in sys.modules"
    subprocess.run([sys.executable, "-c", code], check=True)


def test_shader_library_has_no_version_line():
    src = load_shader_source("fresnel.glsl")
    assert not re.search(r"^\s*#\s*version", src, re.MULTILINE)  # mentioned in comments only
    for name in ("fresnel_exact", "fresnel_exact_sp", "fresnel_schlick", "fresnel_conductor"):
        assert f" {name}(float cos_theta" in src
    full = assemble_shader("void main() {}", includes=("fresnel.glsl",))
    assert full.startswith("#version 330 core\n")
    assert len(re.findall(r"^\s*#\s*version", full, re.MULTILINE)) == 1


def test_shader_loading_errors():
    with pytest.raises(ValueError, match=r"no shader named 'nope\.glsl'.*fresnel\.glsl"):
        load_shader_source("nope.glsl")
    with pytest.raises(ValueError, match="bare file name"):
        load_shader_source("../fresnel.py")
    with pytest.raises(TypeError, match="name must be"):
        load_shader_source(3)
    with pytest.raises(ValueError, match="must not contain a #version"):
        assemble_shader("#version 450 core\nvoid main() {}")
    with pytest.raises(ValueError, match="version must be"):
        assemble_shader("void main() {}", version=120)
