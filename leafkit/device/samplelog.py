"""The sample log: an SQLite database (WAL) of runs and samples that loses nothing.

Tables
------
``runs``: one row per tray (``id``, ``device``, ``tray`` - the device's tray
counter, ``holes``, ``started_utc``, ``ended_utc``, ``end_reason``, ``synthetic``).

``samples``: one row per punch (``run``, ``hole`` 1..holes, ``utc`` when the
punch was commanded, ``confirmed_utc``, ``lat``, ``lon``, ``alt``,
``fix_quality``, ``gps_state`` ok/stale/none, ``gps_age_s``, ``gps_utc``,
``sats``, ``hdop``, ``leaf_angle_deg``, ``grasp_x``/``grasp_y``/``grasp_z``
(m, camera frame), ``status``, ``note``).

A sample row is written with status ``intent`` *before* the punch and turned
into ``stored`` after the device confirms it.  If the host or the device dies
in between, the next run asks the device: a hole it reports filled confirms
the row (``stored``), a hole whose punch was cut by a reset flags it
(``flagged``: the lab checks that hole), a hole still empty marks it
``aborted`` (no punch happened; the hole is sampled again).  A partial unique
index allows at most one intent/stored/flagged row per (run, hole), so a
sample can never be logged twice.

Every change is its own committed transaction with ``synchronous=FULL``, so a
power cut loses nothing that was reported as written.
"""

from __future__ import annotations

import csv
import datetime as dt
import math
import os
import sqlite3
from pathlib import Path

from leafkit.errors import DataNotFound, FileFormatError, InvalidParameter, is_real, number

SCHEMA_VERSION = 1
STATUSES = ("intent", "stored", "flagged", "aborted")
LIVE = ("intent", "stored", "flagged")
#: the log's own limits (its CHECK constraints, written from these) and a sanity bound on a grasp point
MAX_HOLES = 32
GPS_STATES = ("ok", "stale", "none")
MAX_GRASP_M = 10.0


def _sql_list(values) -> str:
    return ", ".join(f"'{v}'" for v in values)


