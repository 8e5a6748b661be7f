"""Synthetic datasets on disk, generated once and shared.

:func:`ensure_dataset` is what notebooks call: it returns the folder of a
complete dataset with the asked-for size, seed, split and parameters,
generating it only when no matching one is there.  A dataset is complete when
its ``manifest.json`` (written last, atomically) lists the same parameters and
generator version; anything else in that folder is regenerated.

Every parameter is checked before anything on disk changes, and a new dataset
is rendered into a hidden folder inside the output folder and moved in by renames
once complete: the earlier dataset it replaces is removed only then, so a bad
parameter or a failure half-way loses nothing.

Frame ``i`` of a dataset with seed ``S`` is rendered from its own seed
:func:`frame_seed` ``(S, i)`` (stored in its truth JSON), so one frame can be
re-rendered alone with :func:`leafkit.synth.render_frame`.
"""

from __future__ import annotations

import json
import os
import sys
from os import PathLike
from pathlib import Path

import numpy as np

from leafkit.errors import InvalidParameter, OutputError, number
from leafkit.fsutil import check_dir_path, replace_entries, staging_dir, user_entries, write_json
from leafkit.io import dataset as layout
from leafkit.synth.noise import DepthNoise
from leafkit.synth.render import TRUTH_VERSION, render_frame
from leafkit.synth.scene import SceneParams

#: Bump when the renderer's output changes for the same seed: old datasets are regenerated.
RENDER_VERSION = 2
GENERATOR_VERSION = f"{RENDER_VERSION}.{TRUTH_VERSION}"
MANIFEST = "manifest.json"
_MANAGED = ("images", "depth", "labels", "truth")


def frame_seed(seed: int, index: int) -> int:
    """The seed of frame ``index`` in a dataset of seed ``seed`` (independent streams)."""
    seed, index = number("seed", seed, 0, integer=True), number("frame index", index, 0, integer=True)
    return int(np.random.SeedSequence([seed, index]).generate_state(1, dtype=np.uint32)[0])


#: Largest camera image the synthetic scenes render (per camera): 16 MP is 4x the D435i's largest
#: colour mode (1920 x 1080); rendering holds several float arrays per pixel, so a mistyped
#: image size (10^9 px wide) would otherwise exhaust memory instead of failing at once.
MAX_RENDER_PIXELS = 16_000_000


def _checked(n, seed, split, params, noise, rig, workers):
    """Every parameter of a dataset, checked before any file is touched -> (n, seed, split, params, rig, workers)."""
    from leafkit.camera import CameraRig

    n = number("n (number of frames)", n, 1, 1_000_000, integer=True)  # 1e6 frames: about 1 TB of PNGs
    seed = number("seed", seed, 0, integer=True)
    sp = parse_split(split, n)
    if isinstance(params, dict):
        params = SceneParams.from_dict(params)
    params = params if params is not None else SceneParams()
    if not isinstance(params, SceneParams):
        raise InvalidParameter(f"params must be a SceneParams or its dict, got {type(params).__name__}")
    if not (isinstance(noise, DepthNoise) or noise is True or noise is False):
        raise InvalidParameter(f"noise must be True, False or a DepthNoise, got {noise!r}")
    if rig is None:
        from leafkit.synth.render import default_rig

        rig = default_rig()
    if not isinstance(rig, CameraRig):
        raise InvalidParameter(f"rig must be a leafkit.camera.CameraRig, got {type(rig).__name__}")
    for name, cam in (("colour", rig.color), ("depth", rig.depth)):
        w, h = cam.size
        if w * h > MAX_RENDER_PIXELS:  # a mistyped image size would exhaust memory while rendering
            raise InvalidParameter(f"rig: the {name} camera's {w}x{h} px is too large to render "
                                   f"(at most {MAX_RENDER_PIXELS / 1e6:g} megapixels a camera)")
    workers = number("workers (0 = one per CPU core)", workers, 0, integer=True)
    return n, seed, sp, params, rig, workers


