"""Synthetic corn-row RGB-D scenes with known leaf rolling angles (always labelled synthetic).

* :func:`build_scene` -- a procedural corn row (triangle mesh with per-face leaf/segment ids);
* :func:`render_frame` -- RGB (colour camera, distortion applied), depth (depth camera,
  D435i-like noise) and the per-frame truth;
* :func:`ensure_dataset` / :func:`generate_dataset` -- a dataset on disk in the layout of
  :mod:`leafkit.io.dataset`, reused when its manifest matches.

See docs/synthetic.md for the scene model, the depth model and the file formats.
"""

from leafkit.synth.noise import DepthNoise, depth_rms
from leafkit.synth.render import (
    TARGET_MAX_TILT_DEG,
    TARGET_MAX_VIEW_DEG,
    TARGET_MIN_PIXELS,
    TARGET_MIN_VISIBLE,
    Frame,
    render_frame,
    render_scene,
)
from leafkit.synth.scene import GROUND, LEAF, STALK, Scene, SceneParams, build_scene
from leafkit.synth.views import aligned_depth, depth_in_boxes

__all__ = [
    "DepthNoise",
    "depth_rms",
    "Frame",
    "render_frame",
    "render_scene",
    "Scene",
    "SceneParams",
    "build_scene",
    "aligned_depth",
    "depth_in_boxes",
    "GROUND",
    "LEAF",
    "STALK",
    "TARGET_MAX_TILT_DEG",
    "TARGET_MAX_VIEW_DEG",
    "TARGET_MIN_PIXELS",
    "TARGET_MIN_VISIBLE",
    "ensure_dataset",
    "generate_dataset",
    "frame_seed",
]


def __getattr__(name):
    if name in ("ensure_dataset", "generate_dataset", "frame_seed"):
        from leafkit.synth import dataset

        return getattr(dataset, name)
    raise AttributeError(name)
