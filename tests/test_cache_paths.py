"""The cache folder's path (fresnelfit._cache): the part of it that does not exist yet is checked
as it is made, a relative name cannot follow the working folder, and the environment's folders
are used only as the XDG Base Directory specification allows.

The second audit's C01 to C04: a ``..`` after a missing folder, a folder someone else makes in
the race between the check and the ``mkdir``, a relative ``FRESNELFIT_CACHE_DIR`` followed by
``os.chdir`` into a downloaded dataset, and a relative ``XDG_CACHE_HOME``, each of which led the
cache into a folder another user could write.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from fresnelfit import _cache


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """No earlier verdicts, and the cache's environment variables unset (each test sets its
    own)."""
    for name in ("FRESNELFIT_CACHE_DIR", "XDG_CACHE_HOME"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(_cache, "_PRIVATE", set())
    _cache._warn_once.cache_clear()
    yield tmp_path
    _cache._warn_once.cache_clear()


def _open_folder(path: Path) -> Path:
    path.mkdir()
    path.chmod(0o777)  # not sticky: whoever can write it can rename what it holds
    return path


def test_a_dotdot_after_a_missing_folder_is_checked_like_the_rest(fresh, monkeypatch):
    shared = _open_folder(fresh / "shared")
    monkeypatch.setenv("FRESNELFIT_CACHE_DIR", str(fresh / "new" / ".." / "shared" / "cache"))
    with pytest.warns(_cache.CacheWarning, match=re.escape(f"{shared}, a folder on the way")):
        assert _cache.folder() is None
    assert not (fresh / "new").exists() and not (shared / "cache").exists()
    # Through a private folder: used, made, and handed on resolved (nothing else made).
    (fresh / "mine").mkdir(mode=0o700)
    monkeypatch.setenv("FRESNELFIT_CACHE_DIR", str(fresh / "a" / "b" / ".." / ".." / "mine/c"))
    assert _cache.folder() == fresh / "mine" / "c"
    assert not (fresh / "a").exists()
    assert sorted(p.name for p in fresh.iterdir()) == ["mine", "shared"]


@pytest.mark.parametrize("winner", ["mode 0777", "another user"])
def test_a_folder_someone_else_makes_in_the_race_is_checked(fresh, monkeypatch, winner):
    # Another user makes the first missing folder between fresnelfit's check of the path and
    # its mkdir (as the audit did, pausing at that mkdir): it is checked like any existing one.
    race = fresh / "race"
    if winner == "another user" and os.geteuid() != 0:
        pytest.skip("only root can give a folder to another user")
    real_mkdir = os.mkdir

    def mkdir(path, mode=0o777, **kwargs):
        if Path(path) == race and not race.exists():
            real_mkdir(race)
            if winner == "mode 0777":
                race.chmod(0o777)
            else:
                race.chmod(0o755)
                os.chown(race, 65534, 65534)
        return real_mkdir(path, mode, **kwargs)

    monkeypatch.setattr(os, "mkdir", mkdir)
    monkeypatch.setenv("FRESNELFIT_CACHE_DIR", str(race / "jax"))
    why = "writable by its group and others" if winner == "mode 0777" else "user id 65534"
    with pytest.warns(_cache.CacheWarning, match=why):
        assert _cache.folder() is None
    assert list(race.iterdir()) == []  # nothing made inside it


CHILD = r"""
import json, os, sys, warnings
warnings.simplefilter("always")
with warnings.catch_warnings(record=True) as caught:
    import jax
    from fresnelfit import _cache
    os.chdir(sys.argv[1])  # into a downloaded dataset, after the import
    plans = _cache.folder("plans")
print(json.dumps({
    "jax": jax.config.jax_compilation_cache_dir, "plans": str(plans),
    "warnings": [str(w.message) for w in caught if w.category.__name__ == "CacheWarning"],
}))
"""


def test_a_relative_cache_folder_does_not_follow_the_working_folder(tmp_path):
    (tmp_path / "work").mkdir()
    dataset = tmp_path / "dataset"
    (dataset / "ffc" / "plans").mkdir(parents=True, mode=0o700)  # what the dataset ships
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["FRESNELFIT_CACHE_DIR"] = "ffc"
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(dataset)],
        capture_output=True, text=True, env=env, cwd=tmp_path / "work", check=True,
    )  # fmt: skip
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["jax"] == str(tmp_path / "work" / "ffc")
    assert got["plans"] == str(tmp_path / "work" / "ffc" / "plans")
    assert got["warnings"] == []


def test_a_relative_cache_folder_is_made_absolute_once(fresh, monkeypatch):
    monkeypatch.setenv("FRESNELFIT_CACHE_DIR", "relative-cache")
    first = _cache.cache_dir()
    assert first is not None and first.is_absolute()
    monkeypatch.chdir(fresh)
    assert _cache.cache_dir() == first and _cache.plan_dir() == first / "plans"


def test_a_relative_xdg_cache_home_is_ignored(fresh, monkeypatch):
    monkeypatch.setenv("HOME", str(fresh / "home"))
    monkeypatch.chdir(fresh)
    for xdg in (".cache", "cache", ""):
        monkeypatch.setenv("XDG_CACHE_HOME", xdg)
        assert _cache.cache_dir() == fresh / "home" / ".cache" / "fresnelfit" / "jax"
    monkeypatch.setenv("XDG_CACHE_HOME", str(fresh / "xdg"))
    assert _cache.cache_dir() == fresh / "xdg" / "fresnelfit" / "jax"


@pytest.mark.parametrize("home", ["", "relative/home", "."])
@pytest.mark.parametrize("variable", [None, "~/cache"])
def test_a_home_folder_that_is_not_absolute_turns_the_cache_off(fresh, monkeypatch, home, variable):
    monkeypatch.setenv("HOME", home)
    monkeypatch.chdir(fresh)
    if variable is not None:
        monkeypatch.setenv("FRESNELFIT_CACHE_DIR", variable)
    with pytest.warns(_cache.CacheWarning, match=re.escape(f"HOME is {home!r}, not an absolute")):
        assert _cache.cache_dir() is None
    assert _cache.folder() is None and _cache.plan_dir() is None
    assert list(fresh.iterdir()) == []
