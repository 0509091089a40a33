"""The cache folder as a trust boundary (fresnelfit._cache): what another user could plant there
never runs, files that do not match their name count as absent, and folders are private.

JAX's persistent cache in the same folder loads executables, so the folder itself is the
boundary: it must be the user's own and writable by nobody else, as ssh asks of its keys; and
what fresnelfit itself reads back (plans, programs) is never unpickled and carries its own key
and checksum.  The cross-process cases run fresh interpreters, since the folder is chosen when
fresnelfit is imported.
"""

from __future__ import annotations

import json
import os
import pickle
import stat
import subprocess
import sys
import warnings
import zlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fresnelfit import _cache, _programs, camera, envmap
from fresnelfit import prefilter as P

# A few of fresnelfit's kept programs (the camera's, the fast prefilter's sums) and a fast
# Phong plan: programs/ and plans/, small enough to compile in a second or two.  The child
# reports the JAX cache folder in use, the CacheWarnings and its results.
CHILD = r"""
import json, os, sys, warnings
if len(sys.argv) > 1:
    os.umask(int(sys.argv[1], 8))
warnings.simplefilter("always")
with warnings.catch_warnings(record=True) as caught:
    import jax
    import numpy as np
    from fresnelfit import camera, envmap, prefilter
    cam = camera.Camera.look_at((0.3, 0.4, 2.5), (0, 0, 0), (0, 1, 0), 0.8, 1.0, 0.1, 10.0)
    points = np.linspace(-1, 1, 15, dtype=np.float32).reshape(5, 3)
    clip = np.asarray(camera._project(cam, points))
    cube = envmap.CubeMap(np.linspace(0.1, 2, 6 * 4 * 4 * 3, dtype=np.float32).reshape(6, 4, 4, 3))
    lobe = np.asarray(prefilter.phong(cube, 9.0, method="fast").levels[0])
print(json.dumps({
    "jax_cache": jax.config.jax_compilation_cache_dir,
    "warnings": [f"{w.category.__name__}: {w.message}" for w in caught
                 if w.category.__name__ == "CacheWarning"],
    "image": [clip.tolist(), lobe.tolist()],
}))
"""