_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs(
  id INTEGER PRIMARY KEY,
  device TEXT NOT NULL,
  tray INTEGER NOT NULL,
  holes INTEGER NOT NULL CHECK (holes BETWEEN 1 AND {MAX_HOLES}),
  started_utc TEXT NOT NULL,
  ended_utc TEXT,
  end_reason TEXT,
  synthetic INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS samples(
  id INTEGER PRIMARY KEY,
  run INTEGER NOT NULL REFERENCES runs(id),
  hole INTEGER NOT NULL CHECK (hole BETWEEN 1 AND {MAX_HOLES}),
  utc TEXT NOT NULL,
  confirmed_utc TEXT,
  lat REAL, lon REAL, alt REAL,
  fix_quality INTEGER,
  gps_state TEXT NOT NULL CHECK (gps_state IN ({_sql_list(GPS_STATES)})),
  gps_age_s REAL, gps_utc TEXT, sats INTEGER, hdop REAL,
  leaf_angle_deg REAL, grasp_x REAL, grasp_y REAL, grasp_z REAL,
  status TEXT NOT NULL CHECK (status IN ({_sql_list(STATUSES)})),
  note TEXT,
  target TEXT
);
CREATE UNIQUE INDEX IF NOT EXISTS one_live_sample_per_hole ON samples(run, hole)
  WHERE status IN ({_sql_list(LIVE)});
CREATE INDEX IF NOT EXISTS samples_by_run ON samples(run, status);
"""

EXPORT_COLUMNS = ("label", "run", "tray", "hole", "status", "utc", "lat", "lon", "alt", "fix_quality", "gps_state",
                  "gps_age_s", "gps_utc", "sats", "hdop", "leaf_angle_deg", "grasp_x_m", "grasp_y_m", "grasp_z_m",
                  "note", "synthetic")


def utc_now() -> str:
    """Current UTC time, ISO 8601 with milliseconds and 'Z'."""
    return dt.datetime.now(dt.UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def check_grasp(grasp) -> tuple[float, float, float]:
    """A grasp point ``(x, y, z)`` in metres, each within :data:`MAX_GRASP_M` of the camera, as floats;
    InvalidParameter otherwise (a point in millimetres is the usual mistake)."""
    try:
        ok = not isinstance(grasp, str | bytes) and len(grasp) == 3 and all(
            is_real(v) and math.isfinite(v) and abs(v) <= MAX_GRASP_M for v in grasp)
    except (TypeError, OverflowError):  # no len() (a number, None inside...), or an integer past a float's range
        ok = False
    if not ok:
        raise InvalidParameter(f"grasp point must be [x, y, z] in metres, each within {MAX_GRASP_M:g} m of the "
                               f"camera, got {grasp!r} (millimetres / 1000?)")
    return tuple(float(v) for v in grasp)


def _is_label_sheet(path: Path) -> bool:
    """The file's first line is a label sheet's header (an earlier ``export_csv``, also of a version
    with other columns after the first six)."""
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            first = fh.readline(4096)
    except (OSError, UnicodeDecodeError):
        return False
    head = first.rstrip("\r\n").split(",")
    return head[:6] == list(EXPORT_COLUMNS[:6])


def _cut_short(path: Path) -> str | None:
    """Why a log file at rest is shorter than its header says (an interrupted copy), or None.

    Only for a file at rest: with a non-empty -wal file beside it a writer may be checkpointing (or
    was, when the power went), and SQLite writes page 1, with the new page count, before the pages
    that make the file longer; the -wal file then still holds every record, and the integrity check
    reads them.  Read before any SQLite connection to the file is opened in this process: closing a
    descriptor of the file drops every POSIX lock the process holds on it, SQLite's included.
    """
    wal = Path(str(path) + "-wal")
    try:
        if wal.exists() and wal.stat().st_size > 0:
            return None
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(100)
    except FileNotFoundError:
        return None  # a new log
    except OSError as exc:
        return f"sample log {path} cannot be read: {exc.strerror or exc}"
    if len(head) < 100 or not head.startswith(b"SQLite format 3\x00"):
        return None  # not SQLite at all: said by the connection's own check
    page = int.from_bytes(head[16:18], "big")
    page = 65536 if page == 1 else page
    pages = int.from_bytes(head[28:32], "big")
    if head[24:28] == head[92:96] and pages and size < page * pages:  # the count is valid when these agree
        return (f"sample log {path} is cut short: {size} bytes where its header says {page * pages} "
                "(an interrupted copy?); copy it again from the original, which is not changed")
    return None


class SampleLog:
    """An open sample log.

    Parameters
    ----------
    path : path
        The SQLite file (created when missing, with its folder), or ``":memory:"``.
    durable : bool
        ``synchronous=FULL`` (every commit reaches the disk; the default) or ``OFF``
        (for simulations that need speed, not power-loss safety).
    create : bool
        If False, a missing file raises DataNotFound instead of being created.
    """

    def __init__(self, path: str | os.PathLike, durable: bool = True, create: bool = True):
        self.path = Path(path)
        self._holes: dict[int, int] = {}
        self.writable = bool(create)
        memory = str(path) == ":memory:"
        if not create and not memory and not self.path.exists():
            raise DataNotFound(f"sample log {self.path} does not exist")
        if not create and not memory and self.path.is_dir():
            raise DataNotFound(f"sample log {self.path} is a folder; name the log file")
        if create and not memory:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock_fd = None
        if create and not memory:
            self._lock()
        self.db = None
        try:
            # before the connection: closing any descriptor of the file would drop SQLite's locks on it
            self._cut_short = None if memory else _cut_short(self.path)
            self.db = sqlite3.connect(self.path, isolation_level=None, timeout=10.0)
            self.db.row_factory = sqlite3.Row
            self.db.execute(f"PRAGMA synchronous={'FULL' if durable else 'OFF'}")  # connection settings only
            self.db.execute("PRAGMA foreign_keys=ON")
            self._check_or_create(create)
        except BaseException as exc:  # refused: release the connection and the lock, nothing stays open
            if self.db is not None:
                self.db.close()
            if self._lock_fd is not None:
                os.close(self._lock_fd)
                self._lock_fd = None
            if isinstance(exc, sqlite3.DatabaseError):
                raise FileFormatError(f"sample log {self.path} is not a usable SQLite database: {exc}") from None
            raise

    def _lock(self) -> None:
        """One writer at a time: an exclusive flock on the log file (gone with the process, so a killed
        run never leaves it locked); readers (``leafkit samples``) take none.  Not
        :func:`leafkit.fsutil.folder_lock`: that one lets the thread that holds it in again, and a
        second writer in the same process must be refused too; and it is held for the log's life,
        not for a ``with`` block."""
        try:
            import fcntl
        except ImportError:  # pragma: no cover - no flock on this platform
            return
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except IsADirectoryError:
            raise DataNotFound(f"sample log {self.path} is a folder; name the log file") from None
        except OSError as exc:
            raise FileFormatError(f"sample log {self.path} cannot be opened: {exc.strerror or exc}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise FileFormatError(f"sample log {self.path} is in use by another `leafkit device` run; wait for it "
                                  "to finish (one run writes a log at a time)") from None
        self._lock_fd = fd

    def _check_or_create(self, create: bool) -> None:
        """Read the schema first; write only into a new file or a leafkit log, and only when ``create``.

        A read-only command (``create=False``: ``leafkit samples``) never changes the file; a database
        that is not a sample log is refused before anything is written into it.
        """
        tables = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if not tables:
            if not create:
                raise FileFormatError(f"sample log {self.path} is empty: no run was ever logged in it")
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.executescript(_SCHEMA)
            self.db.execute("INSERT INTO meta VALUES ('schema', ?)", (str(SCHEMA_VERSION),))
            return
        if not {"meta", "runs", "samples"} <= tables:
            raise FileFormatError(f"{self.path} is not a leafkit sample log (it holds the table(s) "
                                  f"{', '.join(sorted(tables)[:5])})")
        row = self.db.execute("SELECT value FROM meta WHERE key='schema'").fetchone()
        try:
            version = int(row[0]) if row is not None else None
        except (TypeError, ValueError):
            version = None
        if version != SCHEMA_VERSION:
            found = "no schema" if row is None else f"schema {row[0]!r}"
            raise FileFormatError(f"sample log {self.path} has {found}, expected {SCHEMA_VERSION}")
        self._check_intact()
        if create:
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.executescript(_SCHEMA)
            cols = {r[1] for r in self.db.execute("PRAGMA table_info(samples)")}
            if "target" not in cols:  # a log written before targets were named: the column is added, nothing else
                self.db.execute("ALTER TABLE samples ADD COLUMN target TEXT")
            self._checkpoint("PASSIVE")

    def _check_intact(self) -> None:
        """Refuse a damaged log before anything is read from it or written into it.

        A copy cut short by even one byte (an interrupted transfer) still opens, and SQLite's
        ``quick_check`` passes, but a sample whose index entry was in the lost page is left out of
        every query: the label sheet would silently miss it.  The file's size against the page count
        in its header (:func:`_cut_short`, read before the connection was opened), then
        ``PRAGMA integrity_check`` (milliseconds for a season's log) catches the rest.
        """
        if self._cut_short:
            raise FileFormatError(self._cut_short)
        problems = [r[0] for r in self.db.execute("PRAGMA integrity_check(3)")]
        if problems != ["ok"]:
            raise FileFormatError(
                f"sample log {self.path} is damaged ({'; '.join(problems)}); nothing was read from it or "
                "written into it. Copy it again from the original, or recover what SQLite can with "
                "`sqlite3 LOG .recover`"
            )
        # a sample whose run is gone (the file edited by another tool: leafkit enforces the link) would
        # drop out of the label sheet's join without a word
        orphans = self.db.execute("PRAGMA foreign_key_check(samples)").fetchall()
        if orphans:
            raise FileFormatError(
                f"sample log {self.path}: {len(orphans)} sample(s) name a run the log does not hold (edited by "
                "another tool?); nothing was read from it or written into it, so that no sample is left off"
            )

    def _checkpoint(self, mode: str = "PASSIVE") -> None:
        """Copy the write-ahead log into the main file, so that the .sqlite file alone holds every
        record written so far (a copy of it without its -wal file is not missing the last samples)."""
        if self.writable:
            self.db.execute(f"PRAGMA wal_checkpoint({mode})")

    def close(self, remove_if_empty: bool = False) -> None:
        """Close the log.  ``remove_if_empty``: a log that holds no run is deleted (a command that
        created it and failed before its first run leaves nothing), while the lock is still held, so
        that no other writer can have opened it in between."""
        empty = False
        if remove_if_empty and str(self.path) != ":memory:":
            try:
                empty = not self.runs()
            except sqlite3.Error:  # a failing disk: keep whatever is there
                empty = False
        try:
            self._checkpoint("TRUNCATE")
        except sqlite3.Error:  # noqa: S110 - another reader holds the WAL: the next writer checkpoints it
            pass
        self.db.close()
        if empty:
            for sfx in ("-wal", "-shm", "-journal", ""):
                try:
                    os.unlink(str(self.path) + sfx)
                except OSError:
                    pass
        if self._lock_fd is not None:
            os.close(self._lock_fd)  # releases the flock
            self._lock_fd = None

    def __enter__(self) -> SampleLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- runs ---------------------------------------------------------------------------
    def open_run(self, device: str, tray: int, holes: int, synthetic: bool = False) -> sqlite3.Row:
        """The open run of ``tray``, or a new one (an open run of another tray is closed first)."""
        for run in self.db.execute("SELECT * FROM runs WHERE ended_utc IS NULL ORDER BY id").fetchall():
            if run["tray"] == tray and run["holes"] == holes:
                return run
            self.close_run(run["id"], f"device reports tray {tray}")
        tray = number("tray", tray, 1, integer=True)
        holes = number("holes", holes, 1, MAX_HOLES, integer=True)  # the log's own CHECK, as one clear line
        cur = self.db.execute("INSERT INTO runs(device, tray, holes, started_utc, synthetic) VALUES (?, ?, ?, ?, ?)",
                              (device, tray, holes, utc_now(), int(bool(synthetic))))
        self._checkpoint()
        return self.run(cur.lastrowid)

    def run(self, run_id: int) -> sqlite3.Row:
        row = self.db.execute("SELECT * FROM runs WHERE id=?", (run_id,)).fetchone()
        if row is None:
            raise DataNotFound(f"sample log {self.path} has no run {run_id}")
        return row

    def runs(self) -> list[sqlite3.Row]:
        return self.db.execute("SELECT * FROM runs ORDER BY id").fetchall()

    def open_runs(self) -> list[sqlite3.Row]:
        return self.db.execute("SELECT * FROM runs WHERE ended_utc IS NULL ORDER BY id").fetchall()

    def close_run(self, run_id: int, reason: str) -> None:
        """End a run.  A sample of it still in flight (``intent``: nobody read the device's state for
        it, e.g. a tray swapped after a power cut) is flagged in the same transaction, so that it
        reaches the label sheet as a hole to check instead of staying unsettled for ever."""
        now = utc_now()
        self.db.execute("BEGIN IMMEDIATE")
        try:
            open_ = self.db.execute("SELECT 1 FROM runs WHERE id=? AND ended_utc IS NULL", (run_id,)).fetchone()
            if open_:
                self.db.execute("UPDATE samples SET status='flagged', confirmed_utc=?, note=? "
                                "WHERE run=? AND status='intent'",
                                (now, f"in flight when its run ended ({reason}), not settled from the device: "
                                 "check this hole", run_id))
            self.db.execute("UPDATE runs SET ended_utc=?, end_reason=? WHERE id=? AND ended_utc IS NULL",
                            (now, reason, run_id))
            self.db.execute("COMMIT")
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        self._checkpoint()

    # -- samples -------------------------------------------------------------------------
    def intent(self, run_id: int, hole: int, fix, utc: str | None = None, leaf_angle_deg: float | None = None,
               grasp: tuple[float, float, float] | None = None, target: str | None = None) -> int:
        """Write a sample about to be punched; returns its id.  ``fix`` is a :class:`~leafkit.device.gps.Fix`;
        ``target`` names the target it was taken for ("<targets key>#<index>", :meth:`targets_taken`)."""
        holes = self._holes.get(run_id)
        if holes is None:
            holes = self._holes[run_id] = self.run(run_id)["holes"]
        hole = number("hole", hole, 1, holes, integer=True)  # 2.7 is not a hole (int() made it 2)
        if fix is None or not hasattr(fix, "state"):
            raise InvalidParameter(f"fix must be a leafkit.device.gps.Fix (Fix.missing() without a GPS), got {fix!r}")
        if fix.state not in GPS_STATES:
            raise InvalidParameter(f"fix state must be one of {', '.join(GPS_STATES)}, got {fix.state!r}")
        if leaf_angle_deg is not None:  # a rolling angle (thesis: degrees to the vertical, 0..180)
            leaf_angle_deg = number("leaf_angle_deg", leaf_angle_deg, 0.0, 180.0)
        g = (None, None, None) if grasp is None else check_grasp(grasp)
        try:
            cur = self.db.execute(
                "INSERT INTO samples(run, hole, utc, lat, lon, alt, fix_quality, gps_state, gps_age_s, gps_utc, sats, hdop,"
                " leaf_angle_deg, grasp_x, grasp_y, grasp_z, status, target)"
                " VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?, 'intent', ?)",
                (run_id, int(hole), utc or utc_now(), fix.lat, fix.lon, fix.alt, fix.quality, fix.state, fix.age_s,
                 fix.gps_utc, fix.sats, fix.hdop, leaf_angle_deg, *g,
                 target))
        except sqlite3.IntegrityError:
            raise InvalidParameter(f"run {run_id} already has a sample at hole {hole}") from None
        self._checkpoint()
        return int(cur.lastrowid)

    def _set(self, sample_id: int, status: str, note: str | None, from_status: str = "intent") -> None:
        cur = self.db.execute("UPDATE samples SET status=?, note=COALESCE(?, note), confirmed_utc=? "
                              "WHERE id=? AND status=?", (status, note, utc_now(), sample_id, from_status))
        if cur.rowcount != 1:
            row = self.db.execute("SELECT status FROM samples WHERE id=?", (sample_id,)).fetchone()
            raise InvalidParameter(f"sample {sample_id} cannot become {status}: it is "
                                   f"{row['status'] if row else 'missing'}, expected {from_status}")
        self._checkpoint()

    def confirm(self, sample_id: int, note: str | None = None) -> None:
        self._set(sample_id, "stored", note)

    def flag(self, sample_id: int, note: str) -> None:
        self._set(sample_id, "flagged", note)

    def abort(self, sample_id: int, note: str) -> None:
        self._set(sample_id, "aborted", note)

    def targets_taken(self, key: str) -> set[int]:
        """Indices of the targets of ``key`` (a targets file's content hash) that a live sample holds
        (intent, stored or flagged, in any run): what a rerun of the same command must not sample again."""
        rows = self.db.execute("SELECT target FROM samples WHERE target IS NOT NULL "
                               "AND status IN ('intent', 'stored', 'flagged')").fetchall()
        head = f"{key}#"
        return {int(r[0][len(head):]) for r in rows if r[0].startswith(head) and r[0][len(head):].isdigit()}

    def samples(self, run_id: int | None = None, statuses=STATUSES) -> list[sqlite3.Row]:
        q = f"SELECT * FROM samples WHERE status IN ({','.join('?' * len(statuses))})"
        args: list = list(statuses)
        if run_id is not None:
            q += " AND run=?"
            args.append(run_id)
        return self.db.execute(q + " ORDER BY run, hole, id", args).fetchall()

    # -- export -----------------------------------------------------------------------
    def export_rows(self) -> list[dict]:
        """The label sheet: one row per sample in a tray (stored or flagged), by run and hole."""
        rows = self.db.execute(
            "SELECT s.*, r.tray, r.synthetic FROM samples s JOIN runs r ON r.id = s.run "
            "WHERE s.status IN ('stored', 'flagged') ORDER BY s.run, s.hole").fetchall()
        out = []
        for s in rows:
            out.append({"label": f"R{s['run']:04d}-T{s['tray']:04d}-H{s['hole']:02d}", "run": s["run"],
                        "tray": s["tray"], "hole": s["hole"], "status": s["status"], "utc": s["utc"], "lat": s["lat"],
                        "lon": s["lon"], "alt": s["alt"], "fix_quality": s["fix_quality"], "gps_state": s["gps_state"],
                        "gps_age_s": s["gps_age_s"], "gps_utc": s["gps_utc"], "sats": s["sats"], "hdop": s["hdop"],
                        "leaf_angle_deg": s["leaf_angle_deg"], "grasp_x_m": s["grasp_x"], "grasp_y_m": s["grasp_y"],
                        "grasp_z_m": s["grasp_z"], "note": s["note"], "synthetic": bool(s["synthetic"])})
        return out

    def export_csv(self, out: str | os.PathLike, force: bool = False) -> int:
        """Write the label sheet as CSV (atomically); returns the number of samples.

        An existing file is replaced when it is empty or an earlier label sheet (its header starts
        as this one's: exporting again after each run is the usual way), otherwise only with ``force``."""
        from leafkit.fsutil import atomic_write

        target = Path(out)
        if str(self.path) != ":memory:":
            mine = {Path(str(self.path) + sfx).resolve() for sfx in ("", "-wal", "-shm", "-journal")}
            if target.resolve() in mine:
                raise InvalidParameter(f"the CSV {out} would replace the sample log itself; name another file")
        if target.is_file():
            with open(target, "rb") as fh:
                if fh.read(16) == b"SQLite format 3\x00":
                    raise InvalidParameter(f"{out} is an SQLite database (a sample log?), not a CSV: "
                                           "it is not overwritten; name another file")
            if not force and target.stat().st_size and not _is_label_sheet(target):
                raise InvalidParameter(f"{out} exists and is not a label sheet of leafkit's; pass --force to "
                                       "replace it, or name another file")
        rows = self.export_rows()
        with atomic_write(out) as fh:
            w = csv.DictWriter(fh, fieldnames=EXPORT_COLUMNS, lineterminator="\n")
            w.writeheader()
            for r in rows:
                w.writerow({k: ("" if v is None else v) for k, v in r.items()})
        return len(rows)
