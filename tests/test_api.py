"""The public surface: every exported name exists, is documented, and heavy imports stay lazy."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

MODULES = [
    "fresnel",
    "fresnel.formulas",
    "fresnel.models",
    "envmap",
    "io",
    "sh",
    "shading",
    "prefilter",
    "camera",
    "mesh",
    "raster",
    "render",
    "studies",
    "studies.bias",
    "lighting",
    "scenes",
    "io.dataset",
    "fit",
]


@pytest.mark.parametrize("name", MODULES)
def test_every_public_name_is_documented(name):
    module = importlib.import_module(f"fresnelfit.{name}")
    assert module.__doc__, name
    for public in module.__all__:
        obj = getattr(module, public)
        if callable(obj) and not isinstance(obj, type(sys)):
            assert obj.__doc__ and obj.__doc__.strip(), f"{name}.{public} has no docstring"


def test_importing_fresnelfit_does_not_load_gl_or_pyplot():
    code = (
        "import sys, fresnelfit; "
        "print('moderngl' in sys.modules, 'matplotlib.pyplot' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
