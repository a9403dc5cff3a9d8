"""Sensor logs, ground truth and frame headers for a dataset: pure functions of the config."""

from __future__ import annotations

import hashlib
import importlib.metadata as md
import json

import numpy as np

from frames.header import FrameMeta
from scenes.config import DatasetConfig
from scenes.coordinates import attitude_from_R
from scenes.other_lights import other_lights, vehicle_trajectory
from scenes.shutter import line_time_s
from scenes.targets_config import lamps_of
from scenes.track import (
    LAMP_SIDES,
    FrameRef,
    R_world_cam,
    camera_centre,
    lamp_centres,
    lamp_offsets_target,
    motion_x,
)


def config_sha256(cfg: DatasetConfig) -> str:
    return hashlib.sha256(json.dumps(cfg.to_dict(), sort_keys=True).encode()).hexdigest()


def software_versions() -> dict:
    out = {}
    for pkg in ("mitsuba", "drjit", "numpy", "OpenEXR", "opencv-python-headless", "trimesh"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "absent"
    return out


def truth_row(cfg: DatasetConfig, f: FrameRef, effects=()) -> dict:
    tr = cfg.expanded_tracks()[f.track]
    t = f.t_frame_s
    ex, ev = motion_x(tr.ego, t)
    tx, tv = motion_x(tr.target, t)
    C, _ = camera_centre(cfg, tr, t)
    L = lamp_centres(cfg, tr, t)
    rel = L.mean(axis=0) - C
    row = {
        "frame_id": f.frame_id,
        "track": f.track,
        "frame_index": f.index,
        "t_true_s": t,
        "ego_x_m": float(ex),
        "ego_y_m": tr.ego.lateral_m,
        "ego_speed_mps": float(ev),
        "target_x_m": float(tx),
        "target_y_m": tr.target.lateral_m,
        "target_speed_mps": float(tv),
        "cam_x_m": C[0],
        "cam_y_m": C[1],
        "cam_z_m": C[2],
        "rel_x_m": rel[0],
        "rel_y_m": rel[1],
        "rel_z_m": rel[2],
    }
    for side, p in zip(LAMP_SIDES, L):
        for k, axis in enumerate("xyz"):
            row[f"lamp_{side}_{axis}_m"] = p[k]
    row = {k: (float(v) if isinstance(v, (np.floating, float)) else v) for k, v in row.items()}
    for e in effects:
        row = e.truth(cfg, f, row)
    return row


def log_row(cfg: DatasetConfig, f: FrameRef, effects=()) -> dict:
    """What the estimating vehicle records for a frame; effects may corrupt it (bias, offsets)."""
    tr = cfg.expanded_tracks()[f.track]
    _, ev = motion_x(tr.ego, f.t_frame_s)
    yaw, pitch, roll = attitude_from_R(R_world_cam(cfg))
    row = {
        "frame_id": f.frame_id,
        "t_frame_s": f.t_frame_s,
        "speedometer_mps": float(ev),
        "imu_yaw_deg": yaw,
        "imu_pitch_deg": pitch,
        "imu_roll_deg": roll,
        "track": f.track,
        "frame_index": f.index,
    }
    for e in effects:
        row = e.logs(cfg, f, row)
    return row


def other_lights_truth(cfg: DatasetConfig) -> dict:
    """truth.json's "other_lights": every light beside the target's lamps (scenes.other_lights:
    name, kind, frame of reference, shape, centre in that frame, radius, radiance) and, per
    track, the other vehicles' trajectories in W, so that a test knows where each one is."""
    return {
        "lights": [dict(vars(lt)) for lt in other_lights(cfg)],
        "vehicle_tracks": [
            [vars(vehicle_trajectory(cfg, t, k)) for k in range(len(cfg.other_lights.vehicles))]
            for t in cfg.expanded_tracks()
        ],
        "wet_road_reflection": cfg.other_lights.wet_road_reflection,
        "reflection_blur_m": cfg.other_lights.reflection_blur_m,
        "frames": "centre_m is in the light's frame: world (W), target (the target's frame) or "
        "vehicle_<k> (origin: vehicle_tracks[track][k] at time t, axes of W)",
    }


def declared_lamps(cfg: DatasetConfig) -> dict:
    """dataset.json's "lamps": what the estimator is told (m), cfg.lamps' geometry and, for the
    tracks of a named target (TrackConfig.target_name), "per_track": track id -> that target's
    separation_m, height_m and its "target" name (frames.dataset checks it on opening)."""
    out = {
        "separation_m": cfg.lamps.separation_m,
        "diameter_m": cfg.lamps.diameter_m,
        "height_m": cfg.lamps.height_m,
    }
    per_track = {
        str(k): {"separation_m": lp.separation_m, "height_m": lp.height_m, "target": tr.target_name}
        for k, tr in enumerate(cfg.expanded_tracks())
        if tr.target_name and (lp := lamps_of(cfg, tr.target_name))
    }
    return {**out, "per_track": per_track} if per_track else out


def truth_json(cfg: DatasetConfig, effects=()) -> dict:
    extra = {"other_lights": other_lights_truth(cfg)} if cfg.other_lights.any else {}
    return {
        "schema": "v2v-truth/1",
        "tracks": [
            {"ego": vars(t.ego), "target": vars(t.target), "t0_s": t.t0_s, "n_frames": t.n_frames}
            for t in cfg.expanded_tracks()
        ],
        "lamp_offsets_target_m": lamp_offsets_target(cfg).tolist(),
        "R_world_cam": R_world_cam(cfg).tolist(),
        "effects": [e.describe() for e in effects],
        **extra,
    }


def frame_meta(
    cfg: DatasetConfig,
    f: FrameRef,
    log: dict,
    effects=(),
    variant: str = "",
    lamp_windows: list | None = None,
) -> FrameMeta:
    """The header a frame carries: what the camera declares (effects may make it differ from
    the truth, e.g. a wrong datasheet readout). lamp_windows: the windows rendered at
    render.spp (FrameRenderer.render's info["windows"]), kept in the provenance JSON so that a
    frame says which of its pixels had spp samples and which spp_background."""
    cam, sh = cfg.camera, cfg.shutter
    fx, fy = cam.focal_px
    cx, cy = cam.principal_point_px
    kw = dict(
        frame_id=f.frame_id,
        t_frame_s=float(log["t_frame_s"]),
        width_px=cam.width_px,
        height_px=cam.height_px,
        fx_px=fx,
        fy_px=fy,
        cx_px=cx,
        cy_px=cy,
        shutter_mode=sh.mode,
        readout_s=sh.readout_s,
        line_time_s=line_time_s(sh, cam.height_px),
        line_time_convention=sh.line_time_convention,
        readout_direction=sh.direction,
        timestamp_ref=sh.timestamp_ref,
        exposure_s=sh.exposure_s,
        band_rows=sh.band_rows,
        track=f.track,
        frame_index=f.index,
        focal_mm=cam.focal_mm,
        sensor_width_mm=cam.sensor_width_mm,
        sensor_height_mm=cam.sensor_height_mm,
        seed=cfg.render.seed,
        spp=cfg.render.spp,
        spp_background=cfg.render.spp_background,
        provenance=json.dumps(
            {
                "config_sha256": config_sha256(cfg),
                "variant": variant,
                "software": software_versions(),
                **({} if lamp_windows is None else {"lamp_windows": lamp_windows}),
            },
            sort_keys=True,
        ),
    )
    for e in effects:
        kw = e.declared(kw)
    return FrameMeta(**kw)
