"""Pinhole projection in the project's frames (scenes.coordinates): the model, pure numpy."""

from __future__ import annotations

import numpy as np

from .config import CameraConfig


def intrinsics_matrix(fx, fy, cx, cy) -> np.ndarray:
    """K (..., 3, 3), pixels, from focal lengths and principal point (scalars or arrays (...,));
    u = fx Xc/Zc + cx, v = fy Yc/Zc + cy. The one intrinsics matrix of the project."""
    fx, fy, cx, cy = np.broadcast_arrays(
        *(np.asarray(a, dtype=np.float64) for a in (fx, fy, cx, cy))
    )
    K = np.zeros(fx.shape + (3, 3))
    K[..., 0, 0], K[..., 1, 1], K[..., 0, 2], K[..., 1, 2], K[..., 2, 2] = fx, fy, cx, cy, 1.0
    return K


def intrinsics(cam: CameraConfig) -> np.ndarray:
    """K, (3, 3), pixels, of a configured camera."""
    return intrinsics_matrix(*cam.focal_px, *cam.principal_point_px)


# Brown-Conrady lens distortion on normalised pinhole coordinates (x, y) = (Xc/Zc, Yc/Zc):
# x_d = x (1 + k1 r^2 + k2 r^4) + 2 p1 x y + p2 (r^2 + 2 x^2), y_d likewise with p1 <-> p2.
# Plain arithmetic only, so the same code runs on numpy arrays (diagnose's model) and on Dr.Jit
# arrays inside the renderer's ray generation (render/mitsuba_scene.py).


def brown_distort(x, y, k1, k2, p1, p2):
    r2 = x * x + y * y
    radial = 1.0 + k1 * r2 + k2 * r2 * r2
    return (
        x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
        y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
    )


def brown_undistort(xd, yd, k1, k2, p1, p2, n_iter: int = 8):
    """Inverse of brown_distort by fixed-point iteration (6 passes converge to < 1e-7 for
    |k1| < 0.1 across the frame)."""
    x, y = xd, yd
    for _ in range(n_iter):
        r2 = x * x + y * y
        radial = 1.0 + k1 * r2 + k2 * r2 * r2
        dx = 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        dy = p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        x = (xd - dx) / radial
        y = (yd - dy) / radial
    return x, y


def project(
    P_world: np.ndarray, C_world: np.ndarray, R_world_cam: np.ndarray, cam: CameraConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Image coordinates of world points.

    P_world: (..., 3) points, metres. C_world: (..., 3) camera centre(s), broadcastable.
    Returns (uv (..., 2) pixels, depth Zc (...) metres; Zc <= 0 means behind the camera).
    """
    Pc = np.einsum("ji,...j->...i", R_world_cam, np.asarray(P_world) - np.asarray(C_world))
    fx, fy = cam.focal_px
    cx, cy = cam.principal_point_px
    z = Pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([fx * Pc[..., 0] / z + cx, fy * Pc[..., 1] / z + cy], axis=-1)
    return uv, z
