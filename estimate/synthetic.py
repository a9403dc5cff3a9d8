"""Analytic rolling-shutter frames of two round lamps, for tests and checks without Mitsuba.

Each image row i is exposed over [t_frame + row_start_s[i], ... + exposure_s] (FrameMeta's
declared timing); the lamps are flat disks facing -x_W (facing the camera behind them). The
pixel value is background + radiance x the area of the pixel the lamps cover, averaged over the
row's exposure, plus optional Gaussian pixel noise. The area is exact at each instant (the
disk's image is an ellipse: its chords are integrated in closed form along u and by
Gauss-Legendre quadrature between the chord ends' pixel-edge crossings along v, _row_coverage)
and the exposure is integrated by ``n_time`` Gauss-Legendre instants. On a 2 px lamp closing
at 15 m/s from 9 m the frame is converged in space to its float32 pixels (6 and 12 nodes per
piece give the same bytes) and a lamp's centroid to ~3e-6 px in time (3 instants against 8),
where 32 x 32 sub-pixel samples and 3 instants leave 3e-4 px (tests/test_synthetic.py;
measured 2026-12-17).
Frames and units: scenes.coordinates (world x forward, y left, z up; camera OpenCV).

The datasets written follow docs/dataset-layout.md (frames/*.exr, logs.csv, truth.csv,
dataset.json) so that estimate.evaluate reads them exactly like rendered ones.
"""

from __future__ import annotations

import json
from functools import lru_cache
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from frames.atomic import write_text_atomic
from frames.exr import write_frame
from frames.header import FrameMeta
from frames.tables import write_logs, write_truth
from scenes.coordinates import R_world_camera
from scenes.shutter import line_time_from

QUAD_NODES = 6  # Gauss-Legendre nodes per smooth piece of a row (theta)


@dataclass(frozen=True)
class SynthTrack:
    """Straight-line constant-speed motion of both vehicles along +x_W (m, m/s, s)."""

    ego_speed_mps: float = 0.0
    target_speed_mps: float = 0.0
    gap_m: float = 8.0  # target rear face minus camera, x, at t0
    lateral_m: float = 0.0  # target centre y
    n_frames: int = 3
    t0_s: float = 0.0


@dataclass(frozen=True)
class SynthSetup:
    width_px: int = 360
    height_px: int = 240
    f_px: float = 350.0
    readout_s: float = 0.1
    frame_rate_hz: float = 36.0
    exposure_s: float = 0.001
    direction: str = "top_to_bottom"
    line_time_convention: str = "T/H"
    timestamp_ref: str = "first_row_start"
    shutter_mode: str = "rolling"
    camera_height_m: float = 0.8
    lamp_height_m: float = 0.8
    separation_m: float = 1.0
    diameter_m: float = 0.10
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    radiance: float = 1.0
    background: float = 0.0
    noise_sigma: float = 0.0
    n_time: int = 3  # Gauss-Legendre instants over each row's exposure
    quad_nodes: int = QUAD_NODES  # Gauss-Legendre nodes per smooth piece of a row (_row_coverage)
    seed: int = 0

    @property
    def R_world_cam(self) -> np.ndarray:
        return R_world_camera(self.yaw_deg, self.pitch_deg, self.roll_deg)

    def meta(self, frame_id: str, t_frame_s: float, track: int = -1, index: int = -1) -> FrameMeta:
        H = self.height_px
        lt = line_time_from(self.readout_s, H, self.line_time_convention, self.shutter_mode)
        return FrameMeta(
            frame_id=frame_id,
            t_frame_s=t_frame_s,
            width_px=self.width_px,
            height_px=H,
            fx_px=self.f_px,
            fy_px=self.f_px,
            cx_px=self.width_px / 2.0,
            cy_px=H / 2.0,
            shutter_mode=self.shutter_mode,
            readout_s=self.readout_s,
            line_time_s=lt,
            line_time_convention=self.line_time_convention,
            readout_direction=self.direction,
            timestamp_ref=self.timestamp_ref,
            exposure_s=self.exposure_s,
            track=track,
            frame_index=index,
        )


