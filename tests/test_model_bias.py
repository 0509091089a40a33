"""The Fresnel-model bias study (fresnelfit.studies.bias): a control pair (render and fit with
the same model) must recover the truth, and Schlick's approximation fitted to exact-Fresnel
data must show the bias the published table (``docs/model_bias.md``, made by
``docs/make_bias_study.py``; the README quotes some of its rows) reports, in sign and size.

The table is the single source of the numbers: the test reads it, and reproduces some of its
rows on the scene the script makes it with (the script is run up to its ``model_bias`` call,
which the test intercepts to take the environment and arguments), on fewer truths.  A change
of the study's results fails here until the table is made again (``python
docs/make_bias_study.py``) and the README's rows are updated from it.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import numpy as np
import pytest

from fresnelfit import fresnel
from fresnelfit.studies.bias import model_bias

ROOT = Path(__file__).resolve().parents[1]
TABLE = ROOT / "docs" / "model_bias.md"
README = ROOT / "README.md"

# The truths reproduced: glass-like and high IORs, both exponents of the table (the README
# discusses these; IOR 1.1, where R0 is 0.2% and the fit cannot tell it from 0, is left out).
IORS = (1.5, 2.2)
EXPONENTS = (16.0, 128.0)

# The reproduction is the table's computation (same script, scene, view and start) with 4
# truths in the batch instead of 14; measured, it differs from the table by 0.02 percentage
# points at most (the exponent bias at IOR 1.5, s = 128: -9.74% against -9.72%), 0.2% of that
# bias.  Each bias must be within 10% of the table's (room for another CPU's float32 rounding
# in the solves, 50x the measured difference) plus half the table's last printed digit.  A
# wrong sign or a bias off by a quarter fails.  (A reduced view is no cheaper, the time is
# compilation, and it is not comparable: at 24^2 the exponent bias is -4.4% against -6.6%.)
RELATIVE_SPREAD = 0.10

_CELL = re.compile(r"^(?P<value>[-+]?[\d.]+)%?(?: \((?P<bias>[-+][\d.]+)(?P<pct>%?)\))?$")


def _number(text: str) -> tuple[float, float]:
    """A printed number and half its last digit (its rounding)."""
    decimals = len(text.split(".")[1]) if "." in text else 0
    return float(text), 0.5 * 10.0**-decimals


def _cell(text: str) -> dict[str, tuple[float, float]]:
    """``"1.5239 (+1.59%)"`` -> value and bias (a fraction), each with its rounding;
    ``"0.92%"`` -> value 0.92."""
    m = _CELL.match(text.strip())
    assert m, f"unreadable table cell {text!r}"
    out = {"value": _number(m["value"])}
    if m["bias"] is not None:
        b, r = _number(m["bias"])
        out["bias"] = (b / 100, r / 100) if m["pct"] else (b, r)
    return out


def _tables(text: str) -> list[dict[str, str]]:
    """Every row of the markdown tables in ``text`` whose header starts with "| data |", as
    {column header: cell}."""
    rows, header = [], None
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")] if "|" in line else None
        if cells is None:
            header = None
        elif cells[0] == "data":
            header = cells
        elif header and not set(cells[0]) <= {"-", ":"}:
            rows.append(dict(zip(header, cells, strict=True)))
    return rows


def _published(render_model: str, fit_model: str) -> dict[tuple[float, float], dict]:
    """The table's rows of one pair, by (IOR, exponent)."""
    pair = (render_model, fit_model)
    rows = [r for r in _tables(TABLE.read_text()) if (r["data"], r["fitted with"]) == pair]
    assert rows, f"{TABLE} has no {render_model} -> {fit_model} rows"
    return {(float(r["IOR"]), float(r["exponent"])): r for r in rows}


