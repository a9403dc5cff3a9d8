"""Per-frame render plan: what every image row sees and when, as plain numpy arrays.

The scene is rendered in the *target* frame: the target vehicle (lamps, body) is fixed there
and only the camera moves. That is exact for everything fixed to the target and for the
uniform, infinite road plane and sky (they look the same from any point displaced along the
road). Each image row gets the camera pose at its own rendered start time
(scenes.shutter.rendered_row_start_s), plus the pose's rate of change so that samples spread
over the row's exposure window see the motion (exposure motion blur).
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, replace

import numpy as np

from scenes.config import DatasetConfig, TrackConfig
from scenes.shutter import rendered_row_start_s
from scenes.track import FrameRef, R_world_cam, camera_centre, lamp_offsets_target, vehicle_origin


@dataclass(frozen=True)
class FramePlan:
    frame: FrameRef
    t_true_s: float                 # true time of the instant the frame timestamp names
    row_start_s: np.ndarray         # (H,) rendered exposure start per image row, rel. to t_true_s
    cam_pos_target: np.ndarray      # (H, 3) camera centre in the target frame at row start, m
    cam_vel_target: np.ndarray      # (H, 3) its rate of change, m/s
    R_target_cam: np.ndarray        # (H, 3, 3) camera attitude per row (target axes = world axes)
    R_rate: np.ndarray              # (H, 3, 3) d/dt of R_target_cam, 1/s (first order in time)
    exposure_s: float
    seed: int                       # per-frame Monte Carlo seed

    def with_(self, **kw) -> "FramePlan":
        return replace(self, **kw)

    def retimed(self, row_start_s: np.ndarray) -> "FramePlan":
        """The same motion with rows exposed at other start times (s, rel. to t_true_s): each
        row's camera pose moves along its rates by the change (first order in time)."""
        dt = (row_start_s - self.row_start_s)[:, None]
        return replace(self, row_start_s=row_start_s,
                       cam_pos_target=self.cam_pos_target + self.cam_vel_target * dt,
                       R_target_cam=self.R_target_cam + self.R_rate * dt[:, :, None])


def frame_seed(dataset_seed: int, frame_id: str) -> int:
    """A 31-bit seed from the dataset seed and the frame id: independent of rendering order."""
    h = hashlib.sha256(f"{dataset_seed}:{frame_id}".encode()).digest()
    return int.from_bytes(h[:4], "little") & 0x7FFFFFFF


def plan_frame(cfg: DatasetConfig, track: TrackConfig, frame: FrameRef) -> FramePlan:
    H = cfg.camera.height_px
    starts = rendered_row_start_s(cfg.shutter, H)
    t = frame.t_frame_s + starts
    C, Cv = camera_centre(cfg, track, t)
    T, Tv = vehicle_origin(track.target, t)
    R = np.broadcast_to(R_world_cam(cfg), (H, 3, 3)).copy()
    return FramePlan(frame=frame, t_true_s=frame.t_frame_s, row_start_s=starts,
                     cam_pos_target=C - T, cam_vel_target=Cv - Tv, R_target_cam=R,
                     R_rate=np.zeros_like(R), exposure_s=cfg.shutter.exposure_s,
                     seed=frame_seed(cfg.render.seed, frame.frame_id))


def lamp_rows_cols(cfg: DatasetConfig, plan: FramePlan) -> tuple[int, int, int, int]:
    """Bounding box (col0, row0, col1, row1), end-exclusive, of the pixels the lamps can touch,
    from each row's own camera pose at the start and end of its exposure. Not clipped."""
    fx, fy = cfg.camera.focal_px
    cx, cy = cfg.camera.principal_point_px
    lamps = lamp_offsets_target(cfg)                       # (2, 3)
    r = cfg.lamps.diameter_m / 2.0
    rows = np.arange(cfg.camera.height_px) + 0.5
    lo_u, hi_u, lo_v, hi_v = np.inf, -np.inf, np.inf, -np.inf
    for dt in (0.0, plan.exposure_s):
        C = plan.cam_pos_target + plan.cam_vel_target * dt      # (H, 3)
        R = plan.R_target_cam + plan.R_rate * dt
        Pc = np.einsum("hji,hlj->hli", R, lamps[None, :, :] - C[:, None, :])  # (H, 2, 3)
        z = np.maximum(Pc[..., 2], 1e-6)
        u = fx * Pc[..., 0] / z + cx
        v = fy * Pc[..., 1] / z + cy
        rad = max(fx, fy) * r / z
        hit = np.abs(v - rows[:, None]) <= rad + 1.0            # rows that cross a lamp
        if hit.any():
            lo_u = min(lo_u, float((u - rad)[hit].min()))
            hi_u = max(hi_u, float((u + rad)[hit].max()))
            ih = np.nonzero(hit.any(axis=1))[0]
            lo_v, hi_v = min(lo_v, float(ih.min())), max(hi_v, float(ih.max() + 1))
    if not np.isfinite(lo_u):
        return (0, 0, 0, 0)
    return (int(np.floor(lo_u)), int(np.floor(lo_v)), int(np.ceil(hi_u)), int(np.ceil(hi_v)))


def window_size(cfg: DatasetConfig, boxes: list[tuple[int, int, int, int]]) -> tuple[int, int]:
    """One (width, height) for the high-spp lamp window of every frame of a dataset, so that
    one compiled kernel serves them all: the largest box plus margins, rounded up to 16 px."""
    m = cfg.render.lamp_window_margin_px
    W, H = cfg.camera.width_px, cfg.camera.height_px
    w = max((c1 - c0 for c0, _, c1, _ in boxes), default=0) + 2 * m
    h = max((r1 - r0 for _, r0, _, r1 in boxes), default=0) + 2 * m
    rnd = lambda x, lim: int(min(lim, -(-max(x, 16) // 16) * 16))
    return rnd(w, W), rnd(h, H)


def place_window(cfg: DatasetConfig, box, size) -> tuple[int, int]:
    """Top-left (col, row) of a window of `size` centred on `box`, kept inside the image."""
    W, H = cfg.camera.width_px, cfg.camera.height_px
    c0, r0, c1, r1 = box
    w, h = size
    col = int(round((c0 + c1) / 2 - w / 2))
    row = int(round((r0 + r1) / 2 - h / 2))
    return min(max(col, 0), W - w), min(max(row, 0), H - h)
