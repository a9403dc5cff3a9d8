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
from .targets_config import lamps_of


def kinematics_x(x0_m, v0_mps, accel_mps2, tau_s) -> tuple[np.ndarray, np.ndarray]:
    """Position (m) and speed (m/s) along the road tau_s seconds after the state (x0_m, v0_mps)
    under a constant acceleration accel_mps2. Vehicles drive forward: one braking (a < 0) stops
    at v = 0 and stays stopped, one already at rest with a < 0 stays put. The project's one
    kinematics formula: render, truth and the diagnosed model all go through it."""
    tau = np.asarray(tau_s, dtype=np.float64)
    v0, a = np.asarray(v0_mps, dtype=np.float64), np.asarray(accel_mps2, dtype=np.float64)
    t_stop = np.maximum(v0, 0.0) / np.maximum(-a, 1e-300)
    tt = np.where(a < 0, np.minimum(tau, t_stop), tau)
    return x0_m + v0 * tt + 0.5 * a * tt**2, v0 + a * tt  # v = 0 once stopped


def motion_x(traj: TrajectoryConfig, t) -> tuple[np.ndarray, np.ndarray]:
    """(x_m, vx_mps) at times t (array-like, s); a braking vehicle stops and stays stopped."""
    return kinematics_x(traj.start_x_m, traj.speed_mps, traj.accel_mps2, t)


def motion_x_accelerated(
    traj: TrajectoryConfig, t, t0_s: float, extra_accel_mps2
) -> tuple[np.ndarray, np.ndarray]:
    """(x_m, vx_mps) at times t of a vehicle that follows traj until t0_s and from then on
    accelerates by extra_accel_mps2 more (braking to a stop, never reversing): what a target
    that brakes or accelerates from the start of its track (t0_s) really does."""
    t = np.asarray(t, dtype=np.float64)
    x0, v0 = motion_x(traj, t0_s)
    x1, v1 = kinematics_x(x0, v0, traj.accel_mps2 + extra_accel_mps2, t - t0_s)
    xb, vb = motion_x(traj, t)
    after = t > t0_s
    return np.where(after, x1, xb), np.where(after, v1, vb)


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


# The lamps' names in the order of lamp_offsets_target, and of every per-lamp list and column.
LAMP_SIDES = ("left", "right")


def lamp_offsets_target(cfg: DatasetConfig, track: TrackConfig | None = None) -> np.ndarray:
    """Lamp centres in the target frame, (2, 3) m: row 0 left (+y), row 1 right (LAMP_SIDES);
    of the track's target vehicle (its target_name among cfg.targets), cfg.lamps' without one."""
    lamps = cfg.lamps if track is None else lamps_of(cfg, track.target_name)
    s, h = lamps.separation_m / 2.0, lamps.height_m
    return np.array([[0.0, s, h], [0.0, -s, h]])


def lamp_centres(cfg: DatasetConfig, track: TrackConfig, t) -> np.ndarray:
    """Lamp centres in W at times t, (..., 2, 3), of the track's target vehicle."""
    pos, _ = vehicle_origin(track.target, t)
    return pos[..., None, :] + lamp_offsets_target(cfg, track)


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
            raise ConfigError(
                f"{where}: a lamp is {z.min():.3f} m from the camera plane, behind "
                "or at the camera; expected the target ahead (tracks[].target.start_x_m)"
            )
        fx = cfg.camera.focal_px[0]
        r_px = fx * cfg.lamps.diameter_m / 2.0 / z
        lo = (uv - r_px[..., None]).min(axis=(0, 1))
        hi = (uv + r_px[..., None]).max(axis=(0, 1))
        if lo[0] < 0 or lo[1] < 0 or hi[0] > W or hi[1] > H:
            raise ConfigError(
                f"{where}: the lamps span u {lo[0]:.1f}..{hi[0]:.1f}, v {lo[1]:.1f}.."
                f"{hi[1]:.1f} px, outside the {W} x {H} image; expected them in view "
                "(check the gap, lateral offset and camera attitude)"
            )
