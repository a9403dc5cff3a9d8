"""Measurements of a dataset: every frame's lamp detection (estimate.detect) with its context.

Per usable frame: both lamps' intensity-weighted centroids (u, v) px, flux, per-axis second
moments (px^2) of the background-subtracted blob, photon-transfer points (pixel spread in the
lamps' flat interiors and the dark background: what sensor noise changes), the declared row timing from the header,
the logs, and the truth (continuous trajectories from truth.json, the nominal config from
dataset.json without its render-side effects - those are what diagnose must find).
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from frames.atomic import atomic_path
from frames.dataset import open_dataset
from frames.errors import DatasetError
from frames.exr import read_signal
from frames.sensor import saturation_threshold
from scenes.config import TIMESTAMP_REFS, load_config
from scenes.presets import preset

from .nuisance import placeholder_truth


@dataclass
class Observations:
    root: Path
    frame_id: np.ndarray  # (N,) str
    track: np.ndarray  # (N,) int
    t_log_s: np.ndarray  # (N,) frame timestamp from the logs (camera clock)
    v_meas_mps: np.ndarray  # (N,) ego speed from the logs (speedometer_mps)
    att_deg: np.ndarray  # (N, 3) IMU yaw, pitch, roll
    K: np.ndarray  # (N, 4) fx, fy, cx, cy
    W: int
    H: int
    line_time_s: np.ndarray  # (N,) declared
    readout_s: np.ndarray
    down: np.ndarray  # (N,) bool: readout top_to_bottom
    ts_ref: np.ndarray  # (N,) int index into scenes.config.TIMESTAMP_REFS
    exposure_s: np.ndarray
    uv: np.ndarray  # (N, 2, 2) measured [left, right] x (u, v), px
    flux: np.ndarray  # (N, 2)
    m2: np.ndarray  # (N, 2, 2) per-axis second moments, px^2
    var_uv: np.ndarray  # (N, 2, 2) centroid variance factors (estimate.detect)
    noise: np.ndarray  # (N,) frame background noise (radiance units)
    rows: list  # per frame, per lamp (rows, weights)
    ptc_level: np.ndarray  # (N, 3) photon transfer [left, right interior, background]:
    ptc_sd: np.ndarray  #   mean level and one pixel's sd (radiance units, nan if
    ptc_n: np.ndarray  #   too few pairs) from ptc_n adjacent pixel pairs
    cfg: object  # nominal scenes.config.DatasetConfig (no effects)
    tracks: list  # truth.json tracks
    lamp_offsets: np.ndarray  # (2, 3) target frame, m
    R_true: np.ndarray  # (3, 3) truth.json R_world_cam
    radiance: float  # lamp radiance in the detection channel
    # The nominal scene came from dataset.json with the trajectories of truth.json: the model's
    # prediction can be rendered frame by frame (not for a measured reference in truth.csv).
    renderable: bool = True
    # "truth.json", "truth.csv" or "none": without one the trajectories are nuisance parameters
    # (diagnose.nuisance; nuisance = its (Nuisance, start vector), set by diagnose.reference_free's
    # Problem: loading leaves it None).
    reference: str = "truth.json"
    nuisance: object = None
    # The sensor the frames' headers declare (frames.sensor.Sensor: full well, ADC bits, gain,
    # black and white level), None if they declare none: the sensor-noise model takes it as given.
    sensor: object = None
    notes: list = field(default_factory=list)
    dropped: dict = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.frame_id)


def _moments(img, blob, bg, grow=3):
    x0, y0, w, h = blob.bbox
    Hh, Ww = img.shape
    X0, Y0, X1, Y1 = (
        max(0, x0 - grow),
        max(0, y0 - grow),
        min(Ww, x0 + w + grow),
        min(Hh, y0 + h + grow),
    )
    p = np.clip(img[Y0:Y1, X0:X1].astype(np.float64) - bg, 0, None)
    s = p.sum()
    cu = np.arange(X0, X1) + 0.5
    cv = np.arange(Y0, Y1) + 0.5
    mu = (p.sum(0) * cu).sum() / s
    mv = (p.sum(1) * cv).sum() / s
    return ((p.sum(0) * (cu - mu) ** 2).sum() / s, (p.sum(1) * (cv - mv) ** 2).sum() / s)


def _pair_spread(img, mask, robust=False):
    """(mean level, sd of one pixel, pairs) from horizontally adjacent pixel pairs both in mask:
    var(a - b) / 2 is one pixel's variance where both share a mean (same row: same exposure
    window, so flicker stripes cancel). robust: pairs whose difference is beyond 4 sd of the
    median |a - b| (Gaussian: 0.6745 sd) are left out, so that the few pairs that straddle a
    lamp's edge do not count (4 sd cuts 6e-5 of Gaussian pairs); not near black, where
    quantisation makes most differences 0."""
    both = mask[:, 1:] & mask[:, :-1]
    n = int(both.sum())
    if n < PTC_MIN_PAIRS:
        return np.nan, np.nan, n
    a = img[:, 1:][both].astype(np.float64)
    b = img[:, :-1][both].astype(np.float64)
    d = a - b
    if robust:
        d = d[np.abs(d) <= 4 * np.median(np.abs(d)) / 0.6745]
    return float((a + b).mean() / 2), float(np.sqrt((d * d).mean() / 2)), n


PTC_MIN_PAIRS = 4


def photon_transfer(img, det, bg, lamps) -> tuple[list, list, list]:
    """Photon-transfer points of one frame, [left lamp, right lamp, background]: each lamp's
    flat interior (pixels wholly inside the disk after blur: radius from the measured lamp
    separation, blur from the measured second moments beyond a sharp disk's r^2/4 + 1/12) and
    the dark background (outside grown lamp boxes, below 5 % of the dimmer lamp's peak)."""
    H, W = img.shape
    r = abs(det.right.u - det.left.u) * lamps.diameter_m / 2 / lamps.separation_m
    pts = []
    bgmask = np.ones((H, W), dtype=bool)
    for b in (det.left, det.right):
        mu, mv = _moments(img, b, bg)
        blur = np.sqrt(max(mu - r * r / 4 - 1 / 12, mv - r * r / 4 - 1 / 12, 0.0))
        ri = max(r - 0.75 - 2 * blur, 0.0)
        x0, y0, w, h = b.bbox
        X0, Y0 = max(0, x0), max(0, y0)
        vv, uu = np.mgrid[Y0 : min(H, y0 + h), X0 : min(W, x0 + w)] + 0.5
        # (the centroid sits off the disk's centre under flicker: the robust spread ignores
        # the edge pixels that lets in)
        pts.append(
            _pair_spread(
                img[Y0 : Y0 + vv.shape[0], X0 : X0 + vv.shape[1]],
                (uu - b.u) ** 2 + (vv - b.v) ** 2 < ri * ri,
                robust=True,
            )
        )
        g = int(max(4, 2 * r))
        bgmask[max(0, y0 - g) : y0 + h + g, max(0, x0 - g) : x0 + w + g] = False
    bgmask &= img < bg + 0.05 * min(det.left.peak, det.right.peak)
    pts.append(_pair_spread(img, bgmask))
    return [p[0] for p in pts], [p[1] for p in pts], [p[2] for p in pts]


# A reference trajectory is fitted piecewise: constant acceleration holds over half a second of
# driving, not over a recording's minutes.
SEGMENT_S = 0.5


def _fit_motion(t, x, v):
    """x(t) = x0 + v0 t + a t^2 / 2 (t absolute, s) by least squares on positions (m) and speeds
    (m/s) together, solved about the samples' first instant for conditioning; a constant speed
    from a single sample. Returns (scenes TrajectoryConfig fields, position RMS residual m)."""
    ts = float(t.min())
    tau = t - ts
    A = np.concatenate(
        [
            np.stack([np.ones_like(tau), tau, tau * tau / 2], 1),
            np.stack([np.zeros_like(tau), np.ones_like(tau), tau], 1),
        ]
    )
    if len(t) < 2:
        A = A[:, :2]
    c = np.linalg.lstsq(A, np.concatenate([x, v]), rcond=None)[0]
    x1, v1, a = c[0], c[1], (c[2] if len(c) > 2 else 0.0)
    rms = float(np.sqrt(((x1 + v1 * tau + a * tau * tau / 2 - x) ** 2).mean()))
    # The same motion written from t = 0 (scenes.track.motion_x): a braking vehicle's stop
    # instant v(0) / -a is then the absolute one.
    return {
        "start_x_m": float(x1 - v1 * ts + a * ts * ts / 2),
        "speed_mps": float(v1 - a * ts),
        "accel_mps2": float(a),
    }, rms


def truth_from_samples(ds, ids, cfgd) -> tuple[dict, dict, dict, str]:
    """Continuous truth from truth.csv's per-frame samples (what a reference system on real
    vehicles gives): each track cut into segments of at most SEGMENT_S, ego and target x(t)
    fitted per segment as constant-acceleration motions, lateral positions, the camera mount and
    the lamp offsets averaged. The nominal config is dataset.json's, or the paper preset with
    the dataset's lamps. Returns (truth.json-like dict whose "tracks" are the segments, config
    dict, frame_id -> segment index, a note saying what was done)."""
    T = ds.truth
    wanted = set(ids)
    rows = [i for i, f in enumerate(T["frame_id"]) if f in wanted]
    if not rows:
        raise DatasetError(f"{ds.root / 'truth.csv'}: no row for any frame in frames/")

    def col(k):
        return np.asarray(T[k], dtype=float)[rows]

    fids = np.asarray(T["frame_id"])[rows]
    t, track = col("t_true_s"), np.asarray(T["track"], dtype=int)[rows]
    ego_p = np.stack([col("ego_x_m"), col("ego_y_m"), np.zeros(len(rows))], 1)
    tgt_p = np.stack([col("target_x_m"), col("target_y_m"), np.zeros(len(rows))], 1)
    cam = np.stack([col("cam_x_m"), col("cam_y_m"), col("cam_z_m")], 1)
    lamps = np.stack(
        [
            np.stack([col(f"lamp_{s}_x_m"), col(f"lamp_{s}_y_m"), col(f"lamp_{s}_z_m")], 1)
            for s in ("left", "right")
        ],
        1,
    )
    mount = (cam - ego_p).mean(0)
    offsets = (lamps - tgt_p[:, None]).mean(0)
    segments, segment_of, worst = [], {}, 0.0
    for k in sorted(set(track.tolist())):  # -1 (unknown) is one track like any other
        idx = np.flatnonzero(track == k)
        idx = idx[np.argsort(t[idx])]
        t_track = float(t[idx[0]])
        while idx.size:
            sel = idx[t[idx] - t[idx[0]] <= SEGMENT_S]
            idx = idx[sel.size :]
            ego, r_e = _fit_motion(t[sel], ego_p[sel, 0], col("ego_speed_mps")[sel])
            tgt, r_t = _fit_motion(t[sel], tgt_p[sel, 0], col("target_speed_mps")[sel])
            ego["lateral_m"] = float(ego_p[sel, 1].mean())
            tgt["lateral_m"] = float(tgt_p[sel, 1].mean())
            worst = max(worst, r_e, r_t)
            segment_of.update({str(f): len(segments) for f in fids[sel]})
            # t0_s: the track's start, so that "time along the track" keeps its meaning.
            segments.append(
                {
                    "ego": ego,
                    "target": tgt,
                    "t0_s": t_track,
                    "n_frames": int(sel.size),
                    "track": int(k),
                }
            )
    if cfgd:
        cfgd = dict(cfgd, effects=[])
        origin = "dataset.json's config"
    else:
        cfgd = preset("paper")
        cfgd["lamps"] = {
            **cfgd["lamps"],
            **{k: v for k, v in ds.lamps.items() if k in cfgd["lamps"]},
        }
        origin = "the paper preset with the dataset's lamps"
    cfgd["camera"] = {
        **cfgd["camera"],
        "mount_forward_m": float(mount[0]),
        "mount_left_m": float(mount[1]),
        "mount_height_m": float(mount[2]),
    }
    tj = {
        "tracks": segments,
        "lamp_offsets_target_m": offsets.tolist(),
        "R_world_cam": np.eye(3).tolist(),
    }
    note = (
        f"truth.json not found: trajectories fitted to truth.csv's {len(rows)} samples as "
        f"constant-acceleration motions over {len(segments)} segment(s) of at most {SEGMENT_S:g} s "
        f"(worst position RMS residual {worst:.3g} m), camera mount and lamp offsets averaged; "
        f"nominal scene from {origin}"
    )
    return tj, cfgd, segment_of, note


IMAGE_MEASUREMENTS = ("uv", "flux", "m2", "var", "noise", "rows", "ptc_level", "ptc_sd", "ptc_n")


def measure_image(path: Path, lamps) -> dict:
    """What diagnose measures in one frame file: its header ("meta") and, when both lamps are
    usable, IMAGE_MEASUREMENTS (centroids, flux, second moments, centroid variance factors,
    background noise, per-row weights, photon-transfer points); else {"dropped": reason}."""
    from estimate.detect import detect_lamps  # (imports cv2: only where frames are measured)

    try:
        meta, signal = read_signal(path)
    except DatasetError as e:
        return {"dropped": f"unreadable: {e}"}
    # Lamps at the declared white level are flagged ("saturated") and dropped, counted.
    det = detect_lamps(
        signal,
        lamp_size_ratio=lamps.diameter_m / lamps.separation_m,
        saturation_level=saturation_threshold(meta.white_level),
    )
    if not det.usable:
        return {"meta": meta, "dropped": f"{det.status}: {det.reason}"}
    bl = (det.left, det.right)
    lvl, sd, npair = photon_transfer(signal, det, det.background, lamps)
    return {
        "meta": meta,
        "uv": [[b.u, b.v] for b in bl],
        "flux": [b.flux for b in bl],
        "m2": [_moments(signal, b, det.background) for b in bl],
        "var": [[b.var_u, b.var_v] for b in bl],
        "noise": det.noise,
        "rows": [(b.rows, b.row_w) for b in bl],
        "ptc_level": lvl,
        "ptc_sd": sd,
        "ptc_n": npair,
    }


# The code measure_image runs: a change to any of these files makes every cached measurement stale.
_MEASURING_MODULES = (
    "diagnose/data.py",
    "estimate/detect.py",
    "frames/exr.py",
    "frames/signal_stats.py",
    "frames/sensor.py",
)


class MeasurementCache:
    """measure_image's results per frame file, kept between diagnose runs on a dataset (the
    loop "add an effect, rerun" then skips reading and measuring every frame). A frame is
    measured again when its file's size or modification time, the lamps' geometry or the
    measuring code changed. Stored atomically under $V2V_CACHE_DIR (default ~/.cache/v2v),
    one pickle per dataset folder; V2V_CACHE_DIR=off turns it off."""

    def __init__(self, root: Path, lamps):
        self.lamps = lamps
        where = os.environ.get("V2V_CACHE_DIR", str(Path.home() / ".cache" / "v2v"))
        self.path = (
            None
            if where == "off"
            else Path(where)
            / "diagnose"
            / (hashlib.sha256(str(Path(root).resolve()).encode()).hexdigest()[:20] + ".pkl")
        )
        code = hashlib.sha256()
        base = Path(__file__).resolve().parents[1]
        for m in _MEASURING_MODULES:
            code.update((base / m).read_bytes())
        self.stamp = (code.hexdigest(), float(lamps.diameter_m), float(lamps.separation_m))
        self.entries, self.changed = {}, False
        if self.path is not None and self.path.is_file():
            try:
                stored = pickle.loads(self.path.read_bytes())
                if stored.get("stamp") == self.stamp:
                    self.entries = stored["entries"]
            except Exception:  # a damaged cache is only a slower run
                self.entries = {}

    def measure(self, fid: str, path: Path) -> dict:
        try:
            st = Path(path).stat()
            key = (st.st_size, st.st_mtime_ns)
        except OSError:
            key = None
        hit = self.entries.get(fid)
        if key is not None and hit is not None and hit[0] == key:
            return hit[1]
        got = measure_image(path, self.lamps)
        if key is not None:
            self.entries[fid], self.changed = (key, got), True
        return got

    def save(self) -> None:
        if self.path is None or not self.changed:
            return
        try:
            with atomic_path(self.path) as tmp:
                tmp.write_bytes(pickle.dumps({"stamp": self.stamp, "entries": self.entries}))
        except OSError:  # a read-only home: no cache, same results
            pass


def load(root, frames: list | None = None, without_reference: bool = False) -> Observations:
    """Detect the lamps in every frame of a dataset (frames: restrict to these ids).
    without_reference: a dataset with neither truth.json nor truth.csv is loaded with the
    trajectories to be fitted (diagnose.reference_free) instead of raising: obs.tracks empty,
    the nuisance not yet started (diagnose.reference_free.Problem starts it)."""
    root = Path(root)
    ds = open_dataset(root)
    notes = list(ds.notes)
    ids = [f for f in ds.frame_paths if frames is None or f in frames]
    cfgd = ds.info.get("config")
    tj_path = root / "truth.json"
    if tj_path.is_file():
        if not cfgd:
            raise DatasetError(
                f"{root}: dataset.json has no 'config' beside truth.json: the "
                "trajectories need the nominal scene (camera mount, lamps)"
            )
        try:
            tj = json.loads(tj_path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DatasetError(f"{tj_path}: not valid JSON ({e})") from None
        cfgd = dict(cfgd, effects=[])
        renderable, segment_of, reference = True, None, "truth.json"
    elif ds.truth is not None:
        # A measured reference (e.g. RTK GNSS on both vehicles) sampled once per frame.
        tj, cfgd, segment_of, note = truth_from_samples(ds, ids, cfgd)
        notes.append(note)
        renderable, reference = False, "truth.csv"
    elif without_reference:
        tj, cfgd, note = placeholder_truth(ds, cfgd)
        notes.append(note)
        renderable, segment_of, reference = False, None, "none"
    else:
        raise DatasetError(
            f"{root}: neither truth.json nor truth.csv; diagnose predicts what the "
            "camera should see from a ground truth (a real camera's reference "
            "trajectory goes in truth.csv, docs/dataset-layout.md). Without one, "
            "load(..., without_reference=True) fits the trajectories (as `v2v "
            "diagnose` does, diagnose/reference_free.py)"
        )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the render already warned about a readout overrun
        cfg = load_config(cfgd)
    rec = {
        k: []
        for k in (
            "fid",
            "track",
            "t",
            "v",
            "att",
            "K",
            "lt",
            "ro",
            "down",
            "ref",
            "exp",
            "uv",
            "flux",
            "m2",
            "var",
            "noise",
            "rows",
            "ptc_level",
            "ptc_sd",
            "ptc_n",
        )
    }
    dropped = {}
    W = H = None
    cache = MeasurementCache(root, cfg.lamps)
    sensors = {}  # declared sensor -> frames declaring it
    for fid in ids:
        log = ds.log_row(fid)
        if log is None:
            dropped[fid] = "no log row"
            continue
        got = cache.measure(fid, ds.frame_paths[fid])
        if "meta" in got:
            sensors.setdefault(got["meta"].sensor(), []).append(fid)
        if "dropped" in got:  # one bad frame is reported as dropped, the rest go on
            dropped[fid] = got["dropped"]
            continue
        m = got["meta"]
        W, H = m.width_px, m.height_px
        if segment_of is not None and fid not in segment_of:
            dropped[fid] = "no row in truth.csv"
            continue
        rec["fid"].append(fid)
        # With a sampled reference a frame's "track" is the segment its motion was fitted on.
        rec["track"].append(
            segment_of[fid] if segment_of is not None else int(log.get("track", m.track))
        )
        rec["t"].append(float(log["t_frame_s"]))
        rec["v"].append(float(log["speedometer_mps"]))
        rec["att"].append([log["imu_yaw_deg"], log["imu_pitch_deg"], log["imu_roll_deg"]])
        rec["K"].append([m.fx_px, m.fy_px, m.cx_px, m.cy_px])
        rec["lt"].append(m.line_time_s if m.shutter_mode == "rolling" else 0.0)
        rec["ro"].append(m.readout_s)
        rec["down"].append(m.readout_direction == "top_to_bottom")
        rec["ref"].append(TIMESTAMP_REFS.index(m.timestamp_ref))
        rec["exp"].append(m.exposure_s)
        for k in IMAGE_MEASUREMENTS:
            rec[k].append(got[k])
    cache.save()
    sensor = _declared_sensor(sensors, notes)
    if not rec["fid"]:
        raise DatasetError(
            f"{root}: no usable frame ({len(dropped)} dropped: {next(iter(dropped.values()), '')})"
        )

    def a(k, dt=float):
        return np.asarray(rec[k], dtype=dt)

    obs = Observations(
        root=root,
        frame_id=np.asarray(rec["fid"]),
        track=a("track", int),
        t_log_s=a("t"),
        v_meas_mps=a("v"),
        att_deg=a("att"),
        K=a("K"),
        W=W,
        H=H,
        line_time_s=a("lt"),
        readout_s=a("ro"),
        down=a("down", bool),
        ts_ref=a("ref", int),
        exposure_s=a("exp"),
        uv=a("uv"),
        flux=a("flux"),
        m2=a("m2"),
        var_uv=a("var"),
        noise=a("noise"),
        rows=rec["rows"],
        ptc_level=a("ptc_level"),
        ptc_sd=a("ptc_sd"),
        ptc_n=a("ptc_n", int),
        cfg=cfg,
        tracks=tj["tracks"],
        lamp_offsets=np.asarray(tj["lamp_offsets_target_m"]),
        R_true=np.asarray(tj["R_world_cam"]),
        radiance=float(cfg.lamps.radiance_rgb[0]),
        renderable=renderable,
        notes=notes,
        dropped=dropped,
        reference=reference,
        sensor=sensor,
    )
    return obs


def _declared_sensor(sensors: dict, notes: list):
    """The frames' declared sensor (the most frames' when they differ, said in a note), or None
    when no frame declares one."""
    if not sensors:
        return None
    best = max(sensors, key=lambda s: len(sensors[s]))
    if len(sensors) > 1:
        notes.append(
            f"the frames declare {len(sensors)} different sensors; the sensor-noise model "
            f"takes the one {len(sensors[best])} of them declare ({best})"
        )
    return best if best.declared else None
