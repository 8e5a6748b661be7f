"""File writing that never leaves a half-written file behind.

Everything leafkit writes for a user (reports, exports, calibration files,
datasets, logs) goes through :func:`atomic_write` or :func:`atomic_path`: the
content is written to a temporary file in the destination folder, flushed,
fsync'ed and renamed over the destination, so a crash or a bad input never
leaves a truncated file where a good one was expected.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from leafkit.errors import OutputError

#: errno values that mean the destination cannot take the data (disk full, quota, read-only file system)
_WRITE_ERRNOS = frozenset(getattr(errno, n) for n in ("ENOSPC", "EDQUOT", "EFBIG", "EROFS") if hasattr(errno, n))


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it over ``path`` on success.

    For libraries that insist on writing a file by name (cv2.imwrite, cadquery
    exporters, papermill).  The temporary name keeps ``path``'s suffix so that
    writers that pick the format from the suffix still work.  On an exception
    the temporary file is removed and ``path`` is left as it was.  A full disk, a
    quota or a read-only file system (while the block writes, or at the final
    fsync and rename) is an :class:`~leafkit.errors.OutputError` naming ``path``.
    When ``path`` is a symbolic link the file it points to is replaced, not the link.
    """
    path = Path(path)
    if path.is_symlink():  # write through the link (a dangling one creates its target)
        path = Path(os.path.realpath(path))
    if path.is_dir():
        raise OutputError(f"cannot write {path}: it is a folder (name a file inside it)")
    if path.exists() and not path.is_file():
        # the rename below would replace the node itself (as root, /dev/null or /dev/full become files)
        raise OutputError(f"cannot write {path}: it is not a regular file (a device, FIFO or socket); leafkit "
                          "writes a temporary file and renames it, so name a file")
    make_dir(path.parent)
    try:  # the stem is shortened so that the temporary name stays within NAME_MAX when path's does
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem[:64]}.", suffix=f".tmp{path.suffix[:32]}",
                                   dir=path.parent)
    except OSError as exc:
        raise OutputError(f"cannot write {path}: {exc.strerror or exc}") from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        try:
            yield tmp_path
        except OSError as exc:
            if isinstance(exc, OutputError) or exc.errno not in _WRITE_ERRNOS:
                raise
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}; it is left as it was") from None
        try:
            with open(tmp_path, "rb+") as fh:
                os.fsync(fh.fileno())
            os.chmod(tmp_path, _mode_for(path))
            os.replace(tmp_path, path)
        except OSError as exc:
            raise OutputError(f"cannot write {path}: {exc.strerror or exc}; it is left as it was") from None
        _fsync_dir(path.parent)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp_path.unlink()
        raise


def _fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (best effort: not every platform opens folders)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        with contextlib.suppress(OSError):
            os.fsync(fd)
    finally:
        os.close(fd)


def make_dir(path: str | os.PathLike, what: str = "output folder") -> Path:
    """``mkdir -p path``, with an :class:`~leafkit.errors.OutputError` naming the obstacle.

    A file where the folder (or one of its parents) should be, or a folder that cannot be
    created, is one clear line instead of FileExistsError / NotADirectoryError.
    """
    path = check_dir_path(path, what)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create the {what} {path}: {exc.strerror or exc}") from None
    return path


def check_out_file(out: str | os.PathLike, example: str, inputs=(), force: bool = False, option: str = "--out") -> Path:
    """Refuse an output file (the command's ``option``) that cannot become a file, or that is one of
    the ``inputs``, before any work.

    ``atomic_path`` would refuse it too, but only after the work ran; a folder named as the
    output, or a file where one of its folders should be, is a typing error worth one line at
    once, and so is an output that would replace an input (a board image, the camera file).  An
    existing file is kept unless ``force``: it is most likely an earlier result, or a file of
    one's own, which a rerun would silently replace.  Nothing is created here.
    """
    text = os.fspath(out)
    p = Path(text)
    if not text or text.endswith(("/", os.sep)) or p.is_dir():
        raise OutputError(f"cannot write {p}: it names a folder (name a file inside it, e.g. {p / example})")
    check_dir_path(p.parent, f"folder of {p}")
    if p.exists():
        same = [q for q in inputs if Path(q).exists() and os.path.samefile(q, p)]
        if same:
            raise OutputError(f"{option} {p} is also an input ({same[0]}); it would be replaced: name another file")
        if not force:
            raise OutputError(f"{option} {p} already exists; pass --force to replace it, or name another file")
    return p