def parse_split(split, n: int) -> tuple[int, int]:
    """(train, test) counts from None (90 %/10 %), a "TRAIN/TEST" string or a pair; must sum to n."""
    if split is None:
        n_test = int(round(0.1 * n))
        if n >= 2:
            n_test = max(1, n_test)
        return n - n_test, n_test
    if isinstance(split, str):
        try:
            a, b = (int(x) for x in split.split("/"))
        except ValueError:
            raise InvalidParameter(f"split must look like TRAIN/TEST (e.g. 1000/100), got {split!r}") from None
    else:
        try:
            a, b = split
        except (TypeError, ValueError):
            raise InvalidParameter(f"split must be two counts (train, test), got {split!r}") from None
        # counts, not numbers that int() would truncate (1.5 -> 1) or booleans
        a, b = (number(f"split count ({split!r})", x, integer=True) for x in (a, b))
    if a < 0 or b < 0 or a + b != n:
        raise InvalidParameter(f"split {a}/{b} must be two non-negative counts that add up to n={n}")
    return a, b


def frame_name(index: int) -> str:
    return f"synth_{index:05d}"


def _manifest(n, seed, split, params: SceneParams, noise, rig) -> dict:
    from leafkit import __version__

    noise_d = noise.to_dict() if isinstance(noise, DepthNoise) else bool(noise)
    return {
        "synthetic": True,
        "generator": "leafkit.synth",
        "generator_version": GENERATOR_VERSION,
        "leafkit_version": __version__,
        "n": int(n),
        "seed": int(seed),
        "split": {"train": split[0], "test": split[1]},
        "scene_params": params.to_dict(),
        "noise": noise_d,
        "rig": {
            "color": rig.color.to_dict(),
            "depth": rig.depth.to_dict(),
            "T_depth_to_color": np.asarray(rig.T_depth_to_color).tolist(),
        },
    }


def _same(a: dict, b: dict) -> bool:
    keys = ("generator_version", "n", "seed", "split", "scene_params", "noise", "rig")
    return all(json.dumps(a.get(k), sort_keys=True) == json.dumps(b.get(k), sort_keys=True) for k in keys)


def read_manifest(out_dir: str | PathLike) -> dict | None:
    """The folder's manifest, or None when it has none (or one that is not a leafkit manifest)."""
    path = Path(out_dir) / MANIFEST
    if not path.is_file():
        return None
    try:
        d = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return d if isinstance(d, dict) else None


def _complete(out_dir: Path, split: tuple[int, int]) -> bool:
    for name, count in zip(layout.SPLITS, split, strict=True):
        if len(layout.list_frames(out_dir, name)) != count:
            return False
        for sub in ("depth", "labels", "truth"):
            folder = out_dir / sub / name
            if count and (not folder.is_dir() or sum(1 for _ in folder.iterdir()) != count):
                return False
    return True


def ensure_dataset(
    out_dir: str | PathLike,
    n: int = 100,
    seed: int = 0,
    split=None,
    params: SceneParams | dict | None = None,
    noise: bool | DepthNoise = True,
    rig=None,
    progress: bool = True,
    workers: int = 0,
    force: bool = False,
) -> Path:
    """Return ``out_dir`` holding a complete synthetic dataset; generate it unless a matching one is there.

    Parameters
    ----------
    out_dir : folder of the dataset (created).  If it holds a dataset made with
        other parameters (its manifest differs), that dataset is replaced, once the
        new one is rendered; a non-empty folder without a leafkit synthetic manifest
        is refused, never deleted.  Files of the user's beside the dataset's
        (anything but images/, depth/, labels/, truth/, data.yaml, rig.yaml and
        manifest.json) are left alone.  While another run (process or thread) writes the
        folder, this one waits for it, then uses what it wrote when that is the dataset asked for.
    n : number of frames.  seed : dataset seed.
    split : (train, test) counts or "TRAIN/TEST"; default 90 % / 10 %.
    params : :class:`SceneParams` (or its dict); noise : True / False / DepthNoise.
    rig : :class:`leafkit.camera.CameraRig`, default the thesis's D435i.
    progress : show a tqdm bar.
    workers : processes rendering frames (1 = in this process, 0 = cores + 1, at most 4).
        The output does not depend on it: every frame has its own seed.
    force : regenerate even when ``out_dir`` holds a matching dataset.

    Returns the dataset folder (with images/, depth/, labels/, truth/, data.yaml,
    rig.yaml, manifest.json).
    """

    out = Path(out_dir)
    n, seed, sp, params, rig, workers = _checked(n, seed, split, params, noise, rig, workers)
    check_dir_path(out, "dataset folder")
    want = _manifest(n, seed, sp, params, noise, rig)
    if not force and _holds(out, want, sp):
        return out
    _check_foreign(out)  # refused before anything on disk changes
    target = out.resolve()

    def say_wait():
        if progress:
            print(f"waiting for another run that is writing {out} ...", file=sys.stderr, flush=True)

    # one run at a time writes a dataset folder; a run that finds it being written waits, and then
    # usually finds the dataset it wants (two notebooks or test workers asking for the same one).
    # The frames are rendered into a hidden folder inside the dataset folder and swapped in by
    # renames (fsutil.staging_dir, replace_entries: all or nothing), so the dataset being replaced
    # stays whole until the new one is complete.
    with staging_dir(target, "dataset folder", wait=True, on_wait=say_wait) as tmp:
        if not force and _holds(out, want, sp):
            return out
        _check_foreign(out)
        _render(tmp, n, seed, sp, params, noise, rig, progress, workers)
        _write_meta(tmp, target, seed, rig)
        write_json(tmp / MANIFEST, {**want, "summary": layout.dataset_summary(tmp)})
        # the manifest moves with the rest: the old dataset and its manifest come back if the swap fails
        replace_entries(tmp, target, (MANIFEST, *_MANAGED, "data.yaml", "rig.yaml"))
    return out


