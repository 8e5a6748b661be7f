"""Atomic writes: all or nothing, and files readable as if created plainly."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from leafkit.fsutil import atomic_path, atomic_write, write_json


def test_failed_write_leaves_the_old_file(tmp_path):
    target = tmp_path / "a.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_write(target) as fh:
            fh.write("new, half")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]


def test_success_replaces_and_mode_follows_umask(tmp_path):
    target = tmp_path / "sub" / "b.bin"
    old = os.umask(0o022)
    try:
        with atomic_path(target) as tmp:
            assert tmp.suffix == ".bin" and tmp.parent == target.parent
            tmp.write_bytes(b"xyz")
    finally:
        os.umask(old)
    assert target.read_bytes() == b"xyz"
    assert target.stat().st_mode & 0o777 == 0o644


def test_existing_mode_is_kept(tmp_path):
    target = tmp_path / "c.txt"
    target.write_text("1")
    target.chmod(0o640)
    with atomic_write(target) as fh:
        fh.write("2")
    assert target.stat().st_mode & 0o777 == 0o640 and target.read_text() == "2"


def test_write_json_numpy(tmp_path):
    p = write_json(tmp_path / "d.json", {"a": np.arange(3), "b": np.float32(1.5), "c": tmp_path})
    d = json.loads(p.read_text())
    assert d["a"] == [0, 1, 2] and d["b"] == 1.5 and d["c"] == str(tmp_path)


def test_staging_dir_failure_leaves_the_folder_as_found(tmp_path):
    from leafkit.fsutil import TMP_PREFIX, replace_entries, staging_dir

    new = tmp_path / "new"
    with pytest.raises(RuntimeError):
        with staging_dir(new) as tmp:
            assert tmp.parent == new and tmp.name.startswith(TMP_PREFIX)
            (tmp / "part.txt").write_text("half")
            raise RuntimeError("interrupted")
    assert not new.exists()  # made by the failed run: gone

    old = tmp_path / "old"
    old.mkdir()
    (old / "keep.txt").write_text("old")
    with pytest.raises(RuntimeError):
        with staging_dir(old) as tmp:
            raise RuntimeError("interrupted")
    assert sorted(p.name for p in old.iterdir()) == ["keep.txt"]  # there before: kept, no temporary left

    with staging_dir(old) as tmp:
        (tmp / "keep.txt").write_text("new")
        replace_entries(tmp, old, ["keep.txt"])
    assert sorted(p.name for p in old.iterdir()) == ["keep.txt"]
    assert (old / "keep.txt").read_text() == "new"


def test_staging_dir_refuses_a_second_writer_and_keeps_the_first_ones_files(tmp_path, lock_held_elsewhere):
    from leafkit.errors import OutputError
    from leafkit.fsutil import TMP_PREFIX, staging_dir

    out = tmp_path / "out"
    first = out / f"{TMP_PREFIX}first.tmp"
    first.mkdir(parents=True)
    (first / "frame.png").write_text("first run")
    with lock_held_elsewhere(out):  # the first run is writing
        with pytest.raises(OutputError, match="another leafkit run is writing into"):
            with staging_dir(out):
                pass
        assert (first / "frame.png").read_text() == "first run"  # the refused run removed nothing
    # once the first run is done, the folder can be written again (and what it left is removed)
    with staging_dir(out) as tmp2:
        assert tmp2.is_dir() and not first.exists()
    # within one thread the lock is re-entrant: a step that stages inside a held folder proceeds
    with staging_dir(out), staging_dir(out) as inner:
        assert inner.is_dir()


def test_staging_dir_removes_what_an_interrupted_run_left(tmp_path):
    from leafkit.fsutil import TMP_PREFIX, staging_dir

    out = tmp_path / "out"
    stale = out / f"{TMP_PREFIX}abc.tmp"
    stale.mkdir(parents=True)
    (stale / "half.png").write_text("x")
    with staging_dir(out) as tmp:
        assert not stale.exists() and tmp.is_dir()


def _failing_replace(monkeypatch, fail):
    """os.replace in leafkit.fsutil raising OSError (ENOSPC) for the calls ``fail(src, dst)`` picks."""
    import errno

    import leafkit.fsutil as fs

    real = os.replace

    def replace(src, dst):
        if fail(os.fspath(src), os.fspath(dst)):
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(fs.os, "replace", replace)


def _old_and_new(tmp_path):
    """``src`` with the new entries a and b, ``dst`` with the old ones."""
    src, dst = tmp_path / "src", tmp_path / "dst"
    src.mkdir(), dst.mkdir()
    for name in ("a", "b"):
        (src / name).write_text("new " + name)
        (dst / name).write_text("old " + name)
    return src, dst


def test_replace_entries_restores_the_old_entries(tmp_path, monkeypatch):
    from leafkit.errors import OutputError
    from leafkit.fsutil import replace_entries

    src, dst = _old_and_new(tmp_path)
    _failing_replace(monkeypatch, lambda s, d: s == str(src / "b"))  # the second new entry cannot move in
    with pytest.raises(OutputError, match="the folder is as it was"):
        replace_entries(src, dst, ["a", "b"])
    assert sorted(p.name for p in dst.iterdir()) == ["a", "b"]
    assert (dst / "a").read_text() == "old a" and (dst / "b").read_text() == "old b"
    assert (src / "a").read_text() == "new a"


def test_replace_entries_says_where_an_old_entry_that_cannot_go_back_is(tmp_path, monkeypatch):
    from leafkit.errors import OutputError
    from leafkit.fsutil import BACKUP_PREFIX, TMP_PREFIX, replace_entries

    src, dst = _old_and_new(tmp_path)
    # the second new entry cannot move in, and the old "a" cannot move back either
    _failing_replace(monkeypatch, lambda s, d: s == str(src / "b") or (BACKUP_PREFIX in s and d == str(dst / "a")))
    with pytest.raises(OutputError, match=r"the old a could not be put back and are kept in") as e:
        replace_entries(src, dst, ["a", "b"])
    backups = [p for p in dst.iterdir() if p.name.startswith(BACKUP_PREFIX)]
    assert len(backups) == 1 and str(backups[0]) in str(e.value)
    assert (backups[0] / "a").read_text() == "old a"  # kept, and not taken for a stale temporary folder
    assert not backups[0].name.startswith(TMP_PREFIX)


def test_replace_entries_rolls_back_on_an_interrupt(tmp_path, monkeypatch):
    import leafkit.fsutil as fs
    from leafkit.fsutil import replace_entries

    src, dst = _old_and_new(tmp_path)
    real = os.replace

    def replace(s, d):
        if os.fspath(s) == str(src / "b"):
            raise KeyboardInterrupt
        return real(s, d)

    monkeypatch.setattr(fs.os, "replace", replace)
    with pytest.raises(KeyboardInterrupt):
        replace_entries(src, dst, ["a", "b"])
    assert sorted(p.name for p in dst.iterdir()) == ["a", "b"]
    assert (dst / "a").read_text() == "old a" and (dst / "b").read_text() == "old b"


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="no FIFOs on this platform")
def test_a_fifo_or_device_is_refused_not_replaced(tmp_path):
    """Renaming a temporary file over a FIFO or a device node would replace the node itself (as root,
    `--csv /dev/full` turned /dev/full into a file)."""
    import stat

    from leafkit.cli import main
    from leafkit.errors import OutputError

    fifo = tmp_path / "labels.csv"
    os.mkfifo(fifo)
    with pytest.raises(OutputError, match="not a regular file"):
        write_json(fifo, {"a": 1})
    via_link = tmp_path / "link.json"
    via_link.symlink_to(fifo)
    with pytest.raises(OutputError, match="not a regular file"):
        with atomic_path(via_link):
            pass
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and via_link.is_symlink()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["labels.csv", "link.json"]  # no temporary left
    # the same through a command: one line, exit 2
    log = tmp_path / "log.sqlite"
    assert main(["device", "run", "--port", "sim://", "--log", str(log), "--samples", "1", "--json"]) == 0
    assert main(["samples", "export", "--log", str(log), "--csv", str(fifo)]) == 2
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    if os.path.exists("/dev/null"):
        with pytest.raises(OutputError, match="not a regular file"):
            write_json("/dev/null", {})
        assert stat.S_ISCHR(os.stat("/dev/null").st_mode)
