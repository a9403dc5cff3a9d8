"""Vehicle kinematics, frame schedule and ground truth, in the world frame (scenes.coordinates).

Everything is a pure function of the config and time. Times are seconds on the true clock.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import camera as camera_model
from .config import ConfigError, DatasetConfig, TrackConfig, TrajectoryConfig
from .coordinates import R_world_camera
from .shutter import exact_row_start_s


def motion_x(traj: TrajectoryConfig, t) -> tuple[np.ndarray, np.ndarray]:
    """(x_m, vx_mps) at times t (array-like, s); a braking vehicle stops and stays stopped."""
    t = np.asarray(t, dtype=np.float64)
    v0, a = traj.speed_mps, traj.accel_mps2
    if a < 0 and v0 > 0:
        t_stop = v0 / -a
        tt = np.minimum(t, t_stop)
    elif a < 0:
        tt = np.zeros_like(t)  # already stopped
    else:
        tt = t
    x = traj.start_x_m + v0 * tt + 0.5 * a * tt**2
    return x, v0 + a * tt  # zero once stopped, since tt stops at t_stop


def vehicle_origin(traj: TrajectoryConfig, t) -> tuple[np.ndarray, np.ndarray]:
    """Vehicle reference point and velocity in W: ((..., 3) m, (..., 3) m/s)."""
    x, vx = motion_x(traj, t)
    zeros = np.zeros_like(x)
    pos = np.stack([x, zeros + traj.lateral_m, zeros], axis=-1)
    vel = np.stack([vx, zeros, zeros], axis=-1)
    return pos, vel


def camera_centre(cfg: DatasetConfig, track: TrackConfig, t) -> tuple[np.ndarray, np.ndarray]:
    """Camera optical centre and velocity in W at times t."""
    pos, vel = vehicle_origin(track.ego, t)
    c = cfg.camera
    return pos + np.array([c.mount_forward_m, c.mount_left_m, c.mount_height_m]), vel


def R_world_cam(cfg: DatasetConfig) -> np.ndarray:
    c = cfg.camera
    return R_world_camera(c.yaw_deg, c.pitch_deg, c.roll_deg)


def lamp_offsets_target(cfg: DatasetConfig) -> np.ndarray:
    """Lamp centres in the target frame, (2, 3): row 0 left (+y), row 1 right."""
    s, h = cfg.lamps.separation_m / 2.0, cfg.lamps.height_m
    return np.array([[0.0, s, h], [0.0, -s, h]])


def lamp_centres(cfg: DatasetConfig, track: TrackConfig, t) -> np.ndarray:
    """Lamp centres in W at times t, (..., 2, 3)."""
    pos, _ = vehicle_origin(track.target, t)
    return pos[..., None, :] + lamp_offsets_target(cfg)


@dataclass(frozen=True)
class FrameRef:
    """One frame of the dataset: its id, track and index, and true timestamp t_frame_s."""
    frame_id: str
    track: int
    index: int
    t_frame_s: float


def frame_id(track: int, index: int) -> str:
    return f"t{track:03d}_f{index:05d}"


def frame_schedule(cfg: DatasetConfig) -> list[FrameRef]:
    """Every frame of every track, in order; track n's frame k is at t0 + k / frame_rate."""
    out = []
    period = cfg.shutter.frame_period_s
    for ti, tr in enumerate(cfg.expanded_tracks()):
        for k in range(tr.n_frames):
            out.append(FrameRef(frame_id(ti, k), ti, k, tr.t0_s + k * period))
    return out


def project_lamps_at(cfg: DatasetConfig, track: TrackConfig, t) -> tuple[np.ndarray, np.ndarray]:
    """Image coordinates (..., 2 lamps, 2) and depths (..., 2) of the lamp centres, everything
    seen at the same instants t (a global-shutter view at each t)."""
    C, _ = camera_centre(cfg, track, t)
    P = lamp_centres(cfg, track, t)
    return camera_model.project(P, C[..., None, :], R_world_cam(cfg), cfg.camera)


def check_geometry(cfg: DatasetConfig) -> None:
    """Raise ConfigError if a lamp is behind the camera or leaves the image in any frame."""
    W, H = cfg.camera.width_px, cfg.camera.height_px
    tracks = cfg.expanded_tracks()
    starts = exact_row_start_s(cfg.shutter, H)
    offsets = np.array([starts.min(), starts.max() + cfg.shutter.exposure_s])
    for f in frame_schedule(cfg):
        tr = tracks[f.track]
        uv, z = project_lamps_at(cfg, tr, f.t_frame_s + offsets)
        where = f"frame {f.frame_id} (track {f.track}, t = {f.t_frame_s:.4f} s)"
        if np.any(z <= 0.05):
            raise ConfigError(f"{where}: a lamp is {z.min():.3f} m from the camera plane, behind "
                              "or at the camera; expected the target ahead (tracks[].target.start_x_m)")
        fx = cfg.camera.focal_px[0]
        r_px = fx * cfg.lamps.diameter_m / 2.0 / z
        lo = (uv - r_px[..., None]).min(axis=(0, 1))
        hi = (uv + r_px[..., None]).max(axis=(0, 1))
        if lo[0] < 0 or lo[1] < 0 or hi[0] > W or hi[1] > H:
            raise ConfigError(f"{where}: the lamps span u {lo[0]:.1f}..{hi[0]:.1f}, v {lo[1]:.1f}.."
                              f"{hi[1]:.1f} px, outside the {W} x {H} image; expected them in view "
                              "(check the gap, lateral offset and camera attitude)")
