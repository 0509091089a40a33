"""Atomic file output: nothing half-written, links written through, permissions kept, read-only
files left alone, and groups of files written all or nothing; in shared sticky folders no other
user's link followed and no other user's file replaced; a held output folder confines writes."""

from __future__ import annotations

import os
import shutil
import stat
from pathlib import Path

import pytest

from fresnelfit import _files
from fresnelfit._files import (
    OutputIsInputError,
    atomic_path,
    check_not_inputs,
    transaction,
    write_text_atomic,
)


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _listing(folder):
    return sorted(p.name for p in folder.iterdir())


def test_atomic_write_has_umask_permissions(tmp_path):
    path = write_text_atomic(tmp_path / "a.txt", "hello")
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~_umask()
    assert path.read_text() == "hello"


def test_failed_write_leaves_nothing_and_keeps_the_old_file(tmp_path):
    target = tmp_path / "b.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("writer failed")
    assert target.read_text() == "old"
    assert _listing(tmp_path) == ["b.txt"]


def test_replacing_a_file_keeps_its_permission_bits(tmp_path):
    target = tmp_path / "c.txt"
    target.write_text("old")
    os.chmod(target, 0o640)  # differs from what any usual umask gives a new file
    write_text_atomic(target, "new")
    assert target.read_text() == "new"
    assert stat.S_IMODE(target.stat().st_mode) == 0o640


def test_writes_through_a_symlink_and_keeps_the_link(tmp_path):
    real_dir = tmp_path / "real"
    real_dir.mkdir()
    target = real_dir / "data.txt"
    target.write_text("old")
    os.chmod(target, 0o600)
    link = tmp_path / "link.txt"
    link.symlink_to(target)
    write_text_atomic(link, "new")
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert target.read_text() == "new"
    assert stat.S_IMODE(target.stat().st_mode) == 0o600
    # The temporary went beside the target and is gone; nothing new beside the link.
    assert _listing(real_dir) == ["data.txt"]
    assert _listing(tmp_path) == ["link.txt", "real"]


def test_a_dangling_symlink_creates_its_target(tmp_path):
    link = tmp_path / "link.txt"
    link.symlink_to(tmp_path / "new.txt")
    write_text_atomic(link, "x")
    assert link.is_symlink() and (tmp_path / "new.txt").read_text() == "x"


def test_refuses_read_only_files_folders_and_non_regular_files(tmp_path):
    ro = tmp_path / "ro.txt"
    ro.write_text("keep")
    os.chmod(ro, 0o444)
    # Refused even for root (who could write it): a file without write bits is read-only.
    with pytest.raises(PermissionError, match=r"ro\.txt: the file is read-only \(mode 0444\)"):
        write_text_atomic(ro, "new")
    assert ro.read_text() == "keep" and stat.S_IMODE(ro.stat().st_mode) == 0o444
    link = tmp_path / "to_ro.txt"
    link.symlink_to(ro)
    with pytest.raises(PermissionError, match=r"to_ro\.txt \(a link to .*ro\.txt\)"):
        write_text_atomic(link, "new")
    (tmp_path / "folder").mkdir()
    with pytest.raises(IsADirectoryError, match="it is a folder"):
        write_text_atomic(tmp_path / "folder", "x")
    os.mkfifo(tmp_path / "fifo")
    with pytest.raises(ValueError, match="not a regular file"):
        write_text_atomic(tmp_path / "fifo", "x")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        write_text_atomic(tmp_path / "missing" / "x.txt", "x")
    assert _listing(tmp_path) == ["fifo", "folder", "ro.txt", "to_ro.txt"]
    assert ro.read_text() == "keep"


