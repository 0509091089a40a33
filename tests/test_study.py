"""The accuracy study against an independent float64 computation, closed forms and mpmath."""

from __future__ import annotations

import csv
import io
import json
import math

import fresnel_reference as ref
import mpmath
import numpy as np
import pytest

from fresnelfit import studies


@pytest.fixture(scope="module")
def dielectric_study():
    return studies.fresnel_accuracy((1.33, 1.5, 2.4))


def _independent_stats(ior, ior_outside, model, cut_deg, n=400_001):
    """The study's numbers recomputed another way: the amplitude equations on a uniform grid in
    theta (no break point), trapezoid integrals, plain NumPy float64."""
    theta = np.linspace(0.0, math.pi / 2, n)
    cos = np.cos(theta).clip(0, 1)
    exact = ref.dielectric(cos, ior, ior_outside)
    r0 = ((ior - ior_outside) / (ior + ior_outside)) ** 2
    if model == "schlick":
        approx = r0 + (1 - r0) * (1 - cos) ** 5
    else:  # schlick_ior, following de Greve's description directly
        eta = ior_outside / ior
        sin_t2 = eta**2 * (1 - cos**2)
        cos_t = np.sqrt(np.clip(1 - sin_t2, 0, None))
        c_eff = cos_t if eta > 1 else cos
        approx = np.where(sin_t2 >= 1, 1.0, r0 + (1 - r0) * (1 - c_eff) ** 5)
    err = approx - exact
    keep = theta <= math.radians(cut_deg) + 1e-12
    rel = np.where(keep, np.abs(err) / exact, 0)
    w = 2 * np.cos(theta) * np.sin(theta)
    return {
        "max_over": err.max(),
        "max_over_deg": math.degrees(theta[err.argmax()]),
        "max_under": err.min(),
        "max_under_deg": math.degrees(theta[err.argmin()]),
        "max_rel": rel.max(),
        "max_rel_deg": math.degrees(theta[rel.argmax()]),
        "mae_cos": np.trapezoid(np.abs(err) * w, theta),
        "albedo": np.trapezoid(approx * w, theta),
        "albedo_exact": np.trapezoid(exact * w, theta),
    }


def test_table_matches_independent_float64_computation(dielectric_study):
    assert len(dielectric_study.rows) == 3 * 2 * 2
    for cfg in dielectric_study.configs:
        for row in (r for r in dielectric_study.rows if r.config == cfg["config"]):
            want = _independent_stats(
                cfg["ior"], cfg["ior_outside"], row.model, dielectric_study.relative_cut_deg
            )
            # Values: the extremes are smooth maxima (grid error ~h^2) or jumps at the critical
            # angle, where both grids resolve the same float64 value to ~1e-5 (the study's grid
            # step is 90/20000 degrees, the reference's 90/400000; F changes by < 1e-5 over the
            # coarser step except right at the TIR kink).  Integrals: trapezoid on 4e5 points
            # across the sqrt kink is accurate to ~1e-8.
            for key in ("max_over", "max_under", "mae_cos", "albedo", "albedo_exact"):
                assert getattr(row, key) == pytest.approx(want[key], abs=2e-5), (row, key)
            assert row.max_rel == pytest.approx(want["max_rel"], rel=1e-3, abs=1e-5), row
            # Angles: to within a few of the study's grid steps (0.0045 degrees), unless the
            # extreme is flat (then any nearby angle is as good) - never the case for these.
            for key in ("max_over_deg", "max_under_deg", "max_rel_deg"):
                if abs(getattr(row, key.removesuffix("_deg"))) > 1e-6:
                    assert getattr(row, key) == pytest.approx(want[key], abs=0.05), (row, key)


def _mp_extremes(ior: float, dps: int = 30):
    """The extremes of Schlick's error for a dielectric seen from outside, found in mpmath.

    Independent of the study's grid and of the fresnelfit code: a coarse scan brackets each
    interior extremum of e(theta) = Schlick - exact, and a golden-section search in mpmath at
    ``dps`` digits narrows the bracket to 1e-12 rad.  Returns ``[(theta_deg, e), ...]`` for the
    maximum and the minimum.
    """

    def err(theta):
        c = mpmath.cos(theta)
        r0 = ((mpmath.mpf(ior) - 1) / (mpmath.mpf(ior) + 1)) ** 2
        return r0 + (1 - r0) * (1 - c) ** 5 - ref.dielectric_mp(c, ior, 1.0, dps=dps)

    theta = np.linspace(0.01, math.pi / 2 - 0.01, 400)
    values = np.array([float(err(mpmath.mpf(t))) for t in theta])
    out = []
    for sign, pick in ((1, np.argmax), (-1, np.argmin)):
        i = int(pick(values))
        with mpmath.workdps(dps):
            a, b = mpmath.mpf(theta[i - 1]), mpmath.mpf(theta[i + 1])
            g = (mpmath.sqrt(5) - 1) / 2
            while b - a > 1e-12:
                x1, x2 = b - g * (b - a), a + g * (b - a)
                if sign * err(x1) > sign * err(x2):
                    b = x2
                else:
                    a = x1
            t = (a + b) / 2
            out.append((float(mpmath.degrees(t)), float(err(t))))
    return out


