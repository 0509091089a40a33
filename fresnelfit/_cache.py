"""JAX's persistent compilation cache, on by default in a per-user folder.

Every new Python process or Jupyter kernel would otherwise compile fresnelfit's programs again
(seconds each on a laptop CPU).  Importing fresnelfit points JAX's persistent cache at
``$FRESNELFIT_CACHE_DIR``, else ``$XDG_CACHE_HOME/fresnelfit/jax``, else
``~/.cache/fresnelfit/jax``, and caches every compilation (JAX's default skips those under
1 s, but fresnelfit's first calls are made of many shorter ones: caching them too halves a warm
first render, ``benchmarks/RESULTS.md``); a later process then loads the compiled programs
instead of compiling them (a warm first call).

* ``FRESNELFIT_CACHE_DIR=/some/folder`` moves the cache; ``FRESNELFIT_CACHE_DIR=off`` (or ``0``,
  ``none``, an empty string) leaves JAX's configuration untouched.
* A cache folder that the user already gave JAX (``jax.config.update("jax_compilation_cache_dir",
  ...)`` before importing fresnelfit, or ``JAX_COMPILATION_CACHE_DIR``) is kept as it is.
* The plans of the fast Phong prefiltering (``plans/``, NumPy work of about a second for a
  6 x 128^2 chain) are kept there too, named by a hash of the job and of the planning code.
* So are the executables of fresnelfit's own compiled programs (``programs/``,
  :mod:`fresnelfit._programs`): JAX's cache spares a new process the compilation but not the
  tracing and lowering that compute its key; these files spare it both (a warm first 256^2
  render 0.3 s instead of 1.5 s).
* Deleting the folder is always safe: it only holds compiled programs, keyed by JAX's version,
  the program and the devices, and plans that are made again when missing.
"""

from __future__ import annotations

import os
from pathlib import Path

import jax

__all__ = ["DISABLED", "MIN_COMPILE_SECONDS", "cache_dir", "enable", "plan_dir", "program_dir"]

#: The values of FRESNELFIT_CACHE_DIR that turn the cache off.
DISABLED = ("", "0", "off", "none", "false", "no")
#: Compilations faster than this are not written to the cache (JAX's default is 1 s; 0 caches
#: every one: measured, a warm first 256^2 render takes 2.8 s with 0, 5.3 s with 0.2).
MIN_COMPILE_SECONDS = 0.0


def cache_dir() -> Path | None:
    """The folder fresnelfit uses for JAX's compilation cache, or ``None`` when it is off."""
    env = os.environ.get("FRESNELFIT_CACHE_DIR")
    if env is not None:
        return None if env.strip().lower() in DISABLED else Path(env).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "fresnelfit" / "jax"


def plan_dir() -> Path | None:
    """Where fresnelfit keeps the plans of its fast Phong prefiltering (NumPy work that a warm
    first call would otherwise repeat: :mod:`fresnelfit.prefilter`): ``plans/`` in
    :func:`cache_dir`, or ``None`` when the cache is off."""
    folder = cache_dir()
    return None if folder is None else folder / "plans"


def program_dir() -> Path | None:
    """Where fresnelfit keeps the executables of its compiled programs, so that a new process
    runs them without tracing them again (:mod:`fresnelfit._programs`): ``programs/`` in
    :func:`cache_dir`, or ``None`` when the cache is off."""
    folder = cache_dir()
    return None if folder is None else folder / "programs"


def enable() -> Path | None:
    """Point JAX's persistent compilation cache at :func:`cache_dir` (module docstring), unless
    it is off or the user configured a cache folder already; returns the folder in use (or
    ``None``).  Called once when fresnelfit is imported."""
    current = jax.config.jax_compilation_cache_dir
    if current:
        return Path(current)
    folder = cache_dir()
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: run without the cache rather than fail to import
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_SECONDS)
    return folder
