"""The sampling loop: punch, label and store samples without losing or doubling one.

Each turn of :func:`run_samples` asks the device for its state, settles the
log with it, and does the one next thing: wait for the lid, home, move past a
used hole, or take a sample::

    status -> reconcile intents -> [lid open: wait] [not homed: HOME]
           -> hole used? ADVANCE : (GPS fix, write intent, SAMPLE hole, confirm)

The device's own state (which holes are filled or uncertain, where the tray
is) is the truth; the log follows it.  Because the firmware refuses to punch
a used hole and checks that the named hole is the one under the punch, no
retry, restart or reset can put two discs in one hole.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field, replace

from leafkit.device import protocol as P
from leafkit.device.gps import Fix
from leafkit.device.link import DeviceRefused, EndEffector, Status, TrayFull
from leafkit.device.samplelog import SampleLog, check_grasp, utc_now
from leafkit.errors import DeviceError, InvalidParameter, number

TRAY_FULL_MESSAGE = "tray full: fit a new tray"


@dataclass
class Target:
    """What the perception pipeline says about the leaf being sampled (optional)."""

    leaf_angle_deg: float | None = None
    grasp: tuple[float, float, float] | None = None  # m, camera frame

    def __post_init__(self):
        self.leaf_angle_deg = number("leaf angle (degrees)", self.leaf_angle_deg, 0.0, 180.0, none=True)
        if self.grasp is not None:
            self.grasp = check_grasp(self.grasp)

    @classmethod
    def from_estimate(cls, estimate) -> Target:
        """The best component of a fusion ``LeafEstimate`` (or its ``to_dict()``): its angle and grasp point.

        The best component is the one whose grasp cluster has the most points
        (thesis 4.5), the one the punch should go to.  An empty estimate has
        neither (:func:`targets_from_fusion` skips those).
        """
        d = estimate if isinstance(estimate, dict) else estimate.to_dict()
        if d.get("status") != "ok" or d.get("best_grasp_point") is None:
            return cls()
        angle = d.get("best_angle_deg")
        if angle is None:  # a file written before "best_angle_deg": the component whose grasp point is the best one
            angles, points = d.get("angles_deg") or [], d.get("grasp_points") or []
            angle = next((a for a, gp in zip(angles, points) if gp == d["best_grasp_point"]), None)
        return cls(leaf_angle_deg=angle, grasp=d["best_grasp_point"])


def targets_from_fusion(doc) -> tuple[list[Target], int]:
    """Targets from a parsed JSON document, and how many empty leaves were skipped.

    ``doc`` is either a list of ``{"leaf_angle_deg": A, "grasp": [x, y, z]}``
    objects (either key may be missing or null), or what ``leafkit fuse --json``
    prints: one frame ``{"frame", "leaves": [...]}`` or a list of such frames.
    From fusion output, each leaf with status "ok", in frame and box order,
    gives one target (its best component, :meth:`Target.from_estimate`);
    empty leaves are skipped and counted.  Raises ValueError naming the item
    that is neither.
    """
    frames = [doc] if isinstance(doc, dict) else doc
    if not isinstance(frames, list):
        raise ValueError(f"expected a JSON list or a fusion result object, found {type(doc).__name__}")
    out: list[Target] = []
    skipped = 0
    for i, item in enumerate(frames):
        if not isinstance(item, dict):
            raise ValueError(f"item {i} is {type(item).__name__}, not an object")
        if "leaves" in item:
            leaves = item["leaves"]
            if not isinstance(leaves, list) or not all(isinstance(lf, dict) for lf in leaves):
                raise ValueError(f"item {i} ({item.get('frame', 'frame')}): 'leaves' must be a list of objects")
            for j, lf in enumerate(leaves):
                if lf.get("status") != "ok" or lf.get("best_grasp_point") is None:
                    skipped += 1
                    continue
                try:
                    out.append(Target.from_estimate(lf))
                except InvalidParameter as exc:
                    raise ValueError(f"item {i} leaf {j}: {exc}") from None
                except (TypeError, AttributeError):  # angles_deg or grasp_points of the wrong shape
                    raise ValueError(f"item {i} leaf {j}: 'angles_deg' and 'grasp_points' must be lists, one entry "
                                     "per component") from None
        else:
            unknown = set(item) - {"leaf_angle_deg", "grasp"}
            if unknown:
                raise ValueError(f"item {i} has unknown key(s) {', '.join(sorted(unknown))} "
                                 "(expected leaf_angle_deg and grasp, or a fusion result with leaves)")
            try:
                out.append(Target(leaf_angle_deg=item.get("leaf_angle_deg"), grasp=item.get("grasp")))
            except InvalidParameter as exc:
                raise ValueError(f"item {i}: {exc}") from None
    return out, skipped


@dataclass
class RunResult:
    run_id: int
    tray: int
    taken: list[dict] = field(default_factory=list)  # {"hole", "status", "id", "gps_state", "t"}
    reconciled: list[dict] = field(default_factory=list)
    reason: str = "done"  # done | tray_full
    holes_used: int = 0
    link: dict = field(default_factory=dict)
    already_logged: int = 0  # samples of the same targets (targets_key) an earlier call logged

    def as_dict(self) -> dict:
        return {"run": self.run_id, "tray": self.tray, "taken": self.taken, "reconciled": self.reconciled,
                "reason": self.reason, "holes_used": self.holes_used, "link": self.link,
                "already_logged": self.already_logged}


def settle_intents(log: SampleLog, run_id: int, st: Status) -> list[dict]:
    """Settle the run's ``intent`` rows with the device state (``st``, of the run's tray)."""
    changes = []
    for row in log.samples(run_id, statuses=("intent",)):
        bit = 1 << (row["hole"] - 1)
        if st.unc & bit:
            log.flag(row["id"], "punch cut by a device reset: check this hole")
            status = "flagged"
        elif st.filled & bit:
            log.confirm(row["id"], "confirmed from the device state")
            status = "stored"
        else:
            log.abort(row["id"], "not punched (the device reports the hole empty)")
            status = "aborted"
        changes.append({"id": row["id"], "hole": row["hole"], "status": status})
    return changes


def reconcile(log: SampleLog, run_id: int, st: Status, holes: int) -> list[dict]:
    """Settle the run's ``intent`` rows with the device state; check stored rows against it."""
    changes = settle_intents(log, run_id, st)
    live = log.samples(run_id, statuses=("stored", "flagged"))
    used = st.filled | st.unc
    bad = [r["hole"] for r in live if not used >> (r["hole"] - 1) & 1]
    if bad:
        raise DeviceError(f"sample log says hole(s) {bad} of tray {st.tray} hold samples but the device reports them "
                          "empty: is this the log of this device and tray?")
    return changes


