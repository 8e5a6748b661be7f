"""Batch detection and fusion of many RGB-D frames on dask.distributed.

A season of field runs is thousands of frames.  :func:`run_batch` sends every
frame through a per-frame function (by default :class:`FusionStep`: boxes from
the truth labels or a detector, then :func:`leafkit.fusion.fuse`) on a dask
cluster -- a :class:`~distributed.LocalCluster` by default, or an existing
scheduler -- and writes one row per leaf estimate to a Parquet dataset.

Output layout (``OUT`` is a folder, readable as one table with
``pandas.read_parquet(OUT)`` or :func:`read_results`)::

    OUT/_manifest.json             config, counts, leafkit version; rewritten atomically
    OUT/part-<hash of frame>.parquet   the rows of exactly one frame, written atomically

Every frame's rows land in one part file that appears by an atomic rename, so
a batch that is killed at any moment leaves only whole frames behind; running
it again skips the frames that have a part file (resumable) and ends with
every frame exactly once.  A frame whose processing raises, or whose function
returns rows that are not a list of row dicts (:func:`check_rows`), is recorded
as one row with ``status="failed"`` and the error, and the batch goes on; such
frames are retried only with ``retry_failed=True``.  A frame without any box is
recorded as one row with ``status="no_boxes"``.  Frame-level rows have
``box_index = -1``.

The rows do not depend on the cluster: :func:`run_sequential` runs the same
function in this process, frame by frame, and gives the same table.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import time
import traceback
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from leafkit.errors import DataNotFound, DeviceError, FileFormatError, InvalidParameter, OutputError

MANIFEST = "_manifest.json"
FORMAT = "leafkit-batch/1"
FRAME_ROW = -1  # box_index of a frame-level row (failed / no_boxes)

#: Columns of every output row, in order.
COLUMNS = (
    "frame",
    "box_index",
    "timestamp",
    "box",
    "score",
    "angles_deg",
    "variances",
    "weights",
    "grasp_points",
    "best_grasp_point",
    "status",
    "reason",
    "n_points",
    "error",
    "boxes_source",
)
#: Keys every row a per-frame function returns must have (``frame`` is set by the batch).
REQUIRED_KEYS = ("box_index", "status")


def _schema():
    import pyarrow as pa

    f64 = pa.float64()
    return pa.schema(
        [
            ("frame", pa.string()),
            ("box_index", pa.int32()),
            ("timestamp", f64),
            ("box", pa.list_(f64)),
            ("score", f64),
            ("angles_deg", pa.list_(f64)),
            ("variances", pa.list_(f64)),
            ("weights", pa.list_(f64)),
            ("grasp_points", pa.list_(pa.list_(f64))),
            ("best_grasp_point", pa.list_(f64)),
            ("status", pa.string()),
            ("reason", pa.string()),
            ("n_points", pa.int64()),
            ("error", pa.string()),
            ("boxes_source", pa.string()),
        ]
    )


# --------------------------------------------------------------------------- frames


@dataclass(frozen=True)
class FrameRef:
    """Where one frame lives; small and picklable, so it is what travels to the workers.

    ``frame`` is the frame's id in the output (unique within a batch); ``source``
    the dataset folder or recording file; ``split`` and ``name`` locate a frame in
    a dataset; ``index`` a frame in a recording.
    """

    frame: str
    source: str
    kind: str = "dataset"
    split: str | None = None
    name: str | None = None
    index: int | None = None
    timestamp: float | None = None


def dataset_frames(root: str | os.PathLike, split: str | None = None) -> list[FrameRef]:
    """The frames of a dataset on disk (``ROOT/images|depth|labels|truth/<split>/NAME.*``), sorted.

    ``split=None`` takes every split.  The frame id is ``<root name>/<split>/<name>``.
    """
    root = Path(root)
    depth_root = root / "depth"
    if not depth_root.is_dir():
        raise DataNotFound(f"dataset {root}: expected a depth/<split>/ folder (the synthetic layout), found none")
    splits = [split] if split else sorted(p.name for p in depth_root.iterdir() if p.is_dir())
    if not splits:
        loose = [p.name for p in depth_root.iterdir() if p.is_file() and not p.name.startswith(".")]
        raise DataNotFound(f"dataset {root}: depth/ has no split folder"
                           + (f" (it holds {len(loose)} file(s) directly, e.g. {loose[0]})" if loose else "")
                           + ": expected depth/<split>/NAME.png beside images/<split>/NAME.png, e.g. depth/test/")
    refs: list[FrameRef] = []
    for sp in splits:
        d = depth_root / sp
        if not d.is_dir():
            raise DataNotFound(f"dataset {root}: split {sp!r} not found (expected folder {d})")
        # depth files (.png, or .npy float metres) and colour images name the frames; a dot inside a
        # name (row7.run2_00001, 2021-07-14.12.30) is part of it, and other files (Thumbs.db) are no
        # frames. A colour image without its depth is a frame too: it fails, named, and is counted.
        names = _frame_names(d, (".png", ".npy")) | _frame_names(root / "images" / sp, (".png", ".jpg", ".jpeg"))
        refs += [FrameRef(frame=f"{root.name}/{sp}/{n}", source=str(root), split=sp, name=n) for n in sorted(names)]
    if not refs:  # an empty dataset is bad input, not an empty success
        raise DataNotFound(f"dataset {root}: no frames in {', '.join(f'depth/{sp}/' for sp in splits)} "
                           "(expected NAME.png depth images in millimetres, or NAME.npy in metres)")
    return refs


def _frame_names(folder: Path, suffixes: Sequence[str]) -> set[str]:
    if not folder.is_dir():
        return set()
    return {p.stem for p in folder.iterdir()
            if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in suffixes}


def recording_frames(path: str | os.PathLike) -> list[FrameRef]:
    """The frames of a recording (RealSense .db3, ROS 2 bag folder, ROS 1 .bag), via :mod:`leafkit.io.recordings`.

    Uses ``leafkit.io.recordings.frame_timestamps(path)`` and ``read_frame(path, index)``;
    where those are not available, extract the recording into the dataset layout first
    (``leafkit recording extract``) and give the folder.
    """
    path = Path(path)
    try:
        from leafkit.io import recordings as recording
    except ImportError:
        recording = None
    if recording is None or not hasattr(recording, "frame_timestamps") or not hasattr(recording, "read_frame"):
        raise FileFormatError(
            f"batch input {path}: expected a dataset folder; reading recording files directly needs "
            "leafkit.io.recordings.frame_timestamps/read_frame, which this installation lacks "
            "(extract the recording into a dataset folder first: leafkit recording extract)"
        )
    stamps = recording.frame_timestamps(path)
    if not stamps:  # a recording that gives no frame is bad input, not an empty success
        try:
            rec = recording.open_recording(path)
            d, c = rec.depth_stream, rec.color_stream
            why = ("no depth image stream" if d is None else "no colour image stream" if c is None
                   else f"no depth/colour pairs within 20 ms (depth {d.topic}, colour {c.topic})")
        except Exception:  # noqa: BLE001 - only the reason is missing
            why = "no depth/colour pairs"
        raise DataNotFound(f"batch input {path}: {why}; `leafkit recording extract --max-dt-ms MS` pairs frames "
                           "further apart into a dataset folder that batch reads")
    return [
        FrameRef(frame=f"{path.name}/{i:06d}", source=str(path), kind="recording", index=i, timestamp=float(t))
        for i, t in enumerate(stamps)
    ]


def extrinsic_warnings(refs: Sequence[FrameRef]) -> list[str]:
    """One line per input whose rig will use the identity depth-to-colour extrinsic: a recording without
    one recorded, or a dataset extracted from such a recording (its data.yaml says so)."""
    out = []
    for source, kind in dict.fromkeys((r.source, r.kind) for r in refs):
        if kind == "recording":
            from leafkit.io import recordings

            try:
                missing = recordings.open_recording(source).T_depth_to_color is None
            except Exception:  # noqa: BLE001 - a broken recording fails its frames, saying why
                missing = False
            if missing:
                out.append(f"{source}: {recordings.NO_EXTRINSIC}")
        else:
            from leafkit.io import dataset as layout

            warning = layout.dataset_info(source)["extrinsic_warning"]
            if warning:
                out.append(f"{source}: {warning}")
    return out


def _season_members(folder: Path) -> list[Path]:
    """The recordings and dataset folders directly inside ``folder`` (sorted by name)."""
    out = []
    for q in sorted(folder.iterdir()):
        if q.name.startswith("."):
            continue
        if q.is_file() and q.suffix.lower() in (".db3", ".bag"):
            out.append(q)
        elif q.is_dir() and ((q / "metadata.yaml").exists() or (q / "depth").is_dir()):
            out.append(q)
    return out


def discover_frames(inputs: Iterable[str | os.PathLike], split: str | None = None) -> list[FrameRef]:
    """Frames of every input: dataset folders and recording files, in the order given."""
    if isinstance(inputs, (str, os.PathLike)):
        inputs = [inputs]  # one folder or file, not its letters
    refs: list[FrameRef] = []
    for inp in inputs:
        if not isinstance(inp, (str, os.PathLike)):
            raise InvalidParameter(f"batch inputs must be paths, got {inp!r}")
        p = Path(inp)
        members = _season_members(p) if p.is_dir() and not (p / "depth").is_dir() else []
        if p.is_dir() and not (p / "depth").is_dir() and (p / "metadata.yaml").exists():
            refs += recording_frames(p)  # a ROS 2 bag folder
        elif members:
            # a season folder: its recordings (.db3, .bag, ROS 2 bag folders) and dataset folders, by name
            for q in members:
                refs += recording_frames(q) if q.is_file() or (q / "metadata.yaml").exists() else dataset_frames(q, split)
        elif p.is_dir():
            nested = [q for q in sorted(p.iterdir()) if q.is_dir() and not q.name.startswith(".")
                      and _season_members(q)] if not (p / "depth").is_dir() else []
            if nested:  # seasonB/day1/*.bag: a season folder is one level deep
                raise DataNotFound(f"batch input {p}: neither a dataset (depth/<split>/) nor a season folder; its "
                                   f"sub-folder(s) {', '.join(q.name for q in nested[:3])} hold recordings or datasets: "
                                   f"give those as inputs (e.g. {nested[0]})")
            refs += dataset_frames(p, split)
        elif p.is_file():
            refs += recording_frames(p)
        else:
            raise DataNotFound(f"batch input {p} does not exist (expected a dataset folder or a recording file)")
    ids = [r.frame for r in refs]
    if len(set(ids)) != len(ids):
        dup = sorted({i for i in ids if ids.count(i) > 1})[:3]
        raise InvalidParameter(f"batch inputs: frame ids must be unique, found duplicates {dup}")
    return refs


# --------------------------------------------------------------------------- rows


def frame_row(ref: FrameRef, status: str, error: str | None = None, boxes_source: str = "") -> dict[str, Any]:
    """The one row recorded for a frame that failed or had no box."""
    return {
        "frame": ref.frame,
        "box_index": FRAME_ROW,
        "timestamp": ref.timestamp,
        "box": [],
        "score": None,
        "angles_deg": [],
        "variances": [],
        "weights": [],
        "grasp_points": [],
        "best_grasp_point": [],
        "status": status,
        "reason": None,
        "n_points": None,
        "error": error,
        "boxes_source": boxes_source,
    }


def _floats(x: Any) -> list[float]:
    if x is None:
        return []
    return [float(v) for v in np.asarray(x, dtype=float).ravel()]


def estimate_row(
    ref: FrameRef,
    box_index: int,
    box: Any,
    estimate: Any,
    *,
    score: float | None = None,
    timestamp: float | None = None,
    boxes_source: str = "",
) -> dict[str, Any]:
    """One output row from a :class:`~leafkit.fusion.LeafEstimate` (or a mapping with the same fields)."""

    def get(name, default=None):
        if isinstance(estimate, dict):
            return estimate.get(name, default)
        return getattr(estimate, name, default)

    gp = get("grasp_points")
    gp = [] if gp is None else [_floats(p) for p in np.asarray(gp, dtype=float).reshape(-1, 3)]
    return {
        "frame": ref.frame,
        "box_index": int(box_index),
        "timestamp": ref.timestamp if timestamp is None else float(timestamp),
        "box": _floats(box),
        "score": None if score is None else float(score),
        "angles_deg": _floats(get("angles_deg")),
        "variances": _floats(get("variances")),
        "weights": _floats(get("weights")),
        "grasp_points": gp,
        "best_grasp_point": _floats(get("best_grasp_point")),
        "status": str(get("status", "ok")),
        "reason": get("reason") or None,
        "n_points": None if get("n_points") is None else int(get("n_points")),
        "error": None,
        "boxes_source": boxes_source,
    }


def _to_table(rows: list[dict[str, Any]]):
    import pyarrow as pa

    schema = _schema()
    cols = {name: [r.get(name) for r in rows] for name in schema.names}
    return pa.table(cols, schema=schema)


def rows_frame(rows: list[dict[str, Any]]):
    """Rows as a pandas DataFrame with the batch schema (the same types :func:`read_results` gives)."""
    return _to_table(rows).to_pandas()


def _describe(exc: BaseException) -> str:
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" (at {Path(tb[-1].filename).name}:{tb[-1].lineno})" if tb else ""
    return f"{type(exc).__name__}: {exc}{where}"


def _func_name(func: Any) -> str:
    name = getattr(func, "__qualname__", None) or type(func).__qualname__
    return f"{getattr(func, '__module__', None) or '?'}.{name}"


def check_rows(rows: Any, where: str = "rows") -> list[dict[str, Any]]:
    """The rows a per-frame function returned, as a list of dicts, or InvalidParameter saying what is wrong.

    Each row must be a dict with at least the keys :data:`REQUIRED_KEYS` (``status`` a non-empty
    string, ``box_index`` an integer >= -1, unique within the frame), no key outside
    :data:`COLUMNS` and values of the column types; :func:`estimate_row` and :func:`frame_row`
    build such rows.
    """
    if rows is None or isinstance(rows, dict | str | bytes) or not isinstance(rows, Iterable):
        raise InvalidParameter(f"{where}: expected a list of row dicts, got {type(rows).__name__}")
    rows = list(rows)
    seen: set[int] = set()
    for i, r in enumerate(rows):
        if not isinstance(r, dict):
            raise InvalidParameter(
                f"{where}: row {i}: expected a dict (see leafkit.batch.estimate_row), got {type(r).__name__}"
            )
        missing = [k for k in REQUIRED_KEYS if k not in r]
        if missing:
            raise InvalidParameter(
                f"{where}: row {i} has no {', '.join(map(repr, missing))} key (every row needs {list(REQUIRED_KEYS)}; "
                "build rows with leafkit.batch.estimate_row)"
            )
        unknown = sorted(str(k) for k in r if k not in COLUMNS)
        if unknown:
            raise InvalidParameter(
                f"{where}: row {i} has keys that are not batch columns: {unknown} (columns: {list(COLUMNS)})"
            )
        if not isinstance(r["status"], str) or not r["status"]:
            raise InvalidParameter(f"{where}: row {i}: 'status' must be a non-empty string, got {r['status']!r}")
        bi = r["box_index"]
        if isinstance(bi, bool) or not isinstance(bi, int | np.integer) or bi < FRAME_ROW:
            raise InvalidParameter(f"{where}: row {i}: 'box_index' must be an integer >= {FRAME_ROW}, got {bi!r}")
        if int(bi) in seen:
            raise InvalidParameter(f"{where}: row {i}: box_index {int(bi)} appears twice in the frame")
        seen.add(int(bi))
    try:
        _to_table(rows)
    except Exception as exc:  # pyarrow raises several types for values of the wrong type
        raise InvalidParameter(
            f"{where}: the rows do not fit the batch columns ({type(exc).__name__}: {exc})"
        ) from None
    return [dict(r) for r in rows]


def process_one(func: Callable[[FrameRef], list[dict[str, Any]]], ref: FrameRef) -> list[dict[str, Any]]:
    """Run ``func`` on one frame; an exception, or rows :func:`check_rows` refuses, become one ``failed`` row.

    The batch goes on either way: a frame's failure is data, recorded with its error.
    """
    source = getattr(func, "boxes_source", "")
    try:
        result = func(ref)
    except Exception as exc:  # a frame's failure is data, not a crash of the batch
        return [frame_row(ref, "failed", _describe(exc), source)]
    try:
        rows = check_rows(result, f"rows {_func_name(func)} returned")
    except Exception as exc:  # InvalidParameter, or an iterator that raises while it is read
        return [frame_row(ref, "failed", f"{type(exc).__name__}: {exc}", source)]
    if not rows:
        return [frame_row(ref, "no_boxes", None, source)]
    for r in rows:
        r["frame"] = ref.frame
    return rows


# --------------------------------------------------------------------------- output folder


def part_name(frame: str) -> str:
    """File name of a frame's part file (a hash, since frame ids contain slashes)."""
    return f"part-{hashlib.sha1(frame.encode('utf-8')).hexdigest()[:20]}.parquet"