def _holds(out: Path, want: dict, sp) -> bool:
    """``out`` holds a complete dataset of the manifest ``want``."""
    have = read_manifest(out)
    return have is not None and _same(have, want) and _complete(out, sp)


def _check_foreign(out: Path) -> None:
    """InvalidParameter when ``out`` holds files but no leafkit synthetic manifest (never overwritten)."""
    if not user_entries(out):
        return  # new, empty, or holding only what an interrupted run left (staging_dir removes it)
    have = read_manifest(out)
    if have is None or have.get("synthetic") is not True:
        raise InvalidParameter(
            f"out_dir {out} is not empty and holds no leafkit synthetic manifest; "
            "expected an empty folder or an earlier synthetic dataset (refusing to overwrite it)"
        )


def generate_dataset(
    out_dir: str | PathLike,
    n: int,
    seed: int = 0,
    split=None,
    params: SceneParams | None = None,
    noise: bool | DepthNoise = True,
    rig=None,
    progress: bool = True,
    workers: int = 0,
) -> Path:
    """Render ``n`` frames into ``out_dir``, always (no reuse): :func:`ensure_dataset` with ``force=True``.

    The frames of an earlier dataset in ``out_dir`` are replaced as a whole, never mixed with the new
    ones, and the new dataset gets its manifest (so a later :func:`ensure_dataset` sees what it holds).
    """
    return ensure_dataset(out_dir, n, seed, split, params, noise, rig, progress, workers, force=True)


def _render(out: Path, n: int, seed: int, sp, params, noise, rig, progress: bool, workers: int) -> None:
    """The frames (images/, depth/, labels/, truth/) of a checked parameter set, into ``out``."""
    from leafkit.progress import tqdm

    jobs = [(i, "train" if i < sp[0] else "test") for i in range(n)]
    workers = resolve_workers(workers, len(jobs))
    with tqdm(total=len(jobs), desc="synthetic frames", unit="frame", disable=not progress) as bar:
        if workers <= 1:
            for i, s in jobs:
                _write_one(out, i, s, seed, params, noise, rig, 0)
                bar.update(1)
        else:
            _run_workers(out, jobs, seed, params, noise, rig, workers, bar)


def _write_meta(folder: Path, final: Path, seed: int, rig) -> None:
    """data.yaml and rig.yaml into ``folder``; data.yaml's ``path`` names ``final``, where it will be read."""
    layout.write_data_yaml(
        folder,
        synthetic=True,
        extra={"path": str(Path(final).resolve()), "generator": "leafkit.synth", "seed": int(seed)},
    )
    rig.to_file(folder / "rig.yaml")


