"""A synthetic VLP-16-like spinning LiDAR, for the camera-LiDAR calibration (thesis 4.2.2, 4.3).

The thesis first paired its camera with a Velodyne VLP-16 (16 rings from -15 to
+15 deg, 2 deg apart; about 0.2 deg between firings at 10 Hz; +-3 cm range
accuracy) and then dropped it because its resolution cannot resolve corn leaves
(Fig. 4.6).  This module simulates such a scan by ray casting a triangle mesh
with ``open3d.t.geometry.RaycastingScene``, so that the extrinsic calibration
can be checked against known truth and the resolution argument can be shown.

Frames: the LiDAR frame is that of the ROS velodyne driver's point clouds (x forward,
y left, z up, metres; Velodyne's manual draws y forward, x right); ``ring`` counts from
the lowest laser (-15 deg) up, as the driver's ``ring`` field does (not Velodyne's
interleaved laser ids).  The azimuth is measured counter-clockwise about +z from +x,
in degrees: the negative of the azimuth in Velodyne's data packets, which grows
clockwise (the sensor spins clockwise seen from above).

Everything produced here is synthetic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from leafkit.camera import CameraModel, invert_transform, make_transform, rotation_about, transform_points
from leafkit.errors import CalibrationError, InvalidParameter

__all__ = [
    "VLP16",
    "Scan",
    "scan_mesh",
    "board_mesh",
    "select_board_points",
    "BoardView",
    "simulate_board_views",
    "default_T_lidar_to_camera",
    "corn_row_standin",
    "cast_camera",
    "project_scan",
    "samples_per_label",
    "LIDAR_TO_CAMERA_AXES",
]

#: Rotation taking LiDAR axes (x fwd, y left, z up) to camera axes (x right, y down, z fwd).
LIDAR_TO_CAMERA_AXES = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class VLP16:
    """A VLP-16-like scanner.

    Parameters
    ----------
    n_rings : number of lasers (16), evenly spread over ``elevation_deg``.
    elevation_deg : (lowest, highest) ring elevation, degrees (-15, +15).
    azimuth_res_deg : angle between firings (0.2 deg at 10 Hz).
    azimuth_range_deg : the part of the revolution to simulate, degrees about +z from +x
        (the full -180..180 by default; a sector is faster).
    range_noise_m : standard deviation of the Gaussian range noise (VLP-16: +-3 cm accuracy).
    min_range_m, max_range_m : returns outside this range are dropped.
    """

    n_rings: int = 16
    elevation_deg: tuple[float, float] = (-15.0, 15.0)
    azimuth_res_deg: float = 0.2
    azimuth_range_deg: tuple[float, float] = (-180.0, 180.0)
    range_noise_m: float = 0.025
    min_range_m: float = 0.3
    max_range_m: float = 100.0

    def __post_init__(self) -> None:
        if not isinstance(self.n_rings, int) or self.n_rings < 1:
            raise InvalidParameter(f"n_rings must be a positive integer, got {self.n_rings!r}")
        if not self.azimuth_res_deg > 0:
            raise InvalidParameter(f"azimuth_res_deg must be > 0, got {self.azimuth_res_deg!r}")
        if not self.range_noise_m >= 0:
            raise InvalidParameter(f"range_noise_m must be >= 0, got {self.range_noise_m!r}")
        lo, hi = self.elevation_deg
        if not -90.0 < lo <= hi < 90.0:  # reversed, rings would count from the top
            raise InvalidParameter(
                f"elevation_deg must be (lowest, highest) ring elevation in degrees, within -90..90, "
                f"got {self.elevation_deg!r}"
            )
        if not 0.0 <= self.min_range_m < self.max_range_m:
            raise InvalidParameter(
                f"min_range_m and max_range_m must satisfy 0 <= min < max, got {self.min_range_m!r}, "
                f"{self.max_range_m!r}"
            )
        a0, a1 = self.azimuth_range_deg
        if not a1 > a0:
            raise InvalidParameter(
                f"azimuth_range_deg must be (start, end) with end > start, got {self.azimuth_range_deg!r}"
            )
        if a1 - a0 > 360.0:  # more than one revolution would fire every ray twice (duplicate points)
            raise InvalidParameter(
                f"azimuth_range_deg spans {a1 - a0:g} deg, more than one revolution (360), got {self.azimuth_range_deg!r}"
            )

    def elevations_deg(self) -> np.ndarray:
        """(n_rings,) ring elevations in degrees."""
        lo, hi = self.elevation_deg
        return np.linspace(lo, hi, self.n_rings) if self.n_rings > 1 else np.array([(lo + hi) / 2])

    def azimuths_deg(self) -> np.ndarray:
        a0, a1 = self.azimuth_range_deg
        return np.arange(a0, a1, self.azimuth_res_deg)

    def directions(self) -> np.ndarray:
        """(n_rings, n_azimuths, 3) unit ray directions in the LiDAR frame."""
        el = np.radians(self.elevations_deg())[:, None]
        az = np.radians(self.azimuths_deg())[None, :]
        return np.stack(np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)), axis=-1)

    def with_sector(self, start_deg: float, end_deg: float) -> VLP16:
        from dataclasses import replace

        return replace(self, azimuth_range_deg=(start_deg, end_deg))


@dataclass
class Scan:
    """One synthetic LiDAR sweep (only rays that hit something).

    points (N, 3) in the LiDAR frame; ring (N,) 0..n_rings-1 from the lowest;
    azimuth_deg (N,); range_m (N,) measured (noisy) range; face (N,) hit triangle index.
    """

    points: np.ndarray
    ring: np.ndarray
    azimuth_deg: np.ndarray
    range_m: np.ndarray
    face: np.ndarray
    synthetic: bool = True

    def __len__(self) -> int:
        return len(self.points)

    def subset(self, mask: np.ndarray) -> Scan:
        return Scan(self.points[mask], self.ring[mask], self.azimuth_deg[mask], self.range_m[mask], self.face[mask])


def scan_mesh(
    vertices: Any,
    faces: Any,
    lidar: VLP16 | None = None,
    T_lidar_to_mesh: Any | None = None,
    rng: np.random.Generator | int | None = 0,
    nthreads: int = 0,
) -> Scan:
    """Scan a triangle mesh with ``lidar``; returns the hits in the LiDAR frame.

    Parameters
    ----------
    vertices : (V, 3) mesh vertices, in the mesh's frame.
    faces : (F, 3) vertex indices.
    T_lidar_to_mesh : (4, 4) pose of the LiDAR in the mesh's frame (identity: the mesh
        is already in the LiDAR frame).
    rng : seed or Generator for the range noise.
    nthreads : open3d threads (0 = all).
    """
    import open3d as o3d

    lidar = lidar or VLP16()
    V = np.asarray(vertices, dtype=float)
    F = np.asarray(faces)
    if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
        raise InvalidParameter(f"vertices must be (V, 3) and faces (F, 3), got {V.shape} and {F.shape}")
    T = np.eye(4) if T_lidar_to_mesh is None else np.asarray(T_lidar_to_mesh, float)
    # put the mesh into the LiDAR frame, so that rays start at the origin
    V_l = transform_points(invert_transform(T), V)
    rs = o3d.t.geometry.RaycastingScene(nthreads=nthreads)
    rs.add_triangles(o3d.core.Tensor(V_l.astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    dirs = lidar.directions()
    nr, na, _ = dirs.shape
    rays = np.concatenate([np.zeros((nr * na, 3)), dirs.reshape(-1, 3)], axis=1).astype(np.float32)
    ans = rs.cast_rays(o3d.core.Tensor(rays), nthreads=nthreads)
    t = ans["t_hit"].numpy().astype(float)
    prim = ans["primitive_ids"].numpy().astype(np.int64)
    hit = np.isfinite(t)
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    noise = gen.normal(0.0, lidar.range_noise_m, t.shape) if lidar.range_noise_m else np.zeros_like(t)
    r = np.where(hit, t + noise, np.nan)
    with np.errstate(invalid="ignore"):
        keep = hit & (r >= lidar.min_range_m) & (r <= lidar.max_range_m)
    ring = np.repeat(np.arange(nr), na)
    az = np.tile(lidar.azimuths_deg(), nr)
    d = dirs.reshape(-1, 3)
    pts = d[keep] * r[keep, None]
    return Scan(pts, ring[keep], az[keep], r[keep], prim[keep])


def cast_camera(
    camera: CameraModel,
    vertices: Any,
    faces: Any,
    T_camera_to_mesh: Any | None = None,
    stride: int = 1,
    nthreads: int = 0,
) -> tuple[np.ndarray, np.ndarray]:
    """Ray-cast a mesh through a camera model: (depth (H', W') z in metres, 0 = no hit; face id (H', W'), -1 = none).

    For comparing the LiDAR's samples with a depth camera's (thesis 4.3: why the D435i replaced the VLP-16).
    """
    import open3d as o3d

    V = np.asarray(vertices, float)
    T = np.eye(4) if T_camera_to_mesh is None else np.asarray(T_camera_to_mesh, float)
    V_c = transform_points(invert_transform(T), V)
    rs = o3d.t.geometry.RaycastingScene(nthreads=nthreads)
    rs.add_triangles(o3d.core.Tensor(V_c.astype(np.float32)), o3d.core.Tensor(np.asarray(faces).astype(np.uint32)))
    rays = camera._ray_grid(stride)
    dirs = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    r = np.concatenate([np.zeros(dirs.shape), dirs], axis=-1).reshape(-1, 6).astype(np.float32)
    ans = rs.cast_rays(o3d.core.Tensor(r), nthreads=nthreads)
    t = ans["t_hit"].numpy().reshape(rays.shape[:2]).astype(float)
    face = ans["primitive_ids"].numpy().astype(np.int64).reshape(rays.shape[:2])
    hit = np.isfinite(t)
    depth = np.where(hit, t * dirs[..., 2], 0.0)
    return depth, np.where(hit, face, -1)


def project_scan(points: Any, camera: CameraModel, T_lidar_to_cam: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """LiDAR points into the image (thesis Eq. 4.1-4.8): (pixels (N, 2), in-image mask (N,), camera z (N,))."""
    P = transform_points(np.asarray(T_lidar_to_cam, float), points)
    uv, ok = camera.project(P, return_valid=True)
    return uv, ok, P[..., 2]


def samples_per_label(face_ids: Any, face_label: Any, labels: Any) -> np.ndarray:
    """How many samples (scan points or pixels) hit each of ``labels``, from hit face ids (-1 = none)."""
    f = np.ravel(np.asarray(face_ids))
    f = f[f >= 0]
    lab = np.asarray(face_label)[f]
    labels = np.asarray(labels)
    return np.array([(lab == k).sum() for k in labels], dtype=int)


def board_mesh(board, T_board_to_frame: Any) -> tuple[np.ndarray, np.ndarray]:
    """The printed board (margin included) as a two-triangle mesh in the frame ``T_board_to_frame`` maps to."""
    V = transform_points(np.asarray(T_board_to_frame, float), board.outline(with_margin=True))
    return V, np.array([[0, 1, 2], [0, 2, 3]])


def select_board_points(points: Any, center: Any, radius: float, threshold: float | None = None) -> np.ndarray:
    """The board's points from a scan: inside a sphere around ``center``, then the dominant plane.

    The automatic version of circling the board by hand in Autoware's toolkit
    (thesis Fig. 4.4).  Returns the (M, 3) selected points.  Non-finite points (a
    scanner's missing returns) are never selected.
    """
    from leafkit.calibration import fit_plane

    try:
        P = np.asarray(points, float)
        c = np.asarray(center, float)
    except (TypeError, ValueError):
        raise InvalidParameter("points and center must be numbers: (N, 3) points and a 3-vector") from None
    if P.ndim != 2 or P.shape[1] != 3:
        raise InvalidParameter(f"points must have shape (N, 3), got {P.shape}")
    if c.size != 3 or not np.all(np.isfinite(c)):
        raise InvalidParameter(f"center must be 3 finite coordinates (m), got {np.ravel(c).tolist()}")
    c = c.reshape(3)
    if not (isinstance(radius, int | float | np.integer | np.floating) and math.isfinite(radius) and radius > 0):
        raise InvalidParameter(f"radius must be a positive distance in metres, got {radius!r}")
    # NaN rows compare False here, so they never count as near the board
    near = P[np.linalg.norm(P - c, axis=1) <= radius]
    if len(near) < 10:
        raise CalibrationError(f"only {len(near)} points within {radius} m of {c.tolist()}; is the board there?")
    _, _, inl = fit_plane(near, robust=True, threshold=threshold)
    return near[inl]


def default_T_lidar_to_camera() -> np.ndarray:
    """A plausible LiDAR-to-camera mounting for simulations: LiDAR 12 cm above and 5 cm beside the
    camera, axes swapped (LiDAR x forward = camera z) and turned by a few degrees."""
    R = rotation_about("z", 2.0) @ rotation_about("x", -1.5) @ rotation_about("y", 3.0) @ LIDAR_TO_CAMERA_AXES
    return make_transform(R, [0.05, -0.12, 0.03])


@dataclass
class BoardView:
    """One synthetic calibration view: the camera image and the LiDAR scan of the same board pose."""

    image: np.ndarray
    T_board_to_cam: np.ndarray
    scan: Scan
    board_points: np.ndarray  # the scan's points on the board (ground truth selection), LiDAR frame
    synthetic: bool = True


def simulate_board_views(
    camera: CameraModel,
    board,
    n: int,
    T_lidar_to_cam: Any | None = None,
    lidar: VLP16 | None = None,
    rng: np.random.Generator | int | None = 0,
    distance: tuple[float, float] = (1.8, 3.2),
    max_tilt_deg: float = 40.0,
    min_board_points: int = 150,
    background: bool = True,
    render: bool = True,
) -> list[BoardView]:
    """``n`` views of ``board`` seen by ``camera`` and a LiDAR at ``T_lidar_to_cam``.

    The board is placed at random poses (whole board in the image, at least
    ``min_board_points`` LiDAR returns on it); the scan also sees a floor 1.2 m
    below the camera and a wall 6 m ahead when ``background`` is set, so that the
    board's points have to be selected.  With ``render`` each view has the
    camera's image (:func:`leafkit.calibration.render_chessboard`).
    """
    from leafkit.calibration import random_board_poses, render_chessboard

    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    T_lc = default_T_lidar_to_camera() if T_lidar_to_cam is None else np.asarray(T_lidar_to_cam, float)
    T_cl = invert_transform(T_lc)
    lidar = lidar or VLP16()
    # only simulate the sector the camera can see (plus a margin)
    fwd = T_cl[:3, :3] @ np.array([0.0, 0.0, 1.0])
    yaw = math.degrees(math.atan2(fwd[1], fwd[0]))
    lidar = lidar.with_sector(yaw - 50.0, yaw + 50.0)
    bg_v = bg_f = None
    if background:
        # floor (camera y = +1.2 m) and a wall at camera z = 6 m, in the camera frame
        floor = np.array([[-6, 1.2, 0.2], [6, 1.2, 0.2], [6, 1.2, 8], [-6, 1.2, 8]], float)
        wall = np.array([[-6, -3, 6], [6, -3, 6], [6, 1.2, 6], [-6, 1.2, 6]], float)
        bg_v = np.concatenate([floor, wall])
        bg_f = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    views: list[BoardView] = []
    tries = 0
    while len(views) < n:
        tries += 1
        if tries > 50 * max(n, 1):
            raise CalibrationError(f"could only place {len(views)} of {n} boards where both sensors see them")
        (T_bc,) = random_board_poses(
            camera, board, 1, rng=gen, distance=distance, max_tilt_deg=max_tilt_deg, min_tilt_deg=10.0
        )
        bv, bf = board_mesh(board, T_bc)
        if bg_v is not None:
            V = np.concatenate([bv, bg_v])
            F = np.concatenate([bf, bg_f + len(bv)])
        else:
            V, F = bv, bf
        scan = scan_mesh(V, F, lidar, T_lidar_to_mesh=T_lc, rng=gen)
        on_board = scan.face < 2
        if on_board.sum() < min_board_points:
            continue
        img = render_chessboard(camera, board, T_bc, rng=gen) if render else np.zeros((0, 0), np.uint8)
        views.append(BoardView(img, T_bc, scan, scan.points[on_board]))
    return views


def corn_row_standin(
    rng: np.random.Generator | int | None = 0,
    n_plants: int = 7,
    row_distance: float = 0.9,
    plant_spacing: float = 0.18,
    leaves_per_plant: int = 6,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A simple corn row of thin tilted rectangles (leaves) and thin boxes (stalks) on a ground plane.

    A stand-in geometry for the VLP-16 resolution figure when no richer scene
    is used.  World frame as :mod:`leafkit.synth`: x along the row, y across it
    (away from the sensor), z up, ground at z = 0; the row is at ``y = row_distance``.

    Returns (vertices (V, 3), faces (F, 3), face_label (F,)): label -1 ground,
    0 stalk, k >= 1 leaf k.
    """
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    V, F, L = [], [], []

    def quad(corners, label):
        base = sum(len(v) for v in V)
        V.append(np.asarray(corners, float))
        F.append(np.array([[0, 1, 2], [0, 2, 3]]) + base)
        L.append(np.full(2, label))

    quad([[-4, -1, 0], [4, -1, 0], [4, 5, 0], [-4, 5, 0]], -1)
    leaf_id = 1
    x0 = -(n_plants - 1) * plant_spacing / 2
    for p in range(n_plants):
        x = x0 + p * plant_spacing + gen.normal(0, 0.02)
        y = row_distance + gen.normal(0, 0.03)
        h = gen.uniform(1.6, 2.0)
        r = 0.012
        for dx, dy in ((r, 0), (0, r)):  # two crossed thin stalk planes
            quad([[x - dx, y - dy, 0], [x + dx, y + dy, 0], [x + dx, y + dy, h], [x - dx, y - dy, h]], 0)
        for k in range(leaves_per_plant):
            z = 0.35 + k * (h - 0.6) / max(1, leaves_per_plant - 1)
            heading = math.radians((90.0 if k % 2 else -90.0) + gen.normal(0, 30))
            elev = math.radians(gen.uniform(-10, 45))
            roll = math.radians(gen.normal(0, 25))
            length, width = gen.uniform(0.35, 0.6), gen.uniform(0.06, 0.09)
            a = np.array([math.cos(heading) * math.cos(elev), math.sin(heading) * math.cos(elev), math.sin(elev)])
            side0 = np.array([-math.sin(heading), math.cos(heading), 0.0])
            side = rotation_about(a, math.degrees(roll)) @ side0
            base = np.array([x, y, z])
            w = side * width / 2
            quad([base - w, base + w, base + a * length + w * 0.4, base + a * length - w * 0.4], leaf_id)
            leaf_id += 1
    return np.concatenate(V), np.concatenate(F), np.concatenate(L)
