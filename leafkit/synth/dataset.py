"""Synthetic datasets on disk, generated once and shared.

:func:`ensure_dataset` is what notebooks call: it returns the folder of a
complete dataset with the asked-for size, seed, split and parameters,
generating it only when no matching one is there.  A dataset is complete when
its ``manifest.json`` (written last, atomically) lists the same parameters and
generator version; anything else in that folder is regenerated.

Frame ``i`` of a dataset with seed ``S`` is rendered from its own seed
:func:`frame_seed` ``(S, i)`` (stored in its truth JSON), so one frame can be
re-rendered alone with :func:`leafkit.synth.render_frame`.
"""

from __future__ import annotations

import json
import shutil
from os import PathLike
from pathlib import Path

import numpy as np

from leafkit.errors import InvalidParameter
from leafkit.fsutil import write_json
from leafkit.io import dataset as layout
from leafkit.synth.noise import DepthNoise
from leafkit.synth.render import TRUTH_VERSION, render_frame
from leafkit.synth.scene import SceneParams

#: Bump when the renderer's output changes for the same seed: old datasets are regenerated.
GENERATOR_VERSION = f"1.{TRUTH_VERSION}"
MANIFEST = "manifest.json"
_MANAGED = ("images", "depth", "labels", "truth")


def frame_seed(seed: int, index: int) -> int:
    """The seed of frame ``index`` in a dataset of seed ``seed`` (independent streams)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1, dtype=np.uint32)[0])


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
            a, b = (int(x) for x in split)
        except (TypeError, ValueError):
            raise InvalidParameter(f"split must be two counts (train, test), got {split!r}") from None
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
    path = Path(out_dir) / MANIFEST
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        return None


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
    workers: int = 1,
) -> Path:
    """Return ``out_dir`` holding a complete synthetic dataset; generate it unless a matching one is there.

    Parameters
    ----------
    out_dir : folder of the dataset (created).  If it holds a dataset made with
        other parameters (its manifest differs), that dataset is replaced; a
        non-empty folder without a leafkit manifest is refused, never deleted.
    n : number of frames.  seed : dataset seed.
    split : (train, test) counts or "TRAIN/TEST"; default 90 % / 10 %.
    params : :class:`SceneParams` (or its dict); noise : True / False / DepthNoise.
    rig : :class:`leafkit.camera.CameraRig`, default the thesis's D435i.
    progress : show a tqdm bar.  workers : processes (1 = in this process).

    Returns the dataset folder (with images/, depth/, labels/, truth/, data.yaml,
    rig.yaml, manifest.json).
    """
    out = Path(out_dir)
    n = int(n)
    if n < 1:
        raise InvalidParameter(f"n (number of frames) must be >= 1, got {n}")
    sp = parse_split(split, n)
    if isinstance(params, dict):
        params = SceneParams.from_dict(params)
    params = params or SceneParams()
    if rig is None:
        from leafkit.synth.render import default_rig

        rig = default_rig()
    want = _manifest(n, seed, sp, params, noise, rig)
    have = read_manifest(out)
    if have is not None and _same(have, want) and _complete(out, sp):
        return out
    if out.exists() and any(out.iterdir()):
        if have is None or not have.get("synthetic"):
            raise InvalidParameter(
                f"out_dir {out} is not empty and holds no leafkit synthetic manifest; "
                "expected an empty folder or an earlier synthetic dataset (refusing to overwrite it)"
            )
        (out / MANIFEST).unlink(missing_ok=True)
        for sub in _MANAGED:
            shutil.rmtree(out / sub, ignore_errors=True)
    generate_dataset(out, n, seed, sp, params, noise, rig, progress=progress, workers=workers)
    write_json(out / MANIFEST, {**want, "summary": layout.dataset_summary(out)})
    return out


def generate_dataset(
    out_dir: str | PathLike,
    n: int,
    seed: int = 0,
    split=None,
    params: SceneParams | None = None,
    noise: bool | DepthNoise = True,
    rig=None,
    progress: bool = True,
    workers: int = 1,
) -> Path:
    """Render ``n`` frames into ``out_dir`` (no manifest check; see :func:`ensure_dataset`)."""
    from tqdm.auto import tqdm

    out = Path(out_dir)
    sp = parse_split(split, int(n))
    params = params or SceneParams()
    if rig is None:
        from leafkit.synth.render import default_rig

        rig = default_rig()
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(i, "train" if i < sp[0] else "test") for i in range(int(n))]
    bar = tqdm(total=len(jobs), desc="synthetic frames", unit="frame", disable=not progress)
    if workers <= 1:
        for i, s in jobs:
            _write_one(out, i, s, seed, params, noise, rig)
            bar.update(1)
    else:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(max_workers=int(workers)) as ex:
            futs = [ex.submit(_write_one, out, i, s, seed, params, noise, rig) for i, s in jobs]
            for f in futs:
                f.result()
                bar.update(1)
    bar.close()
    layout.write_data_yaml(out, synthetic=True, extra={"generator": "leafkit.synth", "seed": int(seed)})
    rig.to_file(out / "rig.yaml")
    return out


def _write_one(out: Path, i: int, split: str, seed: int, params, noise, rig) -> None:
    fs = frame_seed(seed, i)
    frame = render_frame(fs, rig=rig, params=params, noise=noise)
    truth = frame.truth
    truth["dataset_seed"] = int(seed)
    truth["index"] = int(i)
    truth["split"] = split
    layout.write_frame(out, split, frame_name(i), frame.rgb, frame.depth_mm, frame.boxes(), truth)