def track_state(setup: SynthSetup, tr: SynthTrack, t):
    """Camera centre (..., 3) and lamp centres (..., 2, 3) in W at absolute times t (s)."""
    t = np.asarray(t, dtype=np.float64)
    ego_x = tr.ego_speed_mps * (t - tr.t0_s)
    tgt_x = tr.gap_m + tr.target_speed_mps * (t - tr.t0_s)
    z = np.zeros_like(t)
    C = np.stack([ego_x, z, z + setup.camera_height_m], axis=-1)
    s = setup.separation_m / 2.0
    mid = np.stack([tgt_x, z + tr.lateral_m, z + setup.lamp_height_m], axis=-1)
    lamps = mid[..., None, :] + np.array([[0.0, s, 0.0], [0.0, -s, 0.0]])
    return C, lamps


# Exact lamp images. For one instant, the disk (centre p relative to the camera, radius r, in
# the plane x_W = p_x) is seen by pixel point (u, v) iff the ray d = T [u - uc, v - vc, 1]^T
# (world axes; T from R_world_cam and the intrinsics, (uc, vc) the disk centre's projection, a
# local origin that keeps the coefficients well conditioned) meets the plane inside the disk:
# with n1 = (-p_y, p_x, 0), n2 = (-p_z, 0, p_x), (n1.d)^2 + (n2.d)^2 < r^2 d_x^2, a quadratic
# form [x y 1] Q [x y 1]^T < 0 in the local pixel offsets (x, y): the image is an ellipse
# (conic). At a height y its chord in x is exact, x = (-b(y) +- sqrt(disc(y))) / Q00, with
# disc(y) = -k (y - y_top)(y - y_bot); y = m - h cos(theta) makes sqrt(disc) = sqrt(k) h
# sin(theta) and the chord ends analytic in theta. A pixel's covered area, the integral over y
# of its column's share of the chord, is then smooth in theta between the heights where a chord
# end crosses a column edge (roots of Q(x = edge, y) = 0) or y a row edge; Gauss-Legendre on
# each such piece is exact to round-off. Time: Gauss-Legendre over each row's exposure.
@lru_cache(maxsize=8)
def _gauss_legendre(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.polynomial.legendre.leggauss(n)


def _lamp_conic(rel_m, R_world_cam, fx, fy, cx, cy, r_m):
    """(Q (3, 3) in local pixel offsets from the centre's projection, (uc, vc) px) of a disk of
    radius r_m facing -x_W at rel_m (3,) from the camera, world axes, m; None if it is not in
    front of the camera."""
    Pc = R_world_cam.T @ rel_m
    if Pc[2] <= 0 or rel_m[0] <= 0:
        return None
    uc, vc = fx * Pc[0] / Pc[2] + cx, fy * Pc[1] / Pc[2] + cy
    Du, Dv = R_world_cam[:, 0] / fx, R_world_cam[:, 1] / fy
    T = np.stack([Du, Dv, R_world_cam[:, 2] + (uc - cx) * Du + (vc - cy) * Dv], axis=1)
    px, py, pz = rel_m
    # n1 n1^T + n2 n2^T - r^2 e_x e_x^T, n1 = (-p_y, p_x, 0), n2 = (-p_z, 0, p_x)
    M = np.array(
        [
            [py * py + pz * pz - r_m * r_m, -py * px, -pz * px],
            [-py * px, px * px, 0.0],
            [-pz * px, 0.0, px * px],
        ]
    )
    return T.T @ M @ T, uc, vc


def _row_coverage(Q, uc, vc, row, j0, j1, nodes):
    """Exact area (px^2) of the conic's inside [x y 1] Q [x y 1]^T < 0 (local offsets from
    (uc, vc), px) within pixels (row, j0..j1-1), (j1 - j0,). Raises ValueError if it is not an
    ellipse."""
    A, b1, b0 = Q[0, 0], Q[0, 1], Q[0, 2]  # x-coefficient a(y) = b1 y + b0
    qa, qb, qc = b1 * b1 - A * Q[1, 1], b1 * b0 - A * Q[1, 2], b0 * b0 - A * Q[2, 2]
    if not (A > 0 and qa < 0):
        raise ValueError("a lamp's image is not an ellipse (lamp too close or beside the camera)")
    root = np.sqrt(max(qb * qb - qa * qc, 0.0))
    y_top, y_bot = (-qb + root) / qa, (-qb - root) / qa  # qa < 0: y_top < y_bot
    m, h, sk = 0.5 * (y_top + y_bot), 0.5 * (y_bot - y_top), np.sqrt(-qa)
    lo, hi = max(row - vc, y_top), min(row + 1 - vc, y_bot)
    out = np.zeros(j1 - j0)
    if hi <= lo or h <= 0:
        return out
    theta = lambda y: np.arccos(np.clip((m - y) / h, -1.0, 1.0))  # noqa: E731
    # Heights where the ellipse crosses a column edge x = e: Q11 y^2 + 2 (b1 e + Q12) y + (A e^2
    # + 2 b0 e + Q22) = 0.
    e = np.arange(j0, j1 + 1) - uc
    c1, c0 = b1 * e + Q[1, 2], A * e * e + 2 * b0 * e + Q[2, 2]
    dsc = c1 * c1 - Q[1, 1] * c0
    ok = dsc > 0
    ys = np.concatenate([(-c1[ok] + s * np.sqrt(dsc[ok])) / Q[1, 1] for s in (-1.0, 1.0)])
    ys = ys[(ys > lo) & (ys < hi)]
    breaks = np.sort(np.concatenate([[theta(lo), theta(hi)], theta(ys)]))  # repeats: 0 width
    gx, gw = _gauss_legendre(nodes)
    a, bb = breaks[:-1, None], breaks[1:, None]
    th = (0.5 * (a + bb) + 0.5 * (bb - a) * gx).ravel()
    w = (0.5 * (bb - a) * gw).ravel() * h * np.sin(th)  # dy = h sin(theta) dtheta
    y = m - h * np.cos(th)
    half = sk * h * np.sin(th) / A
    xc = -(b1 * y + b0) / A
    left, right = xc - half, xc + half  # (n,) chord ends, local px
    cl = np.clip(
        np.minimum(right[:, None], e[None, 1:]) - np.maximum(left[:, None], e[None, :-1]), 0.0, None
    )  # (n, j1 - j0) chord share per column
    return w @ cl


def render_signal(
    setup: SynthSetup, meta: FrameMeta, tr: SynthTrack, rng: np.random.Generator | None = None
) -> np.ndarray:
    """(H, W) float32 lamp image of one frame under the rolling shutter (see module doc)."""
    H, W = meta.height_px, meta.width_px
    R = setup.R_world_cam
    fx, fy, cx, cy = meta.fx_px, meta.fy_px, meta.cx_px, meta.cy_px
    r = setup.diameter_m / 2.0
    starts = meta.t_frame_s + meta.row_start_s()  # (H,)
    tx, tw = _gauss_legendre(setup.n_time)
    times = starts[:, None] + meta.exposure_s * 0.5 * (1.0 + tx[None, :])  # (H, nt)
    C, L = track_state(setup, tr, times)  # (H,nt,3), (H,nt,2,3)
    rel = L - C[..., None, :]  # (H, nt, 2, 3)
    Pc = rel @ R  # camera coords
    vcen = fy * Pc[..., 1] / Pc[..., 2] + cy
    ucen = fx * Pc[..., 0] / Pc[..., 2] + cx
    # The rows and columns a lamp can reach: its radius (an oblique view makes the ellipse's
    # semi-axes differ from it by ~1e-3 at the tests' attitudes) plus a pixel.
    rad = 1.1 * max(fx, fy) * r / np.where(Pc[..., 2] > 0, Pc[..., 2], np.inf) + 1.0  # px
    img = np.zeros((H, W))
    rows = np.arange(H)[:, None, None] + 0.5
    for i, k, lamp in zip(*np.nonzero(np.abs(vcen - rows) < rad)):
        conic = _lamp_conic(rel[i, k, lamp], R, fx, fy, cx, cy, r)
        if conic is None:
            continue
        j0 = max(0, int(np.floor(ucen[i, k, lamp] - rad[i, k, lamp])))
        j1 = min(W, int(np.ceil(ucen[i, k, lamp] + rad[i, k, lamp])) + 1)
        if j1 > j0:
            img[i, j0:j1] += 0.5 * tw[k] * _row_coverage(*conic, i, j0, j1, setup.quad_nodes)
    img = setup.background + setup.radiance * img
    if setup.noise_sigma > 0:
        rng = rng or np.random.default_rng(setup.seed)
        img += rng.normal(0.0, setup.noise_sigma, img.shape)
    return img.astype(np.float32)


def write_synthetic_dataset(
    out: Path,
    setup: SynthSetup,
    tracks: list[SynthTrack],
    name: str = "synthetic",
    log_overrides: dict | None = None,
) -> list[str]:
    """Write a dataset in the layout (frames, logs, truth, dataset.json); returns frame ids.

    log_overrides: frame_id -> dict of log columns to replace (e.g. to test no_log_row, drop it
    with {"__drop__": True}).
    """
    out = Path(out)
    rng = np.random.default_rng(setup.seed)
    logs, truth, ids = [], [], []
    period = 1.0 / setup.frame_rate_hz
    for ti, tr in enumerate(tracks):
        for k in range(tr.n_frames):
            fid = f"t{ti:03d}_f{k:05d}"
            t = tr.t0_s + k * period
            meta = setup.meta(fid, t, ti, k)
            sig = render_signal(setup, meta, tr, rng)
            rgb = np.stack([sig, 0.02 * sig, 0.01 * sig], axis=-1)
            write_frame(out / "frames" / f"{fid}.exr", meta, rgb)
            C, L = track_state(setup, tr, t)
            mid = L.mean(axis=0)
            row = {
                "frame_id": fid,
                "t_frame_s": t,
                "speedometer_mps": tr.ego_speed_mps,
                "imu_yaw_deg": setup.yaw_deg,
                "imu_pitch_deg": setup.pitch_deg,
                "imu_roll_deg": setup.roll_deg,
                "track": ti,
                "frame_index": k,
            }
            row.update((log_overrides or {}).get(fid, {}))
            if not row.pop("__drop__", False):
                logs.append(row)
            truth.append(
                {
                    "frame_id": fid,
                    "track": ti,
                    "frame_index": k,
                    "t_true_s": t,
                    "ego_x_m": C[0],
                    "ego_y_m": 0.0,
                    "ego_speed_mps": tr.ego_speed_mps,
                    "target_x_m": mid[0],
                    "target_y_m": mid[1],
                    "target_speed_mps": tr.target_speed_mps,
                    "cam_x_m": C[0],
                    "cam_y_m": C[1],
                    "cam_z_m": C[2],
                    "lamp_left_x_m": L[0, 0],
                    "lamp_left_y_m": L[0, 1],
                    "lamp_left_z_m": L[0, 2],
                    "lamp_right_x_m": L[1, 0],
                    "lamp_right_y_m": L[1, 1],
                    "lamp_right_z_m": L[1, 2],
                    "rel_x_m": mid[0] - C[0],
                    "rel_y_m": mid[1] - C[1],
                    "rel_z_m": mid[2] - C[2],
                }
            )
            ids.append(fid)
    write_logs(out / "logs.csv", logs)
    write_truth(out / "truth.csv", truth)
    info = {
        "schema": "v2v-dataset/1",
        "name": name,
        "lamps": {
            "separation_m": setup.separation_m,
            "diameter_m": setup.diameter_m,
            "height_m": setup.lamp_height_m,
        },
        "config": {"synthetic": {k: getattr(setup, k) for k in setup.__dataclass_fields__}},
        "frame_ids": ids,
    }
    write_text_atomic(out / "dataset.json", json.dumps(info, indent=1))
    return ids


def with_(setup: SynthSetup, **kw) -> SynthSetup:
    return replace(setup, **kw)
