"""Measurements of a dataset: every frame's lamp detection with its context, as Observations.

Per usable frame: what diagnose.measure measures in the frame file (both lamps' centroids, flux,
second moments, photon-transfer points), the declared row timing from the header, the logs, and
the truth (continuous trajectories from truth.json, or fitted to truth.csv's samples by
diagnose.sampled_truth; the nominal config from dataset.json without its render-side effects -
those are what diagnose must find).
"""

from __future__ import annotations

import copy
import json
import math
import warnings
from dataclasses import astuple, dataclass, field, fields
from pathlib import Path

import numpy as np

from frames.dataset import open_dataset
from frames.errors import DatasetError
from scenes.config import TIMESTAMP_REFS, load_config

from .clipped_lamps import saturation_note
from .measure import IMAGE_MEASUREMENTS, MeasurementCache, measure_image
from .site_gains import pixels_to_read
from .parallel import workers
from .nuisance import placeholder_truth
from .sampled_truth import truth_from_samples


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
    # Frame files read and measured by this load (the others came from MeasurementCache).
    frames_measured: int = 0
    # The lossy codec the headers declare (frames.header.CODECS, "": none) and its full scale
    # (the headers' white level, stored units): its noise is in the floors (diagnose.noise).
    codec: str = ""
    codec_full_scale: float = math.nan
    codec_response: str = "linear"  # the pixel response the frames were stored with before it
    # Every time here (t_log_s, the tracks' t0_s and motions) is camera-clock seconds since
    # time_origin_s (recording_time_origin): 0 for a render, a whole second near the start for
    # Unix-like stamps, so that trajectories written from t = 0 keep float64's precision.
    time_origin_s: float = 0.0
    # Where tracks follow different targets (dataset.json / lamps.json "lamps": "per_track",
    # frame_targets): each frame's target name (N,) str ("": the declared lamps' own target)
    # and its declared lamp offsets (N, 2, 3), m, target frame; None where one target is all.
    target: np.ndarray | None = None
    frame_lamp_offsets: np.ndarray | None = None
    # (N,) bool: the frame's lamps clipped ("saturated_fitted": a mosaic's, measured by their
    # per-site fit with the clipped sites censored, diagnose.measure.fitted_flux_and_moments).
    saturated: np.ndarray | None = None

    @property
    def n(self) -> int:
        return len(self.frame_id)


# Stamps above this (s) are absolute (Unix-like, ~1.7e9 s): a trajectory x0 + v t + a t^2 / 2
# written from t = 0 there loses float64's precision (a t^2 / 2 ~ 1e18 m for a = 1 m/s^2).
ABSOLUTE_TIME_ABOVE_S = 1e6


def recording_time_origin(ds, ids) -> float:
    """The camera-clock instant (s) diagnose measures time from: the whole second at or before
    the earliest frame time of ids (logs and reference samples alike) where the stamps are
    absolute (above ABSOLUTE_TIME_ABOVE_S), else 0 (renders start at 0: nothing changes)."""
    logs = ds.logs
    times = [np.asarray(logs["t_frame_s"], float)[np.isin(logs["frame_id"], list(ids))]]
    if ds.truth is not None and "t_true_s" in ds.truth:
        times.append(np.asarray(ds.truth["t_true_s"], float))
    t = np.concatenate(times)
    t = t[np.isfinite(t)]
    if not t.size or t.min() <= ABSOLUTE_TIME_ABOVE_S:
        return 0.0
    return float(math.floor(t.min()))