def check_dir_path(path: str | os.PathLike, what: str = "output folder") -> Path:
    """``path`` if it can be (or is) a folder: OutputError when it, or one of its parents, is a file.

    Creates nothing, so a command can check its output before it does any work.
    """
    path = Path(path)
    for p in (path, *path.parents):
        if p.exists() and not p.is_dir():
            where = "it is a file" if p == path else f"{p} is a file"
            raise OutputError(f"cannot use {path} as the {what}: {where}, not a folder")
    return path


#: Name prefix of leafkit's temporary folders inside an output folder (removed when stale).
TMP_PREFIX = ".leafkit-tmp."


@contextlib.contextmanager
def staging_dir(path: str | os.PathLike, what: str = "output folder", wait: bool = False,
                on_wait=None) -> Iterator[Path]:
    """``with staging_dir(out) as tmp:`` a new hidden temporary folder inside ``out``, always removed.

    Inside, not beside or in /tmp: it is on the same file system as ``out``'s entries even when
    ``out`` is a mount point, so the body's final :func:`replace_entries` (``tmp`` -> ``out``)
    moves the finished parts in by renames, and what they replace stays whole until then.  On
    any error ``tmp`` goes, and so does ``out`` when this call created it and it is still empty,
    so a failed run leaves the folder as it found it.  While the block runs ``out`` is locked
    (:func:`folder_lock`; ``wait`` and ``on_wait`` as there): a second run writing into the
    same folder is refused (or waits) instead of mixing its files with this one's, and only
    then are the temporary folders of interrupted runs removed (they cannot belong to a live run).
    """
    import shutil

    target = Path(path)
    created = not target.exists()
    make_dir(target, what)
    try:
        with folder_lock(target, what, wait=wait, on_wait=on_wait):
            for p in leafkit_temp_entries(target):
                shutil.rmtree(p, ignore_errors=True)
            try:
                tmp = Path(tempfile.mkdtemp(prefix=TMP_PREFIX, suffix=".tmp", dir=target))
            except OSError as exc:
                raise OutputError(f"cannot write into {target}: {exc.strerror or exc}") from None
            try:
                yield tmp
            finally:
                shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        if created:  # a folder this run made is not left behind empty
            with contextlib.suppress(OSError):
                target.rmdir()
        raise


_held = threading.local()  # the folders this thread holds a folder_lock on (re-entry is a no-op)


