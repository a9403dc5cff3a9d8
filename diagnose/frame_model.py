"""What the estimator believes about every frame (FrameModel), and the truth seen through it.

A model = a list of effects (effects.base) with parameter values; each effect's model hook
edits the FrameModel (claimed time, row timing, camera pose, target motion, lens, flux gain,
PSF, emission, pixel noise) before diagnose.predict predicts what the frames should show and
what the estimator makes of them. world_state: the truth trajectories (truth.json) seen
through that model at any vehicle-clock instants.

Frames and units: scenes.coordinates (world x forward, y left, z up; camera OpenCV; pixels with
the origin at the top-left pixel corner). Times: seconds on the vehicle clock unless "log".
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Callable, NamedTuple

import numpy as np

from scenes.config import TIMESTAMP_REFS
from scenes.coordinates import R_world_camera
from scenes.shutter import row_start_at
from scenes.track import motion_x

from .data import Observations


def no_distortion(x, y):
    """A pinhole's distort and undistort: normalised coordinates unchanged."""
    return x, y


@dataclass
class FrameModel:
    """What the estimator believes about every frame: a few quantities that effects' model hooks
    (effects.base.Effect.model) change or wrap, composing in the order the effects are listed.
    Per-frame arrays are (N,); the callables take arrays whose first axis is the frame (N, ...).

    claimed time   t_claim_s: the vehicle-clock instant each frame timestamp names, s
    row timing     line_time_s, exposure_s (s) and row_start(v) -> exposure start of the row at
                   image coordinate v, s relative to the frame instant (declared_row_start)
    camera pose    yaw/pitch/roll_deg (the IMU's), pitch_offsets_deg: callables t -> extra
                   pitch (deg) at vehicle-clock times t; v_ego_mps: the ego's believed speed
    target motion  target_motion(traj, t, t0_s) -> (x m, vx m/s) along the road (scenes.track)
    target lamps   lamp_offsets_m: the lamps' offsets in the target frame (2, 3) m, or per
                   frame (N, 2, 3) where tracks follow different targets, where they are and
                   what the estimator solves with; None: the declared (lamp_offsets)
    projection     distort(x, y) / undistort(xd, yd) on normalised pinhole coordinates
    flux gain      flux_gain(u, v) -> relative illumination at image points (px)
    PSF variance   psf_var_px2: per-axis variance a blur adds to the lamps' second moments, px^2
    emission       lit_window(t_start, exposure) -> (gain, mean lit instant after t_start) of a
                   row's exposure window (scenes.emission), None for steady lamps
    extra noise    pixel_stats(level, exposure) -> a stored pixel's (mean, sd), None: noise-free
    pixel format   pixels: the header fields (frames.response.PixelFormat: pixel_response,
                   cfa_pattern, site_gains) the model believes instead of the declared ones;
                   {} (default): as declared. Not a prediction: diagnose.problem re-measures
                   the frame files under it (a tone curve or mosaic acts on every pixel)
    obs gives the context an effect may need (intrinsics K, image size W x H, declared timing).
    """

    obs: Observations
    t_claim_s: np.ndarray
    line_time_s: np.ndarray
    readout_s: np.ndarray  # declared readout (a read-only reference for effects)
    exposure_s: np.ndarray
    yaw_deg: np.ndarray
    pitch_deg: np.ndarray
    roll_deg: np.ndarray
    v_ego_mps: np.ndarray
    row_start: Callable = None
    pitch_offsets_deg: list = field(default_factory=list)
    target_motion: Callable = None
    distort: Callable = no_distortion
    undistort: Callable = no_distortion
    flux_gain: Callable = None
    psf_var_px2: float = 0.0
    lit_window: Callable | None = None
    pixel_stats: Callable | None = None
    lamp_offsets_m: np.ndarray | None = None
    pixels: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.row_start is None:
            self.row_start = self.declared_row_start
        if self.target_motion is None:
            self.target_motion = lambda traj, t, t0_s: motion_x(traj, t)
        if self.flux_gain is None:
            self.flux_gain = lambda u, v: np.ones(np.shape(u))

    def declared_row_start(self, v_px, reversed_order: bool = False) -> np.ndarray:
        """Exposure start (s, relative to the frame instant) of the row at continuous image
        coordinate v (row i covers [i, i+1)), v (N, ...): the header's readout order (or the
        opposite one), this model's line time, the timestamp reference placed with the
        declared exposure (scenes.shutter.row_start_at)."""
        obs = self.obs
        v = np.asarray(v_px, dtype=float)
        ex = (slice(None),) + (None,) * (v.ndim - 1)
        ref = np.asarray(TIMESTAMP_REFS)[obs.ts_ref][ex]
        down = obs.down[ex] != reversed_order
        return row_start_at(v - 0.5, obs.H, self.line_time_s[ex], obs.exposure_s[ex], down, ref)


def frame_model(obs: Observations, effects=()) -> FrameModel:
    fm = FrameModel(
        obs=obs,
        t_claim_s=obs.t_log_s.copy(),
        line_time_s=obs.line_time_s.copy(),
        readout_s=obs.readout_s.copy(),
        exposure_s=obs.exposure_s.copy(),
        yaw_deg=obs.att_deg[:, 0].copy(),
        pitch_deg=obs.att_deg[:, 1].copy(),
        roll_deg=obs.att_deg[:, 2].copy(),
        v_ego_mps=obs.v_meas_mps.copy(),
    )
    if getattr(obs, "codec", ""):  # a declared codec widens the lamps, adds pixel spread
        from .codec import codec_model

        codec_model(obs, fm)
    for e in effects:
        e.model(fm)
    return fm


def row_start(obs: Observations, fm: FrameModel, v_px) -> np.ndarray:
    """Believed exposure start (s, relative to the frame instant) of the row at image
    coordinate v (N, ...)."""
    return fm.row_start(np.asarray(v_px, dtype=float))


