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
