"""Procedural corn rows: stalks, ribbon leaves with 1-3 flat rolling segments, soil.

Everything here is built in a *world* frame W: x along the row, y across the
row (away from the robot), z up, ground at z = 0.  The camera pose (where the
colour camera sits and where it looks) is part of the scene, so that the
whole frame is a pure function of one seed.

A leaf is a ribbon along a midrib.  The midrib is made of *pieces*:

* flat segments (the thesis's rolling segments, fig. 4.11): inside one the
  ribbon lies in a single plane; the midrib may curve inside that plane, so the
  segment stays exactly flat and its normal is a well-defined truth;
* short transitions between segments, where the ribbon's frame turns about one
  body axis (a droop about the leaf's width axis plus a twist about the
  midrib), which joins the segments smoothly (C1 midrib, continuous surface).

Every piece is a rotation of its start frame about a fixed body axis, so the
whole leaf is computed in closed form with numpy (no per-sample loop).

The width profile is lanceolate: narrow at the collar, widest at about a third
of the length, tapering to a pointed tip.

Why hand-written: no maintained library builds plant canopies with known
per-segment orientation truth; trimesh / open3d only give primitives.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from leafkit.errors import InvalidParameter, number

# face kinds
GROUND, STALK, LEAF = 0, 1, 2

_Z = np.array([0.0, 0.0, 1.0])


@dataclass
class SceneParams:
    """Distributions of the procedural corn row (lengths in metres, angles in degrees).

    The defaults describe a mature corn row seen by a TerraSentia-like robot
    driving in the 0.76 m inter-row space, its camera looking sideways at the
    row from below the canopy.
    """

    row_distance: tuple[float, float] = (0.42, 0.62)  # camera -> front row (across the row)
    row_spacing: float = 0.76  # between rows (US corn)
    n_rows: int = 2  # front row and the row behind it
    plant_spacing: tuple[float, float] = (0.14, 0.22)  # along the row
    stalk_height: tuple[float, float] = (1.5, 2.1)
    stalk_radius: tuple[float, float] = (0.009, 0.014)
    node_first: tuple[float, float] = (0.12, 0.25)  # height of the lowest leaf
    node_step: tuple[float, float] = (0.11, 0.17)  # vertical spacing of leaves
    leaf_length: tuple[float, float] = (0.40, 0.75)
    leaf_width: tuple[float, float] = (0.055, 0.095)  # maximum width
    # segment counts 1, 2, 3 with these probabilities (thesis fig. 4.11: up to three)
    segment_probs: tuple[float, float, float] = (0.35, 0.40, 0.25)
    # first segment: share of leaves that leave the collar nearly horizontal
    flat_leaf_share: float = 0.45
    flat_elevation: tuple[float, float] = (-12.0, 15.0)
    steep_elevation: tuple[float, float] = (35.0, 75.0)
    roll_sd: float = 10.0  # roll of the first segment about the midrib
    droop: tuple[float, float] = (10.0, 40.0)  # pitch change at a transition
    twist_sd: float = 20.0  # roll change at a transition
    big_twist_prob: float = 0.12  # a transition that rolls the leaf over (angles 90-170 deg)
    big_twist: tuple[float, float] = (60.0, 140.0)
    in_plane_curvature_sd: float = 0.8  # 1/m, midrib curvature inside a flat segment
    transition_length: tuple[float, float] = (0.03, 0.05)
    heading_sd: float = 30.0  # leaf azimuth spread around "across the row"
    # camera pose (the robot's colour camera)
    camera_height: tuple[float, float] = (0.32, 0.55)
    camera_pitch: tuple[float, float] = (0.0, 14.0)  # looking up
    camera_yaw_sd: float = 6.0
    camera_roll_sd: float = 1.5
    min_tip_distance: float = 0.22  # leaves are kept out of the lens (m, across the row)

    # (low, high) ranges: lengths in metres (> 0 unless listed as >= 0), angles in degrees
    _LENGTHS = ("row_distance", "plant_spacing", "stalk_height", "stalk_radius", "node_step", "leaf_length",
                "leaf_width", "transition_length", "camera_height")
    _ANGLES = ("flat_elevation", "steep_elevation", "droop", "big_twist", "camera_pitch")
    _MAX_LENGTH_M = 10.0  # no part of a corn row is longer: a larger value is a unit mistake (mm for m)

    _MIN_NODE_STEP_M = 0.02  # leaves grow at nodes centimetres apart; less builds thousands of leaves per stalk

    def __post_init__(self):
        # a bad value would otherwise loop for ever (plant spacing 0) or fail deep in numpy.
        # Every value is stored back as a plain float / int (tuples for ranges), so that the
        # parameters are JSON (the dataset manifest, the worker processes) whatever numpy types came in.
        for name in self._LENGTHS + ("node_first",) + self._ANGLES:
            value = getattr(self, name)
            if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
                raise InvalidParameter(f"scene parameter {name} must be a (low, high) pair, got {value!r}")
            lo, hi = (number(f"scene parameter {name}", v) for v in value)
            if lo > hi:
                raise InvalidParameter(f"scene parameter {name} must be (low, high) with low <= high, got {value!r}")
            if name not in self._ANGLES:
                if lo < 0 or (lo == 0 and name != "node_first"):
                    raise InvalidParameter(f"scene parameter {name} must be lengths in metres > 0, got {value!r}")
                if hi > self._MAX_LENGTH_M:
                    raise InvalidParameter(f"scene parameter {name} is in metres, got {value!r} (millimetres?)")
            setattr(self, name, (lo, hi))
        self.row_spacing = number("scene parameter row_spacing", self.row_spacing, 0.0, self._MAX_LENGTH_M,
                                  low_open=True)
        self.n_rows = number("scene parameter n_rows", self.n_rows, 1, 20, integer=True)
        for name in ("flat_leaf_share", "big_twist_prob"):
            setattr(self, name, number(f"scene parameter {name}", getattr(self, name), 0.0, 1.0))
        for name in ("roll_sd", "twist_sd", "in_plane_curvature_sd", "heading_sd", "camera_yaw_sd", "camera_roll_sd"):
            setattr(self, name, number(f"scene parameter {name}", getattr(self, name), 0.0))
        self.min_tip_distance = number("scene parameter min_tip_distance", self.min_tip_distance, 0.0,
                                       self._MAX_LENGTH_M)
        probs = self.segment_probs
        if isinstance(probs, (str, bytes)) or not hasattr(probs, "__len__") or len(probs) != 3:
            raise InvalidParameter(f"scene parameter segment_probs must be 3 probabilities (1, 2, 3 segments), "
                                   f"got {probs!r}")
        ps = [number("scene parameter segment_probs", v, 0.0, 1.0) for v in probs]
        if abs(sum(ps) - 1.0) > 1e-6:
            raise InvalidParameter(f"scene parameter segment_probs must add up to 1, got {probs!r}")
        self.segment_probs = tuple(ps)
        # values that are fine alone but not together
        max_segments = max(k + 1 for k, q in enumerate(ps) if q > 0)
        joints = (max_segments - 1) * self.transition_length[1]
        if self.leaf_length[0] <= joints:
            # the flat segments' share (leaf length - joints) would be negative: segments of negative length
            raise InvalidParameter(
                f"scene parameter leaf_length {self.leaf_length} must be longer than the joints of a "
                f"{max_segments}-segment leaf ({max_segments - 1} x transition_length up to "
                f"{self.transition_length[1]:g} m = {joints:g} m)"
            )
        if self.plant_spacing[0] < 2 * self.stalk_radius[1]:
            raise InvalidParameter(
                f"scene parameter plant_spacing {self.plant_spacing} must be at least the stalk diameter "
                f"(2 x stalk_radius up to {self.stalk_radius[1]:g} m = {2 * self.stalk_radius[1]:g} m): "
                "closer stalks would stand inside one another"
            )
        if self.node_step[0] < self._MIN_NODE_STEP_M:
            raise InvalidParameter(
                f"scene parameter node_step {self.node_step} must be at least {self._MIN_NODE_STEP_M:g} m "
                "(a smaller step builds thousands of leaves per stalk)"
            )

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> SceneParams:
        if not isinstance(d, dict):
            raise InvalidParameter(f"scene parameters must be a mapping of names to values, got {type(d).__name__}")
        known = set(cls.__dataclass_fields__)
        bad = set(d) - known
        if bad:
            raise InvalidParameter(f"scene parameters {sorted(bad)} are unknown; expected some of {sorted(known)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def as_scene_params(params) -> SceneParams:
    """``params`` as SceneParams: None (the defaults), a SceneParams, or a dict of its fields."""
    if params is None:
        return SceneParams()
    if isinstance(params, SceneParams):
        return params
    if isinstance(params, dict):
        return SceneParams.from_dict(params)
    raise InvalidParameter(f"scene parameters must be a SceneParams or a dict of its fields, got {type(params).__name__}")


@dataclass
class SegmentInfo:
    """One flat rolling segment of a leaf (world frame)."""

    index: int
    normal_w: np.ndarray  # (3,) unit normal of the segment's plane, world frame (sign arbitrary)
    length: float


@dataclass
class LeafInfo:
    """A leaf's parameters and its segments."""

    id: int
    plant: int
    row: int
    length: float
    width: float
    segments: list[SegmentInfo] = field(default_factory=list)


