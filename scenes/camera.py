"""Pinhole projection in the project's frames (scenes.coordinates): the model, pure numpy."""
from __future__ import annotations

import numpy as np

from .config import CameraConfig


def intrinsics(cam: CameraConfig) -> np.ndarray:
    """K, (3, 3), pixels; u = fx Xc/Zc + cx, v = fy Yc/Zc + cy."""
    fx, fy = cam.focal_px
    cx, cy = cam.principal_point_px
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def project(P_world: np.ndarray, C_world: np.ndarray, R_world_cam: np.ndarray,
            cam: CameraConfig) -> tuple[np.ndarray, np.ndarray]:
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
