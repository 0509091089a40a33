"""Reflection maps as lights: exact power, and the prefiltered response of a small light."""

from __future__ import annotations

import math

import numpy as np
import pytest

import fresnelfit
from fresnelfit import envmap as E
from fresnelfit import prefilter as P

LIGHTS = [
    E.DiskLight((0.3, 0.8, 0.5), 0.05, (10.0, 5.0, 1.0)),
    E.RectLight((0.0, 0.0, -1.0), (1.0, 0.0, 0.0), 0.2, 0.1, (2.0, 2.0, 2.0)),
]
RES = {"latlong": 128, "cube": 64, "dual_paraboloid": 96, "sphere": 128, "hemisphere": 96}


@pytest.mark.parametrize("kind", sorted(RES))
def test_total_power_is_exact(kind):
    m = E.draw_lights(kind, RES[kind], LIGHTS)
    omega = np.asarray(m.solid_angles(), np.float64)
    power = np.einsum("lhw,lhwc->c", omega, np.asarray(m.levels[0], np.float64))
    disk, rect = LIGHTS
    # The rectangle straddles the horizon symmetrically: a hemisphere map holds half of it.
    rect_part = 0.5 if kind == "hemisphere" else 1.0
    want = 10 * disk.solid_angle * np.array([1.0, 0.5, 0.1]) + 2 * rect.solid_angle * rect_part
    np.testing.assert_allclose(power, want, rtol=2e-6)  # float32 texels
    assert float(np.min(m.levels[0])) >= 0


def _corner_margin(m) -> np.ndarray:
    """Per texel, the largest angle between its centre and its corners (radians, float64).

    Computed from the map's inverse parameterization at the texel's corner coordinates, not
    from the sub-samples ``draw_lights`` uses, so it is an independent measure of texel size.
    """
    n, h, w = m.levels[0].shape[:3]
    jj, ii = np.meshgrid(np.arange(w), np.arange(h))
    layer = np.broadcast_to(np.arange(n)[:, None, None], (n, h, w))
    centre = np.asarray(m.texel_directions(), np.float64)
    margin = np.zeros((n, h, w))
    for di in (0, 1):
        for dj in (0, 1):
            s = np.broadcast_to((jj + dj) / w, (n, h, w)).astype(np.float32)
            t = np.broadcast_to((ii + di) / h, (n, h, w)).astype(np.float32)
            corner = np.asarray(m.from_texcoords(s, t, layer), np.float64)
            cos = np.sum(corner * centre, -1) / np.linalg.norm(corner, axis=-1)
            margin = np.maximum(margin, np.arccos(np.clip(cos, -1, 1)))
    return margin


def _angle_outside(light, d: np.ndarray) -> np.ndarray:
    """A lower bound on the angle from unit directions ``d`` to the light's region (0 inside),
    from the light's definition: a cap for a disk, four great-circle half-spaces for a rect."""
    if isinstance(light, E.DiskLight):
        c = np.asarray(light.direction, np.float64)
        c = c / np.linalg.norm(c)
        return np.maximum(0.0, np.arccos(np.clip(d @ c, -1, 1)) - light.angular_radius)
    c, u, v = light._frame()
    # |u.d| <= tan(hw) c.d is the lune between two great circles with unit normals
    # (cos hw u -/+ sin hw c); a direction's angle to a great circle is asin(|n.d|).
    gaps = []
    for axis, half in ((u, light.half_width), (v, light.half_height)):
        for sign in (1.0, -1.0):
            normal = math.cos(half) * sign * axis - math.sin(half) * c
            gaps.append(np.arcsin(np.clip(d @ normal, 0, 1)))
    behind = np.where(d @ c <= 0, math.pi / 2, 0.0)
    return np.maximum(np.max(gaps, axis=0), behind)


SHAPE_LIGHTS = [
    E.DiskLight((0.3, 0.8, 0.5), 0.2, 3.0),
    E.RectLight((0.1, 0.6, -0.8), (1.0, 0.0, 0.0), 0.3, 0.15, 2.0),
]


@pytest.mark.parametrize("light", SHAPE_LIGHTS, ids=["disk", "rect"])
@pytest.mark.parametrize("kind", sorted(RES))
def test_light_lands_where_and_as_its_definition_says(kind, light):
    """Energy only near the light, full radiance inside it, its centre where it should be.

    draw_lights rescales each light to its exact power, so a power check alone cannot see a
    misplaced or misshapen light; these checks can.  Both lights sit above the horizon, so the
    hemisphere map holds all of them.
    """
    m = E.draw_lights(kind, RES[kind], [light])
    value = np.asarray(m.levels[0], np.float64)[..., 0]
    omega = np.asarray(m.solid_angles(), np.float64)
    d = np.asarray(m.texel_directions(), np.float64)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    margin = _corner_margin(m)
    gap = _angle_outside(light, d)
    radiance = float(np.atleast_1d(light.radiance)[0])
    domain = omega > 0
    # A texel farther from the light than the reach of its own footprint receives nothing.
    outside = domain & (gap > 1.01 * margin)
    assert outside.any() and np.all(value[outside] == 0), "energy outside the light"
    # A texel whose footprint lies wholly inside the light (its centre deeper inside than any
    # corner reaches; the regions are convex) is fully covered, so it holds the radiance times
    # draw_lights' global rescale factor.  That factor corrects only the boundary texels'
    # 4 x 4 coverage estimates: with a few hundred boundary texels each off by at most 1/16
    # of a texel, the total is off by well under 1% (measured 0.0-0.6% here), so 1.5% fails
    # any light drawn with the wrong size (a 5% larger radius changes the power by 10%).
    inner = light.angular_radius if isinstance(light, E.DiskLight) else None
    if inner is not None:
        c = np.asarray(light.direction, np.float64) / np.linalg.norm(light.direction)
        depth = light.angular_radius - np.arccos(np.clip(d @ c, -1, 1))
    else:
        cc, u, v = light._frame()
        x, y = (d @ u) / (d @ cc), (d @ v) / (d @ cc)
        # Angular depth inside the rectangle, a lower bound from its tangent-plane edges.
        depth = np.minimum(
            light.half_width - np.abs(np.arctan(x)), light.half_height - np.abs(np.arctan(y))
        ) * np.cos(max(light.half_width, light.half_height))
        depth = np.where(d @ cc > 0, depth, -np.inf)  # the antipodal rectangle is not lit
    interior = domain & (depth > 1.01 * margin)
    assert interior.sum() >= 8, "the light should cover several whole texels"
    np.testing.assert_allclose(value[interior], radiance, rtol=1.5e-2)
    assert np.ptp(value[interior]) <= 1e-6 * radiance  # one rescale factor for all of them
    # The power-weighted mean direction is the light's axis (both lights are symmetric about
    # it) to within a tenth of the largest texel.
    mean = np.einsum("lhw,lhwk->k", omega * value, d)
    axis = np.asarray(light.direction if inner is not None else light.center, np.float64)
    cos = mean @ axis / np.linalg.norm(mean) / np.linalg.norm(axis)
    assert np.arccos(min(1.0, cos)) <= 0.1 * margin[domain].max()


