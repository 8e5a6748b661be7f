"""Shared by the depth-cue tests: a rendered frame and the interiors of its large leaf segments."""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np


@lru_cache(maxsize=2)
def rendered_frame(seed: int = 5):
    """An exact-depth synthetic frame (rendered once per test process)."""
    from leafkit import synth

    return synth.render_frame(seed, noise=False)


def segment_interiors(frame, min_pixels: int = 2000, erode_px: int = 9, min_interior: int = 500):
    """``(segment, mask)`` for each truth segment of at least ``min_pixels`` colour pixels whose
    interior (the mask eroded by ``erode_px``, away from edges) keeps ``min_interior`` pixels."""
    for leaf in frame.truth["leaves"]:
        for s in leaf["segments"]:
            if s["n_pixels"] < min_pixels:
                continue
            m = (frame.color_leaf == leaf["id"]) & (frame.color_segment == s["index"])
            m = cv2.erode(m.astype(np.uint8), np.ones((erode_px, erode_px), np.uint8)).astype(bool)
            if m.sum() >= min_interior:
                yield s, m