def run_samples(ee: EndEffector, log: SampleLog, n: int, gps=None, targets: Iterable[Target] | None = None,
                synthetic: bool | None = None, lid_wait_s: float = 120.0, progress: bool = False,
                on_event=None, targets_key: str | None = None) -> RunResult:
    """Take ``n`` samples into the device's current tray, logging each one.

    Parameters
    ----------
    ee : EndEffector
    log : SampleLog
    n : int
        Samples to take now (an interrupted sample of an earlier call is settled, not counted).
    gps : GpsReader or None
        Without one every sample is recorded with gps_state 'none'.
    targets : iterable of Target, optional
        Leaf angle and grasp point for each sample, in order.
    targets_key : str, optional
        Names the targets (the CLI uses a hash of the targets file's content).  Each
        sample is logged with ``"<key>#<index>"``, and a call with a key whose targets
        the log already holds (an earlier call that crashed or was stopped) skips those
        targets and counts them towards ``n``: running the same command again finishes
        the job instead of sampling the same leaves twice.  ``result.already_logged``
        says how many were found.
    synthetic : bool, optional
        Mark the run synthetic (default: True for a ``sim://`` port).
    on_event : callable(dict), optional
        Called with every step (for timing charts).

    Raises
    ------
    TrayFull
        When the tray fills before ``n`` samples; the message starts with "tray full: fit a new tray".
    DeviceError
        When the device stops answering or keeps refusing.
    """
    n = number("samples", n, 1, integer=True)
    holes = ee.holes
    if not 1 <= n <= holes:
        raise InvalidParameter(f"samples must be 1..{holes} (holes in a tray), got {n}")
    if synthetic is None:
        synthetic = ee.url.lower().startswith("sim://")
    tlist = list(targets) if targets is not None else []
    current: Target | None = None
    current_name: str | None = None
    emit = on_event or (lambda ev: None)

    st = ee.status()
    settled: list[dict] = []
    open_same = [r for r in log.open_runs() if r["tray"] == st.tray and r["holes"] == holes]
    if open_same:  # settle a sample left in flight first: the job's count below must include it or not
        settled = reconcile(log, open_same[-1]["id"], st, holes)
    # The job: n slots, slot i for target i (or, past the end of the targets, none). With a key, the
    # slots an earlier call logged (stored, flagged or still in flight) are not taken again.
    done = {i for i in log.targets_taken(targets_key) if i < n} if targets_key else set()
    slots: Iterator[int] = (i for i in range(n) if i not in done)
    n_now = n - len(done)
    earlier = [r for r in log.runs() if r["tray"] == st.tray and r["holes"] == holes]
    if n_now <= 0:  # the job is done (a rerun of a finished command): nothing to take, no run opened
        rid = open_same[-1]["id"] if open_same else (earlier[-1]["id"] if earlier else 0)
        return RunResult(run_id=rid, tray=st.tray, reconciled=settled, holes_used=bin(st.filled | st.unc).count("1"),
                         link=dict(ee.stats, boots_seen=ee.boots_seen), already_logged=len(done))
    full_tray = (st.filled | st.unc) == (1 << holes) - 1
    if full_tray and earlier and not open_same:
        # the tray's run was closed as full: say so again without opening an empty run for it
        raise _tray_full(RunResult(run_id=earlier[-1]["id"], tray=st.tray, reason="tray_full", holes_used=holes,
                                   link=dict(ee.stats, boots_seen=ee.boots_seen), already_logged=len(done)),
                         holes, n_now)
    run = log.open_run(ee.url, st.tray, holes, synthetic)
    result = RunResult(run_id=run["id"], tray=st.tray, reconciled=settled, already_logged=len(done))
    mine: set[int] = set()
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_now, desc="samples", unit="sample")
    budget = 40 * n + 200  # device turns before giving up (each turn is one command)
    refusals: list[str] = []
    fresh: Status | None = None
    try:
        while True:
            budget -= 1
            if budget < 0:
                raise DeviceError(f"end effector at {ee.url!r} made no progress; last refusals: {refusals[-3:]}")
            if fresh is not None:  # the last SAMPLE's reply already says where the tray is
                st, fresh = fresh, None
            else:
                st = ee.status()
            if st.tray != result.tray:
                log.close_run(result.run_id, f"device reports tray {st.tray}")
                run = log.open_run(ee.url, st.tray, holes, synthetic)
                result = RunResult(run_id=run["id"], tray=st.tray, taken=result.taken,
                                   already_logged=result.already_logged)
            for ch in reconcile(log, result.run_id, st, holes):
                if ch["id"] not in mine:  # an earlier call's sample; this call's own refusals are retried
                    result.reconciled.append(ch)
                if ch["id"] in mine and ch["status"] in ("stored", "flagged"):
                    result.taken.append({"hole": ch["hole"], "status": ch["status"], "id": ch["id"], "t": ee.now()})
                    current = None
                    if bar:
                        bar.update(1)
            used = st.filled | st.unc
            full = used == (1 << holes) - 1
            if len(result.taken) >= n_now:
                break
            if full:
                result.reason = "tray_full"
                break
            if not st.lid_closed:
                _wait_lid(ee, lid_wait_s)
                continue
            if not st.homed:
                emit({"t": ee.now(), "event": "home"})
                _try(ee.command("HOME"), refusals)
                continue
            h = st.hole
            if st.used(h):
                emit({"t": ee.now(), "event": "advance", "hole": h})
                _try(ee.advance(h), refusals)
                continue
            if current is None:
                idx = next(slots, None)
                current = tlist[idx] if idx is not None and idx < len(tlist) else Target()
                current_name = f"{targets_key}#{idx}" if targets_key and idx is not None else None
            fix = gps.fix() if gps is not None else Fix.missing()
            sid = log.intent(result.run_id, h, fix, utc=utc_now(), leaf_angle_deg=current.leaf_angle_deg,
                             grasp=current.grasp, target=current_name)
            mine.add(sid)
            emit({"t": ee.now(), "event": "sample", "hole": h, "gps": fix.state})
            r = ee.sample(h)
            if r.ok and r.int("punched", 0) == h:
                log.confirm(sid)
                fresh = replace(st, hole=r.int("hole"), filled=st.filled | 1 << (h - 1))
                result.taken.append({"hole": h, "status": "stored", "id": sid, "gps_state": fix.state, "t": ee.now()})
                current = None
                if bar:
                    bar.update(1)
            else:
                _try(r, refusals)
    finally:
        if bar:
            bar.close()
    st = ee.status()
    result.holes_used = bin(st.filled | st.unc).count("1")
    if st.filled | st.unc == (1 << holes) - 1:
        log.close_run(result.run_id, "tray full")
    result.link = dict(ee.stats, boots_seen=ee.boots_seen)
    if result.reason == "tray_full":
        raise _tray_full(result, holes, n_now)
    return result


