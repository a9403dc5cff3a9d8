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
    t_true_s: float  # true time of the instant the frame timestamp names
    row_start_s: np.ndarray  # (H,) rendered exposure start per image row, rel. to t_true_s
    cam_pos_target: np.ndarray  # (H, 3) camera centre in the target frame at row start, m
    cam_vel_target: np.ndarray  # (H, 3) its rate of change, m/s
    R_target_cam: np.ndarray  # (H, 3, 3) camera attitude per row (target axes = world axes)
    R_rate: np.ndarray  # (H, 3, 3) d/dt of R_target_cam, 1/s (first order in time)
    exposure_s: float
    seed: int  # per-frame Monte Carlo seed

    def with_(self, **kw) -> "FramePlan":
        return replace(self, **kw)

    def retimed(self, row_start_s: np.ndarray) -> "FramePlan":
        """The same motion with rows exposed at other start times (s, rel. to t_true_s): each
        row's camera pose moves along its rates by the change (first order in time)."""
        dt = (row_start_s - self.row_start_s)[:, None]
        return replace(
            self,
            row_start_s=row_start_s,
            cam_pos_target=self.cam_pos_target + self.cam_vel_target * dt,
            R_target_cam=self.R_target_cam + self.R_rate * dt[:, :, None],
        )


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
    return FramePlan(
        frame=frame,
        t_true_s=frame.t_frame_s,
        row_start_s=starts,
        cam_pos_target=C - T,
        cam_vel_target=Cv - Tv,
        R_target_cam=R,
        R_rate=np.zeros_like(R),
        exposure_s=cfg.shutter.exposure_s,
        seed=frame_seed(cfg.render.seed, frame.frame_id),
    )


Box = tuple[int, int, int, int]  # (col0, row0, col1, row1), end-exclusive, full-frame px

# Seed stride between a frame's render passes: odd, so k * stride differs mod 2**32 for every
# k < 2**32 (the frame's passes never share a seed, hence never a sample sequence).
_PASS_SEED_STRIDE = 0x9E3779B9


def pass_seed(frame_seed: int, k: int) -> int:
    """The 32-bit Mitsuba seed of a frame's k-th render pass (0: the full frame; 1, 2, ...:
    the lamp windows in render order). Distinct for every k of one frame."""
    return (frame_seed + k * _PASS_SEED_STRIDE) & 0xFFFFFFFF


def lamp_boxes(cfg: DatasetConfig, plan: FramePlan) -> list[Box | None]:
    """Per lamp (LAMP_SIDES order) the box of the pixels it can touch, from each row's own
    camera pose at the start and end of its exposure (the motion is linear in between), clipped
    to the image; None for a lamp that touches no pixel of it (e.g. out of the side of the frame).
    Rows count as touched within the lamp's image radius + 1 px of its centre."""
    lamps = lamp_offsets_target(cfg)  # (2, 3)
    return light_boxes(cfg, plan, lamps, np.full(len(lamps), cfg.lamps.diameter_m / 2.0))


