"""JAX's persistent compilation cache (fresnelfit._cache): on by default in a per-user folder,
moved or turned off by FRESNELFIT_CACHE_DIR, and a folder the user gave JAX is kept.

Each case runs in a fresh interpreter, since the cache is configured when fresnelfit is imported.
"""

from __future__ import annotations

import os
import subprocess
import sys

from fresnelfit import _cache

PROBE = (
    "import jax, jax.numpy as jnp, fresnelfit; "
    "print(jax.config.jax_compilation_cache_dir); "
    "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0.0); "
    "print(float(jax.jit(lambda x: jnp.sin(x) * 3)(1.0)))"
)


def _run(env_changes: dict, tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "FRESNELFIT_CACHE"))}
    env.update({"HOME": str(tmp_path / "home"), "XDG_CACHE_HOME": ""}, **env_changes)
    env = {k: v for k, v in env.items() if v is not None}
    out = subprocess.run(
        [sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, check=True
    )
    return out.stdout.split()[0]


def test_default_folder_is_per_user_and_gets_the_compiled_programs(tmp_path):
    folder = _run({"XDG_CACHE_HOME": None}, tmp_path)
    assert folder == str(tmp_path / "home" / ".cache" / "fresnelfit" / "jax")
    assert any((tmp_path / "home" / ".cache" / "fresnelfit" / "jax").iterdir())


def test_environment_variable_moves_or_disables_it(tmp_path, monkeypatch):
    moved = tmp_path / "elsewhere"
    assert _run({"FRESNELFIT_CACHE_DIR": str(moved), "XDG_CACHE_HOME": None}, tmp_path) == str(
        moved
    )
    assert any(moved.iterdir())
    assert _run({"FRESNELFIT_CACHE_DIR": "off", "XDG_CACHE_HOME": None}, tmp_path) == "None"
    assert not (tmp_path / "home" / ".cache").exists()
    # The folder is a function of the environment alone (read at import by enable(), which
    # the two runs above check end to end): the other spellings, in this process.
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    for off in ("", "0", "none", "OFF", " off "):
        monkeypatch.setenv("FRESNELFIT_CACHE_DIR", off)
        assert _cache.cache_dir() is None and _cache.plan_dir() is None
    monkeypatch.setenv("FRESNELFIT_CACHE_DIR", str(moved))
    assert _cache.plan_dir() == moved / "plans"
    monkeypatch.delenv("FRESNELFIT_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert _cache.cache_dir() == tmp_path / "xdg" / "fresnelfit" / "jax"


def test_a_folder_the_user_gave_jax_is_kept(tmp_path):
    own = tmp_path / "mine"
    got = _run({"JAX_COMPILATION_CACHE_DIR": str(own), "XDG_CACHE_HOME": None}, tmp_path)
    assert got == str(own)