def test_schlick_glass_extremes_match_an_independent_mpmath_search(dielectric_study):
    """Schlick's largest over- and under-estimate for glass from air, found in mpmath.

    (They are about +0.036 near 85 degrees and -0.020 near 62 degrees; the test derives them
    rather than quoting them.)
    """
    (over_deg, over), (under_deg, under) = _mp_extremes(1.5)
    assert 80 < over_deg < 90 and 55 < under_deg < 70  # the scan found the interior extremes
    row = next(
        r for r in dielectric_study.rows if r.config == "n=1.5 outside" and r.model == "schlick"
    )
    # The study samples a grid of step 90/20000 degrees (7.9e-5 rad): at a smooth extremum the
    # sampled value is within e''(theta) h^2 / 2 < 1e-7 of the true one (|e''| < 10 here), and
    # the sampled angle within one step of the true angle.
    assert row.max_over == pytest.approx(over, abs=1e-6)
    assert row.max_under == pytest.approx(under, abs=1e-6)
    assert row.max_over_deg == pytest.approx(over_deg, abs=0.0045)
    assert row.max_under_deg == pytest.approx(under_deg, abs=0.0045)


def test_schlick_albedo_closed_form(dielectric_study):
    # 2 int_0^1 (R0 + (1 - R0)(1 - mu)^5) mu dmu = R0 + (1 - R0) * 2 B(2, 6) = R0 + (1 - R0)/21.
    for row in (r for r in dielectric_study.rows if r.model == "schlick"):
        n = float(row.config.split()[0].removeprefix("n="))
        r0 = ((n - 1) / (n + 1)) ** 2
        assert row.albedo == pytest.approx(r0 + (1 - r0) / 21, abs=1e-12)


@pytest.mark.parametrize("ior", [1.33, 1.5, 2.4])
def test_exact_albedo_matches_mpmath_quadrature(dielectric_study, ior):
    for side, nt, ni in (("outside", ior, 1.0), ("inside", 1.0, ior)):
        mu_c = math.sqrt(max(0.0, 1 - (nt / ni) ** 2))
        with mpmath.workdps(30):
            points = [0, mu_c, 1] if mu_c > 0 else [0, 1]
            want = float(
                mpmath.quad(
                    lambda mu, nt=nt, ni=ni: 2 * mu * ref.dielectric_mp(mu, nt, ni, dps=30), points
                )
            )
        row = next(r for r in dielectric_study.rows if r.config == f"n={ior:g} {side}")
        # Simpson with the critical angle as a break point: h^1.5 convergence at the kink gives
        # ~2e-7 at the default 20001 samples (see the convergence test).
        assert row.albedo_exact == pytest.approx(want, abs=1e-6)


def test_integrals_converge():
    results = [
        studies.fresnel_accuracy([1.5], sides=["inside"], models=["schlick_ior"], n_samples=n).rows[
            0
        ]
        for n in (501, 2001, 8001, 32001)
    ]
    for key in ("albedo_exact", "albedo", "mae_cos"):
        values = np.array([getattr(r, key) for r in results])
        diffs = np.abs(np.diff(values))
        # Each 4x refinement shrinks the change at least 4x (h^1.5 at the kink -> 8x ideally),
        # and the last change is negligible at table precision.
        assert np.all(diffs[1:] <= diffs[:-1] / 4 + 1e-12), (key, diffs)
        assert diffs[-1] < 1e-6, (key, diffs)


def test_conductor_study_rows_and_tint():
    res = studies.conductor_accuracy([(0.2, 3.0), (1.0, 6.7)], n_samples=4001)
    assert [r.model for r in res.rows] == ["schlick", "f82_tint"] * 2
    for cfg in res.configs:
        rows = {r.model: r for r in res.rows if r.config == cfg["config"]}
        # F82-tint matches exact at normal incidence, hence its albedo is closer than Schlick's.
        assert abs(rows["f82_tint"].albedo - rows["f82_tint"].albedo_exact) < abs(
            rows["schlick"].albedo - rows["schlick"].albedo_exact
        )
        # Schlick with the exact R0 never under-estimates these strongly absorbing metals.
        assert rows["schlick"].max_under > -1e-9


def test_formats_round_trip(dielectric_study):
    rows = list(csv.DictReader(io.StringIO(dielectric_study.render("csv"))))
    assert len(rows) == len(dielectric_study.rows)
    assert float(rows[0]["albedo"]) == dielectric_study.rows[0].albedo
    data = json.loads(dielectric_study.render("json"))
    assert data["rows"][3]["max_under"] == dielectric_study.rows[3].max_under
    assert data["relative_cut_deg"] == 85.0
    md = dielectric_study.render("markdown")
    assert md.count("\n| n=") == len(dielectric_study.rows)
    assert "θ ≤ 85°" in md
    with pytest.raises(ValueError, match="fmt must be one of"):
        dielectric_study.render("xml")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"iors": [1.0]}, "each ior must be"),
        ({"iors": [-2.0]}, "each ior must be"),
        ({"iors": []}, "at least one"),
        ({"sides": ["above"]}, "sides must be drawn from"),
        ({"models": ["blinn"]}, "models must be drawn from"),
        ({"n_samples": 2}, "n_samples must be an integer >= 3"),
        # Refused from an estimate before allocating (it would need ~360 GiB).
        ({"n_samples": 10**9}, "needs about .* more than the"),
        ({"relative_cut_deg": 95}, "relative_cut_deg"),
    ],
)
def test_invalid_study_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        studies.fresnel_accuracy(**kwargs)


def test_plot_writes_png_atomically(tmp_path, dielectric_study):
    out = studies.plot(dielectric_study, tmp_path / "study.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study.png"]  # no temporary left
    with pytest.raises(FileNotFoundError, match="does not exist"):
        studies.plot(dielectric_study, tmp_path / "missing" / "study.png")
