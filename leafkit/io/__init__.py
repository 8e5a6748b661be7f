"""Reading and writing data: datasets on disk, RealSense / ROS recordings, point clouds.

* :mod:`leafkit.io.dataset` -- the images/depth/labels/truth layout shared by the
  detector, the fusion and the evaluation (``iter_frames``, ``write_frame``, ...);
* :mod:`leafkit.io.recordings` -- RealSense SDK .db3 and ROS1 .bag recordings
  (``open_recording``, ``extract``);
* :mod:`leafkit.io.pointclouds` -- PLY/PCD and the reference-leaf text format.

Submodules are imported on first use so that ``import leafkit.io`` stays light.
"""

from __future__ import annotations

import importlib

__all__ = ["dataset", "recordings", "pointclouds"]


def __getattr__(name: str):
    if name == "recording":  # singular alias
        return importlib.import_module("leafkit.io.recordings")
    if name in __all__:
        return importlib.import_module(f"leafkit.io.{name}")
    raise AttributeError(f"module 'leafkit.io' has no attribute {name!r}")