def test_transaction_writes_all_or_nothing(tmp_path):
    old = tmp_path / "old.txt"
    old.write_text("old")
    with pytest.raises(RuntimeError, match="third"), transaction():
        write_text_atomic(tmp_path / "one.txt", "1")
        write_text_atomic(old, "2")
        # Nothing is in place until the whole group succeeded.
        assert not (tmp_path / "one.txt").exists() and old.read_text() == "old"
        raise RuntimeError("third file failed")
    assert _listing(tmp_path) == ["old.txt"] and old.read_text() == "old"
    with transaction():
        write_text_atomic(tmp_path / "one.txt", "1")
        write_text_atomic(old, "2")
    assert (tmp_path / "one.txt").read_text() == "1" and old.read_text() == "2"
    assert _listing(tmp_path) == ["old.txt", "one.txt"]


def test_a_failed_rename_half_way_through_the_commit_is_rolled_back(tmp_path, monkeypatch):
    a, b, c = (tmp_path / f"{n}.txt" for n in "abc")
    a.write_text("old a")
    b.write_text("old b")
    real_replace = os.replace
    calls = []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 3:  # the third rename of the commit fails (c.txt, a new file)
            raise OSError("rename failed")
        return real_replace(src, dst)

    with pytest.raises(OSError, match="rename failed"), transaction():
        for p in (a, b, c):
            write_text_atomic(p, f"new {p.stem}")
        monkeypatch.setattr(_files.os, "replace", replace)
    monkeypatch.undo()
    assert len(calls) >= 3
    assert a.read_text() == "old a" and b.read_text() == "old b" and not c.exists()
    assert _listing(tmp_path) == ["a.txt", "b.txt"]  # no temporaries or backups left


def test_transaction_refuses_the_same_file_twice_and_protected_inputs(tmp_path):
    with pytest.raises(ValueError, match="written twice"), transaction():
        write_text_atomic(tmp_path / "x.txt", "1")
        write_text_atomic(tmp_path / "sub" / ".." / "x.txt", "2")
    assert _listing(tmp_path) == []
    src = tmp_path / "in.txt"
    src.write_text("input")
    os.link(src, tmp_path / "hard.txt")
    (tmp_path / "soft.txt").symlink_to(src)
    for name in ("in.txt", "hard.txt", "soft.txt"):
        with pytest.raises(OutputIsInputError, match="would overwrite the input"):
            with transaction(protect=[src]):
                write_text_atomic(tmp_path / "fine.txt", "ok")
                write_text_atomic(tmp_path / name, "clobbered")
        assert src.read_text() == "input"
    assert _listing(tmp_path) == ["hard.txt", "in.txt", "soft.txt"]