def _tray_full(result: RunResult, holes: int, wanted: int) -> TrayFull:
    """The TrayFull that stops a run (its ``result`` attached): every hole used before ``wanted`` samples."""
    exc = TrayFull(f"{TRAY_FULL_MESSAGE} (tray {result.tray}: all {holes} holes used, run {result.run_id}; took "
                   f"{len(result.taken)} of {wanted} samples; run `leafkit device new-tray` after fitting it)")
    exc.result = result
    return exc


def _try(reply: P.Reply, refusals: list[str]) -> None:
    if not reply.ok:
        refusals.append(f"{reply.code} {reply.name}")


def _wait_lid(ee: EndEffector, limit_s: float) -> None:
    deadline = ee.now() + limit_s
    while ee.now() < deadline:
        ee.wait(0.5)
        if ee.status().lid_closed:
            return
    raise DeviceRefused(f"end effector lid is open (waited {limit_s:g} s): close the lid to go on",
                        P.Reply(0, False, "LID_OPEN", int(P.ErrorCode.LID_OPEN)))


__all__ = ["RunResult", "Target", "TrayFull", "TRAY_FULL_MESSAGE", "new_tray", "reconcile", "run_samples",
           "settle_intents", "targets_from_fusion"]


def new_tray(ee: EndEffector, log: SampleLog | None = None, lid_wait_s: float = 120.0, tries: int = 40) -> int:
    """Tell the device a new tray is fitted (homing first if needed); close the log's open run.

    Returns the new tray number.
    """
    refusals: list[str] = []
    for _ in range(tries):
        st = ee.status()
        if not st.lid_closed:
            _wait_lid(ee, lid_wait_s)
            continue
        if not st.homed:
            _try(ee.command("HOME"), refusals)
            continue
        if log is not None:
            # a sample left in flight in the tray being taken out is settled while the device still
            # knows that tray's holes (after NEWTRAY it reports the new, empty tray)
            for run in log.open_runs():
                if run["tray"] == st.tray and run["holes"] == ee.holes:
                    settle_intents(log, run["id"], st)
        r = ee.command("NEWTRAY")
        if r.ok:
            tray = r.int("tray")
            if log is not None:
                for run in log.open_runs():  # closing flags what is still in flight (another tray's)
                    log.close_run(run["id"], f"new tray {tray} fitted")
            return tray
        _try(r, refusals)
    raise DeviceError(f"end effector at {ee.url!r} did not take the new tray after {tries} tries: {refusals[-3:]}")
