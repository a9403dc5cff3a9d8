"""Cramér-Rao bounds for the lamp position, from the centroid noise measured in the data.

Measurement model (pixels): each observation is one image coordinate c (a blob's u or v, or one
row's u) with Gaussian noise of variance sigma^2 * f, where f is the observation's variance
factor for unit i.i.d. pixel noise (estimate.detect: var_u, var_v, row_var_u) and sigma the
pixel-noise scale. A linear collinearity row h (estimate.solver.collinearity_rows, px) with
h . theta = rhs has, to first order, d c / d theta = h / Z, Z the point's depth along the
optical axis (m). The Fisher information is therefore J = sum h h^T / (Z^2 sigma^2 f) and the
bound on any linear function g . theta is g J^-1 g^T; the least-squares estimators in this
package that weight rows by 1 / (Z^2 f) attain it to first order.

sigma is *measured*: the weighted residuals of a fit give sigma^2 = sum r^2 / f / (n - p).
"""
from __future__ import annotations

import numpy as np


def information(H: np.ndarray, depth_m: np.ndarray, var_factor: np.ndarray,
                sigma_px: float = 1.0) -> np.ndarray:
    """Fisher information (p, p) for observations with rows H (n, p) px, depths (n,) m,
    variance factors (n,) px^2 and pixel-noise scale sigma_px."""
    w = 1.0 / (np.asarray(depth_m) ** 2 * np.asarray(var_factor) * sigma_px**2)
    return (H * w[:, None]).T @ H


def bound_cov(J: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Lower bound on the covariance of G theta, (k, k), for information J (p, p) and G (k, p)."""
    return G @ np.linalg.solve(J, G.T)


def measured_sigma(residual_px: np.ndarray, var_factor: np.ndarray, n_params: int) -> tuple[float, int]:
    """(sigma_px, degrees of freedom) from fit residuals (n,) px and variance factors (n,)."""
    r = np.asarray(residual_px, dtype=np.float64)
    dof = r.size - n_params
    if dof <= 0:
        return float("nan"), 0
    return float(np.sqrt((r**2 / np.asarray(var_factor)).sum() / dof)), dof


def frame_bound(uv: np.ndarray, R_world_cam: np.ndarray, K: np.ndarray, left_m: np.ndarray,
                lamp_offset_m: np.ndarray, var_u: np.ndarray, var_v: np.ndarray,
                sigma_px: float) -> np.ndarray:
    """Bound (3, 3), m^2, on the covariance of one frame's lamp-midpoint estimate from its two
    blob centroids (the paper's per-frame problem, three unknowns).

    uv: (2, 2) px; left_m: (3,) left lamp relative to the camera (the estimate), world, m;
    var_u, var_v: (2,) variance factors of the left and right blob centroids, px^2.
    """
    from .solver import collinearity_rows
    H = collinearity_rows(uv, R_world_cam, K).reshape(4, 3)
    pts = np.stack([left_m, left_m + lamp_offset_m])
    depth = np.repeat(pts @ R_world_cam[:, 2], 2)
    f = np.array([var_u[0], var_v[0], var_u[1], var_v[1]])
    return bound_cov(information(H, depth, f, sigma_px), np.eye(3))