class FrameTrajectories(NamedTuple):
    """One vehicle's trajectory (scenes.config.TrajectoryConfig's fields) for every frame, each
    field a (N, 1, ...) array that broadcasts against times (N, ...): scenes.track's kinematics
    take it in place of one TrajectoryConfig, so all frames move in one vectorised call."""

    start_x_m: np.ndarray
    lateral_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray


# Each tracks list's fields as arrays (per_track), by the list's identity: world_state runs about
# ten times an evaluation, and reading the fields off every track in Python each time cost a
# per-frame constant (issue 28). The lists are held (so an id stays its own) and never edited in
# place (diagnose.nuisance sets a new list).
_PER_TRACK: dict = {}
_PER_TRACK_SIZE = 16
_PER_TRACK_LOCK = threading.Lock()  # (evaluations may run in threads: diagnose._numeric.jacobian)


def per_track(tracks: list) -> dict:
    """{(kind, field): (n_tracks,) array} of the trajectories' fields (kind "ego" / "target",
    field of FrameTrajectories) and {"t0_s": (n_tracks,)}, s; cached by the list's identity."""
    with _PER_TRACK_LOCK:
        hit = _PER_TRACK.get(id(tracks))
    if hit is not None and hit[0] is tracks:
        return hit[1]
    out = {
        (kind, k): np.array([tr[kind][k] for tr in tracks], dtype=float)
        for kind in ("ego", "target")
        for k in FrameTrajectories._fields
    }
    out["t0_s"] = np.array([tr["t0_s"] for tr in tracks], dtype=float)
    with _PER_TRACK_LOCK:
        if len(_PER_TRACK) >= _PER_TRACK_SIZE:
            _PER_TRACK.pop(next(iter(_PER_TRACK)))
        _PER_TRACK[id(tracks)] = (tracks, out)
    return out


def frame_trajectories(obs: Observations, kind: str, ndim: int) -> FrameTrajectories:
    """The `kind` ("ego" or "target") trajectory of each frame's track, shaped (N,) + (1,) *
    (ndim - 1) to broadcast against times of ndim dimensions."""
    ex = (slice(None),) + (None,) * (ndim - 1)
    arrays = per_track(obs.tracks)
    return FrameTrajectories(
        **{k: arrays[kind, k][obs.track][ex] for k in FrameTrajectories._fields}
    )


def lamp_offsets(obs: Observations, fm: FrameModel) -> np.ndarray:
    """The lamp offsets the model believes, (2, 3) or per frame (N, 2, 3) m in the target frame:
    fm.lamp_offsets_m (a fitted lamp geometry), else the declared ones (per frame where tracks
    follow different targets: obs.frame_lamp_offsets)."""
    if fm.lamp_offsets_m is not None:
        return np.asarray(fm.lamp_offsets_m)
    per_frame = getattr(obs, "frame_lamp_offsets", None)
    return obs.lamp_offsets if per_frame is None else per_frame


def world_state(obs: Observations, fm: FrameModel, t):
    """Truth seen through the model at vehicle-clock times t (N, ...): camera centre (.., 3),
    lamp centres (.., 2, 3), target speed (..) and ego speed (..)."""
    t = np.asarray(t, dtype=float)
    ego, tgt = frame_trajectories(obs, "ego", t.ndim), frame_trajectories(obs, "target", t.ndim)
    t0 = per_track(obs.tracks)["t0_s"][obs.track][(slice(None),) + (None,) * (t.ndim - 1)]
    cam = obs.cfg.camera
    mount = np.array([cam.mount_forward_m, cam.mount_left_m, cam.mount_height_m])
    ex, ve = motion_x(ego, t)
    tx, vt = fm.target_motion(tgt, t, t0)
    zero = np.zeros_like(t)
    C = np.stack([ex, ego.lateral_m + zero, zero], -1) + mount
    T = np.stack([tx, tgt.lateral_m + zero, zero], -1)
    lamps = lamp_offsets(obs, fm)
    if lamps.ndim == 3:  # (N, 2, 3): a frame's own, against times (N, ...)
        lamps = lamps[(slice(None),) + (None,) * (t.ndim - 1)]
    L = T[..., None, :] + lamps
    return C, L, np.broadcast_to(vt, t.shape), np.broadcast_to(ve, t.shape)


# The last fixed attitudes made (angles, R_world_cam): attitudes' cache across FrameModels.
_LAST_ATTITUDES = None


def attitudes(fm: FrameModel, t_lamp=None) -> np.ndarray:
    """R_world_cam per frame (N, 3, 3), or per frame and lamp (N, 2, 3, 3) when pitch varies."""
    global _LAST_ATTITUDES
    if t_lamp is None or not fm.pitch_offsets_deg:
        # (the same matrices for every instant of a prediction: made once per set of angles;
        # callers do not write into them)
        # (and across evaluations: each builds its own FrameModel, most with the logged
        # attitudes; compared by value, so a model that changes the angles gets its own)
        angles = (fm.yaw_deg, fm.pitch_deg, fm.roll_deg)
        for hit in (getattr(fm, "_fixed_attitudes", None), _LAST_ATTITUDES):
            if hit is not None and all(np.array_equal(a, b) for a, b in zip(hit[0], angles)):
                break
        else:
            hit = (tuple(np.array(a, copy=True) for a in angles), R_world_camera(*angles))
        fm._fixed_attitudes = _LAST_ATTITUDES = hit
        return hit[1]
    extra = sum(f(t_lamp) for f in fm.pitch_offsets_deg)
    return R_world_camera(fm.yaw_deg[:, None], fm.pitch_deg[:, None] + extra, fm.roll_deg[:, None])