def write_part(out: Path, frame: str, rows: list[dict[str, Any]]) -> Path:
    """Write one frame's rows to its part file atomically."""
    import pyarrow.parquet as pq

    from leafkit.fsutil import atomic_path

    dest = out / part_name(frame)
    with atomic_path(dest) as tmp:  # the temporary name starts with '.', which Parquet readers skip
        pq.write_table(_to_table(rows), tmp)
    return dest


def read_results(out: str | os.PathLike):
    """The batch output folder as one DataFrame sorted by (frame, box_index)."""
    import pyarrow.parquet as pq

    out = Path(out)
    if not out.is_dir():
        raise DataNotFound(f"batch output {out} does not exist")
    parts = sorted(out.glob("part-*.parquet"))
    if not parts:
        return _to_table([]).to_pandas()
    try:
        table = pq.ParquetDataset([str(p) for p in parts], schema=_schema()).read()
    except Exception as exc:
        raise FileFormatError(f"batch output {out}: could not read its part files ({exc})") from None
    df = table.to_pandas()
    return df.sort_values(["frame", "box_index"], kind="stable").reset_index(drop=True)


def read_manifest(out: str | os.PathLike) -> dict[str, Any]:
    path = Path(out) / MANIFEST
    if not path.exists():
        raise DataNotFound(f"batch output {out}: {MANIFEST} is missing")
    try:
        doc = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FileFormatError(f"batch manifest {path}: expected JSON ({exc})") from None
    if not isinstance(doc, dict):
        raise FileFormatError(f"batch manifest {path}: expected a JSON object, got {type(doc).__name__}")
    return doc


