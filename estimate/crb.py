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

from .solver import collinearity_rows
from .velocity import local_velocity_weights

# A track's own residuals set its bound's noise when they have at least this many degrees of
# freedom (sigma then known to ~15 %); otherwise the dataset's pooled value is used.
MIN_TRACK_DOF = 20


def information(
    H: np.ndarray, depth_m: np.ndarray, var_factor: np.ndarray, sigma_px: float = 1.0
) -> np.ndarray:
    """Fisher information (p, p) for observations with rows H (n, p) px, depths (n,) m,
    variance factors (n,) px^2 and pixel-noise scale sigma_px."""
    w = 1.0 / (np.asarray(depth_m) ** 2 * np.asarray(var_factor) * sigma_px**2)
    return (H * w[:, None]).T @ H


def bound_cov(J: np.ndarray, G: np.ndarray) -> np.ndarray:
    """Lower bound on the covariance of G theta, (k, k), for information J (p, p) and G (k, p)."""
    return G @ np.linalg.solve(J, G.T)


def measured_sigma(
    residual_px: np.ndarray, var_factor: np.ndarray, n_params: int
) -> tuple[float, int]:
    """(sigma_px, degrees of freedom) from fit residuals (n,) px and variance factors (n,)."""
    r = np.asarray(residual_px, dtype=np.float64)
    dof = r.size - n_params
    if dof <= 0:
        return float("nan"), 0
    return float(np.sqrt((r**2 / np.asarray(var_factor)).sum() / dof)), dof


def frame_bound(
    uv: np.ndarray,
    R_world_cam: np.ndarray,
    K: np.ndarray,
    left_m: np.ndarray,
    lamp_offset_m: np.ndarray,
    var_u: np.ndarray,
    var_v: np.ndarray,
    sigma_px: float,
) -> np.ndarray:
    """Bound (3, 3), m^2, on the covariance of one frame's lamp-midpoint estimate from its two
    blob centroids (the paper's per-frame problem, three unknowns).

    uv: (2, 2) px; left_m: (3,) left lamp relative to the camera (the estimate), world, m;
    var_u, var_v: (2,) variance factors of the left and right blob centroids, px^2.
    """
    H = collinearity_rows(uv, R_world_cam, K).reshape(4, 3)
    pts = np.stack([left_m, left_m + lamp_offset_m])
    depth = np.repeat(pts @ R_world_cam[:, 2], 2)
    f = np.array([var_u[0], var_v[0], var_u[1], var_v[1]])
    return bound_cov(information(H, depth, f, sigma_px), np.eye(3))


def compensated_cov(
    frame_cov: np.ndarray,
    t_frame_s: np.ndarray,
    t_capture_s: np.ndarray,
    window: int = 7,
    n_iter: int = 3,
) -> np.ndarray:
    """Covariance (n, 3, 3), m^2, of the paper's compensated midpoints over one track
    (estimate.track.paper_track) when each frame's solve attains its per-frame bound.

    frame_cov: (n, 3, 3) per-frame bounds (frame_bound, v_rel known), m^2; t_frame_s (n,) the
    frame timestamps, t_capture_s (n,) the lamps' mean capture times, s. The paper's method
    does not know v_rel: it moves each frame's position from its capture time to t_frame with a
    target speed fitted over the window, so (first order; frames' errors independent)
        e_k = dp_k + e_x dt_k sum_j V[k, j] dp_j,x,     dt_k = t_frame_k - t_capture_k,
    V the speed's weights on the frames' x errors after paper_track's iterations (the slope of
    the uncompensated x over the capture times, then n_iter - 1 times the slope of the
    compensated x over the frame times, which carries the previous speed error through dt).
    Hence Cov e_k = C_k + dt_k V_kk (C_k e_x^T + e_x C_k^T) + e_x e_x^T dt_k^2 sum_j V_kj^2
    C_j,xx: above the per-frame bound by the speed's error, below it where the frame's own
    noise enters its slope with the opposite sign. With 3 frames at 36 fps and lamps read 0.05
    s after t_frame the range's ratio is 2.1, 1.6, 0.9 (equal C); with the 7-frame window
    0.85-1.22. A one-frame track (speed assumed 0) returns frame_cov."""
    C = np.asarray(frame_cov, dtype=np.float64)
    n = C.shape[0]
    if n < 2:
        return C.copy()
    dt = np.asarray(t_frame_s, dtype=np.float64) - np.asarray(t_capture_s, dtype=np.float64)
    W_f = local_velocity_weights(t_frame_s, window)
    V = local_velocity_weights(t_capture_s, window)
    for _ in range(n_iter - 1):
        V = W_f + W_f @ (dt[:, None] * V)
    out = C.copy()
    for k in range(n):
        cross = dt[k] * V[k, k] * C[k, :, 0]
        out[k, :, 0] += cross
        out[k, 0, :] += cross
        out[k, 0, 0] += dt[k] ** 2 * (V[k] ** 2 * C[:, 0, 0]).sum()
    return out
