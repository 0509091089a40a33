"""Reflection maps as lights: exact power, and the prefiltered response of a small light."""

from __future__ import annotations

import math

import numpy as np
import pytest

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