@dataclass
class Scene:
    """A triangle mesh of the corn row plus the colour camera's pose.

    Attributes
    ----------
    vertices : (V, 3) float64, world frame, metres.
    faces : (F, 3) int32 vertex indices.
    face_kind : (F,) int8, GROUND / STALK / LEAF.
    face_leaf : (F,) int32, leaf id or -1.
    face_segment : (F,) int16, segment index inside the leaf, -1 for transitions and non-leaf faces.
    vertex_uv : (V, 2) float32, leaves: (along the midrib 0..1, across the width -1..1); others 0.
    face_plant : (F,) int32, plant index (-1 ground).
    T_color_to_world : (4, 4) pose of the colour camera in the world.
    leaves : list of LeafInfo, indexed by leaf id.
    """

    vertices: np.ndarray
    faces: np.ndarray
    face_kind: np.ndarray
    face_leaf: np.ndarray
    face_segment: np.ndarray
    vertex_uv: np.ndarray
    face_plant: np.ndarray
    T_color_to_world: np.ndarray
    leaves: list[LeafInfo]
    camera_pose: dict

    @property
    def T_world_to_color(self) -> np.ndarray:
        R = self.T_color_to_world[:3, :3]
        t = self.T_color_to_world[:3, 3]
        T = np.eye(4)
        T[:3, :3] = R.T
        T[:3, 3] = -R.T @ t
        return T

    def mesh(self, frame: str = "color") -> tuple[np.ndarray, np.ndarray]:
        """(vertices (V, 3), faces (F, 3)) in the ``"color"`` camera frame or the ``"world"`` frame.

        Per-face labels are :attr:`face_kind`, :attr:`face_leaf` and
        :attr:`face_segment`; a ray caster (e.g. a LiDAR simulation) maps a hit
        primitive id to them.
        """
        if frame == "world":
            return self.vertices.copy(), self.faces.copy()
        if frame != "color":
            raise InvalidParameter(f"frame must be 'color' or 'world', got {frame!r}")
        T = self.T_world_to_color
        return self.vertices @ T[:3, :3].T + T[:3, 3], self.faces.copy()

    def raycasting_scene(self, frame: str = "world"):
        """An open3d RaycastingScene of the mesh (one geometry; primitive id = face index)."""
        import open3d as o3d

        v, f = self.mesh(frame)
        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(f.astype(np.uint32)))
        return rs


