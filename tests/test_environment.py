"""The suite tests this checkout in this environment, and nothing it happens to find on the machine.

A green run must mean that a new user who clones the repository and runs the README's test command
gets the same result.  These checks fail, with what they found, when the suite is running against
a globally installed package, another copy of fresnelfit, or a console script from elsewhere.
"""

from __future__ import annotations

import importlib
import pkgutil
import sys
import sysconfig
from pathlib import Path

import fresnelfit

REPO = Path(__file__).resolve().parents[1]


def test_fresnelfit_is_imported_from_this_checkout():
    here = Path(fresnelfit.__file__).resolve()
    assert here.is_relative_to(REPO / "fresnelfit"), (
        f"fresnelfit was imported from {here}, not from the checkout under test ({REPO}): "
        "install it editable into the test environment (`pip install -e .[test]`)"
    )


def _allowed_roots() -> list[Path]:
    """The checkout, the running environment, and the base interpreter's standard library."""
    roots = [REPO, Path(sys.prefix), Path(sys.exec_prefix)]
    base = {"base": sys.base_prefix, "platbase": sys.base_exec_prefix}
    roots += [Path(sysconfig.get_paths(vars=base)[k]) for k in ("stdlib", "platstdlib")]
    return [r.resolve() for r in roots]


def _base_site_packages() -> list[Path]:
    """The base interpreter's site-packages, when the suite runs in a virtual environment.

    They lie below the base standard library but are outside the environment: packages there
    are what a new user's fresh venv would not have.
    """
    if sys.prefix == sys.base_prefix:
        return []
    base = {"base": sys.base_prefix, "platbase": sys.base_exec_prefix}
    return [Path(sysconfig.get_paths(vars=base)[k]).resolve() for k in ("purelib", "platlib")]


def _inside_environment(path: Path) -> bool:
    path = path.resolve()
    if any(path.is_relative_to(s) for s in _base_site_packages()):
        return False
    return any(path.is_relative_to(r) for r in _allowed_roots())


def _outside_environment() -> list[str]:
    """Modules loaded from files outside the checkout, the environment and the stdlib."""
    bad = []
    for name, module in list(sys.modules.items()):
        file = getattr(module, "__file__", None)
        if file and not _inside_environment(Path(file)):
            bad.append(f"{name}: {Path(file).resolve()}")
    return sorted(bad)


def test_every_module_comes_from_the_checkout_or_its_environment():
    """Import the whole package and the test dependencies, then check where each module lives."""
    for info in pkgutil.walk_packages(fresnelfit.__path__, "fresnelfit."):
        if not info.name.endswith(".__main__"):  # that one runs the CLI
            importlib.import_module(info.name)
    for name in ("data_synth", "pytest", "hypothesis", "mpmath", "nbclient", "ipykernel"):
        importlib.import_module(name)
    bad = _outside_environment()
    assert not bad, (
        "modules were loaded from outside the checkout and its environment "
        f"(sys.prefix = {sys.prefix}); a new user would not have them:\n  " + "\n  ".join(bad)
    )


def test_no_import_path_outside_the_environment():
    """No ``sys.path`` entry (PYTHONPATH, the user's site-packages, a .pth file) lies elsewhere."""
    bad = [p for p in sys.path if p and Path(p).exists() and not _inside_environment(Path(p))]
    assert not bad, f"sys.path reaches outside the checkout and its environment: {bad}"