def _child(folder, umask: str | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["FRESNELFIT_CACHE_DIR"] = str(folder)
    argv = [sys.executable, "-c", CHILD] + ([umask] if umask else [])
    out = subprocess.run(argv, capture_output=True, text=True, env=env, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


class _Planted:
    """What a hostile file would do if it were unpickled: create ``marker``."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _plant(folder, marker) -> int:
    """Replace every program and plan file under ``folder`` with a pickle that creates
    ``marker`` when loaded; the number of files replaced."""
    n = 0
    for path in sorted(folder.rglob("*")):
        if path.is_file() and path.parent.name in ("programs", "plans"):
            path.write_bytes(pickle.dumps(_Planted(marker)))
            n += 1
    return n


def test_folders_are_made_private_whatever_the_umask(tmp_path):
    root = tmp_path / "new" / "cache"
    _child(root, umask="000")
    made = [tmp_path / "new", root, root / "programs", root / "plans"]
    for folder in made:
        assert stat.S_IMODE(folder.stat().st_mode) == 0o700, folder
    # fresnelfit's own files are 0600; JAX writes its cache files with the umask's mode, which
    # the 0700 folder keeps out of everyone else's reach.
    files = [p for sub in ("programs", "plans") for p in (root / sub).iterdir()]
    assert files and all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in files)


def test_a_planted_file_in_the_users_own_folder_never_runs(tmp_path):
    first = _child(tmp_path / "cache")
    marker = tmp_path / "planted-code-ran"
    assert _plant(tmp_path / "cache", marker) >= 4
    second = _child(tmp_path / "cache")
    assert not marker.exists()  # nothing read back is unpickled
    assert second["image"] == first["image"] and second["warnings"] == []


@pytest.mark.parametrize("mode", [0o777, 0o770, 0o702])
def test_a_folder_others_can_write_is_not_used_and_says_so_once(tmp_path, mode):
    folder = tmp_path / "shared"
    first = _child(folder)
    marker = tmp_path / "planted-code-ran"
    _plant(folder, marker)
    before = sorted(str(p) for p in folder.rglob("*"))
    folder.chmod(mode)
    run = _child(folder)
    assert not marker.exists()
    assert run["jax_cache"] is None  # JAX's own cache does not use it either
    assert len(run["warnings"]) == 1, run["warnings"]
    assert str(folder) in run["warnings"][0] and "writable by" in run["warnings"][0]
    assert sorted(str(p) for p in folder.rglob("*")) == before  # nothing written there
    assert run["image"] == first["image"]


def test_a_folder_under_a_folder_others_can_write_is_not_used(tmp_path):
    parent = tmp_path / "open"
    parent.mkdir()
    parent.chmod(0o777)  # not sticky: anyone could move the cache folder away and plant one
    run = _child(parent / "cache")
    assert run["jax_cache"] is None and len(run["warnings"]) == 1
    assert "above it" in run["warnings"][0] or str(parent) in run["warnings"][0]
    parent.chmod(0o1777)  # sticky, as /tmp: no one else may rename our entries
    assert _child(parent / "cache")["warnings"] == []


def _another_user(path) -> None:
    """Give ``path`` to another user (as root), else skip."""
    if os.geteuid() != 0:
        pytest.skip("only root can give a file to another user")
    os.chown(path, 65534, 65534, follow_symlinks=False)


@pytest.fixture
def fresh(tmp_path, monkeypatch):
    """The cache in ``tmp_path/cache`` for this process, with no earlier verdicts."""
    monkeypatch.setenv("FRESNELFIT_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(_cache, "_PRIVATE", set())
    _cache._warn_once.cache_clear()
    yield tmp_path / "cache"
    _cache._warn_once.cache_clear()
    P._phong_plan.cache_clear()


def test_a_folder_of_another_user_is_not_used(fresh):
    fresh.mkdir(mode=0o700)
    _another_user(fresh)
    with pytest.warns(_cache.CacheWarning, match="owned by user id 65534"):
        assert _cache.folder("programs") is None
    assert not (fresh / "programs").exists()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # said once, not at every call
        assert _cache.folder("plans") is None


def test_only_regular_files_of_the_user_are_read(fresh, tmp_path):
    folder = _cache.folder("programs")
    (folder / "mine").write_bytes(b"data")
    assert _cache.read_file(folder, "mine") == b"data"
    (tmp_path / "elsewhere").write_bytes(b"data")
    (folder / "link").symlink_to(tmp_path / "elsewhere")
    assert _cache.read_file(folder, "link") is None
    os.mkfifo(folder / "pipe")  # would block a plain open() for reading
    assert _cache.read_file(folder, "pipe") is None
    (folder / "open").write_bytes(b"data")
    (folder / "open").chmod(0o666)
    assert _cache.read_file(folder, "open") is None
    (folder / "theirs").write_bytes(b"data")
    _another_user(folder / "theirs")
    assert _cache.read_file(folder, "theirs") is None


def _swap(a, b) -> None:
    data_a, data_b = a.read_bytes(), b.read_bytes()
    a.write_bytes(data_b)
    b.write_bytes(data_a)


def _forget(*programs) -> None:
    """As a new process: no program held in memory."""
    for prog in programs:
        prog._memory.clear()
        prog._last = None


def test_swapped_program_files_count_as_absent(fresh):
    rng = np.random.default_rng(0)
    cube = envmap.CubeMap(jnp.asarray(rng.random((6, 4, 4, 1)), jnp.float32))
    d = jnp.asarray(rng.normal(size=(64, 3)), jnp.float32)
    linear = np.asarray(cube.sample(d, filter="linear"))
    nearest = np.asarray(cube.sample(d, filter="nearest"))
    assert np.abs(linear - nearest).max() > 1e-2  # the two programs differ
    files = sorted((fresh / "programs").glob("_sample-*"))
    assert len(files) == 2
    _swap(*files)
    _forget(envmap._base._sample)
    np.testing.assert_array_equal(cube.sample(d, filter="linear"), linear)
    np.testing.assert_array_equal(cube.sample(d, filter="nearest"), nearest)
    # Programs of other shapes swapped: compiled again, not a TypeError.
    cam = camera.Camera.look_at((0.2, 0.3, 3.0), (0, 0, 0), (0, 1, 0), 0.8, 1.0, 0.1, 10.0)
    p5, p3 = (jnp.asarray(rng.normal(size=(n, 3)), jnp.float32) for n in (5, 3))
    want = [np.asarray(camera._project(cam, p)) for p in (p5, p3)]
    _swap(*sorted((fresh / "programs").glob("_project-*"))[-2:])
    _forget(camera._project)
    for p, w in zip((p5, p3), want, strict=True):
        np.testing.assert_array_equal(camera._project(cam, p), w)


def test_swapped_plan_files_count_as_absent(fresh):
    rng = np.random.default_rng(1)
    cube = envmap.CubeMap(jnp.asarray(rng.random((6, 8, 8, 1)) ** 4, jnp.float32))
    P._phong_plan.cache_clear()
    want = [np.asarray(P.phong(cube, s, method="fast").levels[0]) for s in (3.0, 300.0)]
    files = sorted((fresh / "plans").glob("phong-*.npz"))
    assert len(files) == 2
    _swap(*files)
    P._phong_plan.cache_clear()
    for s, w in zip((3.0, 300.0), want, strict=True):
        np.testing.assert_array_equal(P.phong(cube, s, method="fast").levels[0], w)
    P._phong_plan.cache_clear()


def test_a_program_file_holds_no_pickle(fresh):
    cam = camera.Camera.look_at((0.2, 0.3, 3.0), (0, 0, 0), (0, 1, 0), 0.8, 1.0, 0.1, 10.0)
    camera._project(cam, jnp.ones((4, 3), jnp.float32))
    (path,) = (fresh / "programs").glob("_project-*")
    data = path.read_bytes()
    assert data.startswith(_programs.MAGIC)
    # The header is JSON naming its own key; the rest is jax.export's serialized program.
    unpacked = _programs._unpack(data, path.name.removesuffix(_programs.SUFFIX))
    assert unpacked is not None
    exported = jax.export.deserialize(bytearray(unpacked[1]))
    assert exported.in_avals[-1].shape == (4, 3)
    assert _programs._unpack(data, "_project-" + "0" * 32) is None  # another key's file


def test_the_path_to_the_folder_is_checked_link_by_link(fresh, tmp_path, monkeypatch):
    # A link on the way, owned by another user: they could point it elsewhere after the check.
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    (tmp_path / "safe").mkdir(mode=0o755)
    link = tmp_path / "safe" / "cache"
    link.symlink_to(real)
    monkeypatch.setenv("FRESNELFIT_CACHE_DIR", str(link / "jax"))
    assert _cache.folder() == real / "jax"  # the user's own link: used, resolved
    assert _cache.folder("programs") == real / "jax" / "programs"
    _another_user(link)
    with pytest.warns(_cache.CacheWarning, match="symbolic link owned by user id 65534"):
        assert _cache.folder() is None
    # The user's own link, but in a folder others can write (a group's project folder): they
    # could replace the link.
    shared = tmp_path / "project"
    shared.mkdir()
    shared.chmod(0o2775)
    (shared / "cache").symlink_to(real)
    monkeypatch.setenv("FRESNELFIT_CACHE_DIR", str(shared / "cache" / "jax"))
    with pytest.warns(_cache.CacheWarning, match="a folder on the way to it, is writable by"):
        assert _cache.folder() is None


def test_jax_is_handed_the_resolved_folder(tmp_path):
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    (tmp_path / "link").symlink_to(real)
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    env["FRESNELFIT_CACHE_DIR"] = str(tmp_path / "link" / "jax")
    code = "import jax, fresnelfit; print(jax.config.jax_compilation_cache_dir)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.stdout.strip() == str(real / "jax")  # re-pointing the link later changes nothing


def test_a_cache_folder_others_can_enter_is_made_private(fresh):
    # JAX writes its entries with the umask's mode: under umask 000 they are 0666, and a 0755
    # folder would let anyone rewrite them.
    fresh.mkdir(mode=0o755)
    fresh.chmod(0o755)
    entry = fresh / ("jit_f-" + "0" * 64 + "-cache")
    entry.write_bytes(b"planted")
    entry.chmod(0o666)
    kept = fresh / ("jit_g-" + "1" * 64 + "-cache")
    kept.write_bytes(b"ours")
    kept.chmod(0o644)
    assert _cache.folder() == fresh
    assert stat.S_IMODE(fresh.stat().st_mode) == 0o700
    assert not entry.exists() and kept.exists()  # what others could write is gone
    # A folder others can enter that holds more than a cache is not fresnelfit's to change.
    other = fresh.parent / "home"
    other.mkdir(mode=0o755)
    other.chmod(0o755)
    (other / "notes.txt").write_text("mine")
    os.environ["FRESNELFIT_CACHE_DIR"] = str(other)  # restored by the fixture's monkeypatch
    with pytest.warns(_cache.CacheWarning, match="can be entered by others"):
        assert _cache.folder() is None
    assert stat.S_IMODE(other.stat().st_mode) == 0o755


def test_a_refused_subfolder_says_what_is_still_used(fresh):
    fresh.mkdir(mode=0o700)
    (fresh.parent / "elsewhere").mkdir(mode=0o700)
    (fresh / "programs").symlink_to(fresh.parent / "elsewhere")
    with pytest.warns(_cache.CacheWarning) as caught:
        assert _cache.folder("programs") is None
    text = str(caught[0].message)
    assert "programs" in text and "is a symbolic link" in text
    assert "JAX's compilation cache in the folder above is used as before" in text
    assert _cache.folder() == fresh  # the cache folder itself is fine


def test_a_read_only_folder_is_said_once_not_at_every_compilation(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir(mode=0o500)
    folder.chmod(0o500)
    run = _child(folder)
    assert run["jax_cache"] is None and len(run["warnings"]) == 1
    assert "read-only" in run["warnings"][0]
    assert list(folder.iterdir()) == []


def test_the_message_says_who_can_write_the_folder(tmp_path):
    folder = tmp_path / "shared"
    folder.mkdir()
    cases = {0o777: "its group and others", 0o772: "its group and others", 0o770: "its group"}
    for mode, who in {**cases, 0o702: "others"}.items():
        folder.chmod(mode)
        for own in (True, False):
            reason = _cache.untrusted_reason(folder, own=own)
            assert f"is writable by {who} (mode {oct(mode)};" in reason


# Imports fresnelfit, compiles two tiny programs, and reports the JAX cache folder in use and
# every warning (JAX's own included).
SMALL = r"""
import json, warnings
warnings.simplefilter("always")
with warnings.catch_warnings(record=True) as caught:
    import jax, jax.numpy as jnp
    import fresnelfit
    x = jnp.arange(3.0)
    out = [jax.jit(lambda v: v * 2 + 1)(x).tolist(), jax.jit(lambda v: jnp.sin(v))(x).tolist()]
print(json.dumps({
    "jax_cache": jax.config.jax_compilation_cache_dir, "out": out,
    "warnings": [f"{w.category.__name__}: {w.message}" for w in caught],
}))
"""


def _small(env_changes: dict, cwd=None) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "FRESNELFIT_CACHE"))}
    env.update(env_changes)
    argv = [sys.executable, "-c", SMALL]
    out = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=cwd, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_folder_given_to_jax_is_checked_too(tmp_path):
    world = tmp_path / "world"
    world.mkdir()
    world.chmod(0o777)  # as the audit's C18: another user's folder, open to all
    run = _small({"JAX_COMPILATION_CACHE_DIR": str(world), "FRESNELFIT_CACHE_DIR": "off"})
    assert run["jax_cache"] is None  # JAX's persistent cache turned off, not moved
    assert len(run["warnings"]) == 1, run["warnings"]
    text = run["warnings"][0]
    assert text.startswith("CacheWarning: fresnelfit turned JAX's persistent compilation cache off")
    assert f"{world}, is not safe: {world} is writable by its group and others" in text
    assert list(world.iterdir()) == []  # nothing compiled was written there
    # A safe one is kept; missing, it is made private (JAX would make it with the umask's
    # mode), and a relative name is taken from the working folder at import.
    run = _small({"JAX_COMPILATION_CACHE_DIR": "mine", "FRESNELFIT_CACHE_DIR": "off"}, tmp_path)
    assert run["jax_cache"] == str(tmp_path / "mine") and run["warnings"] == []
    assert stat.S_IMODE((tmp_path / "mine").stat().st_mode) == 0o700


def test_jax_entries_it_cannot_read_are_replaced_with_one_warning(tmp_path):
    folder = tmp_path / "cache"
    first = _small({"FRESNELFIT_CACHE_DIR": str(folder)})
    entries = sorted(folder.glob("*-cache"))
    assert len(entries) >= 2 and first["warnings"] == []
    for i, entry in enumerate(entries):  # the audit's C08 (a byte changed) and C08b (cut short)
        data = bytearray(entry.read_bytes())
        if i % 2:
            entry.write_bytes(data[: len(data) * 4 // 10])
        else:
            data[len(data) // 2] ^= 0x5A
            entry.write_bytes(data)
    second = _small({"FRESNELFIT_CACHE_DIR": str(folder)})
    assert second["out"] == first["out"]
    assert len(second["warnings"]) == 1, second["warnings"]  # not one from JAX per entry
    assert second["warnings"][0].startswith(f"CacheWarning: fresnelfit's cache folder {folder}")
    assert f"held {len(entries)} JAX entries that JAX could not read" in second["warnings"][0]
    for entry in entries:  # written again, whole
        assert zlib.decompress(entry.read_bytes())
    third = _small({"FRESNELFIT_CACHE_DIR": str(folder)})
    assert third["warnings"] == [] and third["out"] == first["out"]


def test_only_entries_jax_could_not_read_are_removed(fresh):
    fresh.mkdir(mode=0o700)
    whole = zlib.compress(bytes(range(256)) * 8192)  # 2 MiB out: read in more than one step
    entries = {
        "whole": whole,
        "trailing": whole + b"junk",  # zlib.decompress, as JAX reads, ignores what follows
        "cut": whole[: len(whole) * 4 // 10],
        "changed": whole[:100] + bytes([whole[100] ^ 0x5A]) + whole[101:],
        "empty": b"",
        "other": b"not a format JAX writes",  # not judged: left to JAX
    }
    for name, data in entries.items():
        (fresh / f"jit_{name}-{'0' * 64}-cache").write_bytes(data)
    with pytest.warns(_cache.CacheWarning, match=f"{fresh} held 3 JAX entries that JAX could"):
        assert _cache._heal(fresh) == 3
    left = sorted(p.name.split("-")[0] for p in fresh.glob("*-cache"))
    assert left == ["jit_other", "jit_trailing", "jit_whole"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # checked already: nothing to say
        assert _cache._heal(fresh) == 0