def _run_workers(out: Path, jobs, seed, params, noise, rig, workers: int, bar) -> None:
    """Render ``jobs`` in ``workers`` child processes (``python -m leafkit.synth.dataset``).

    Plain subprocesses rather than multiprocessing: they need no ``if __name__ ==
    "__main__"`` guard in the caller's script and never fork a ray caster's
    thread pool.  Each child renders every ``workers``-th frame with one thread
    and prints one line per finished frame; this process moves the bar.  When a
    child fails, or this process is interrupted (Ctrl-C) or fails, the other
    children are stopped: none goes on rendering into a folder nobody will use.
    """
    import collections
    import queue
    import subprocess
    import sys
    import tempfile
    import threading

    with tempfile.TemporaryDirectory(prefix="leafkit-synth-") as tmp:
        rig_path = Path(tmp) / "rig.yaml"
        rig.to_file(rig_path)
        spec = {
            "out": str(out),
            "seed": int(seed),
            "params": params.to_dict(),
            "noise": noise.to_dict() if isinstance(noise, DepthNoise) else bool(noise),
            "rig": str(rig_path),
            "jobs": jobs,
        }
        spec_path = Path(tmp) / "spec.json"
        spec_path.write_text(json.dumps(spec))
        events: queue.Queue = queue.Queue()
        stderr_tails: list[collections.deque] = []
        readers: list[list[threading.Thread]] = []
        procs: list[subprocess.Popen] = []

        def pump(k, stream):  # stdout: one event per line, then None at its end
            for line in stream:
                events.put((k, line))
            events.put((k, None))

        def drain(tail, stream):  # stderr, read all along: a chatty child never blocks on a full pipe
            for line in stream:
                tail.append(line)

        try:
            for k in range(workers):
                pr = subprocess.Popen(
                    [sys.executable, "-m", "leafkit.synth.dataset", str(spec_path), str(k), str(workers)],
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                )
                procs.append(pr)
                tail: collections.deque = collections.deque(maxlen=50)
                stderr_tails.append(tail)
                pair = [threading.Thread(target=pump, args=(k, pr.stdout), daemon=True),
                        threading.Thread(target=drain, args=(tail, pr.stderr), daemon=True)]
                for t in pair:
                    t.start()
                readers.append(pair)  # readers[k]: worker k's (stdout, stderr) threads
            running = len(procs)
            while running:
                try:
                    k, line = events.get(timeout=0.5)  # a timeout keeps Ctrl-C prompt
                except queue.Empty:
                    continue
                if line is not None:
                    if line.startswith("done "):
                        bar.update(1)
                    continue
                running -= 1
                if procs[k].wait() != 0:
                    readers[k][1].join(timeout=5)  # its stderr, read to the end
                    err = "".join(stderr_tails[k]).strip()
                    last = err.splitlines()[-1] if err else f"exit status {procs[k].returncode}"
                    raise OutputError(f"rendering synthetic frames failed in a worker process: {last}")
        finally:
            for pr in procs:
                if pr.poll() is None:
                    pr.terminate()
            for pr in procs:
                try:
                    pr.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    pr.kill()
                    pr.wait()
            for pair in readers:
                for t in pair:
                    t.join(timeout=5)


def _worker_main(argv) -> int:
    spec_path, k, workers = argv[0], int(argv[1]), int(argv[2])
    spec = json.loads(Path(spec_path).read_text())
    from leafkit.camera import CameraRig

    rig = CameraRig.from_file(spec["rig"])
    params = SceneParams.from_dict(spec["params"])
    noise = DepthNoise(**spec["noise"]) if isinstance(spec["noise"], dict) else bool(spec["noise"])
    for i, split in spec["jobs"][k::workers]:
        _write_one(Path(spec["out"]), int(i), split, int(spec["seed"]), params, noise, rig, 1)
        print(f"done {i}", flush=True)
    return 0


def resolve_workers(workers: int, n_jobs: int) -> int:
    """Worker processes for ``n_jobs`` frames: ``workers`` or, when 0, one more than the cores (at most 4).

    The extra process keeps the cores busy while the others wait for their files to reach the disk
    (every file is fsync'ed before it is renamed into place).
    """

    w = int(workers)
    if w < 0:
        raise InvalidParameter(f"workers must be >= 0 (0 = one per CPU core), got {workers}")
    if w == 0:  # auto: not worth starting processes for a handful of frames
        w = 1 if n_jobs < 8 else min(4, (os.cpu_count() or 1) + 1)
    return max(1, min(w, n_jobs))


def _write_one(out: Path, i: int, split: str, seed: int, params, noise, rig, nthreads: int = 0) -> None:
    fs = frame_seed(seed, i)
    frame = render_frame(fs, rig=rig, params=params, noise=noise, nthreads=nthreads)
    truth = frame.truth
    truth["dataset_seed"] = int(seed)
    truth["index"] = int(i)
    truth["split"] = split
    layout.write_frame(out, split, frame_name(i), frame.rgb, frame.depth_mm, frame.boxes(), truth)


if __name__ == "__main__":  # a worker process of generate_dataset
    import sys

    sys.exit(_worker_main(sys.argv[1:]))