def first_line(error: Any) -> str:
    """The first line of a recorded error (what the CLI prints for a failed frame)."""
    text = str(error or "").strip()
    return text.splitlines()[0] if text else "(no error recorded)"


def _done_frames(out: Path, refs: Sequence[FrameRef], retry_failed: bool) -> tuple[set[str], dict[str, str]]:
    """Frames already written to ``out`` (skipped on resume) and, of those, the ones recorded as failed
    with their error's first line.  ``retry_failed``: failed frames are not done (processed again)."""
    import pyarrow.parquet as pq

    done: set[str] = set()
    failed: dict[str, str] = {}
    for r in refs:
        p = out / part_name(r.frame)
        if not p.exists():
            continue
        try:
            t = pq.read_table(p, columns=["status", "error"])
        except Exception as exc:  # pyarrow raises several types for a damaged file
            raise FileFormatError(
                f"batch output {out}: part file {p.name} of frame {r.frame} cannot be read ({exc}); "
                "delete it to process the frame again"
            ) from None
        status = t.column("status").to_pylist()
        if "failed" in status:
            if retry_failed:
                continue
            failed[r.frame] = first_line(t.column("error").to_pylist()[status.index("failed")])
        done.add(r.frame)
    return done, failed


def _clean_temporaries(out: Path) -> None:
    for p in out.glob(".part-*.tmp.parquet"):  # left by a batch killed while writing
        with contextlib.suppress(OSError):
            p.unlink()