def light_boxes(
    cfg: DatasetConfig, plan: FramePlan, centres_m: np.ndarray, radii_m: np.ndarray
) -> list[Box | None]:
    """lamp_boxes for any round lights: centres_m (N, 3) in the frame of reference the plan's
    camera rows are in (plan_in_frame), radii_m (N,); a light behind the camera touches none."""
    fx, fy = cfg.camera.focal_px
    cx, cy = cfg.camera.principal_point_px
    W, H = cfg.camera.width_px, cfg.camera.height_px
    lamps = np.asarray(centres_m, dtype=float)
    r = np.asarray(radii_m, dtype=float)[None, :]
    rows = np.arange(H) + 0.5
    lo_u = np.full(len(lamps), np.inf)
    hi_u, lo_v, hi_v = -lo_u, lo_u.copy(), -lo_u
    for dt in (0.0, plan.exposure_s):
        C = plan.cam_pos_target + plan.cam_vel_target * dt  # (H, 3)
        R = plan.R_target_cam + plan.R_rate * dt
        Pc = np.einsum("hji,hlj->hli", R, lamps[None, :, :] - C[:, None, :])  # (H, N, 3)
        ahead = Pc[..., 2] > 1e-6
        z = np.maximum(Pc[..., 2], 1e-6)
        u = fx * Pc[..., 0] / z + cx  # (H, N) px
        v = fy * Pc[..., 1] / z + cy
        rad = max(fx, fy) * r / z
        hit = (np.abs(v - rows[:, None]) <= rad + 1.0) & ahead  # (H, N): rows that cross a lamp
        for k in range(len(lamps)):
            h = hit[:, k]
            if h.any():
                lo_u[k] = min(lo_u[k], float((u[h, k] - rad[h, k]).min()))
                hi_u[k] = max(hi_u[k], float((u[h, k] + rad[h, k]).max()))
                ih = np.nonzero(h)[0]
                lo_v[k], hi_v[k] = min(lo_v[k], float(ih.min())), max(hi_v[k], float(ih.max() + 1))
    boxes: list[Box | None] = []
    for k in range(len(lamps)):
        if not np.isfinite(lo_u[k]):
            boxes.append(None)
            continue
        c0, c1 = max(int(np.floor(lo_u[k])), 0), min(int(np.ceil(hi_u[k])), W)
        r0, r1 = max(int(np.floor(lo_v[k])), 0), min(int(np.ceil(hi_v[k])), H)
        boxes.append((c0, r0, c1, r1) if c1 > c0 and r1 > r0 else None)
    return boxes


def plan_in_frame(plan: FramePlan, shift_m: np.ndarray, shift_mps: np.ndarray) -> FramePlan:
    """The plan's camera rows in another frame of reference (same axes): cam_pos_target and
    cam_vel_target become the camera's position and velocity relative to that frame's origin,
    given shift_m (H, 3) = target origin - that origin at each row's start, and its rate
    shift_mps (H, 3). The names keep "target"; the rows now hold the other frame."""
    return plan.with_(
        cam_pos_target=plan.cam_pos_target + shift_m,
        cam_vel_target=plan.cam_vel_target + shift_mps,
    )


def window_size(cfg: DatasetConfig, boxes: list[Box | None]) -> tuple[int, int]:
    """One (width, height) for every lamp window of a dataset (lamp_boxes of all its frames, any
    lamp), so that one compiled kernel serves them all: the largest box plus
    render.lamp_window_margin_px on each side, at most the image. Not rounded up: the size is
    fixed per dataset anyway, and rounding to 16 px made a 23 px window 32 px (1.9x its area)."""
    m = cfg.render.lamp_window_margin_px
    W, H = cfg.camera.width_px, cfg.camera.height_px
    boxes = [b for b in boxes if b is not None]
    w = max((c1 - c0 for c0, _, c1, _ in boxes), default=0) + 2 * m
    h = max((r1 - r0 for _, r0, _, r1 in boxes), default=0) + 2 * m
    return int(min(W, max(w, 1))), int(min(H, max(h, 1)))


def _axis_starts(b0: int, b1: int, size: int, n_px: int) -> list[int]:
    """Starts of windows of `size` px covering [b0, b1) on an axis of n_px, inside [0, n_px):
    one centred window when it fits, else side by side (the last flush with b1)."""
    if b1 - b0 <= size:
        return [min(max(int(round((b0 + b1) / 2 - size / 2)), 0), n_px - size)]
    starts = list(range(b0, b1 - size, size)) + [b1 - size]
    return [min(max(s, 0), n_px - size) for s in starts]


def place_windows(cfg: DatasetConfig, box: Box, size: tuple[int, int]) -> list[tuple[int, int]]:
    """Top-left (col, row) of the windows of `size` that cover `box` (clipped to the image) and
    its margin, kept inside the image: one window centred on it for every frame of the dataset
    (window_size is their largest box plus margins); several side by side only for a box larger
    than that (a frame at another instant, e.g. one diagnose renders), so a lamp is never cut."""
    W, H = cfg.camera.width_px, cfg.camera.height_px
    m = cfg.render.lamp_window_margin_px
    c0, r0, c1, r1 = box
    c0, r0, c1, r1 = max(c0 - m, 0), max(r0 - m, 0), min(c1 + m, W), min(r1 + m, H)
    w, h = size
    return [(col, row) for row in _axis_starts(r0, r1, h, H) for col in _axis_starts(c0, c1, w, W)]
