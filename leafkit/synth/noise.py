"""A RealSense D435i-like depth error model.

The D435i measures depth by stereo matching two infrared imagers 50 mm apart.
Its errors, as Intel describes them (Grunnet-Jepsen et al., "Tuning depth
cameras for best performance", Intel RealSense white paper), are:

* **RMS error growing with z squared**:  ``rms(z) = z**2 * subpixel / (f * baseline)``
  with ``f`` the depth focal length in pixels and ``subpixel`` the disparity
  matching error in pixels (about 0.08 for a well-textured scene).  We add
  Gaussian noise of ``subpixel`` px to the disparity ``d = f * baseline / z``
  and convert back, which gives exactly that RMS to first order.
* **More missing pixels with distance**: the matching score falls with the
  disparity; holes come in blobs, not as salt-and-pepper.
* **Flying pixels** at depth edges, whose depth lies between foreground and
  background.
* **Nothing nearer than the minimum range** (about 0.28 m at 640x480).
* **Occlusion shadows**: a surface the right imager cannot see has no depth
  (computed by the renderer, which knows the geometry; see
  :func:`leafkit.synth.render.render_scene`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from leafkit.errors import InvalidParameter, number


def depth_rms(z: np.ndarray | float, focal_px: float, baseline_m: float = 0.050, subpixel: float = 0.08):
    """Intel's depth RMS error (metres) at depth ``z`` (metres): ``z**2 * subpixel / (f * baseline)``."""
    z = np.asarray(z, dtype=float)
    return z**2 * subpixel / (focal_px * baseline_m)


@dataclass
class DepthNoise:
    """Parameters of the D435i-like depth model (SI units).

    ``missing_near`` is the hole rate at and below ``missing_start``; above it
    the rate grows as ``1 - exp(-((z - missing_start) / missing_scale)**2)``.
    ``flying_prob`` is the chance that a pixel on a depth edge (a jump larger
    than ``edge_jump + edge_jump_rel * z`` within its 3x3 neighbourhood) takes
    a depth between the two sides.
    """

    baseline_m: float = 0.050
    subpixel: float = 0.08
    min_range_m: float = 0.28
    max_range_m: float = 6.0
    missing_near: float = 0.01
    missing_start_m: float = 0.55
    missing_scale_m: float = 1.6
    hole_blob_px: int = 8
    hole_blob_weight: float = 0.8
    flying_prob: float = 0.35
    edge_jump_m: float = 0.03
    edge_jump_rel: float = 0.03
    shadows: bool = True

    def __post_init__(self) -> None:
        # every field checked and stored back as a plain float / int / bool, so that a bad value fails here
        # (not as a ZeroDivisionError or TypeError deep in apply) and the parameters are JSON (the manifest)
        def check(name, low=0.0, high=math.inf, low_open=False, integer=False):
            setattr(self, name, number(f"DepthNoise.{name}", getattr(self, name), low, high,
                                       low_open=low_open, integer=integer))

        for name in ("baseline_m", "min_range_m", "max_range_m", "missing_scale_m"):
            check(name, low_open=True)
        for name in ("subpixel", "missing_start_m", "edge_jump_m", "edge_jump_rel"):
            check(name)
        for name in ("missing_near", "flying_prob", "hole_blob_weight"):
            check(name, high=1.0)
        check("hole_blob_px", low=1, integer=True)
        if self.min_range_m >= self.max_range_m:
            raise InvalidParameter(f"DepthNoise.min_range_m ({self.min_range_m:g} m) must be less than "
                                   f"max_range_m ({self.max_range_m:g} m)")
        if not isinstance(self.shadows, (bool, np.bool_)):
            raise InvalidParameter(f"DepthNoise.shadows must be True or False, got {self.shadows!r}")
        self.shadows = bool(self.shadows)

    def to_dict(self) -> dict:
        return asdict(self)

    def rms(self, z, focal_px: float):
        """RMS depth error (m) at depth ``z`` for a depth camera of focal length ``focal_px``."""
        return depth_rms(z, focal_px, self.baseline_m, self.subpixel)

    def missing_rate(self, z):
        """Probability that a pixel at depth ``z`` (m) has no measurement (before range limits)."""
        z = np.asarray(z, dtype=float)
        over = np.maximum(z - self.missing_start_m, 0.0) / self.missing_scale_m
        return self.missing_near + (1 - self.missing_near) * (1 - np.exp(-(over**2)))

    def apply(self, depth_m: np.ndarray, focal_px: float, rng: np.random.Generator) -> np.ndarray:
        """Noisy copy of a clean depth image (H, W) in metres; 0 (or NaN/inf) = no surface.

        Returns float32 metres with 0 where the camera reports nothing.
        """
        import cv2
        from scipy.special import ndtr

        z = np.asarray(depth_m, dtype=np.float64)
        H, W = z.shape
        valid = np.isfinite(z) & (z > 0)
        zc = np.where(valid, z, 0.0)

        # flying pixels: on depth edges, a depth between the near and far side
        zmax = cv2.dilate(np.where(valid, zc, 0.0).astype(np.float32), np.ones((3, 3), np.uint8))
        zmin = -cv2.dilate(np.where(valid, -zc, -1e6).astype(np.float32), np.ones((3, 3), np.uint8))
        edge = valid & ((zmax - zmin) > self.edge_jump_m + self.edge_jump_rel * zc)
        fly = edge & (rng.random((H, W)) < self.flying_prob)
        lam = rng.random((H, W))
        zc = np.where(fly, zmin + lam * (zmax - zmin), zc)

        # disparity noise: rms(z) = z^2 * subpixel / (f * b) to first order
        fb = focal_px * self.baseline_m
        with np.errstate(divide="ignore"):
            disp = np.where(valid, fb / np.where(valid, zc, 1.0), 0.0)
        disp_n = disp + rng.normal(0.0, self.subpixel, (H, W)) if self.subpixel > 0 else disp
        ok = valid & (disp_n > 1e-6)
        zn = np.where(ok, fb / np.where(ok, disp_n, 1.0), 0.0)

        # holes: a smooth Gaussian field (blobs) mixed with white noise, mapped to uniform
        bh, bw = max(2, H // self.hole_blob_px), max(2, W // self.hole_blob_px)
        coarse = rng.normal(0.0, 1.0, (bh, bw)).astype(np.float32)
        smooth = cv2.resize(coarse, (W, H), interpolation=cv2.INTER_CUBIC)
        smooth /= max(float(smooth.std()), 1e-6)
        wgt = self.hole_blob_weight
        field = wgt * smooth + np.sqrt(1 - wgt**2) * rng.normal(0.0, 1.0, (H, W))
        u = ndtr(field)
        hole = u < self.missing_rate(zn)

        keep = ok & ~hole & (zn >= self.min_range_m) & (zn <= self.max_range_m)
        return np.where(keep, zn, 0.0).astype(np.float32)