def test_light_solid_angles():
    for radius in (0.01, 0.3, 1.0):
        disk = E.DiskLight((0, 0, 1), radius, 1.0)
        assert disk.solid_angle == pytest.approx(2 * math.pi * (1 - math.cos(radius)))
    rect = E.RectLight((0, 1, 0), (1, 0, 0), 0.4, 0.25, 1.0)
    # Independent: midpoint rule on the tangent plane, density (1 + x^2 + y^2)^(-3/2).
    n = 800
    x = (np.arange(n) + 0.5) / n * 2 * math.tan(0.4) - math.tan(0.4)
    y = (np.arange(n) + 0.5) / n * 2 * math.tan(0.25) - math.tan(0.25)
    xx, yy = np.meshgrid(x, y)
    area = (2 * math.tan(0.4) / n) * (2 * math.tan(0.25) / n)
    assert rect.solid_angle == pytest.approx(np.sum((1 + xx**2 + yy**2) ** -1.5) * area, rel=1e-5)


def test_small_light_through_the_phong_lobe_and_irradiance():
    light = E.DiskLight((0.0, 1.0, 0.0), 0.03, 1.0)
    m = E.draw_lights("cube", 128, [light])
    omega = light.solid_angle
    for s in (8.0, 64.0):
        for a in (0.0, 0.1, 0.3):
            r = np.array([math.sin(a), math.cos(a), 0.0])
            got = float(P.phong_at(m, r, s)[0])
            want = omega * (s + 1) / (2 * math.pi) * math.cos(a) ** s
            # The limit holds for a point light; this one has a radius of 0.03 rad, over which
            # cos^s varies by up to s * a * 0.03 (6% at s = 64, a = 0.3) around its mean.
            assert got == pytest.approx(want, rel=0.06), (s, a)
    for a in (0.0, 0.7, 1.4, 2.0):
        n = np.array([math.sin(a), math.cos(a), 0.0])
        got = float(P.irradiance_at(m, n, method="brute")[0])
        assert got == pytest.approx(omega * max(0.0, math.cos(a)), rel=1e-2, abs=1e-7), a


def test_tiny_light_lands_in_one_texel():
    light = E.DiskLight((0.2, 0.3, 0.9), 1e-4, 5.0)
    m = E.draw_lights("latlong", 32, [light])
    lit = np.argwhere(np.asarray(m.levels[0])[..., 0] > 0)
    assert len(lit) == 1
    power = float(np.sum(np.asarray(m.solid_angles()) * np.asarray(m.levels[0])[..., 0]))
    assert power == pytest.approx(5.0 * light.solid_angle, rel=1e-5)


@pytest.mark.parametrize(
    ("call", "exc", "match"),
    [
        (lambda: E.DiskLight((0, 0, 0), 0.1, 1.0), ValueError, "direction"),
        (lambda: E.DiskLight((0, 0, 1), 4.0, 1.0), ValueError, "angular_radius"),
        (lambda: E.DiskLight((0, 0, 1), 0.1, -1.0), ValueError, "radiance"),
        (lambda: E.RectLight((0, 0, 1), (0, 0, 2), 0.1, 0.1, 1.0), ValueError, "right"),
        (lambda: E.RectLight((0, 0, 1), (1, 0, 0), 2.0, 0.1, 1.0), ValueError, "half_width"),
        (lambda: E.draw_lights("cube", 8, []), ValueError, "at least one"),
        (  # ~7 PiB of sub-samples: refused from an estimate, before allocating
            lambda: E.draw_lights("cube", 10**6, [E.DiskLight((0, 0, 1), 0.1, 1.0)]),
            fresnelfit.RequestTooLargeError,
            "needs about",
        ),
        (lambda: E.draw_lights("cube", 8, ["sun"]), TypeError, "DiskLight"),
        (
            lambda: E.draw_lights(
                "cube",
                8,
                [E.DiskLight((0, 0, 1), 0.1, 1.0), E.DiskLight((0, 1, 0), 0.1, (1.0, 2.0))],
            ),
            ValueError,
            "same number of channels",
        ),
    ],
)
def test_invalid_lights(call, exc, match):
    with pytest.raises(exc, match=match):
        call()
