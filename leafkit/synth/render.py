"""Ray-cast RGB-D rendering of a corn-row scene, with per-frame ground truth.

We ray-cast with open3d's ``RaycastingScene`` (Embree, C++): one ray per
colour pixel, one per depth pixel, which gives the first hit's distance,
triangle id and barycentric coordinates.  From those:

* the **colour image** is shaded in the colour camera, through its lens: each
  pixel's ray is the *undistorted* viewing ray of that pixel
  (:meth:`leafkit.camera.CameraModel.rays`), so the picture carries D2's
  distortion exactly as :meth:`~leafkit.camera.CameraModel.project` predicts;
* the **depth image** is rendered in the depth camera's own frame and pixel
  grid (a RealSense stream recorded unaligned), then passed through the
  D435i-like error model of :mod:`leafkit.synth.noise`; surfaces the right
  infrared imager cannot see (stereo occlusion shadows) get no depth;
* the **truth** comes from the triangle ids: which leaf and which flat
  segment each colour pixel shows, and from the scene the segments' plane
  normals.  A second cast lists *all* intersections along each ray (at half
  resolution) to give each leaf's visible fraction.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from leafkit.errors import InvalidParameter
from leafkit.synth.noise import DepthNoise
from leafkit.synth.scene import GROUND, LEAF, STALK, Scene, SceneParams, build_scene

TRUTH_VERSION = 1
_VIS_STRIDE = 3  # visible fraction from every 3rd row and column

#: A leaf is a target (the detector's class, the thesis's "leaves with high
#: horizontal level") when its largest visible segment is within this angle of
#: horizontal (angle between the segment normal and the vertical)...
TARGET_MAX_TILT_DEG = 30.0
#: ...and enough of it is seen to label it: visible fraction and pixel count
#: (pixel counts at 640x480; scaled with the image area for other sizes).
TARGET_MIN_VISIBLE = 0.5
TARGET_MIN_PIXELS = 1200
TARGET_MIN_BOX_PX = 16
#: ...and the camera must see that segment's face, not its edge: the angle between its normal and
#: the line of sight at most this (beyond it a blade is a sliver whose orientation nobody can judge).
TARGET_MAX_VIEW_DEG = 75.0


@dataclass
class Frame:
    """One rendered RGB-D frame.

    Attributes
    ----------
    rgb : (H, W, 3) uint8, RGB order, colour camera (distortion applied).
    depth_mm : (Hd, Wd) uint16, millimetres in the depth camera's frame and grid; 0 = missing.
    truth : dict, the per-frame truth (see docs/synthetic.md).
    color_leaf, color_segment : (H, W) int32 / int16 label maps of the colour image
        (leaf id, segment index; -1 = none / transition).
    depth_leaf, depth_segment : the same on the depth grid.
    color_depth_m : (H, W) float32, exact z (m) of the surface each colour pixel sees, in the
        colour frame (0 = sky); the aligned depth a perfect sensor would give.
    scene : the :class:`~leafkit.synth.scene.Scene` (mesh with per-face labels).
    """

    rgb: np.ndarray
    depth_mm: np.ndarray
    truth: dict
    color_leaf: np.ndarray
    color_segment: np.ndarray
    depth_leaf: np.ndarray
    depth_segment: np.ndarray
    color_depth_m: np.ndarray = field(repr=False)
    scene: Scene = field(repr=False)

    @property
    def depth_m(self) -> np.ndarray:
        """(Hd, Wd) float32 depth in metres, 0 = missing."""
        return self.depth_mm.astype(np.float32) / 1000.0

    @property
    def bgr(self) -> np.ndarray:
        return np.ascontiguousarray(self.rgb[..., ::-1])

    def boxes(self, targets_only: bool = True) -> np.ndarray:
        """(N, 4) xyxy colour-image boxes of the target leaves (or of every visible leaf)."""
        b = [lf["box"] for lf in self.truth["leaves"] if lf["target"] or not targets_only]
        return np.asarray(b, dtype=float).reshape(-1, 4)


# ----------------------------------------------------------------------------- rays

_RAY_CACHE: dict = {}


def _ray_grid(cam, stride: int = 1) -> np.ndarray:
    """(H', W', 3) viewing rays (x, y, 1) of a CameraModel's pixel grid, cached."""
    key = (cam.K.tobytes(), cam.dist.tobytes(), cam.size, stride)
    if key not in _RAY_CACHE:
        rays = cam.rays(cam.pixel_grid(stride).astype(float))
        if not np.isfinite(rays).all():
            raise InvalidParameter(f"camera {cam!r}: some pixels have no valid viewing ray (distortion out of range)")
        rays.setflags(write=False)
        if len(_RAY_CACHE) > 16:
            _RAY_CACHE.clear()
        _RAY_CACHE[key] = rays
    return _RAY_CACHE[key]


