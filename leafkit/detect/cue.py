"""A depth cue for the detector: how horizontal the surface seen at each colour pixel is.

The detector's class is a *nearly horizontal* leaf (thesis 3.1: "corn leaves with high
horizontal level"; leafkit.synth labels a leaf whose largest segment is within 30 degrees
of horizontal).  From colour alone a leaf tilted 25 degrees looks much like one tilted 40
degrees, while the D435i's depth image, which the robot reads anyway for the fusion,
measures the tilt directly.  :func:`horizontality` turns a depth frame into one 8-bit
channel registered to the colour image,

    h = 255 |n . up|,

with ``n`` the PCA normal of each depth pixel's pixel window (Eq. 4.10-4.11, the fusion's
:func:`~leafkit.fusion.normals.estimate_normals_window`; 7 x 7 pixels at full resolution,
about 1 cm at 0.5 m) and ``up`` the vertical in
the camera frame: from the D435i's accelerometer, or a synthetic frame's camera pose, or the
camera's -y axis when neither is known (then the camera's own pitch and roll blur the cue).
A horizontal surface gives 255, a vertical one 0; pixels without depth are 0.

Registration: each depth pixel's point goes through T_depth^cam and the colour camera's
P2/D2 (as in leafkit.fusion.points) and is drawn over the 2 x 2 colour pixels at its
projection, the nearest point winning (a z-buffer), so that a leaf in front hides what is
behind it.  By default this runs on every third depth pixel (a 214 x 160 grid, the normals
from 3 x 3 of those pixels, about the 7 x 7 full-resolution window) on a colour grid three
times coarser, and the result is resized to the colour image: about 10 ms a frame on the
2-core machine instead of about 80 ms at full resolution (``stride=1``), so that detection
with the cue stays within 40 ms a frame; the tilt it gives matches the full-resolution one
to 0.01-0.04 in |cos| on rendered leaves (more on a thin strip beside a nearer leaf: 0.12 on one segment of
94; tests/test_detect_cue.py).  A detector trained with ``input="rgbh"`` (leafkit.detect.train) reads this as
its fourth input channel; docs/detection.md says what it gains.

A second cue, *facing* (:func:`surface_cues` with ``input="rgbhv"``, a fifth channel):

    f = 255 |n . r|,

with ``r`` the unit line of sight from the colour camera to the surface: the cosine of the view
angle, 255 for a surface seen face-on and 0 for one seen edge-on.  A leaf is a target only when
the camera sees its face (leafkit.synth: view angle at most 75 degrees), and a far horizontal leaf
at about the camera's height is a thin edge-on sliver; horizontality alone is 255 for both.  It
comes from the same normals and the same z-buffer, at almost no extra cost.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from leafkit.errors import InvalidParameter

#: vertical in the camera frame when nothing better is known: the camera's -y axis
#: (image rows run downwards; the sign does not matter, |n . up| is used)
CAMERA_UP = (0.0, -1.0, 0.0)
WINDOW = 7  # px of the full-resolution depth image, the PCA window of the normals
STRIDE = 3  # the cue is computed on every third depth pixel (see horizontality)
#: the depth cues each detector input takes after its three colour channels (leafkit.detect.data.INPUTS)
CUES = {"rgb": (), "rgbh": ("horizontality",), "rgbhv": ("horizontality", "facing")}


@nb.njit(cache=True, nogil=True)
def _splat(uv, z, val, H, W, out, zbuf):
    for i in range(z.shape[0]):
        v = val[i]
        if not np.isfinite(v):
            continue
        u0 = int(np.floor(uv[i, 0]))  # the 2 x 2 pixels around the projection (centres at integers)
        v0 = int(np.floor(uv[i, 1]))
        for dv in range(2):
            r = v0 + dv
            if r < 0 or r >= H:
                continue
            for du in range(2):
                c = u0 + du
                if c < 0 or c >= W:
                    continue
                if z[i] < zbuf[r, c]:
                    zbuf[r, c] = z[i]
                    out[r, c] = v


def up_vector(up=None) -> np.ndarray:
    """A unit vertical in the colour-camera frame (``None`` = :data:`CAMERA_UP`)."""
    try:
        v = np.asarray(CAMERA_UP if up is None else up, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        v = np.zeros(0)
    if v.shape != (3,) or not np.isfinite(v).all() or np.linalg.norm(v) < 1e-9:
        raise InvalidParameter(f"up must be a non-zero 3-vector in the colour-camera frame, got {up!r}")
    return v / np.linalg.norm(v)


def up_from_pose(T_color_to_world) -> np.ndarray:
    """The world's +z (up) in the colour-camera frame, from a 4 x 4 camera-to-world pose."""
    T = np.asarray(T_color_to_world, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise InvalidParameter(f"T_color_to_world must be a finite 4 x 4 matrix, got shape {T.shape}")
    return up_vector(T[2, :3])  # R^T e_z


def up_from_truth(truth: dict | None) -> np.ndarray | None:
    """The vertical of a synthetic frame's truth (its camera pose), or None when it has none."""
    T = ((truth or {}).get("camera") or {}).get("T_color_to_world")
    return None if T is None else up_from_pose(T)


_COARSE: dict = {}  # the coarse rigs of horizontality, per rig and stride


def _subsampled(cam, stride: int):
    """The camera whose pixel (u, v) is pixel (stride u, stride v) of ``cam`` (every stride-th pixel)."""
    K = np.array(cam.K, dtype=np.float64)
    K[:2] /= stride
    return cam.replace(K=K, size=(-(-cam.width // stride), -(-cam.height // stride)))


def horizontality(depth, rig, up=None, depth_scale: float | None = None, stride: int = STRIDE) -> np.ndarray:
    """(H, W) uint8 channel of the colour image: 255 |n . up| of the surface seen there (module text).

    Parameters
    ----------
    depth : (Hd, Wd) depth image of ``rig.depth`` (uint16 mm or float m; 0/NaN = missing).
    rig : :class:`leafkit.camera.CameraRig`.
    up : vertical in the colour-camera frame (e.g. :func:`up_from_pose`, or
        :func:`leafkit.fusion.angles.gravity_reference` of the accelerometer);
        None = the camera's -y axis.
    stride : the cue is computed from every ``stride``-th depth pixel on a colour grid
        ``stride`` times coarser, then resized to the colour image (default 3, module text;
        1: full resolution).
    """
    return _surface_cues(depth, rig, up, depth_scale, stride, facing=False)[..., 0]


def surface_cues(depth, rig, up=None, depth_scale: float | None = None, stride: int = STRIDE,
                 input: str = "rgbhv") -> np.ndarray:
    """The depth cues of a detector ``input`` (:data:`CUES`) for one frame, registered to the colour image.

    ``"rgbh"``: the (H, W) horizontality channel (:func:`horizontality`); ``"rgbhv"``: (H, W, 2),
    horizontality and *facing*, 255 |n . r| with ``r`` the unit line of sight from the colour
    camera to the surface (the cosine of the view angle: 255 for a surface seen face-on, 0 edge-on),
    from the same normals and the same z-buffer.  Other arguments as :func:`horizontality`.
    """
    from leafkit.errors import choice

    choice("detector input with depth cues", input, [k for k in CUES if CUES[k]])
    out = _surface_cues(depth, rig, up, depth_scale, stride, facing=len(CUES[input]) > 1)
    return out[..., 0] if out.shape[2] == 1 else out


def _surface_cues(depth, rig, up, depth_scale, stride, facing: bool) -> np.ndarray:
    """(H, W, 1 or 2) uint8: horizontality, and facing when asked (see :func:`surface_cues`)."""
    import cv2

    from leafkit.camera import CameraRig
    from leafkit.errors import number
    from leafkit.fusion.normals import estimate_normals_window
    from leafkit.fusion.points import _depth_rays, depth_in_metres, select_points

    u = up_vector(up)
    stride = number("stride", stride, 1, 8, integer=True)
    depth = np.asarray(depth)
    Hd, Wd = rig.depth.height, rig.depth.width
    if depth.shape != (Hd, Wd):
        raise InvalidParameter(f"depth must have the depth camera's shape {(Hd, Wd)}, got {depth.shape}")
    d = depth_in_metres(depth[::stride, ::stride] if stride > 1 else depth, depth_scale)
    H, W = rig.color.height, rig.color.width
    if stride > 1:
        key = (stride, rig.color.K.tobytes(), rig.color.dist.tobytes(), rig.color.size, rig.depth.K.tobytes(),
               rig.depth.dist.tobytes(), rig.depth.size, np.asarray(rig.T_depth_to_color, np.float64).tobytes())
        coarse = _COARSE.get(key)
        if coarse is None:
            coarse = _COARSE[key] = CameraRig(color=rig.color.scaled((-(-W // stride), -(-H // stride))),
                                              depth=_subsampled(rig.depth, stride),
                                              T_depth_to_color=rig.T_depth_to_color)
        rig = coarse
    Hs, Ws = rig.color.height, rig.color.width
    k = 2 if facing else 1
    out = np.zeros((k, Hs, Ws), np.float64)
    bp = select_points(d, np.array([[0.0, 0.0, Ws, Hs]]), rig, np.inf)[0]
    if bp.n:
        valid = np.isfinite(d) & (d > 0)
        P = _depth_rays(rig.depth).reshape(d.shape + (3,)) * np.where(valid, d, np.nan)[..., None]
        window = max(3, (WINDOW // stride) | 1)  # about the same size in the scene: 7 px, 5 at stride 2, 3 at stride 3
        N = estimate_normals_window(P, valid, window).reshape(-1, 3)[bp.index]
        R = np.asarray(rig.T_depth_to_color, dtype=np.float64)[:3, :3]
        vals = [np.abs(N @ (R.T @ u))]  # up in the depth frame
        if facing:  # the line of sight from the colour camera (bp.points are in its frame), normals turned into it
            Pc = bp.points
            vals.append(np.abs(np.einsum("ij,ij->i", N @ R.T, Pc)) / np.maximum(np.linalg.norm(Pc, axis=1), 1e-12))
        uv, z = np.ascontiguousarray(bp.uv), np.ascontiguousarray(bp.points[:, 2])
        for c, val in enumerate(vals):  # the same z-buffer for every channel: one surface per pixel
            _splat(uv, z, np.ascontiguousarray(val), Hs, Ws, out[c], np.full((Hs, Ws), np.inf))
    cue = np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8).transpose(1, 2, 0)
    if stride == 1:
        return np.ascontiguousarray(cue)
    big = cv2.resize(np.ascontiguousarray(cue), (W, H), interpolation=cv2.INTER_LINEAR)
    return big[..., None] if big.ndim == 2 else big


# ---------------------------------------------------------------------------------------------
# The cue of a colour image in the dataset layout
# ---------------------------------------------------------------------------------------------


def cue_sources(image_path):
    """Where the depth, truth and rig of a dataset image are: ``DIR/images/SUB/NAME.ext`` ->
    ``(DIR/depth/SUB/NAME.png, DIR/truth/SUB/NAME.json, DIR/rig.yaml)`` (the leafkit.synth layout)."""
    from pathlib import Path

    from leafkit.errors import DataNotFound

    p = Path(image_path)
    parts = list(p.parts)
    if "images" not in parts[:-1]:
        raise DataNotFound(f"{p}: a detector with the depth cues (input rgbh or rgbhv) needs the frame's depth, found beside "
                           "images in the dataset layout DIR/images/SPLIT/NAME.png -> DIR/depth/SPLIT/NAME.png")
    i = len(parts) - 1 - parts[-2::-1].index("images") - 1
    root, sub = Path(*parts[:i]) if i else Path("."), parts[i + 1:-1]
    return (root.joinpath("depth", *sub, p.stem + ".png"), root.joinpath("truth", *sub, p.stem + ".json"),
            root / "rig.yaml")


def missing_depth(image_paths) -> list:
    """The depth images (:func:`cue_sources`) of ``image_paths`` that do not exist."""
    return [d for d in (cue_sources(p)[0] for p in image_paths) if not d.is_file()]


def image_cue(image_path, shape=None, rig=None, input: str = "rgbh") -> np.ndarray:
    """The depth cues of a dataset image (:func:`cue_sources`) for a detector ``input``
    (:func:`surface_cues`: (H, W) horizontality for ``"rgbh"``, (H, W, 2) with facing for
    ``"rgbhv"``): its depth image, the vertical of its truth's camera pose when there is a truth
    file (else the camera's -y axis), and ``rig`` (default: the dataset's ``rig.yaml``, else the
    thesis's D435i).  ``shape`` (H, W) of the colour image is checked against the rig's colour camera."""

    from leafkit.errors import DataNotFound, FileFormatError
    from leafkit.io.dataset import read_depth_png

    depth_path, truth_path, rig_path = cue_sources(image_path)
    if not depth_path.is_file():
        raise DataNotFound(f"{image_path}: a detector with the depth cues (input rgbh or rgbhv) needs the frame's depth image "
                           f"{depth_path}, which does not exist (train with --input rgb for colour only)")
    if rig is None:
        from leafkit.camera import rig_of

        rig = rig_of(rig_path if rig_path.is_file() else None)
    if shape is not None and tuple(shape[:2]) != (rig.color.height, rig.color.width):
        raise InvalidParameter(f"{image_path}: {shape[1]} x {shape[0]} pixels, but the rig's colour camera is "
                               f"{rig.color.width} x {rig.color.height}: the depth cue cannot be registered to it")
    up = None
    if truth_path.is_file():
        try:
            from leafkit.io.dataset import read_truth

            up = up_from_truth(read_truth(truth_path))
        except (ValueError, AttributeError) as exc:
            raise FileFormatError(f"truth file {truth_path}: {exc}") from None
    try:
        return surface_cues(read_depth_png(depth_path), rig, up, input=input)
    except InvalidParameter as exc:  # another size or unit than the rig's depth camera: name the file
        raise InvalidParameter(f"depth image {depth_path} of {image_path}: {exc}") from None


__all__ = ["CAMERA_UP", "CUES", "cue_sources", "horizontality", "image_cue", "missing_depth", "surface_cues",
           "up_from_pose", "up_from_truth", "up_vector"]