# --------------------------------------------------------------------------- engine


@dataclass
class BatchSummary:
    """What a batch did: frames in total, skipped (already in the output), processed now, failed."""

    out: str
    frames_total: int
    frames_skipped: int
    frames_processed: int
    frames_failed: int
    rows_written: int
    seconds: float
    workers: int
    scheduler: str
    failed: list[str] = field(default_factory=list)
    #: frames skipped because an earlier run wrote them, whose rows record a failure (still failed in ``out``)
    failed_earlier: list[str] = field(default_factory=list)
    #: first line of the error of every frame in ``failed`` and ``failed_earlier``
    errors: dict[str, str] = field(default_factory=dict)
    #: ``None``, or what the manifest said of a previous run into ``out`` that did not finish
    previous_run_unfinished: str | None = None

    @property
    def frames_failed_in_output(self) -> int:
        """Frames of this batch recorded as failed in ``out`` now: failed in this run or an earlier one."""
        return self.frames_failed + len(self.failed_earlier)

    @property
    def frames_per_second(self) -> float:
        return self.frames_processed / self.seconds if self.seconds > 0 else float("nan")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["frames_per_second"] = self.frames_per_second
        d["frames_failed_in_output"] = self.frames_failed_in_output
        return d


def _config_of(func: Any, config: dict[str, Any] | None) -> dict[str, Any]:
    if config is not None:
        return dict(config)
    describe = getattr(func, "describe", None)
    if callable(describe):
        return dict(describe())
    return {"function": f"{getattr(func, '__module__', '?')}.{getattr(func, '__qualname__', repr(func))}"}


def _stat(p: Path) -> list[int]:
    st = p.stat()
    return [st.st_size, st.st_mtime_ns]


def input_fingerprints(refs: Sequence[FrameRef], func: Any = None) -> dict[str, Any]:
    """What identifies the inputs' contents, per input: a recording's size and modification time, a
    dataset's frame files (count, total size, newest time) and its ``rig.yaml``; and a ``--rig`` file.

    Stored in the manifest; a resumed batch whose inputs changed is refused (their frame ids stay the
    same, so their old rows would otherwise stand beside new ones).
    """
    out: dict[str, Any] = {}
    splits: dict[str, set] = {}
    for r in refs:
        splits.setdefault(r.source, set()).add(r.split)
    for src, used in splits.items():
        p = Path(src)
        key = str(p.resolve())
        try:
            if p.is_file():
                out[key] = _stat(p)
            elif p.is_dir():
                # a dataset: the files of the splits read (another split may change), or a ROS 2 bag's files
                files = [q for sub in ("depth", "images", "truth", "labels") for sp in sorted(x for x in used if x)
                         if (p / sub / sp).is_dir() for q in (p / sub / sp).iterdir() if q.is_file()] \
                    or [q for q in p.iterdir() if q.is_file()]
                stats = [q.stat() for q in files]
                out[key] = [len(stats), sum(st.st_size for st in stats), max((st.st_mtime_ns for st in stats), default=0),
                            _stat(p / "rig.yaml") if (p / "rig.yaml").is_file() else None]
        except OSError:  # an input that vanished: discover_frames or the frame itself says so
            continue
    for flag, attr in (("--rig", "rig"), ("--boxes", "boxes")):  # the rig file and the detector weights
        f = getattr(func, attr, None)
        if isinstance(f, (str, os.PathLike)) and Path(f).is_file():
            out[f"{flag} {Path(f).resolve()}"] = _stat(Path(f))
    return out


def _write_manifest(out: Path, config: dict[str, Any], refs: Sequence[FrameRef], extra: dict[str, Any]) -> None:
    from leafkit import __version__
    from leafkit.fsutil import write_json

    n_parts = sum(1 for _ in out.glob("part-*.parquet"))
    write_json(
        out / MANIFEST,
        {
            "format": FORMAT,
            "leafkit_version": __version__,
            "config": config,
            "frames_total": len(refs),
            "frames_written": n_parts,
            "complete": n_parts >= len(refs),
            **extra,
        },
    )