def frame_targets(lamps: dict, log_tracks) -> tuple:
    """Each frame's target and declared lamp offsets from a dataset's "lamps" (frames.dataset:
    separation_m, height_m and "per_track": logs.csv track id -> its own separation_m /
    height_m and "target" name): (names (N,) str, offsets (N, 2, 3) m in the target frame, row
    0 left (+y)), or (None, None) without "per_track". A track with an entry but no "target" is
    its own target ("track 3"); tracks naming the same target share it (lamp_geometry fits one
    error per target); tracks without an entry are the declared lamps' target ("")."""
    per_track = lamps.get("per_track") or {}
    if not per_track:
        return None, None
    names, offsets = [], []
    for t in log_tracks:
        own = per_track.get(str(int(t)))
        got = {**lamps, **(own or {})}
        s, h = float(got["separation_m"]) / 2.0, float(got["height_m"])
        names.append("" if own is None else str(own.get("target") or f"track {int(t)}"))
        offsets.append([[0.0, s, h], [0.0, -s, h]])
    return np.asarray(names, dtype=str), np.asarray(offsets, dtype=float)


def load(
    root, frames: list | None = None, without_reference: bool = False, pixels: dict | None = None
) -> Observations:
    """Detect the lamps in every frame of a dataset (frames: restrict to these ids).
    without_reference: a dataset with neither truth.json nor truth.csv is loaded with the
    trajectories to be fitted (diagnose.reference_free) instead of raising: obs.tracks empty,
    the nuisance not yet started (diagnose.reference_free.Problem starts it).
    pixels: PixelFormat fields a model believes (FrameModel.pixels, e.g. a color_filter_array
    found on frames declared grey): every frame measured under them (not from the cache), so
    that the frames usable only under that model are in (remeasure keeps the declared frame
    set: a mosaic read as grey loses a lamp broken into a sliver of rows); a note says so."""
    root = Path(root)
    ds = open_dataset(root)
    notes = list(ds.notes)
    ids = [f for f in ds.frame_paths if frames is None or f in frames]
    origin = recording_time_origin(ds, ids)
    if origin:
        notes.append(
            f"times are seconds since {origin:.0f} s on the camera clock (the stamps are "
            "Unix-like: trajectories are fitted about it, not about 0, for float64 precision)"
        )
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
        tj, cfgd, segment_of, note = truth_from_samples(ds, ids, cfgd, origin)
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
    per_frame = "fid track t v att K lt ro down ref exp log_track".split()
    rec = {k: [] for k in per_frame + list(IMAGE_MEASUREMENTS)}
    dropped = {}
    W = H = None
    cache = MeasurementCache(root, cfg.lamps)
    if pixels:  # (a mosaic the frames do not show read as declared: remeasure's rule)
        pixels = pixels_to_read(pixels, [ds.frame_paths[f] for f in ids])
    if pixels:
        notes.append(f"every frame measured with its pixels read as {pixels}")
    else:
        # (the frames not cached yet measured in worker processes first; the loop reads none)
        cache.prefetch({f: ds.frame_paths[f] for f in ids if ds.log_row(f) is not None}, workers())
    sensors = []  # every frame's declared sensor
    metas = []  # and header
    for fid in ids:
        log = ds.log_row(fid)
        if log is None:
            dropped[fid] = "no log row"
            continue
        path = ds.frame_paths[fid]
        got = measure_image(path, cfg.lamps, pixels) if pixels else cache.measure(fid, path)
        if "meta" in got:
            sensors.append(got["meta"].sensor())
            metas.append(got["meta"])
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
        rec["log_track"].append(int(log.get("track", m.track)))
        rec["t"].append(float(log["t_frame_s"]) - origin)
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
    if note := saturation_note(rec["saturated"], dropped):
        notes.append(note)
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
        saturated=a("saturated", bool),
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
        frames_measured=cache.measured,
        time_origin_s=origin,
    )
    obs.target, obs.frame_lamp_offsets = frame_targets(ds.lamps, rec["log_track"])
    if obs.target is not None:
        named = ", ".join(repr(str(n)) for n in sorted(set(obs.target)))
        obs.notes.append(
            f"lamps declared per track (dataset.json / lamps.json per_track): targets {named} "
            "('': the declared lamps' own)"
        )
    codecs = sorted({m.codec for m in metas} - {""})
    if codecs:
        obs.codec = codecs[0]
        obs.codec_full_scale = float(np.nanmin([m.white_level for m in metas]))
        obs.codec_response = next(m.pixel_response for m in metas if m.codec == codecs[0])
        if len(codecs) > 1:
            obs.notes.append(f"the frames declare codecs {codecs}: the floors take {codecs[0]}")
    mosaics = {m.cfa_pattern for m in metas} - {"none"}
    # a declared mosaic (none read otherwise): its site gains measured over all the frames
    if len(mosaics) == 1 and not pixels:
        obs = remeasure(obs, {"cfa_pattern": mosaics.pop()})
    return obs