@contextlib.contextmanager
def folder_lock(path: str | os.PathLike, what: str = "output folder", wait: bool = False,
                on_wait=None) -> Iterator[None]:
    """Hold an exclusive advisory lock (flock) on the folder ``path`` itself.

    When another process (or thread) holds it: OutputError, or with ``wait`` block until it is
    released (``on_wait()`` is called first, e.g. to say so).  A thread that already holds the
    lock on ``path`` enters again without waiting.  The lock is on the folder's own descriptor,
    so no lock file is left in it, and it goes when the process does: a killed run never leaves
    the folder locked.  Where the platform has no flock (Windows) the block runs unlocked.
    """
    try:
        import fcntl
    except ImportError:  # pragma: no cover - no flock on this platform
        yield
        return
    key = os.path.realpath(path)
    held = _held.__dict__.setdefault("paths", set())
    if key in held:
        yield
        return
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as exc:
        raise OutputError(f"cannot open the {what} {path}: {exc.strerror or exc}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if not wait:
                raise OutputError(f"another leafkit run is writing into {path}; wait for it to finish "
                                  "or choose another folder") from None
            if on_wait is not None:
                on_wait()
            fcntl.flock(fd, fcntl.LOCK_EX)
        held.add(key)
        try:
            yield
        finally:
            held.discard(key)
    finally:
        os.close(fd)  # releases the lock


def leafkit_temp_entries(path: str | os.PathLike) -> list[Path]:
    """The temporary folders leafkit runs have in ``path`` (none when it is not a folder)."""
    p = Path(path)
    return sorted(q for q in p.iterdir() if q.name.startswith(TMP_PREFIX)) if p.is_dir() else []


def user_entries(path: str | os.PathLike) -> list[Path]:
    """The entries of the folder ``path`` other than leafkit's temporary folders (none when it is not a folder):
    what decides whether an output folder is empty."""
    p = Path(path)
    return sorted(q for q in p.iterdir() if not q.name.startswith(TMP_PREFIX)) if p.is_dir() else []


#: Name prefix of the folder :func:`replace_entries` keeps the old entries in while it swaps; one
#: left behind holds entries that could not be put back and is never removed automatically.
BACKUP_PREFIX = ".leafkit-backup."


def replace_entries(src: str | os.PathLike, dst: str | os.PathLike, names) -> None:
    """Move ``src/NAME`` over ``dst/NAME`` for every name, all or nothing (same file system).

    The entries of ``dst`` being replaced are first renamed aside into a hidden folder of
    ``dst``, the new ones renamed in, and only then are the old ones deleted.  On any error
    (an interrupt too) the new entries go back to ``src`` and the old ones are restored; an
    OSError becomes an OutputError that says whether the folder is as it was or, when an old
    entry could not be put back, which ones and the folder that still holds them.
    A name missing from ``src`` removes ``dst/NAME``.
    """
    import shutil

    src, dst = Path(src), Path(dst)
    names = list(names)
    try:
        backup = Path(tempfile.mkdtemp(prefix=BACKUP_PREFIX, dir=dst))
    except OSError as exc:
        raise OutputError(f"cannot write into {dst}: {exc.strerror or exc}") from None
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
    except BaseException as exc:
        not_back = []
        for name in reversed(new):
            with contextlib.suppress(OSError):
                os.replace(dst / name, src / name)
        for name in old:
            try:
                os.replace(backup / name, dst / name)
            except OSError:
                not_back.append(name)
        if not not_back:
            with contextlib.suppress(OSError):
                backup.rmdir()
        state = ("the folder is as it was" if not not_back else
                 f"the old {', '.join(not_back)} could not be put back and are kept in {backup}")
        if isinstance(exc, OSError):
            raise OutputError(f"cannot move the new files into {dst}: {exc.strerror or exc}; {state}") from None
        if not_back:
            import warnings

            warnings.warn(f"interrupted while replacing files in {dst}: {state}", stacklevel=2)
        raise
    shutil.rmtree(backup, ignore_errors=True)


def _mode_for(path: Path) -> int:
    """The mode a plainly created file would get (mkstemp makes 0600): keep an existing file's mode."""
    try:
        return path.stat().st_mode & 0o7777
    except FileNotFoundError:
        return 0o666 & ~_umask()


def _umask() -> int:
    """The process umask, read without setting it where the system says it (Linux /proc): setting
    it to read it back would, for that moment, give files other threads create the mode 0666/0777."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _umask_lock:
        umask = os.umask(0o077)  # the safe value while it is read back
        os.umask(umask)
    return umask


_umask_lock = threading.Lock()


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, mode: str = "w", encoding: str | None = "utf-8") -> Iterator[IO[Any]]:
    """Open a temporary file for writing; it replaces ``path`` only if the block succeeds."""
    if "b" in mode:
        encoding = None
    with atomic_path(path) as tmp, open(tmp, mode, encoding=encoding) as fh:
        yield fh
        fh.flush()


def json_text(obj: Any, **kwargs: Any) -> str:
    """``obj`` as indented JSON text (numpy values and paths allowed), ending in a newline."""
    return json.dumps(obj, indent=2, sort_keys=False, default=_json_default, **kwargs) + "\n"


def write_json(path: str | os.PathLike, obj: Any, **kwargs: Any) -> Path:
    """Write ``obj`` as indented JSON atomically; returns the path."""
    text = json_text(obj, **kwargs)  # fails before the file is touched
    with atomic_write(path) as fh:
        fh.write(text)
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


def read_config_text(path: str | os.PathLike) -> str:
    """A small text file a tool of one's own wrote (a data.yaml): UTF-8 (a byte-order mark too), else
    Windows-1252, the other encoding such files come in (a labelling tool's export on Windows with a
    class named ``feuille_maïs``).  Bytes that are neither are a FileFormatError naming the file."""
    from leafkit.errors import FileFormatError

    raw = Path(path).read_bytes()
    for encoding in ("utf-8-sig", "cp1252"):
        try:
            return raw.decode(encoding)
        except UnicodeDecodeError:
            continue
    raise FileFormatError(f"{path}: not a text file (expected UTF-8 or Windows-1252 text)")