def _check_out(out: Path, config: dict[str, Any], resume: bool) -> dict[str, Any] | None:
    """Refuse an output folder the batch cannot use, changing nothing; returns its manifest (None if new)."""
    from leafkit.fsutil import check_dir_path

    if out.exists() and not out.is_dir():
        raise InvalidParameter(f"batch output {out}: expected a folder (a Parquet dataset), found a file")
    check_dir_path(out, "batch output folder")
    if not out.is_dir():
        return None
    if (out / MANIFEST).exists():
        old = read_manifest(out)
        new = json.loads(json.dumps(config, default=str))
        if resume and old.get("config") != new:
            was = old.get("config") if isinstance(old.get("config"), dict) else {}
            keys = sorted(k for k in set(was) | set(new) if was.get(k) != new.get(k))
            diff = "; ".join(f"{k}: {str(was.get(k))[:60]} -> {str(new.get(k))[:60]}" for k in keys[:4])
            raise InvalidParameter(
                f"batch output {out} was written with another configuration ({diff}); "
                "use another --out or --no-resume to start over"
            )
        return old
    if any(out.glob("part-*.parquet")):
        raise FileFormatError(f"batch output {out}: part files without {MANIFEST}; not a leafkit batch folder")
    others = [p for p in out.iterdir() if not p.name.startswith(".")]
    if others:  # a folder of something else (STL files, a dataset): never write parts among them
        raise InvalidParameter(f"batch output {out} is a folder of other files ({others[0].name}, ...), not a batch "
                               "output; name a new or empty folder")
    return None


def _prepare_out(out: Path, resume: bool) -> None:
    """Create ``out`` (checked by :func:`_check_out`) and remove the temporary parts of a killed batch;
    without ``resume``, delete the frames written before."""
    from leafkit.fsutil import make_dir

    make_dir(out, "batch output folder")
    _clean_temporaries(out)
    if not resume:
        for p in out.glob("part-*.parquet"):
            p.unlink()


#: Address schemes of dask.distributed that name a scheduler on the network (plus ``inproc``).
SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss", "ucx", "inproc")


def check_scheduler_address(address: str) -> str:
    """``address`` if it has the form of a dask scheduler address (``[tcp://]HOST:PORT``), else InvalidParameter."""
    text = str(address).strip()
    scheme, sep, loc = text.rpartition("://")
    scheme = scheme if sep else "tcp"
    example = "expected an address like tcp://HOST:8786 (what `dask scheduler` prints)"
    if scheme not in SCHEDULER_SCHEMES:
        raise InvalidParameter(f"--scheduler {address!r}: unknown scheme {scheme!r}; {example}")
    if scheme != "inproc":
        from distributed.comm.addressing import parse_host_port

        try:
            host, port = parse_host_port(loc)
        except (TypeError, ValueError):
            host, port = "", None
        if not host or port is None or not 0 < int(port) < 65536:
            raise InvalidParameter(f"--scheduler {address!r}: {example}")
    return text


#: LocalCluster worker processes per CPU core at most (frames are CPU-bound; more only waits)
MAX_WORKERS_PER_CPU = 4


@contextlib.contextmanager
def _client(client=None, scheduler: str | None = None, n_workers: int | None = None, processes: bool = True):
    """The dask client to use: the one given, one connected to ``scheduler``, or a new LocalCluster."""
    if client is not None:
        yield client
        return
    from distributed import Client, LocalCluster

    if scheduler:
        address = check_scheduler_address(scheduler)
        try:
            c = Client(address)
        except (OSError, TimeoutError) as exc:  # refused, unreachable, timed out
            raise DeviceError(
                f"--scheduler {scheduler}: no dask scheduler answered there ({exc}); start one "
                "(`dask scheduler`) or leave out --scheduler to use a LocalCluster"
            ) from None
        with c:
            yield c
        return
    n = n_workers or max(1, (os.cpu_count() or 1))
    limit = MAX_WORKERS_PER_CPU * max(1, os.cpu_count() or 1)
    if int(n) > limit:  # a LocalCluster of 100 000 processes would hang the machine, not fail
        raise InvalidParameter(f"--workers {n}: a LocalCluster takes at most {limit} worker processes here "
                               f"({MAX_WORKERS_PER_CPU} per CPU core); for more, start a dask cluster and give "
                               "--scheduler")
    with (
        LocalCluster(
            n_workers=int(n), threads_per_worker=1, processes=processes, dashboard_address=None, silence_logs=40
        ) as cluster,
        Client(cluster) as c,
    ):
        yield c


def _locking_out(fn):
    """Run ``fn(frames, func, out, ...)`` holding :func:`leafkit.fsutil.folder_lock` on ``out`` (when it exists;
    a new folder is created later, once the cluster is up, and run_batch locks it then)."""
    import functools

    @functools.wraps(fn)
    def run(frames, func, out, **options):
        from leafkit.fsutil import folder_lock

        p = Path(out)
        with folder_lock(p, "batch output folder") if p.is_dir() else contextlib.nullcontext():
            return fn(frames, func, p, **options)

    return run


