"""The project's coordinate frames and units, stated once.

Units: metres, seconds, radians inside code (degrees only in configs and logs, suffixed ``_deg``).

World frame ``W`` (right-handed): x forward along the straight road (direction of travel), y to
the left, z up. Origin on the road surface at the ego vehicle's reference point at t = 0.

Vehicle frame (ego or target): the same axes as ``W`` (vehicles drive straight along +x, no
yaw), origin on the road surface under the vehicle's reference point. For the target that point
is the centre of its rear face; for the ego vehicle, the point its camera mount is measured from.

Camera frame ``C`` (OpenCV): x to the right of the image, y down the image, z along the optical
axis. With zero mount attitude z_C = x_W, x_C = -y_W, y_C = -z_W.

Image coordinates (u, v) in pixels: origin at the top-left *corner* of the top-left pixel,
u to the right (columns), v down (rows). Pixel (row i, column j) covers [j, j+1) x [i, i+1);
its centre is (j + 0.5, i + 0.5). The principal point is the image centre (W/2, H/2).

``R_a_b`` maps vectors from frame b into frame a (``x_a = R_a_b @ x_b``, mrcal's convention).
"""

from __future__ import annotations

import numpy as np

# Columns are the camera axes (x right, y down, z forward) written in vehicle axes.
R_VEHICLE_CAMERA_ZERO = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _rot(a, i: int, j: int) -> np.ndarray:
    """Rotation by a (rad, scalar or array (...)) in the (i, j) plane: (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 3 - i - j, 3 - i - j] = 1.0
    R[..., i, i], R[..., i, j], R[..., j, i], R[..., j, j] = c, -s, s, c
    return R


def rot_x(a) -> np.ndarray:
    return _rot(a, 1, 2)


def rot_y(a) -> np.ndarray:
    return _rot(a, 2, 0)


def rot_z(a) -> np.ndarray:
    return _rot(a, 0, 1)


def R_world_camera(yaw_deg, pitch_deg, roll_deg) -> np.ndarray:
    """Camera attitude in the world frame, (3, 3); with array angles (broadcast together) one
    matrix per element, (..., 3, 3).

    yaw_deg: positive turns the optical axis to the left (about +z_W).
    pitch_deg: positive tilts the optical axis up.
    roll_deg: right-handed about the forward axis: positive turns the camera clockwise as seen
        from behind it (its right side down), so the scene appears rotated counter-clockwise on
        screen (v down): a point ahead and to the right of the axis moves up the image.
    """
    y, p, r = np.broadcast_arrays(*np.radians(np.broadcast_arrays(yaw_deg, pitch_deg, roll_deg)))
    return rot_z(y) @ rot_y(-p) @ rot_x(r) @ R_VEHICLE_CAMERA_ZERO


def attitude_from_R(R_world_cam: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`R_world_camera`: (yaw_deg, pitch_deg, roll_deg)."""
    M = R_world_cam @ R_VEHICLE_CAMERA_ZERO.T  # = Rz(y) Ry(-p) Rx(r)
    pitch = -np.arcsin(np.clip(-M[2, 0], -1.0, 1.0))
    yaw = np.arctan2(M[1, 0], M[0, 0])
    roll = np.arctan2(M[2, 1], M[2, 2])
    return tuple(float(x) for x in np.degrees([yaw, pitch, roll]))