def test_check_not_inputs_compares_files_not_names(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("x")
    (tmp_path / "sub").mkdir()
    check_not_inputs([tmp_path / "other.txt"], [src])  # a new file is not the input
    with pytest.raises(OutputIsInputError):
        check_not_inputs([tmp_path / "sub" / ".." / "in.txt"], [src])


def test_check_not_inputs_ends_with_the_callers_advice(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("x")
    with pytest.raises(OutputIsInputError, match=r"the input .*in\.txt; choose another --out$"):
        check_not_inputs([src], [src], advice="choose another --out")


def _out_with_links(tmp_path):
    """``out`` holding a link out (to ``secret.txt`` beside it) and a link within."""
    out = tmp_path / "out"
    out.mkdir()
    secret = tmp_path / "secret.txt"
    secret.write_text("keep")
    (out / "away.txt").symlink_to(secret)
    (out / "within.txt").symlink_to("plain.txt")
    return out, secret


def test_check_within_refuses_what_a_link_leads_out_of_the_folder(tmp_path):
    out, _ = _out_with_links(tmp_path)
    _files.check_within([out / "new.txt", out / "within.txt"], out)  # links inside are fine
    with pytest.raises(_files.OutputOutsideError, match=r"away\.txt is a symbolic link \(to .*"):
        _files.check_within([out / "new.txt", out / "away.txt"], out)
    with pytest.raises(_files.OutputOutsideError, match=r"it resolves to .* outside the output"):
        _files.check_within([out / ".." / "x.txt"], out)
    # The folder itself may be a link the caller named: its target is the folder.
    (tmp_path / "named").symlink_to(out)
    _files.check_within([tmp_path / "named" / "new.txt"], tmp_path / "named")


def test_transaction_within_a_folder_writes_nothing_through_a_link_out(tmp_path):
    out, secret = _out_with_links(tmp_path)
    with pytest.raises(_files.OutputOutsideError, match=r"away\.txt is a symbolic link"):
        with transaction(within=out):
            write_text_atomic(out / "new.txt", "1")
            write_text_atomic(out / "away.txt", "clobbered")
    assert secret.read_text() == "keep"
    assert _listing(out) == ["away.txt", "within.txt"]
    with transaction(within=out):
        write_text_atomic(out / "within.txt", "2")  # through a link that stays inside
    assert (out / "plain.txt").read_text() == "2" and (out / "within.txt").is_symlink()


def test_link_inside_finds_a_link_the_folder_holds_on_the_way(tmp_path):
    ds = tmp_path / "ds"
    (ds / "real").mkdir(parents=True)
    (tmp_path / "elsewhere").mkdir()
    (ds / "sub").symlink_to(tmp_path / "elsewhere")
    (tmp_path / "mine").symlink_to(ds)  # a link outside the folder, to it: followed
    assert _files.link_inside(ds / "sub" / "out", ds) == ds / "sub"
    assert _files.link_inside(ds / "sub" / ".." / "fit", ds) == ds / "sub"
    assert _files.link_inside(tmp_path / "mine" / "sub" / "x", ds) == tmp_path / "mine" / "sub"
    assert _files.link_inside(ds / "sub", tmp_path / "mine") == ds / "sub"
    assert _files.link_inside(ds / "real" / "fit", ds) is None
    assert _files.link_inside(tmp_path / "mine" / "fit", ds) is None
    assert _files.link_inside(tmp_path / "elsewhere" / "fit", ds) is None


# ---- shared folders: another user's link or file in a sticky folder ---------------------------

OTHER, THIRD = 54321, 54322  # user ids of no one on the machine: "another user"
needs_root = pytest.mark.skipif(
    not hasattr(os, "geteuid") or os.geteuid() != 0,
    reason="giving a link or file to another user (chown) needs root",
)


def _sticky(folder, owner=None):
    folder.mkdir()
    folder.chmod(0o1777)
    if owner is not None:
        os.chown(folder, owner, owner)
    return folder


@needs_root
def test_another_users_link_in_a_sticky_shared_folder_is_not_followed(tmp_path):
    shared = _sticky(tmp_path / "shared")
    victim = tmp_path / "notes.txt"
    victim.write_text("keep")
    for name, to in (("a.txt", victim), ("d", tmp_path), ("new.txt", tmp_path / "new.txt")):
        (shared / name).symlink_to(to)
        os.lchown(shared / name, OTHER, OTHER)
    for out in (shared / "a.txt", shared / "d" / "notes.txt", shared / "new.txt"):
        with pytest.raises(_files.OutputLinkError, match=rf"owned by user id {OTHER} in "):
            write_text_atomic(out, "clobbered")
    # The same rule on a link in a link's target: a link of mine to the planted one.
    (tmp_path / "mine.txt").symlink_to(shared / "a.txt")
    with pytest.raises(_files.OutputLinkError, match=r"shared/a\.txt is a symbolic link"):
        write_text_atomic(tmp_path / "mine.txt", "clobbered")
    assert victim.read_text() == "keep" and not (tmp_path / "new.txt").exists()
    assert sorted(p.name for p in shared.iterdir()) == ["a.txt", "d", "new.txt"]


@needs_root
def test_another_users_file_in_a_sticky_folder_is_refused_and_no_backup_is_left(tmp_path):
    folder = _sticky(tmp_path / "shared", owner=OTHER)
    planted = folder / "report.json"
    planted.write_text("planted")
    planted.chmod(0o666)
    os.chown(planted, THIRD, THIRD)
    with pytest.raises(PermissionError, match=rf"belongs to user id {THIRD} .* sticky folder"):
        write_text_atomic(planted, "new")
    assert _listing(folder) == ["report.json"] and planted.read_text() == "planted"
    os.chown(planted, OTHER, OTHER)  # the folder's owner's: refused too (the caller is neither)
    with pytest.raises(PermissionError, match="sticky folder"):
        write_text_atomic(planted, "new")
    os.chown(folder, 0, 0)  # the caller's folder: its files may be replaced
    write_text_atomic(planted, "new")
    assert planted.read_text() == "new" and _listing(folder) == ["report.json"]


@needs_root
def test_a_commit_makes_no_backup_it_could_not_remove(tmp_path):
    """As another user (this process's effective user id, for the commit only): renaming over a
    third user's file in a sticky folder fails, and the commit must not leave behind the
    hard-link backup of that file, which it could not remove."""
    import tempfile

    top = Path(tempfile.mkdtemp(prefix="ff-commit-"))  # outside the root-only tmp_path
    try:
        top.chmod(0o755)
        folder = _sticky(top / "shared")
        target = folder / "report.json"
        target.write_text("planted")
        target.chmod(0o666)  # linkable by anyone (fs.protected_hardlinks allows it then)
        os.chown(target, THIRD, THIRD)
        tmp = folder / ".tmp.json"
        os.seteuid(OTHER)
        try:
            tmp.write_text("new")
            with pytest.raises(PermissionError):
                _files._commit([(tmp, target, target)])
            tmp.unlink()
        finally:
            os.seteuid(0)
        assert _listing(folder) == ["report.json"]  # no .report.json.PID.0.bak
        assert target.read_text() == "planted"
    finally:
        shutil.rmtree(top)


# ---- an output folder held open -----------------------------------------------------------------


def _dataset_with_fit(tmp_path):
    ds, away = tmp_path / "ds", tmp_path / "away"
    (ds / "fit").mkdir(parents=True)
    away.mkdir()
    return ds, away


def _swap(ds, away):
    """What the dataset's owner may do meanwhile: move ``fit`` aside, link ``fit`` elsewhere."""
    os.rename(ds / "fit", ds / "moved")
    (ds / "fit").symlink_to(away, target_is_directory=True)


def test_a_held_folder_refuses_a_link_planted_on_its_path(tmp_path):
    ds, away = _dataset_with_fit(tmp_path)
    with _files.OutputFolder(ds / "fit", no_links_in=ds) as folder:
        _swap(ds, away)
        with pytest.raises(_files.OutputOutsideError, match=r"fit is a symbolic link inside .*"):
            with transaction(within=folder):  # refused when the group starts
                write_text_atomic(ds / "fit" / "report.json", "x")
    assert _listing(away) == [] and _listing(ds / "moved") == []


def test_a_held_folder_refuses_a_link_planted_while_its_files_are_written(tmp_path):
    ds, away = _dataset_with_fit(tmp_path)
    with _files.OutputFolder(ds / "fit", no_links_in=ds) as folder:
        with pytest.raises(
            _files.OutputOutsideError, match=r"made after the folder was checked; .* nothing was"
        ):
            with transaction(within=folder):
                write_text_atomic(ds / "fit" / "report.json", "x")
                _swap(ds, away)  # after the first file, before the renames
    assert _listing(away) == [] and _listing(ds / "moved") == []  # no file, no temporary


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc/self/fd (Linux)")
def test_a_held_folder_gets_its_files_even_if_the_path_changes_after_the_last_check(
    tmp_path, monkeypatch
):
    # The checks bypassed, as if the link came between the last check and the renames: the
    # renames go through the folder's descriptor, never through the new link.
    ds, away = _dataset_with_fit(tmp_path)
    with _files.OutputFolder(ds / "fit", no_links_in=ds) as folder:
        monkeypatch.setattr(_files.OutputFolder, "verify", lambda self, later=False: None)
        with transaction(within=folder):
            with atomic_path(ds / "fit" / "report.json") as tmp:
                tmp.write_text("the report")
                _swap(ds, away)  # while the file is written
    assert _listing(away) == []
    assert _listing(ds / "moved") == ["report.json"]
    assert (ds / "moved" / "report.json").read_text() == "the report"