@_locking_out
def run_batch(
    frames: Sequence[FrameRef],
    func: Callable[[FrameRef], list[dict[str, Any]]],
    out: str | os.PathLike,
    *,
    client=None,
    scheduler: str | None = None,
    n_workers: int | None = None,
    processes: bool = True,
    resume: bool = True,
    retry_failed: bool = False,
    config: dict[str, Any] | None = None,
    progress: bool = True,
    manifest_every_s: float = 10.0,
) -> BatchSummary:
    """Process ``frames`` with ``func`` on dask and write the rows to the Parquet folder ``out``.

    Parameters
    ----------
    frames : the frames (see :func:`discover_frames`).
    func : picklable callable ``func(ref) -> list[row dict]`` run on the workers, e.g. a :class:`FusionStep`.
    out : output folder.
    client, scheduler, n_workers, processes : use ``client``; else connect to the
        ``scheduler`` address; else start a LocalCluster of ``n_workers`` processes
        (``processes=False``: threads) with one thread each.
    resume : skip frames already written (default); ``False`` starts over.
    retry_failed : on resume, process again the frames recorded as failed.
    config : what identifies the run (default ``func.describe()``); a resumed
        batch must have the same config.

    Nothing in ``out`` changes before the cluster is there: a scheduler that does not
    answer (DeviceError) or a malformed address (InvalidParameter) leaves the folder as it
    was.  The manifest's ``state`` is ``running`` while frames are processed, ``finished``
    at the end, and ``interrupted`` (with the ``error``) when the batch stops on an
    exception; a manifest still ``running`` was left by a killed batch, and the summary of
    the next run says so (``previous_run_unfinished``).  While it runs, ``out`` is locked
    (:func:`leafkit.fsutil.folder_lock`): a second batch into the same folder is refused
    (OutputError) rather than mixing its parts and manifest with this one's.

    Returns
    -------
    BatchSummary
    """
    from leafkit.progress import tqdm

    refs = list(frames)
    ids = [r.frame for r in refs]
    if len(set(ids)) != len(ids):
        raise InvalidParameter("frames: frame ids must be unique within a batch")
    out = Path(out)
    cfg = _config_of(func, config)
    cfg = json.loads(json.dumps(cfg, default=str))
    if scheduler and client is None:
        check_scheduler_address(scheduler)
    old = _check_out(out, cfg, resume)
    inputs = input_fingerprints(refs, func)
    if resume and old is not None and isinstance(old.get("inputs"), dict):
        changed = sorted(k for k, v in inputs.items() if k in old["inputs"] and old["inputs"][k] != v)
        if changed:
            raise InvalidParameter(
                f"batch output {out}: input(s) changed since its rows were written ({', '.join(changed[:3])}"
                f"{', ...' if len(changed) > 3 else ''}: other size, time or files); resuming would mix old and "
                "new rows: use --no-resume to start over, or another --out")
        inputs = {**old["inputs"], **inputs}  # an input left out of this run keeps its fingerprint
    elif resume and old is not None and any(r.kind == "recording" for r in refs) and \
            any(p.name.startswith("part-") for p in out.iterdir()):
        # written before inputs were fingerprinted (and before recordings' pairs were numbered as now):
        # its recording frame ids may name other frames
        raise InvalidParameter(
            f"batch output {out} was written by leafkit {old.get('leafkit_version', '?')}, which numbered a "
            "recording's frames differently; resuming would mix frames: use --no-resume or another --out")

    def manifest(extra: dict[str, Any]) -> None:  # every manifest of this run carries the inputs' fingerprints
        _write_manifest(out, cfg, refs, {**extra, "inputs": inputs})

    unfinished = None
    if resume and old is not None and old.get("state") != "finished":
        unfinished = (
            f"the previous batch into {out} did not finish (its manifest says {old.get('state', 'nothing')!r}"
            + (f": {old['error']}" if old.get("error") else "")
            + ")"
        )
    if resume and out.is_dir():
        _clean_temporaries(out)
        done, failed_earlier = _done_frames(out, refs, retry_failed)
    else:
        done, failed_earlier = set(), {}
    todo = [r for r in refs if r.frame not in done]
    t0 = time.perf_counter()
    n_rows = n_failed = 0
    failed: list[str] = []
    errors: dict[str, str] = dict(failed_earlier)
    workers = 0
    sched = "local"
    if n_workers is None and client is None and not scheduler:
        n_workers = min(max(1, os.cpu_count() or 1), max(1, len(todo)))  # no more processes than frames to do
    with _client(client, scheduler, n_workers, processes) if todo else contextlib.nullcontext() as c, \
            contextlib.ExitStack() as locked:
        # the cluster is up (or not needed): only now is anything changed. A folder that did not exist
        # when the batch began is locked as soon as it does, before anything is cleaned or written in it
        # (re-entrant where _locking_out holds it already); a second batch racing for it is refused here.
        from leafkit.fsutil import folder_lock, make_dir

        make_dir(out, "batch output folder")
        locked.enter_context(folder_lock(out, "batch output folder"))
        if old is None and (out / MANIFEST).exists():  # _check_out saw no manifest: another batch wrote one
            raise OutputError(f"another batch wrote into {out} while this one started; run this one again "
                              "to resume or check against it")
        _prepare_out(out, resume)
        manifest({"state": "running"})
        try:
            if todo:
                from distributed import as_completed

                workers = len(c.scheduler_info().get("workers", {}))
                sched = c.scheduler.address if scheduler or client is not None else "LocalCluster"
                fmap = {c.submit(process_one, func, r, pure=False): r for r in todo}
                futures = list(fmap)
                last = time.monotonic()
                bar = tqdm(
                    total=len(refs), initial=len(refs) - len(todo), desc="batch", unit="frame", disable=not progress
                )
                try:
                    for fut in as_completed(futures):
                        ref = fmap.pop(fut)
                        try:
                            rows = fut.result()
                        except Exception as exc:  # the task itself died (worker killed, unpicklable result)
                            rows = [frame_row(ref, "failed", _describe(exc), getattr(func, "boxes_source", ""))]
                        write_part(out, ref.frame, rows)
                        fut.release()
                        n_rows += len(rows)
                        bad = [r for r in rows if r["status"] == "failed"]
                        if bad:
                            n_failed += 1
                            failed.append(ref.frame)
                            errors[ref.frame] = first_line(bad[0].get("error"))
                        bar.update(1)
                        if time.monotonic() - last > manifest_every_s:
                            manifest({"state": "running"})
                            last = time.monotonic()
                finally:
                    bar.close()
        except BaseException as exc:  # stopped (Ctrl-C, a lost scheduler, an unwritable part): say so, then re-raise
            with contextlib.suppress(Exception):
                manifest({"state": "interrupted", "error": first_line(_describe(exc))})
            raise
    seconds = time.perf_counter() - t0
    manifest({"state": "finished", "frames_failed_this_run": n_failed, "frames_failed": n_failed + len(failed_earlier)})
    return BatchSummary(
        out=str(out),
        frames_total=len(refs),
        frames_skipped=len(refs) - len(todo),
        frames_processed=len(todo),
        frames_failed=n_failed,
        rows_written=n_rows,
        seconds=seconds,
        workers=workers,
        scheduler=sched,
        failed=failed,
        failed_earlier=list(failed_earlier),
        errors=errors,
        previous_run_unfinished=unfinished,
    )


def run_sequential(
    frames: Sequence[FrameRef], func: Callable[[FrameRef], list[dict[str, Any]]], progress: bool = False
):
    """The same rows as :func:`run_batch`, computed one frame after another in this process.

    Returns a DataFrame sorted like :func:`read_results`.
    """
    from leafkit.progress import tqdm

    rows: list[dict[str, Any]] = []
    for ref in tqdm(list(frames), desc="frames", unit="frame", disable=not progress):
        rows += process_one(func, ref)
    df = rows_frame(rows)
    return df.sort_values(["frame", "box_index"], kind="stable").reset_index(drop=True)


# --------------------------------------------------------------------------- detection + fusion


