"""Rolling angle of each point (thesis 4.5, figure 4.13).

The rolling angle is the angle, in degrees 0..180, between the point's normal
(oriented towards the viewpoint) and the reference direction [0, 1, 0] of the
camera frame (y down).  For a level camera [0, 1, 0] is the direction of gravity.

Gravity-aligned angles: when the camera is tilted, the D435i's accelerometer
gives the true vertical.  At rest it measures the reaction to gravity, so a level
D435i reads about (0, -9.81, 0) m/s^2 in its (x right, y down, z forward) frame;
the direction of gravity is ``-accel / |accel|`` (:func:`gravity_reference`),
which is [0, 1, 0] for a level camera.  Pass it as ``reference`` to measure the
angle against the true vertical instead of the camera's y axis.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from leafkit.errors import InvalidParameter

Y_AXIS = np.array([0.0, 1.0, 0.0])


def _unit(v, name: str) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.isfinite(a).all():
        raise InvalidParameter(f"{name} must be 3 finite numbers, got {v!r}")
    m = float(np.abs(a).max())
    scaled = a / m if m > 0 else a  # scaled first: the squares of 1e200 overflow, of 1e-200 underflow
    n_scaled = float(np.linalg.norm(scaled))
    if m * n_scaled < 1e-12:
        raise InvalidParameter(f"{name} must not be the zero vector, got {v!r}")
    return scaled / n_scaled


@nb.njit(cache=True, nogil=True)
def _angles_2d(N, ref):
    n = N.shape[0]
    out = np.empty(n)
    for i in range(n):
        x, y, z = N[i, 0], N[i, 1], N[i, 2]
        big = max(abs(x), abs(y), abs(z))
        if not (big > 0.0 and big < np.inf):  # zero, NaN or infinite normal (numba's division by zero raises)
            out[i] = np.nan
            continue
        x, y, z = x / big, y / big, z / big  # the squares of 1e200 overflow, of 1e-200 underflow
        norm = np.sqrt(x * x + y * y + z * z)
        c = (x * ref[0] + y * ref[1] + z * ref[2]) / norm
        if c > 1.0:
            c = 1.0
        elif c < -1.0:
            c = -1.0
        out[i] = np.degrees(np.arccos(c))
    return out


def rolling_angles(normals, reference=Y_AXIS) -> np.ndarray:
    """Angle in degrees between each normal and ``reference``.

    Parameters
    ----------
    normals : (..., 3) float
        Normals (need not be unit length); NaN or zero rows give NaN.
    reference : (3,) float
        Reference direction, [0, 1, 0] by default (the thesis's choice).

    Returns
    -------
    (...,) float64, degrees in [0, 180].
    """
    ref = _unit(reference, "reference")
    n = np.asarray(normals, dtype=np.float64)
    if n.shape[-1:] != (3,):
        raise InvalidParameter(f"normals must be a (..., 3) array, got shape {n.shape}")
    # compiled: one pass, no temporaries (fuse calls it on every chosen point)
    return _angles_2d(np.ascontiguousarray(n.reshape(-1, 3)), ref).reshape(n.shape[:-1])


def gravity_reference(accel) -> np.ndarray:
    """Unit direction of gravity in the camera frame from an accelerometer reading (m/s^2).

    A resting accelerometer measures the reaction to gravity, so gravity is
    ``-accel / |accel|``.  The D435i's IMU axes are those of its depth camera.
    """
    return -_unit(accel, "accel")


def mean_direction_angle(normals, reference=Y_AXIS, weights=None) -> float:
    """Angle (degrees) of the mean of the unit normals: a robust summary of a surface's orientation."""
    n = np.asarray(normals, dtype=np.float64)
    good = np.isfinite(n).all(axis=1)
    n = n[good] / np.linalg.norm(n[good], axis=1, keepdims=True)
    w = None if weights is None else np.asarray(weights, float)[good]
    m = np.average(n, axis=0, weights=w)
    return float(rolling_angles(m, reference))
