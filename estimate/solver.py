"""The seed paper's position solver (Do & Yoo, Eq. 1), with and without rolling-shutter
compensation. Pure numpy.

Frames and units (scenes.coordinates): world W x forward, y left, z up, metres; camera C
(OpenCV) x right, y down, z forward; ``R_world_cam`` maps camera vectors into world axes, so the
camera coordinates of a world vector P are Pc = R^T P and Pc_k = R[:, k] . P.

Collinearity (Eq. 1 of the paper, in these axes): a lamp at world position P relative to the
camera centre images at u = fx Pc_0 / Pc_2 + cx, v = fy Pc_1 / Pc_2 + cy. Multiplying out the
denominator gives two equations LINEAR in P:

    (fx R[:, 0] - (u - cx) R[:, 2]) . P = 0,     (fy R[:, 1] - (v - cy) R[:, 2]) . P = 0.

The two lamps are P1 (left) and P2 = P1 + d with d the known lamp offset (right minus left, world
axes), so the four equations fix the three unknowns (X1, Y1, Z1) of P1 - scale included - by linear
least squares. With rolling-shutter compensation each lamp i is seen at its own capture time
t_i, where it was at P_i(t_ref) + v_rel (t_i - t_ref) (constant relative velocity over the
readout), which keeps the system linear in P1(t_ref):

    A_i P1(t_ref) = -A_i (o_i + v_rel (t_i - t_ref)),   o_1 = 0, o_2 = d.

Uncompensated = the same with v_rel = 0: the answer is then where the lamps were when they were
seen, labelled with the frame timestamp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from scenes.camera import intrinsics_matrix as intrinsics  # noqa: F401  (K from fx, fy, cx, cy)


def collinearity_rows(uv: np.ndarray, R_world_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """The two linear collinearity rows per image point, world axes.

    uv: (n, 2) image points, px, with R_world_cam (3, 3) and K (3, 3); or batched: uv (..., n, 2)
    with R (..., 3, 3) and K (..., 3, 3). Returns (n, 2, 3) (batched: (..., n, 2, 3)):
    A[i] @ P = 0 for the point's world vector P (relative to the camera centre, metres). Each
    row is in px: divided by the depth Pc_2 it is the reprojection residual in pixels.
    """
    R = np.asarray(R_world_cam, dtype=np.float64)
    K = np.asarray(K, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    if R.ndim == 2:
        uv = uv.reshape(-1, 2)
    fx, fy = K[..., 0, 0, None, None], K[..., 1, 1, None, None]
    cx, cy = K[..., 0, 2, None, None], K[..., 1, 2, None, None]
    r0, r1, r2 = (R[..., None, :, k] for k in range(3))  # (..., 1, 3)
    a = fx * r0 - (uv[..., 0:1] - cx) * r2
    b = fy * r1 - (uv[..., 1:2] - cy) * r2
    return np.stack([a, b], axis=-2)


def solve_left_lamp(
    uv: np.ndarray, R_world_cam: np.ndarray, K: np.ndarray, shift: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The left lamp P1 of N frames at once (world axes relative to the camera centre, m) from
    the four collinearity equations A_i (P1 + shift_i) = 0, by least squares (QR, batched).

    uv (N, 2, 2) px [left, right] x (u, v); R_world_cam (N, 3, 3); K (N, 3, 3); shift (N, 2, 3):
    what is added to P1 to get each lamp where it was seen (0 and the right-minus-left offset,
    plus any motion between the capture times and the reference instant). Returns
    (P1 (N, 3), the rows A (N, 2, 2, 3), the system M (N, 4, 3))."""
    A = collinearity_rows(uv, R_world_cam, K)  # (N, 2 lamps, 2 rows, 3)
    N = A.shape[0]
    M = A.reshape(N, 4, 3)
    rhs = -np.einsum("nikj,nij->nik", A, shift).reshape(N, 4)
    Q, Rq = np.linalg.qr(M)
    P1 = np.linalg.solve(Rq, np.einsum("nki,nk->ni", Q, rhs)[..., None])[..., 0]
    return P1, A, M


@dataclass
class Solution:
    """Lamp positions relative to the camera centre at t_ref, world axes, metres."""

    left: np.ndarray  # (3,)
    right: np.ndarray  # (3,)
    mid: np.ndarray  # (3,) the reported quantity: lamps' midpoint - camera centre
    residual_px: np.ndarray  # (4,) reprojection residuals (u1, v1, u2, v2) at the solution
    cond: float  # condition number of the 4 x 3 system


def solve_position(
    uv: np.ndarray,
    R_world_cam: np.ndarray,
    K: np.ndarray,
    lamp_offset_m: np.ndarray,
    t_capture_s=None,
    t_ref_s: float = 0.0,
    v_rel_mps=None,
) -> Solution:
    """Paper's Eq. 1 as linear least squares for the left lamp, reported at t_ref.

    uv: (2, 2) image points [[u_left, v_left], [u_right, v_right]], px.
    R_world_cam: (3, 3) camera attitude (IMU). K: (3, 3) intrinsics, px.
    lamp_offset_m: (3,) right lamp minus left lamp, world axes, m (e.g. (0, -1, 0)).
    t_capture_s: (2,) instants each lamp was seen, s (any clock, same as t_ref_s); None = t_ref.
    v_rel_mps: (3,) target velocity minus ego velocity, world axes, m/s; None or 0 =
        uncompensated.
    Raises numpy.linalg.LinAlgError only for a degenerate system (both points identical).
    """
    d = np.asarray(lamp_offset_m, dtype=np.float64)
    v = np.zeros(3) if v_rel_mps is None else np.asarray(v_rel_mps, dtype=np.float64)
    tc = np.full(2, t_ref_s) if t_capture_s is None else np.asarray(t_capture_s, np.float64)
    shift = np.stack([v * (tc[0] - t_ref_s), d + v * (tc[1] - t_ref_s)])  # (2, 3)
    P1, A, M = solve_left_lamp(
        np.asarray(uv, dtype=np.float64)[None],
        np.asarray(R_world_cam)[None],
        np.asarray(K)[None],
        shift[None],
    )
    P1, A, M = P1[0], A[0], M[0]
    pts = P1[None, :] + shift  # lamps at their capture times
    depth = pts @ R_world_cam[:, 2]
    res = (np.einsum("ikj,ij->ik", A, pts) / depth[:, None]).reshape(4)
    left, right = P1, P1 + d
    return Solution(
        left=left,
        right=right,
        mid=0.5 * (left + right),
        residual_px=res,
        cond=float(np.linalg.cond(M)),
    )


def capture_time_s(v_px: float, row_start_s: np.ndarray, exposure_s: float) -> float:
    """When a blob was seen, relative to the frame timestamp, s.

    The mid-exposure instant of the blob's fractional centroid row: row i's centre is at
    v = i + 0.5, so the row is v - 0.5, and the declared row starts (FrameMeta.row_start_s(),
    from the header) are interpolated linearly there, plus exposure_s / 2. Since the centroid
    row is the intensity-weighted mean row, for linear row timing this is the intensity-weighted
    mean of the blob's rows' mid-exposure instants.
    """
    rows = np.arange(len(row_start_s), dtype=np.float64)
    return float(np.interp(v_px - 0.5, rows, row_start_s) + exposure_s / 2.0)