def load_frame(ref: FrameRef, rgb: bool = True) -> dict[str, Any]:
    """Read one frame: ``{"rgb", "depth_m", "truth", "timestamp", "rig"}`` (rgb, truth, rig may be None);
    a dataset frame also ``"rgb_size"`` (without ``rgb``), ``"rig_note"`` and its ``"ref"`` (for its labels).

    Dataset frames follow :mod:`leafkit.io.dataset` (depth as a 16-bit PNG in the dataset's
    ``depth_units_m``, returned as float64 metres equal to ``mm * 0.001`` -- the values fusion gets from
    the uint16 image itself -- or a ``.npy`` array in metres; truth as JSON; the dataset's
    ``rig.yaml`` when there is one; ``rgb=False`` skips the colour image); recording frames come from
    :mod:`leafkit.io.recordings` (with the recording's own rig, None when its camera_info is missing
    or invalid).  A malformed file raises FileFormatError naming it.
    """
    if ref.kind == "recording":
        from leafkit.io import recordings as recording

        fr = recording.read_frame(ref.source, ref.index)
        return {
            "rgb": fr.get("rgb"), "depth_m": fr["depth_m"], "truth": None, "timestamp": ref.timestamp,
            "rig": fr.get("rig"),
        }  # fmt: skip
    from leafkit.io import dataset as layout

    root = Path(ref.source)
    info = layout.dataset_info(root)
    dp = layout.find_depth(root, ref.split, ref.name)
    if dp is None:
        raise DataNotFound(f"frame {ref.frame}: no depth file {ref.name}.png in {root / 'depth' / ref.split}")
    if dp.suffix.lower() == ".npy":
        depth = layout.read_depth_npy(dp)
    else:
        # millimetres -> metres in float64, exactly as fusion converts an in-memory uint16 image
        # (leafkit.fusion.points.depth_in_metres); read_depth_png's float32 metres differ by up to
        # 5e-7 m, which is enough to move DBSCAN borders and make disk and memory disagree.
        depth = _read_depth_mm(dp).astype(np.float64) * info["depth_scale_m"]
    ip = layout.find_file(root / "images" / ref.split, ref.name, (".png", ".jpg", ".jpeg"))
    image = layout.read_rgb(ip) if ip is not None and rgb else None
    rgb_size = _image_size(ip) if ip is not None and not rgb else None
    truth = None
    tp = root / "truth" / ref.split / f"{ref.name}.json"
    if tp.exists():
        truth = layout.read_truth(tp)  # a JSON object, or one line naming the file
    ts = ref.timestamp
    if ts is None and truth is not None:
        ts = truth.get("timestamp")
    if ts is None:  # an extracted recording: its frames.csv keeps each frame's depth time
        ts = layout.frame_times(root).get(ref.name)
    rig = root / "rig.yaml"
    return {"rgb": image, "depth_m": depth, "truth": truth, "timestamp": ts, "rig": str(rig) if rig.is_file() else None,
            "rgb_size": rgb_size, "rig_note": info["rig_note"], "ref": ref}


def _image_size(path: Path) -> tuple[int, int] | None:
    """(width, height) of an image from its header only (Pillow opens lazily), for the size check of a
    frame whose colour image is not needed (truth boxes); None when Pillow cannot tell."""
    try:
        from PIL import Image

        with Image.open(path) as im:
            return im.size
    except Exception:  # noqa: BLE001 - the check is skipped, as before, rather than the frame failed
        return None


def _read_depth_mm(path: Path) -> np.ndarray:
    """A one-channel 16-bit depth PNG as its uint16 millimetres (leafkit.io.dataset.read_depth_png's checks)."""
    import cv2

    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if d is None or d.dtype != np.uint16 or d.ndim != 2:
        found = "unreadable" if d is None else f"{d.dtype} {d.shape}"
        raise FileFormatError(f"depth image {path}: expected a one-channel 16-bit PNG (millimetres), found {found}")
    return d


def _recording_rig_problem(source: str) -> str:
    """Why a recording gave no rig (leafkit.io.recordings' own reason where it has one)."""
    from leafkit.io import recordings as recording

    opened = getattr(recording, "_cached", None)  # the recording read_frame just opened (cached per worker)
    if opened is not None:
        try:
            opened(source).rig()
        except FileFormatError as exc:  # what read_frame turned into rig=None
            return str(exc)
        except Exception:  # noqa: S110 - only the reason is missing; the frame fails either way
            pass
    return f"recording {source}: no usable camera intrinsics (camera_info missing or invalid)"


_DETECTORS: dict[str, Any] = {}  # one loaded detector per worker process and weights file


def _detector(weights: str):
    det = _DETECTORS.get(weights)
    if det is None:
        import torch

        from leafkit.detect.infer import Detector

        torch.set_num_threads(1)  # one thread per dask worker; the cluster gives the parallelism
        # on the CPU: every worker process on one GPU would each open a CUDA context and load the model
        det = _DETECTORS[weights] = Detector.load(weights, device="cpu")
    return det


def detector_operating_point(weights: str | os.PathLike) -> float:
    """The score threshold a detector is meant to be used at: its training configuration's
    ``score_threshold`` (``leafkit train`` stores it in the checkpoint), else 0.5."""
    det = _DETECTORS.get(str(weights))
    if det is not None:
        meta = getattr(det, "meta", None) or {}
    else:
        from leafkit.detect.infer import load_checkpoint

        meta = load_checkpoint(weights)
    from leafkit.detect.infer import operating_point

    return operating_point(meta)