def default_rig():
    from leafkit.camera import CameraRig

    return CameraRig.thesis_d435i()


def _cast(rs, origin: np.ndarray, dirs: np.ndarray, nthreads: int):
    import open3d as o3d

    shp = dirs.shape[:-1]
    rays = np.empty(shp + (6,), np.float32)
    rays[..., :3] = origin
    rays[..., 3:] = dirs
    out = rs.cast_rays(o3d.core.Tensor(rays), nthreads=nthreads)
    t = out["t_hit"].numpy()
    prim = np.where(np.isfinite(t), out["primitive_ids"].numpy().astype(np.int64), -1)
    return t, prim, out["primitive_uvs"].numpy()


# ----------------------------------------------------------------------------- main


def render_frame(
    seed: int | np.random.Generator = 0,
    rig=None,
    params: SceneParams | None = None,
    noise: bool | DepthNoise = True,
    nthreads: int = 0,
) -> Frame:
    """Sample a corn-row scene from ``seed`` and render it.

    Parameters
    ----------
    seed : int or numpy Generator.  The same int gives the same frame, byte for byte.
    rig : :class:`leafkit.camera.CameraRig`; default the thesis's D435i
        (:meth:`CameraRig.thesis_d435i`).
    params : :class:`SceneParams` (scene distributions); default ``SceneParams()``.
    noise : True (the default :class:`DepthNoise`), a DepthNoise, or False for
        the exact depth (only rounded to millimetres; min/max range still apply).
    nthreads : threads of the ray caster (0 = all).
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(_check_seed(seed))
    from leafkit.camera import check_rig

    rig = check_rig(default_rig() if rig is None else rig)
    ray_c = _ray_grid(rig.color)
    tan_x = float(np.abs(ray_c[..., 0]).max())
    tan_y = float(np.abs(ray_c[..., 1]).max())
    scene = build_scene(rng, params, half_fov_tan=(tan_x, tan_y))
    frame = render_scene(scene, rig, rng, noise=noise, nthreads=nthreads)
    frame.truth["seed"] = None if isinstance(seed, np.random.Generator) else int(seed)
    return frame


def _check_seed(seed) -> int:
    try:
        s = int(seed)
    except (TypeError, ValueError):
        raise InvalidParameter(f"seed must be a non-negative integer or a numpy Generator, got {seed!r}") from None
    if s < 0 or s != seed:
        raise InvalidParameter(f"seed must be a non-negative integer or a numpy Generator, got {seed!r}")
    return s


def render_scene(
    scene: Scene, rig, rng: np.random.Generator, noise: bool | DepthNoise = True, nthreads: int = 0
) -> Frame:
    """Render a built :class:`Scene` with ``rig`` (colour + depth); see :func:`render_frame`."""
    import open3d as o3d

    if noise is True:
        noise_model = DepthNoise()
    elif noise is False or noise is None:
        noise_model = None
    elif isinstance(noise, DepthNoise):
        noise_model = noise
    else:
        raise InvalidParameter(f"noise must be True, False or a DepthNoise, got {noise!r}")

    # independent streams, so that the depth noise does not change the picture (noise=False gives the same RGB)
    try:
        rng_noise, rng_light, rng_shade = rng.spawn(3)
    except (TypeError, ValueError, AttributeError):  # a generator without a SeedSequence
        rng_noise, rng_light, rng_shade = (np.random.default_rng(s) for s in rng.integers(0, 2**63, 3))
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3d.core.Tensor(scene.vertices.astype(np.float32)), o3d.core.Tensor(scene.faces.astype(np.uint32)))
    T_cw = scene.T_color_to_world
    R_cw, c_w = T_cw[:3, :3], T_cw[:3, 3]

    # ---- colour camera
    ray_c = _ray_grid(rig.color)  # (H, W, 3) colour frame, z = 1
    H, W = ray_c.shape[:2]
    d_w = ray_c @ R_cw.T
    t_c, prim_c, bary_c = _cast(rs, c_w, d_w, nthreads)
    hit_c = np.isfinite(t_c)
    prim_c = np.where(hit_c, prim_c, -1)
    pts_c = ray_c * np.where(hit_c, t_c, 0.0)[..., None]  # colour-frame points (z = t)

    face_leaf = scene.face_leaf
    face_seg = scene.face_segment
    color_leaf = np.where(hit_c, face_leaf[np.maximum(prim_c, 0)], -1).astype(np.int32)
    color_seg = np.where(color_leaf >= 0, face_seg[np.maximum(prim_c, 0)], -1).astype(np.int16)

    # ---- depth camera (its own frame and grid)
    T_dc = np.asarray(rig.T_depth_to_color, dtype=float)
    ray_d = _ray_grid(rig.depth)  # depth frame, z = 1
    Hd, Wd = ray_d.shape[:2]
    R_dw = R_cw @ T_dc[:3, :3]
    o_d = R_cw @ T_dc[:3, 3] + c_w
    dd_w = ray_d @ R_dw.T
    t_d, prim_d, _ = _cast(rs, o_d, dd_w, nthreads)
    hit_d = np.isfinite(t_d)
    prim_d = np.where(hit_d, prim_d, -1)
    z_d = np.where(hit_d, t_d, 0.0)  # depth-frame z, since the ray has z = 1 in that frame
    depth_leaf = np.where(hit_d, face_leaf[np.maximum(prim_d, 0)], -1).astype(np.int32)
    depth_seg = np.where(depth_leaf >= 0, face_seg[np.maximum(prim_d, 0)], -1).astype(np.int16)

    if noise_model is not None and noise_model.shadows:
        # stereo shadow: the right imager (50 mm along +x of the depth frame) must see the point too
        right = R_dw @ np.array([noise_model.baseline_m, 0.0, 0.0]) + o_d
        p = o_d + dd_w * z_d[..., None]
        rays = np.empty((Hd, Wd, 6), np.float32)
        rays[..., :3] = p
        rays[..., 3:] = right - p
        occ = rs.test_occlusions(o3d.core.Tensor(rays), tnear=2e-3, tfar=1.0 - 2e-3, nthreads=nthreads).numpy()
        z_d = np.where(occ, 0.0, z_d)

    if noise_model is not None:
        depth = noise_model.apply(z_d, float(rig.depth.fx), rng_noise)
    else:
        ref = DepthNoise()
        depth = np.where((z_d >= ref.min_range_m) & (z_d <= ref.max_range_m), z_d, 0.0)
    depth_mm = np.clip(np.round(depth * 1000.0), 0, 65535).astype(np.uint16)

    # ---- visible fraction: every leaf crossed by each (half-resolution) colour ray
    st = _VIS_STRIDE
    unocc = _unoccluded_counts(rs, c_w, d_w[::st, ::st], face_leaf, len(scene.leaves), nthreads)
    sub = color_leaf[::st, ::st]
    vis_half = np.bincount(sub[sub >= 0], minlength=len(scene.leaves))

    # ---- colour image
    light = _sample_lighting(rng_light)
    rgb = _shade(scene, rng_shade, light, hit_c, prim_c, bary_c, pts_c, d_w, t_c, R_cw, c_w)

    truth = _truth(scene, rig, color_leaf, color_seg, pts_c, unocc, vis_half, R_cw, light)
    color_z = np.where(hit_c, t_c, 0.0).astype(np.float32)  # the colour ray has z = 1
    return Frame(rgb, depth_mm, truth, color_leaf, color_seg, depth_leaf, depth_seg, color_z, scene)


def _unoccluded_counts(rs, origin, dirs, face_leaf, n_leaves, nthreads) -> np.ndarray:
    import open3d as o3d

    rays = np.empty(dirs.shape[:-1] + (6,), np.float32)
    rays[..., :3] = origin
    rays[..., 3:] = dirs
    out = rs.list_intersections(o3d.core.Tensor(rays.reshape(-1, 6)), nthreads=nthreads)
    prim = out["primitive_ids"].numpy().astype(np.int64)
    ray_ids = out["ray_ids"].numpy().astype(np.int64)
    leaf = face_leaf[prim]
    keep = leaf >= 0
    key = np.unique(ray_ids[keep] * (n_leaves + 1) + leaf[keep])  # a leaf counted once per ray
    return np.bincount(key % (n_leaves + 1), minlength=n_leaves)[:n_leaves]


# ----------------------------------------------------------------------------- truth


def _truth(scene: Scene, rig, color_leaf, color_seg, pts_c, unocc, vis_half, R_cw, light) -> dict:
    H, W = color_leaf.shape
    m = color_leaf >= 0
    lid = color_leaf[m].astype(np.int64)
    vv, uu = np.nonzero(m)
    n = len(scene.leaves)
    counts = np.bincount(lid, minlength=n)
    # boxes: min/max of pixel coordinates per leaf (pixel edges: x2 = last column + 1)
    order = np.argsort(lid, kind="stable")
    ls, us, vs = lid[order], uu[order], vv[order]
    starts = np.flatnonzero(np.r_[True, ls[1:] != ls[:-1]]) if len(ls) else np.zeros(0, int)
    boxes = {}
    if len(ls):
        x1 = np.minimum.reduceat(us, starts)
        x2 = np.maximum.reduceat(us, starts) + 1
        y1 = np.minimum.reduceat(vs, starts)
        y2 = np.maximum.reduceat(vs, starts) + 1
        for k, s in enumerate(starts):
            boxes[int(ls[s])] = [int(x1[k]), int(y1[k]), int(x2[k]), int(y2[k])]
    # segment statistics: pixel counts and visible centroids
    seg = color_seg[m].astype(np.int64)
    sm = seg >= 0
    key = lid[sm] * 8 + seg[sm]
    P = pts_c[m][sm]
    nk = np.bincount(key, minlength=8 * n)
    sx = [np.bincount(key, weights=P[:, j], minlength=8 * n) for j in range(3)]

    R_wc = R_cw.T
    area_scale = (H * W) / (640 * 480)
    min_pixels = int(round(TARGET_MIN_PIXELS * area_scale))
    min_box = max(4, int(round(TARGET_MIN_BOX_PX * np.sqrt(area_scale))))
    leaves = []
    for leaf in scene.leaves:
        i = leaf.id
        if counts[i] == 0:
            continue
        segs = []
        for s in leaf.segments:
            k = i * 8 + s.index
            npx = int(nk[k])
            if npx > 0:
                center = np.array([sx[0][k], sx[1][k], sx[2][k]]) / npx
            else:
                fm = (scene.face_leaf == i) & (scene.face_segment == s.index)
                vidx = np.unique(scene.faces[fm])
                center = ((scene.vertices[vidx] - scene.T_color_to_world[:3, 3]) @ R_wc.T).mean(axis=0)
            nc = R_wc @ s.normal_w
            if float(nc @ (-center)) < 0:  # orient towards the viewpoint (the colour camera's origin)
                nc = -nc
            nc = nc / np.linalg.norm(nc)
            angle = float(np.degrees(np.arccos(np.clip(nc[1], -1.0, 1.0))))
            dist = float(np.linalg.norm(center))
            view = float(np.degrees(np.arccos(np.clip(nc @ (-center) / dist, -1.0, 1.0)))) if dist > 0 else 90.0
            tilt = float(np.degrees(np.arccos(np.clip(abs(s.normal_w[2]), 0.0, 1.0))))
            segs.append(
                {
                    "index": s.index,
                    "rolling_angle_deg": round(angle, 4),
                    "tilt_deg": round(tilt, 4),
                    "view_angle_deg": round(view, 4),
                    "center": [round(float(c), 6) for c in center],
                    "normal": [round(float(c), 6) for c in nc],
                    "n_pixels": npx,
                    "length_m": round(float(s.length), 4),
                }
            )
        vis_frac = float(min(1.0, vis_half[i] / unocc[i])) if unocc[i] > 0 else float(counts[i] > 0)
        main = max(segs, key=lambda d: d["n_pixels"])
        box = boxes[i]
        bw, bh = box[2] - box[0], box[3] - box[1]
        target = bool(
            main["n_pixels"] > 0
            and main["tilt_deg"] <= TARGET_MAX_TILT_DEG
            and main["view_angle_deg"] <= TARGET_MAX_VIEW_DEG
            and vis_frac >= TARGET_MIN_VISIBLE
            and counts[i] >= min_pixels
            and min(bw, bh) >= min_box
        )
        zs = [s["center"][2] for s in segs if s["n_pixels"] > 0]
        leaves.append(
            {
                "id": i,
                "plant": leaf.plant,
                "row": leaf.row,
                "box": box,
                "target": target,
                "visible_fraction": round(vis_frac, 4),
                "n_pixels": int(counts[i]),
                "main_segment": main["index"],
                "distance_m": round(float(np.median(zs)), 4) if zs else None,
                "length_m": round(leaf.length, 4),
                "width_m": round(leaf.width, 4),
                "segments": segs,
            }
        )
    cam = {
        "color": {"K": rig.color.K.tolist(), "dist": rig.color.dist.tolist(), "size": list(rig.color.size)},
        "depth": {"K": rig.depth.K.tolist(), "dist": rig.depth.dist.tolist(), "size": list(rig.depth.size)},
        "T_depth_to_color": np.asarray(rig.T_depth_to_color).tolist(),
        "T_color_to_world": scene.T_color_to_world.tolist(),
        "pose": scene.camera_pose,
    }
    return {
        "synthetic": True,
        "version": TRUTH_VERSION,
        "seed": None,
        "camera": cam,
        "depth_units_m": 0.001,
        "target_rule": {
            "max_tilt_deg": TARGET_MAX_TILT_DEG,
            "max_view_angle_deg": TARGET_MAX_VIEW_DEG,
            "min_visible_fraction": TARGET_MIN_VISIBLE,
            "min_pixels": min_pixels,
            "min_box_px": min_box,
        },
        "brightness": light["gain"],
        "high_brightness": light["high"],
        "lighting": {k: v for k, v in light.items() if k not in ("sun",)},
        "leaves": leaves,
    }


# ----------------------------------------------------------------------------- shading


def _sample_lighting(rng: np.random.Generator) -> dict:
    el = np.radians(rng.uniform(25, 75))
    az = rng.uniform(0, 2 * np.pi)
    high = bool(rng.random() < 0.15)  # thesis fig. 3.6b: high-brightness frames
    gain = float(rng.uniform(1.55, 2.1) if high else np.exp(rng.normal(0.0, 0.18)))
    overcast = bool(rng.random() < 0.25)
    return {
        "sun": np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]),
        "sun_elevation_deg": float(np.degrees(el)),
        "sun_azimuth_deg": float(np.degrees(az)),
        "gain": round(gain, 4),
        "high": high,
        "overcast": overcast,
    }


def _hsv(h, s, v) -> np.ndarray:
    import colorsys

    return np.array(colorsys.hsv_to_rgb(h, s, v))


_VIGNETTE: dict = {}


def _vignette(H: int, W: int) -> np.ndarray:
    if (H, W) not in _VIGNETTE:
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        r2 = ((xx - W / 2) / (W / 2)) ** 2 + ((yy - H / 2) / (H / 2)) ** 2
        _VIGNETTE[(H, W)] = (1 - 0.12 * r2).astype(np.float32)
    return _VIGNETTE[(H, W)]


def _shade(scene: Scene, rng, light, hit, prim, bary, pts_c, d_w, t, R_cw, c_w) -> np.ndarray:
    """Linear-light shading -> exposure -> gamma -> blur -> sensor noise; returns (H, W, 3) uint8 RGB.

    Lambertian leaves lit by the sun and the sky, with light transmitted through
    leaves seen against the sun (yellow-green glow), a paler underside, parallel
    venation and a pale midrib; soil with a noise texture; a sky gradient.
    """
    import cv2

    H, W = hit.shape
    img = np.empty((H, W, 3), np.float32)
    L = light["sun"].astype(np.float32)
    sun = 0.3 if light["overcast"] else 1.0
    amb = 0.45 if light["overcast"] else 0.28

    # sky (linear light), only where no surface was hit
    if light["overcast"]:
        hor, zen = np.array([0.70, 0.72, 0.75], np.float32), np.array([0.50, 0.53, 0.58], np.float32)
    else:
        hor, zen = np.array([0.75, 0.80, 0.88], np.float32), np.array([0.18, 0.35, 0.80], np.float32)
    d32 = d_w.astype(np.float32)
    sky_idx = np.flatnonzero(~hit.ravel())
    ds = d32.reshape(-1, 3)[sky_idx]
    a = (np.clip(ds[:, 2] / np.sqrt(np.einsum("ij,ij->i", ds, ds)), 0, 1) ** 0.6)[:, None]
    img.reshape(-1, 3)[sky_idx] = (1 - a) * hor + a * zen

    idx = np.flatnonzero(hit.ravel())
    pr = prim.ravel()[idx]
    kind = scene.face_kind[pr]
    f_all = scene.faces
    V = scene.vertices
    fv = f_all[pr]
    e1 = V[f_all[:, 1]] - V[f_all[:, 0]]
    e2 = V[f_all[:, 2]] - V[f_all[:, 0]]
    fn = np.cross(e1, e2)
    fn = (fn / np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)).astype(np.float32)
    n = fn[pr]
    view = -d32.reshape(-1, 3)[idx]
    facing = np.sign(np.einsum("ij,ij->i", n, view)).astype(np.float32)
    nf = n * facing[:, None]  # normal of the side the camera sees
    lam = np.clip(nf @ L, 0, None)
    out = np.empty((len(idx), 3), np.float32)

    # --- leaves
    m = kind == LEAF
    if m.any():
        b = bary.reshape(-1, 2)[idx[m]].astype(np.float32)
        fvm = fv[m]
        uvv = scene.vertex_uv
        w0 = 1 - b[:, 0] - b[:, 1]
        uv = uvv[fvm[:, 0]] * w0[:, None] + uvv[fvm[:, 1]] * b[:, 0:1] + uvv[fvm[:, 2]] * b[:, 1:2]
        lid = scene.face_leaf[pr[m]]
        nl = len(scene.leaves)
        # per-leaf colour: green hues, some paler/yellower; the underside (abaxial) is paler
        hue = rng.uniform(0.21, 0.30, nl)
        sat = rng.uniform(0.55, 0.85, nl)
        val = rng.uniform(0.22, 0.42, nl)
        base = np.stack([_hsv(h, s_, v) for h, s_, v in zip(hue, sat, val, strict=True)]).astype(np.float32)
        pale = np.stack([_hsv(h, s_ * 0.6, min(1.0, v * 1.3)) for h, s_, v in zip(hue, sat, val, strict=True)])
        table = np.concatenate([base, pale.astype(np.float32)]) ** 2.2  # to linear light
        fm = facing[m]
        # the build frame's normal is the upper (adaxial) side: the camera sees the paler underside when fm < 0
        col = table[lid + nl * (fm < 0)]
        nfm = nf[m]
        trans = np.clip(-(nfm @ L), 0, None)
        inten = amb * (0.55 + 0.45 * (0.5 + 0.5 * nfm[:, 2])) + sun * 0.9 * lam[m]
        u, v = uv[:, 0], uv[:, 1]
        phase = ((lid * 1.7) % (2 * np.pi)).astype(np.float32)
        tex = 1.0 + 0.08 * np.sin(v * np.float32(np.pi * 9) + phase) + 0.04 * np.sin(u * np.float32(90) + phase)
        midrib = np.exp(-((v * np.float32(12.5)) ** 2))
        edge = np.clip((np.abs(v) - 0.85) / 0.15, 0, 1)
        dry = np.clip((u - 0.85) / 0.15, 0, 1) * (lid % 3 == 0)  # some tips dry out
        scal = inten * tex * (1 + 0.5 * midrib) * (1 - 0.25 * edge) * (1 - 0.5 * dry)
        c = col * scal[:, None]
        c += np.outer(sun * 0.35 * trans, np.array([0.30, 0.45, 0.04], np.float32))  # light through the blade
        c += np.outer(0.5 * dry * inten, np.array([0.30, 0.20, 0.05], np.float32))
        out[m] = c

    # --- stalks
    m = kind == STALK
    if m.any():
        out[m] = np.array([0.16, 0.22, 0.05], np.float32) * (amb + sun * 0.8 * lam[m])[:, None]

    # --- soil
    m = kind == GROUND
    if m.any():
        p_w = c_w + d_w.reshape(-1, 3)[idx[m]] * t.ravel()[idx[m]][:, None]
        tex_size = 64
        coarse = rng.normal(0, 1, (tex_size, tex_size)).astype(np.float32)
        soil = cv2.GaussianBlur(coarse, (0, 0), 1.2)
        soil /= max(float(soil.std()), 1e-6)
        ix = ((p_w[:, 0] * 20) % tex_size).astype(int)
        iy = ((p_w[:, 1] * 20) % tex_size).astype(int)
        sv = 1 + 0.25 * soil[iy, ix]
        inten = amb + sun * 0.8 * max(float(L[2]), 0.0)
        out[m] = np.array([0.16, 0.10, 0.055], np.float32) * (sv * inten)[:, None]

    img.reshape(-1, 3)[idx] = out
    # exposure, vignetting, gamma (sRGB-like), optics blur, sensor noise
    img *= (light["gain"] * _vignette(H, W))[..., None]
    np.clip(img, 0, 1, out=img)
    img = cv2.pow(img, 1 / 2.2)
    img = cv2.GaussianBlur(img, (3, 3), 0.7)
    img *= 255.0
    img += rng.standard_normal((H, W, 1), dtype=np.float32) * 2.0  # sensor (luminance) noise
    img += 0.5
    np.clip(img, 0, 255, out=img)
    return img.astype(np.uint8)