def _sensor_key(sensor) -> tuple:
    """A sensor's fields with NaN (not declared) as None: NaN != NaN, so the Sensors themselves
    never compare equal once a field is undeclared."""
    return tuple(None if isinstance(v, float) and math.isnan(v) else v for v in astuple(sensor))


def _declared_sensor(sensors: list, notes: list):
    """The frames' declared sensor, from each frame's (the most frames' when they differ, said in
    a note), or None when no frame declares one."""
    if not sensors:
        return None
    groups = {}  # sensor key -> the sensors of the frames declaring it
    for sensor in sensors:
        groups.setdefault(_sensor_key(sensor), []).append(sensor)
    most = max(groups.values(), key=len)
    best = most[0]
    if len(groups) > 1:
        notes.append(
            f"the frames declare {len(groups)} different sensors; the sensor-noise model "
            f"takes the one {len(most)} of them declare ({best})"
        )
    return best if best.declared else None


def remeasure(obs: Observations, pixels: dict) -> Observations:
    """obs with every frame's image measurements (IMAGE_MEASUREMENTS) made again from its file
    with the stored values read under the pixel format `pixels` (frames.response.PixelFormat
    fields: a tone curve, a mosaic) instead of the declared one (diagnose.measure.measure_image).
    A frame no longer usable under it keeps its measurements as declared, and a note counts it:
    every model is scored on the same frames. A mosaic whose sites the frames show reading
    alike (invisible_mosaic) is read as the declared pixels: obs itself where nothing else
    changes."""
    ds = open_dataset(obs.root)
    lamps = obs.cfg.lamps
    paths = [ds.frame_paths[str(fid)] for fid in obs.frame_id]
    pixels = pixels_to_read(pixels, paths)
    if not pixels:
        return obs
    got = {k: [] for k in IMAGE_MEASUREMENTS}
    kept = 0
    for i, path in enumerate(paths):
        m = measure_image(path, lamps, pixels)
        if "dropped" in m:
            kept += 1
            m = {k: _measurement(obs, k, i) for k in IMAGE_MEASUREMENTS}
        for k in IMAGE_MEASUREMENTS:
            got[k].append(m[k])
    out = copy.copy(obs)
    for k in IMAGE_MEASUREMENTS:
        setattr(out, _OBS_FIELD.get(k, k), got[k] if k == "rows" else np.asarray(got[k]))
    out.ptc_n = out.ptc_n.astype(int)
    if kept:
        out.notes = obs.notes + [
            f"{kept} frame(s) not usable read as {pixels}: their measurements as declared"
        ]
    return out


# Observations' field of a measure_image key, where the names differ.
_OBS_FIELD = {"var": "var_uv"}


def _measurement(obs: Observations, key: str, i: int):
    """Frame i's measurement `key` as obs holds it."""
    return getattr(obs, _OBS_FIELD.get(key, key))[i]


def subset(obs: Observations, idx) -> Observations:
    """The observations of frames idx (indices into obs, in that order): every per-frame array
    and the rows taken, the tracks, config and reference kept whole (track numbers stay valid)."""
    idx = np.asarray(idx, dtype=int)
    out = copy.copy(obs)
    for f in fields(obs):
        v = getattr(obs, f.name)
        if isinstance(v, np.ndarray) and f.name not in _WHOLE_ARRAYS:
            setattr(out, f.name, v[idx])
    out.rows = [obs.rows[i] for i in idx]
    return out


# Observations' arrays that are not per frame.
_WHOLE_ARRAYS = ("lamp_offsets", "R_true")
