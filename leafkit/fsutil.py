"""File writing that never leaves a half-written file behind.

Everything leafkit writes for a user (reports, exports, calibration files,
datasets, logs) goes through :func:`atomic_write` or :func:`atomic_path`: the
content is written to a temporary file in the destination folder, flushed,
fsync'ed and renamed over the destination, so a crash or a bad input never
leaves a truncated file where a good one was expected.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from leafkit.errors import OutputError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    For libraries that insist on writing a file by name (cv2.imwrite, cadquery
    exporters, papermill).  The temporary name keeps ``path``'s suffix so that
    writers that pick the format from the suffix still work.  On an exception
    the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"cannot write {path}: it is a folder (name a file inside it)")
    make_dir(path.parent)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        os.chmod(tmp_path, _mode_for(path))
        os.replace(tmp_path, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def make_dir(path: str | os.PathLike, what: str = "output folder") -> Path:
    """``mkdir -p path``, with an :class:`~leafkit.errors.OutputError` naming the obstacle.

    A file where the folder (or one of its parents) should be, or a folder that cannot be
    created, is one clear line instead of FileExistsError / NotADirectoryError.
    """
    path = Path(path)
    for p in (path, *path.parents):
        if p.exists() and not p.is_dir():
            raise OutputError(f"cannot use {path} as the {what}: {p} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create the {what} {path}: {exc.strerror or exc}") from None
    return path


#: Name prefix of leafkit's temporary folders inside an output folder (removed when stale).
TMP_PREFIX = ".leafkit-tmp."


def temp_dir_inside(path: str | os.PathLike, what: str = "output folder") -> Path:
    """A new hidden temporary folder inside ``path`` (created), for outputs of many files.

    Inside, not beside or in /tmp: it is on the same file system as ``path``'s entries even
    when ``path`` is a mount point, so :func:`replace_entries` moves the finished parts in by
    rename, and what is being replaced stays whole until then.  The caller removes it.
    """
    target = make_dir(path, what)
    try:
        return Path(tempfile.mkdtemp(prefix=TMP_PREFIX, suffix=".tmp", dir=target))
    except OSError as exc:
        raise OutputError(f"cannot write into {target}: {exc.strerror or exc}") from None


@contextlib.contextmanager
def staging_dir(path: str | os.PathLike, what: str = "output folder") -> Iterator[Path]:
    """``with staging_dir(out) as tmp:`` a :func:`temp_dir_inside` ``out`` that is always removed.

    The body writes into ``tmp`` and ends with :func:`replace_entries` (``tmp`` -> ``out``).  On
    any error ``tmp`` goes, and so does ``out`` when this call created it and it is still empty,
    so a failed run leaves the folder as it found it.
    """
    import shutil

    target = Path(path)
    created = not target.exists()
    tmp = temp_dir_inside(target, what)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if created:  # a folder this run made is not left behind empty
            with contextlib.suppress(OSError):
                target.rmdir()
        raise
    shutil.rmtree(tmp, ignore_errors=True)


def leafkit_temp_entries(path: str | os.PathLike) -> list[Path]:
    """The temporary folders an interrupted leafkit run left in ``path`` (none when it is not a folder)."""
    p = Path(path)
    return sorted(q for q in p.iterdir() if q.name.startswith(TMP_PREFIX)) if p.is_dir() else []


def replace_entries(src: str | os.PathLike, dst: str | os.PathLike, names) -> None:
    """Move ``src/NAME`` over ``dst/NAME`` for every name, all or nothing (same file system).

    The entries of ``dst`` being replaced are first renamed aside into a hidden folder of
    ``dst``, the new ones renamed in, and only then are the old ones deleted.  On any error the
    new entries go back to ``src`` and the old ones are restored, and an OutputError says why.
    A name missing from ``src`` removes ``dst/NAME``.
    """
    import shutil

    src, dst = Path(src), Path(dst)
    backup = Path(tempfile.mkdtemp(prefix=TMP_PREFIX, suffix=".old", dir=dst))
    old, new = [], []
    try:
        for name in names:
            if (dst / name).exists() or (dst / name).is_symlink():
                os.replace(dst / name, backup / name)
                old.append(name)
        for name in names:
            if (src / name).exists():
                os.replace(src / name, dst / name)
                new.append(name)
    except OSError as exc:
        for name in new:
            with contextlib.suppress(OSError):
                os.replace(dst / name, src / name)
        for name in old:
            with contextlib.suppress(OSError):
                os.replace(backup / name, dst / name)
        with contextlib.suppress(OSError):
            backup.rmdir()  # only when everything came back
        raise OutputError(f"cannot move the new files into {dst}: {exc.strerror or exc}; the folder is as it was") from None
    shutil.rmtree(backup, ignore_errors=True)


def _mode_for(path: Path) -> int:
    """The mode a plainly created file would get (mkstemp makes 0600): keep an existing file's mode."""
    try:
        return path.stat().st_mode & 0o7777
    except FileNotFoundError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO[Any]]:
    """Open a temporary file for writing; it replaces ``path`` only if the block succeeds."""
    if "b" in mode:
        encoding = None
    with atomic_path(path) as tmp, open(tmp, mode, encoding=encoding) as fh:
        yield fh
        fh.flush()


def write_json(path: str | os.PathLike, obj: Any, **kwargs: Any) -> Path:
    """Write ``obj`` as indented JSON atomically; returns the path."""
    with atomic_write(path) as fh:
        json.dump(obj, fh, indent=2, sort_keys=False, default=_json_default, **kwargs)
        fh.write("\n")
    return Path(path)


def _json_default(obj: Any) -> Any:
    """JSON for numpy scalars/arrays and paths."""
    try:
        import numpy as np

        if isinstance(obj, np.ndarray):
            return obj.tolist()
        if isinstance(obj, np.generic):
            return obj.item()
    except ImportError:  # pragma: no cover
        pass
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")
