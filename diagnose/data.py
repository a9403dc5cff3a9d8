"""Measurements of a dataset: every frame's lamp detection (estimate.detect) with its context.

Per usable frame: both lamps' intensity-weighted centroids (u, v) px, flux, per-axis second
moments (px^2) of the background-subtracted blob, the declared row timing from the header,
the logs, and the truth (continuous trajectories from truth.json, the nominal config from
dataset.json without its render-side effects - those are what diagnose must find).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from frames.dataset import open_dataset
from frames.errors import DatasetError
from frames.exr import read_frame
from scenes.config import TIMESTAMP_REFS



@dataclass
class Observations:
    root: Path
    frame_id: np.ndarray          # (N,) str
    track: np.ndarray             # (N,) int
    t_log_s: np.ndarray           # (N,) frame timestamp from the logs (camera clock)
    v_meas_mps: np.ndarray        # (N,) speedometer
    att_deg: np.ndarray           # (N, 3) IMU yaw, pitch, roll
    K: np.ndarray                 # (N, 4) fx, fy, cx, cy
    W: int
    H: int
    line_time_s: np.ndarray       # (N,) declared
    readout_s: np.ndarray
    down: np.ndarray              # (N,) bool: readout top_to_bottom
    ts_ref: np.ndarray            # (N,) int index into scenes.config.TIMESTAMP_REFS
    exposure_s: np.ndarray
    uv: np.ndarray                # (N, 2, 2) measured [left, right] x (u, v), px
    flux: np.ndarray              # (N, 2)
    m2: np.ndarray                # (N, 2, 2) per-axis second moments, px^2
    var_uv: np.ndarray            # (N, 2, 2) centroid variance factors (estimate.detect)
    noise: np.ndarray             # (N,) frame background noise (radiance units)
    rows: list                    # per frame, per lamp (rows, weights)
    cfg: object                   # nominal scenes.config.DatasetConfig (no effects)
    tracks: list                  # truth.json tracks
    lamp_offsets: np.ndarray      # (2, 3) target frame, m
    R_true: np.ndarray            # (3, 3) truth.json R_world_cam
    radiance: float               # lamp radiance in the detection channel
    notes: list = field(default_factory=list)
    dropped: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.frame_id)


def _moments(img, blob, bg, grow=3):
    x0, y0, w, h = blob.bbox
    Hh, Ww = img.shape
    X0, Y0, X1, Y1 = max(0, x0 - grow), max(0, y0 - grow), min(Ww, x0 + w + grow), min(Hh, y0 + h + grow)
    p = np.clip(img[Y0:Y1, X0:X1].astype(np.float64) - bg, 0, None)
    s = p.sum()
    cu = np.arange(X0, X1) + 0.5
    cv = np.arange(Y0, Y1) + 0.5
    mu = (p.sum(0) * cu).sum() / s
    mv = (p.sum(1) * cv).sum() / s
    return ((p.sum(0) * (cu - mu) ** 2).sum() / s, (p.sum(1) * (cv - mv) ** 2).sum() / s)


def load(root, frames: list | None = None) -> Observations:
    """Detect the lamps in every frame of a dataset (frames: restrict to these ids)."""
    from estimate.detect import detect_lamps
    from scenes.config import load_config
    root = Path(root)
    ds = open_dataset(root)
    notes = list(ds.notes)
    cfgd = ds.info.get("config")
    if not cfgd:
        raise DatasetError(f"{root}: dataset.json has no 'config': diagnose needs the nominal scene "
                           "(tracks, camera mount, lamps) to predict the frames")
    cfgd = dict(cfgd, effects=[])
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # the render already warned about a readout overrun
        cfg = load_config(cfgd)
    tj_path = root / "truth.json"
    if not tj_path.is_file():
        raise DatasetError(f"{tj_path}: not found; diagnose predicts what the camera should see "
                           "from the ground truth (truth.json, truth.csv). Without it, run "
                           "`v2v evaluate` (positions are estimated, not scored)")
    try:
        tj = json.loads(tj_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{tj_path}: not valid JSON ({e})") from None
    ids = [f for f in ds.frame_paths if frames is None or f in frames]
    rec = {k: [] for k in ("fid", "track", "t", "v", "att", "K", "lt", "ro", "down", "ref", "exp",
                           "uv", "flux", "m2", "var", "noise", "rows")}
    dropped = {}
    W = H = None
    for fid in ids:
        log = ds.log_row(fid)
        if log is None:
            dropped[fid] = "no log row"
            continue
        try:
            fr = read_frame(ds.frame_paths[fid])
        except DatasetError as e:  # one bad frame is reported as dropped, the rest go on
            dropped[fid] = f"unreadable: {e}"
            continue
        m = fr.meta
        W, H = m.width_px, m.height_px
        det = detect_lamps(fr.signal)
        if not det.usable:
            dropped[fid] = f"{det.status}: {det.reason}"
            continue
        rec["fid"].append(fid)
        rec["track"].append(int(log.get("track", m.track)))
        rec["t"].append(float(log["t_frame_s"]))
        rec["v"].append(float(log["speedometer_mps"]))
        rec["att"].append([log["imu_yaw_deg"], log["imu_pitch_deg"], log["imu_roll_deg"]])
        rec["K"].append([m.fx_px, m.fy_px, m.cx_px, m.cy_px])
        rec["lt"].append(m.line_time_s if m.shutter_mode == "rolling" else 0.0)
        rec["ro"].append(m.readout_s)
        rec["down"].append(m.readout_direction == "top_to_bottom")
        rec["ref"].append(TIMESTAMP_REFS.index(m.timestamp_ref))
        rec["exp"].append(m.exposure_s)
        bl = (det.left, det.right)
        rec["uv"].append([[b.u, b.v] for b in bl])
        rec["flux"].append([b.flux for b in bl])
        rec["m2"].append([_moments(fr.signal, b, det.background) for b in bl])
        rec["var"].append([[b.var_u, b.var_v] for b in bl])
        rec["noise"].append(det.noise)
        rec["rows"].append([(b.rows, b.row_w) for b in bl])
    if not rec["fid"]:
        raise DatasetError(f"{root}: no usable frame ({len(dropped)} dropped: "
                           f"{next(iter(dropped.values()), '')})")
    a = lambda k, dt=float: np.asarray(rec[k], dtype=dt)
    return Observations(
        root=root, frame_id=np.asarray(rec["fid"]), track=a("track", int), t_log_s=a("t"),
        v_meas_mps=a("v"), att_deg=a("att"), K=a("K"), W=W, H=H, line_time_s=a("lt"),
        readout_s=a("ro"), down=a("down", bool), ts_ref=a("ref", int), exposure_s=a("exp"),
        uv=a("uv"), flux=a("flux"), m2=a("m2"), var_uv=a("var"), noise=a("noise"),
        rows=rec["rows"], cfg=cfg, tracks=tj["tracks"],
        lamp_offsets=np.asarray(tj["lamp_offsets_target_m"]), R_true=np.asarray(tj["R_world_cam"]),
        radiance=float(cfg.lamps.radiance_rgb[0]), notes=notes, dropped=dropped)