def _table_scene():
    """The environment and ``model_bias`` arguments ``docs/make_bias_study.py`` uses."""
    spec = importlib.util.spec_from_file_location(
        "make_bias_study", TABLE.parent / "make_bias_study.py"
    )
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)

    class Intercepted(Exception):
        pass

    def intercept(environment, **kwargs):
        raise Intercepted(environment, kwargs)

    script.model_bias = intercept  # the script's own name for it; nothing is written
    with pytest.raises(Intercepted) as caught:
        script.main()
    return caught.value.args


@pytest.fixture(scope="module")
def study():
    environment, kwargs = _table_scene()
    kwargs = {**kwargs, "iors": IORS, "exponents": EXPONENTS}
    return model_bias(
        environment, pairs=(("dielectric", "dielectric"), ("dielectric", "schlick")), **kwargs
    )


def test_the_control_pair_recovers_the_truth(study):
    control = [r for r in study.rows if r.fit_model == "dielectric"]
    assert len(control) == len(IORS) * len(EXPONENTS) and all(r.converged for r in control)
    for r in control:  # noise-free data of the fitted model
        assert abs(r.bias("ior")) < 1e-4 and abs(r.bias("exponent")) < 1e-3, r
        assert abs(r.bias("kd")) < 1e-4 and r.residual < 1e-4, r


def test_schlick_shows_the_published_bias_in_sign_and_size(study):
    published = _published("dielectric", "schlick")
    rows = [r for r in study.rows if r.fit_model == "schlick"]
    assert len(rows) == len(IORS) * len(EXPONENTS) and all(r.converged for r in rows)
    columns = {
        "ior": "IOR fit (bias)",
        "r0": "R0 fit (bias)",
        "exponent": "exponent fit (bias)",
        "kd": "kd fit (bias)",
    }
    for r in rows:
        row = published[(r.ior, r.exponent)]
        for name, column in columns.items():
            want, rounding = _cell(row[column])["bias"]
            got = r.bias(name)
            where = (r.ior, r.exponent, name, got, want)
            assert np.sign(got) == np.sign(want) != 0, where
            assert abs(got - want) <= RELATIVE_SPREAD * abs(want) + rounding, where
        want, rounding = _cell(row["residual RMS"])["value"]
        assert abs(100 * r.residual - want) <= RELATIVE_SPREAD * want + rounding, (r, want)
        # Consistent columns: the reported IOR is the R0's.
        assert abs(r.r0_fit - float(fresnel.r0_from_ior(r.ior_fit))) < 1e-6


def test_the_table_and_plot_are_written(study, tmp_path):
    table = study.to_markdown()
    assert (
        table.count("\n") == 2 + len(study.rows)
        and "| dielectric | schlick | 2.20 | 128 |" in table
    )
    # The published table is this method's output (same columns).
    assert table.splitlines()[:2] == TABLE.read_text().splitlines()[:2]
    png = study.plot(tmp_path / "bias.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _readme_rows(text: str) -> tuple[float, list[dict[str, str]]]:
    """The rows of the README's bias-study section and the exponent it says they have."""
    section = text.split("### How wrong is Schlick, in the parameters it recovers?", 1)[1]
    section = section.split("\n#", 1)[0]
    exponent = re.search(r"rows, exponent (\d+)", section)
    assert exponent, "the README's bias rows no longer say their exponent"
    return float(exponent[1]), _tables(section)


def test_the_readme_rows_are_the_tables():
    """The README quotes rows of docs/model_bias.md: each number as printed there, rounded to
    the README's digits (``-44.4%`` for ``-44.37%``)."""
    _check_readme_rows(README.read_text())


def _check_readme_rows(text: str) -> None:
    exponent, rows = _readme_rows(text)
    assert len(rows) >= 3
    names = {"Schlick": "schlick"}
    for row in rows:
        pair = tuple(names.get(row[k], row[k]) for k in ("data", "fitted with"))
        source = _published(*pair)[(float(row["true IOR"]), exponent)]
        for column, cell in row.items():
            if column in ("data", "fitted with", "true IOR"):
                continue
            quoted, published = _cell(cell), _cell(source[column])
            for part, (value, rounding) in quoted.items():
                assert abs(value - published[part][0]) <= rounding + 1e-12, (row, column)