@dataclass
class FusionStep:
    """The default per-frame function: boxes, then :func:`leafkit.fusion.fuse`, one row per box.

    Parameters
    ----------
    boxes : ``"truth"`` (the target leaves' boxes from the frame's truth file), ``"labels"`` (the
        frame's YOLO label file, ``labels/<split>/NAME.txt``: hand-labelled boxes), or the path of
        detector weights (:meth:`leafkit.detect.Detector.load`).
    score_threshold : detector boxes below this score are dropped; ``None`` (default):
        the detector's own operating point (:func:`detector_operating_point`).
    rig : a rig YAML file (:meth:`leafkit.camera.CameraRig.from_file`); default the
        dataset's ``rig.yaml`` (else the thesis's D435i), or a recording's own camera_info
        (a recording without usable camera_info is a failed frame saying so, as in
        ``leafkit fuse``: give ``rig``).
    """

    boxes: str = "truth"
    score_threshold: float | None = None
    rig: str | None = None

    def __post_init__(self) -> None:
        if self.boxes not in ("truth", "labels") and not Path(self.boxes).is_file():
            raise DataNotFound(f"--boxes {self.boxes!r}: expected 'truth', 'labels' or a detector weights file, "
                               "found none of them")
        if self.score_threshold is not None and not 0 <= float(self.score_threshold) <= 1:
            raise InvalidParameter(f"score_threshold must be in [0, 1], got {self.score_threshold!r}")
        if self.rig is not None and not Path(self.rig).is_file():
            raise DataNotFound(f"rig file {self.rig} does not exist")

    @property
    def boxes_source(self) -> str:
        return self.boxes if self.boxes in ("truth", "labels") else "detector"

    @property
    def _network(self) -> bool:
        return self.boxes not in ("truth", "labels")

    def describe(self) -> dict[str, Any]:
        d: dict[str, Any] = {"function": "leafkit.batch.FusionStep", "boxes": self.boxes_source}
        if self._network:
            d["weights"] = str(Path(self.boxes).resolve())
            d["weights_sha1"] = hashlib.sha1(Path(self.boxes).read_bytes()).hexdigest()
            d["score_threshold"] = self.threshold()
        d["rig"] = str(Path(self.rig).resolve()) if self.rig else (
            "each dataset's rig.yaml, else thesis_d435i; each recording's camera_info "
            "(identity extrinsic where none was recorded)")
        # the fusion settings, so that resuming a batch made with other ones (e.g. before the median
        # component angles) is refused instead of mixing rows of both
        from dataclasses import asdict

        from leafkit.fusion import FusionParams

        d["fusion"] = {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(FusionParams()).items()}
        return d

    def threshold(self) -> float:
        """The detector score threshold in use (the given one, else the detector's operating point)."""
        if self.score_threshold is not None:
            return float(self.score_threshold)
        return detector_operating_point(self.boxes) if self._network else 0.5

    def frame_boxes(self, frame: dict[str, Any], rig=None) -> tuple[np.ndarray, np.ndarray | None]:
        """(N, 4) xyxy boxes and (N,) scores (None for truth boxes) of one loaded frame.

        ``rig`` (a CameraRig or a rig file; None = the thesis D435i) registers the depth cue of a
        detector trained with ``input="rgbh"`` or ``"rgbhv"``; the frame's sizes are checked against it first."""
        if self.boxes == "truth":
            truth = frame.get("truth")
            if truth is None:
                raise DataNotFound("truth boxes requested but the frame has no truth file")
            from leafkit.io.dataset import target_boxes

            boxes = target_boxes(truth)
            return boxes, None
        if self.boxes == "labels":
            if frame.get("ref") is None:  # load_frame gives a dataset frame's ref; a recording has no labels
                raise DataNotFound("boxes from labels need a dataset frame (labels/<split>/NAME.txt); a recording has none")
            size = frame.get("rgb_size") or (None if frame.get("rgb") is None else frame["rgb"].shape[1::-1])
            if size is None:
                raise DataNotFound("boxes from labels need the frame's colour image (its size scales the YOLO boxes)")
            from leafkit.io.dataset import label_boxes

            ref = frame["ref"]
            return label_boxes(ref.source, ref.split, ref.name, tuple(int(v) for v in size)), None
        if frame.get("rgb") is None:
            raise DataNotFound("detector boxes requested but the frame has no colour image")
        det = _detector(self.boxes)
        threshold = self.threshold()
        cue = None
        if det.input != "rgb":
            from leafkit.camera import check_frame_sizes, rig_of
            from leafkit.detect.cue import up_from_truth

            cam_rig = rig_of(rig)
            check_frame_sizes(cam_rig, frame["rgb"], frame["depth_m"], where="frame (depth cue of the detector)")
            cue = det.cue(frame["depth_m"], cam_rig, up_from_truth(frame.get("truth")))
        boxes, scores = det.predict(frame["rgb"], conf_threshold=threshold, cue=cue)
        boxes, scores = np.asarray(boxes, float).reshape(-1, 4), np.asarray(scores, float).ravel()
        keep = scores >= threshold
        return boxes[keep], scores[keep]

    def __call__(self, ref: FrameRef) -> list[dict[str, Any]]:
        from leafkit.fusion import fuse

        frame = load_frame(ref, rgb=self._network)
        rig = self.rig or frame.get("rig")
        if rig is None and ref.kind == "recording":  # as `leafkit fuse`: no silent fall-back to the thesis rig
            raise FileFormatError(
                f"{_recording_rig_problem(ref.source)}; batch does not guess a rig for a recording: give one with "
                "--rig RIG.yaml (FusionStep(rig=...))"
            )
        if rig is None and frame.get("rig_note"):  # a recording extracted without its calibration: the same
            raise FileFormatError(
                f"dataset {ref.source} was extracted from a recording without a usable rig ({frame['rig_note']}); "
                "batch does not guess a rig for it: give one with --rig RIG.yaml (FusionStep(rig=...))"
            )
        from leafkit.camera import check_frame_sizes, rig_of

        boxes, scores = self.frame_boxes(frame, rig)
        if len(boxes) == 0:
            return []
        cam_rig = rig_of(rig)  # a CameraRig, a rig file (read once per worker), or None: the thesis's D435i
        colour = frame.get("rgb")
        if colour is None and frame.get("rgb_size"):  # truth boxes: the colour image's size from its header
            w, h = frame["rgb_size"]
            colour = np.broadcast_to(np.zeros((), np.uint8), (h, w))  # the shape alone, no pixels
        check_frame_sizes(cam_rig, colour, frame["depth_m"], where=f"frame {ref.frame}",
                          rig_name=str(rig) if isinstance(rig, str | os.PathLike) else
                          "the recording's camera_info" if rig is not None else "the thesis D435i rig")
        estimates = fuse(frame["depth_m"], boxes, cam_rig)
        return [
            estimate_row(
                ref,
                i,
                boxes[i],
                est,
                score=None if scores is None else scores[i],
                timestamp=frame.get("timestamp"),
                boxes_source=self.boxes_source,
            )  # fmt: skip
            for i, est in enumerate(estimates)
        ]