# ----------------------------------------------------------------------------- rotations


def _rodrigues(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices (N, 3, 3) about unit ``axis`` (3,) by ``angle`` (N,) radians."""
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    s = np.sin(angle)[:, None, None]
    c = np.cos(angle)[:, None, None]
    return np.eye(3)[None] + s * K[None] + (1 - c) * (K @ K)[None]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product of two 3-vectors (np.cross is slow on tiny arrays)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


# ----------------------------------------------------------------------------- leaf


def _width_profile(u: np.ndarray) -> np.ndarray:
    """Lanceolate width (fraction of the maximum) at relative position u in [0, 1]."""
    u = np.clip(u, 0.0, 1.0)
    g = (0.3 + 0.7 * np.sqrt(np.minimum(u / 0.32, 1.0))) * np.where(u < 0.32, 1.0, ((1 - u) / 0.68) ** 0.75)
    return g


def build_leaf(
    base: np.ndarray,
    heading: float,
    elevation: float,
    roll: float,
    length: float,
    width: float,
    pieces: list[dict],
    n_samples: int = 26,
):
    """Build one ribbon leaf.

    Parameters
    ----------
    base : (3,) collar point (world).
    heading, elevation, roll : radians; initial midrib azimuth, elevation above
        the horizontal, and roll of the ribbon about the midrib.
    length, width : metres (maximum width).
    pieces : list of {"kind": "flat"|"turn", "length": m, "curvature": 1/m (flat),
        "droop": rad, "twist": rad (turn)}, lengths summing to ``length``.

    Returns
    -------
    vertices (V, 3), faces (F, 3), face_segment (F,), uv (V, 2), segment normals list of (3,).
    """
    t0 = np.array([np.cos(elevation) * np.cos(heading), np.cos(elevation) * np.sin(heading), np.sin(elevation)])
    b_h = np.array([-np.sin(heading), np.cos(heading), 0.0])
    n_h = _cross(t0, b_h)
    # roll about the midrib
    c, s = np.cos(roll), np.sin(roll)
    b0 = c * b_h + s * n_h
    n0 = _cross(t0, b0)
    F = np.stack([t0, b0, n0], axis=1)  # columns t, b, n

    total = sum(p["length"] for p in pieces)
    counts = []
    for p in pieces:
        k = max(3 if p["kind"] == "turn" else 2, int(round(n_samples * p["length"] / total)))
        counts.append(k)

    frames = []
    s_list = []
    piece_of_interval = []
    normals = []
    s0 = 0.0
    seg_index = 0
    for pi, (p, k) in enumerate(zip(pieces, counts, strict=True)):
        ds = np.arange(k + 1) * (p["length"] / k)
        if p["kind"] == "flat":
            axis_body = np.array([0.0, 0.0, 1.0])  # rotate about the normal: in-plane curve
            ang = p.get("curvature", 0.0) * ds
            normals.append(F[:, 2].copy())
            label = seg_index
            seg_index += 1
        else:
            d, tw = p.get("droop", 0.0), p.get("twist", 0.0)
            mag = float(np.hypot(d, tw))
            axis_body = np.array([tw, d, 0.0]) / mag if mag > 0 else np.array([1.0, 0.0, 0.0])
            ang = mag * ds / p["length"]
            label = -1
        R = _rodrigues(axis_body, ang)  # body-frame rotation
        Fs = F[None] @ R  # (k+1, 3, 3)
        start = 0 if pi == 0 else 1  # first sample of a piece is the last of the previous one
        frames.append(Fs[start:])
        s_list.append(s0 + ds[start:])
        piece_of_interval += [label] * k
        F = Fs[-1]
        s0 += p["length"]

    frames = np.concatenate(frames)  # (S, 3, 3)
    s = np.concatenate(s_list)
    t = frames[:, :, 0]
    b = frames[:, :, 1]
    # midrib positions: integrate the tangent (trapezoid rule)
    seg = 0.5 * (t[1:] + t[:-1]) * np.diff(s)[:, None]
    mid = base[None] + np.concatenate([np.zeros((1, 3)), np.cumsum(seg, axis=0)])
    # the flat parts must stay exactly planar: the trapezoid of an in-plane rotation
    # stays in the plane, since t and the chord both lie in span(t, b) of that segment.
    u = s / s[-1]
    half = 0.5 * width * _width_profile(u)
    left = mid - half[:, None] * b
    right = mid + half[:, None] * b
    S = len(s)
    verts = np.empty((S, 3, 3))
    verts[:, 0] = left
    verts[:, 1] = mid
    verts[:, 2] = right
    verts = verts.reshape(-1, 3)
    uv = np.empty((S, 3, 2), dtype=np.float32)
    uv[:, :, 0] = u[:, None]
    uv[:, :, 1] = np.array([-1.0, 0.0, 1.0])[None]
    uv = uv.reshape(-1, 2)
    i = np.arange(S - 1)[:, None] * 3
    quads = []
    for c0 in (0, 1):
        a0 = i + c0
        a1 = i + c0 + 1
        b0_ = i + 3 + c0
        b1 = i + 3 + c0 + 1
        quads.append(np.concatenate([a0, b0_, a1], 1))
        quads.append(np.concatenate([a1, b0_, b1], 1))
    faces = np.stack(quads, axis=1).reshape(-1, 3)  # per interval: 4 triangles
    fseg = np.repeat(np.array(piece_of_interval, dtype=np.int16), 4)
    return verts, faces.astype(np.int32), fseg, uv, normals


def _stalk(base_xy: np.ndarray, height: float, radius: float, sides: int = 8):
    ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = np.stack([np.cos(ang), np.sin(ang)], 1) * radius
    z = np.array([0.0, height])
    v = np.concatenate([np.c_[base_xy + ring, np.full(sides, zz)] for zz in z])
    f = []
    for k in range(sides):
        a, b_ = k, (k + 1) % sides
        f += [[a, b_, a + sides], [b_, b_ + sides, a + sides]]
    f += [[sides + k, sides + (k + 1) % sides, sides + (k + 2) % sides] for k in range(0, sides - 2, 1)][:0]
    return v, np.array(f, dtype=np.int32)


# ----------------------------------------------------------------------------- camera pose


def camera_pose(rng: np.random.Generator, params: SceneParams) -> tuple[np.ndarray, dict]:
    """Sample the colour camera's pose; returns (T_color_to_world (4, 4), description dict)."""
    h = rng.uniform(*params.camera_height)
    pitch = np.radians(rng.uniform(*params.camera_pitch))
    yaw = np.radians(rng.normal(0, params.camera_yaw_sd))
    roll = np.radians(rng.normal(0, params.camera_roll_sd))
    # looking along +y (across the row), pitched up by `pitch`
    z_c = np.array([0.0, np.cos(pitch), np.sin(pitch)])
    x_c = np.array([1.0, 0.0, 0.0])
    y_c = _cross(z_c, x_c)
    R = np.stack([x_c, y_c, z_c], axis=1)
    Ryaw = _rodrigues(_Z, np.array([yaw]))[0]
    Rroll = _rodrigues(z_c, np.array([roll]))[0]
    R = Ryaw @ Rroll @ R
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [0.0, 0.0, h]
    return T, {
        "height_m": float(h),
        "pitch_deg": float(np.degrees(pitch)),
        "yaw_deg": float(np.degrees(yaw)),
        "roll_deg": float(np.degrees(roll)),
    }


def _in_view(center_c: np.ndarray, radius: float, tan_x: float, tan_y: float) -> bool:
    """Can a sphere (centre in the colour frame, radius) intersect the view frustum?"""
    x, y, z = center_c
    if z < -radius:
        return False
    for t, c in ((tan_x, x), (tan_y, y)):
        # side planes |c| = t z, unit normal (1, -t)/sqrt(1 + t^2) in the (c, z) plane
        if (abs(c) - t * z) / np.sqrt(1 + t * t) > radius:
            return False
    return True


# ----------------------------------------------------------------------------- scene


def build_scene(
    rng: np.random.Generator,
    params: SceneParams | None = None,
    half_fov_tan: tuple[float, float] = (0.85, 0.66),
) -> Scene:
    """Sample a corn-row scene and its camera pose from ``rng``.

    ``half_fov_tan`` is tan of the colour camera's half field of view (x, y),
    used only to skip leaves that cannot be seen (the default covers the D435i
    colour camera with P2/D2, distortion included).
    """
    p = as_scene_params(params)
    T_cw, pose = camera_pose(rng, p)
    R = T_cw[:3, :3]
    cam = T_cw[:3, 3]

    def to_cam(pt):
        return R.T @ (pt - cam)

    V, Fc, kind, fleaf, fseg, uvs, fplant = [], [], [], [], [], [], []
    nv = 0

    def add(v, f, k, leaf, seg, uv, plant):
        nonlocal nv
        V.append(v)
        Fc.append(f + nv)
        kind.append(np.full(len(f), k, np.int8))
        fleaf.append(np.full(len(f), leaf, np.int32) if np.isscalar(leaf) else leaf)
        fseg.append(np.full(len(f), seg, np.int16) if np.isscalar(seg) else seg)
        uvs.append(uv if uv is not None else np.zeros((len(v), 2), np.float32))
        fplant.append(np.full(len(f), plant, np.int32))
        nv += len(v)

    # ground
    g = np.array([[-6.0, -2.0, 0.0], [6.0, -2.0, 0.0], [6.0, 8.0, 0.0], [-6.0, 8.0, 0.0]])
    add(g, np.array([[0, 1, 2], [0, 2, 3]], np.int32), GROUND, -1, -1, None, -1)

    leaves: list[LeafInfo] = []
    y0 = rng.uniform(*p.row_distance)
    plant_id = 0
    for row in range(p.n_rows):
        y_row = y0 + row * p.row_spacing
        half_len = 0.9 + 0.7 * row
        x = -half_len + rng.uniform(0, p.plant_spacing[1])
        while x < half_len:
            bx = np.array([x + rng.normal(0, 0.02), y_row + rng.normal(0, 0.04)])
            H = rng.uniform(*p.stalk_height)
            r = rng.uniform(*p.stalk_radius)
            heading0 = np.radians(rng.choice([-90.0, 90.0]) + rng.normal(0, p.heading_sd))
            # stalk
            if _in_view(to_cam(np.r_[bx, H / 2]), H / 2, *half_fov_tan):
                sv, sf = _stalk(bx, H, r)
                add(sv, sf, STALK, -1, -1, None, plant_id)
            z = rng.uniform(*p.node_first)
            k = 0
            while z < H - 0.25:
                leaf_params = _sample_leaf(rng, p, heading0 + k * np.pi)
                k += 1
                base = np.r_[bx, z]
                z += rng.uniform(*p.node_step)
                # cull leaves that cannot reach the view: a ball around the leaf's first half,
                # centred along its heading (leaves run along their heading; they droop, not fold back)
                Lh = leaf_params["length"]
                hd = leaf_params["heading"]
                reach = base + 0.45 * Lh * np.array([np.cos(hd), np.sin(hd), 0.0])
                if not _in_view(to_cam(reach), 0.75 * Lh, *half_fov_tan):
                    continue
                lid = len(leaves)
                v, f, fs, uv, normals = build_leaf(base + _offset(leaf_params["heading"], r), **leaf_params)
                # keep leaves out of the lens: shrink the leaf if it reaches too close across the row
                ymin = v[:, 1].min() - cam[1]
                tries = 0
                while ymin < p.min_tip_distance and tries < 4:
                    leaf_params["length"] *= 0.75
                    for piece in leaf_params["pieces"]:
                        piece["length"] *= 0.75
                    v, f, fs, uv, normals = build_leaf(base + _offset(leaf_params["heading"], r), **leaf_params)
                    ymin = v[:, 1].min() - cam[1]
                    tries += 1
                if ymin < p.min_tip_distance:
                    continue
                segs = [
                    SegmentInfo(i, n, pc["length"])
                    for i, (n, pc) in enumerate(
                        zip(normals, [q for q in leaf_params["pieces"] if q["kind"] == "flat"], strict=True)
                    )
                ]
                leaves.append(LeafInfo(lid, plant_id, row, leaf_params["length"], leaf_params["width"], segs))
                add(v, f, LEAF, lid, fs, uv, plant_id)
            plant_id += 1
            x += rng.uniform(*p.plant_spacing)

    return Scene(
        vertices=np.concatenate(V),
        faces=np.concatenate(Fc).astype(np.int32),
        face_kind=np.concatenate(kind),
        face_leaf=np.concatenate(fleaf),
        face_segment=np.concatenate(fseg),
        vertex_uv=np.concatenate(uvs).astype(np.float32),
        face_plant=np.concatenate(fplant),
        T_color_to_world=T_cw,
        leaves=leaves,
        camera_pose=pose,
    )


def _offset(heading: float, r: float) -> np.ndarray:
    """Leaves start at the stalk's surface, on the side they grow to."""
    return np.array([np.cos(heading) * r, np.sin(heading) * r, 0.0])


def _sample_leaf(rng: np.random.Generator, p: SceneParams, heading_nominal: float) -> dict:
    heading = heading_nominal + np.radians(rng.normal(0, p.heading_sd * 0.5))
    flat = rng.random() < p.flat_leaf_share
    elev = np.radians(rng.uniform(*(p.flat_elevation if flat else p.steep_elevation)))
    roll = np.radians(rng.normal(0, p.roll_sd))
    if not flat and rng.random() < 0.4:  # some steep leaves are steep by their roll
        elev = np.radians(rng.uniform(*p.flat_elevation))
        roll = np.radians(rng.choice([-1, 1]) * rng.uniform(35, 75))
    L = rng.uniform(*p.leaf_length)
    W = rng.uniform(*p.leaf_width)
    nseg = int(rng.choice([1, 2, 3], p=np.asarray(p.segment_probs) / sum(p.segment_probs)))
    trans = [rng.uniform(*p.transition_length) for _ in range(nseg - 1)]
    flat_total = L - sum(trans)
    shares = rng.dirichlet(np.full(nseg, 3.0)) * flat_total
    pieces = []
    for i in range(nseg):
        pieces.append(
            {"kind": "flat", "length": float(shares[i]), "curvature": float(rng.normal(0, p.in_plane_curvature_sd))}
        )
        if i < nseg - 1:
            droop = np.radians(rng.uniform(*p.droop))
            if rng.random() < p.big_twist_prob:
                twist = np.radians(rng.choice([-1, 1]) * rng.uniform(*p.big_twist))
            else:
                twist = np.radians(rng.normal(0, p.twist_sd))
            # droop: the midrib turns towards -n; n is "up" for an un-rolled leaf
            pieces.append({"kind": "turn", "length": float(trans[i]), "droop": float(droop), "twist": float(twist)})
    return {
        "heading": float(heading),
        "elevation": float(elev),
        "roll": float(roll),
        "length": float(L),
        "width": float(W),
        "pieces": pieces,
    }
