"""A reference in the form vehicles record it: GNSS/INS pose and speed samples per vehicle,
turned into the per-frame truth.csv rows (frames.tables.TRUTH_COLUMNS) diagnose reads.

gnss.csv, one row per sample and vehicle, any rate, on the reference (GNSS) clock:
  vehicle       "ego" (the camera's vehicle) or "target" (the lamps' vehicle)
  t_s           sample time, s (GNSS time: the true clock the camera's may be offset from)
  x_m, y_m      the vehicle's reference point (e.g. its antenna), m, in a local level frame
                whose x axis runs along the road and y to its left (rotate ENU by the road's
                bearing first); z is up from the road
  speed_mps     speed over ground, m/s
  heading_deg   direction of travel, degrees from +x toward +y
vehicle.json, the geometry that links the reference points to what the camera sees (vehicle
frame: x forward, y left, metres):
  {"camera": {"forward_m", "left_m", "height_m"},   optical centre from the ego's point;
                                                    height above the road
   "lamps":  {"forward_m", "left_m"}}               lamps' midpoint from the target's point
                                                    (rear lamps: forward_m < 0); their height
                                                    and separation are lamps.json's
Each frame's row is the vehicles' state interpolated (linearly) at the frame's logged instant
t_frame_s; a frame outside a vehicle's sampled time span is left out with a reason (no
extrapolation). t_true_s of the row is that instant on the reference clock: the trajectories
diagnose fits through the rows are then the reference's, and a camera clock offset shows as
the camera's frames disagreeing with them.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from .errors import DatasetError

GNSS_COLUMNS = ("vehicle", "t_s", "x_m", "y_m", "speed_mps", "heading_deg")
VEHICLES = ("ego", "target")
GEOMETRY = {"camera": ("forward_m", "left_m", "height_m"), "lamps": ("forward_m", "left_m")}


def read_gnss(path: Path) -> dict[str, dict[str, np.ndarray]]:
    """vehicle -> column arrays sorted by time; DatasetError names file, line and column."""
    path = Path(path)
    try:
        rows = list(csv.reader(io.StringIO(path.read_text())))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise DatasetError(f"{path}: not a readable CSV file ({e})") from None
    if not rows:
        raise DatasetError(f"{path}: empty file; expected a header row {','.join(GNSS_COLUMNS)}")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in GNSS_COLUMNS if c not in header]
    if missing:
        raise DatasetError(
            f"{path}: missing column(s) {', '.join(missing)}; expected {','.join(GNSS_COLUMNS)}"
        )
    idx = {c: header.index(c) for c in GNSS_COLUMNS}
    out = {v: {c: [] for c in GNSS_COLUMNS[1:]} for v in VEHICLES}
    for lineno, row in enumerate(rows[1:], start=2):
        if not any(x.strip() for x in row):
            continue
        if len(row) != len(header):
            raise DatasetError(f"{path}:{lineno}: {len(row)} fields, expected {len(header)}")
        veh = row[idx["vehicle"]].strip()
        if veh not in VEHICLES:
            raise DatasetError(
                f"{path}:{lineno}: vehicle = {veh!r}: expected one of {', '.join(VEHICLES)}"
            )
        for c in GNSS_COLUMNS[1:]:
            raw = row[idx[c]].strip()
            try:
                v = float(raw)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise DatasetError(
                    f"{path}:{lineno}: column {c} = {raw!r}: expected a finite number"
                )
            out[veh][c].append(v)
    tables = {}
    for veh, cols in out.items():
        if len(cols["t_s"]) < 2:
            raise DatasetError(
                f"{path}: {len(cols['t_s'])} sample(s) of vehicle {veh!r}; expected at least 2"
            )
        order = np.argsort(cols["t_s"])
        tables[veh] = {c: np.asarray(v, dtype=float)[order] for c, v in cols.items()}
        if np.any(np.diff(tables[veh]["t_s"]) <= 0):
            raise DatasetError(f"{path}: vehicle {veh!r} has two samples at the same t_s")
    return tables


def read_geometry(path: Path) -> dict:
    """vehicle.json checked field by field."""
    try:
        raw = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: not readable JSON ({e})") from None
    geo = {}
    for part, fields in GEOMETRY.items():
        sub = raw.get(part) if isinstance(raw, dict) else None
        if not isinstance(sub, dict):
            raise DatasetError(f"{path}: missing object {part!r} with {', '.join(fields)}")
        for f in fields:
            v = sub.get(f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise DatasetError(f"{path}: {part}.{f} = {v!r}: expected a finite number (m)")
        geo[part] = {f: float(sub[f]) for f in fields}
    return geo


def _at(tab: dict, t: float) -> tuple[np.ndarray, float, float]:
    """(x, y) m, speed m/s, heading rad of one vehicle at t (linear interpolation)."""
    p = np.array([np.interp(t, tab["t_s"], tab["x_m"]), np.interp(t, tab["t_s"], tab["y_m"])])
    # heading through its unit vector: no jump at +-180 degrees
    h = np.radians(tab["heading_deg"])
    heading = math.atan2(np.interp(t, tab["t_s"], np.sin(h)), np.interp(t, tab["t_s"], np.cos(h)))
    return p, float(np.interp(t, tab["t_s"], tab["speed_mps"])), heading


def _rotate(heading: float, forward: float, left: float) -> np.ndarray:
    c, s = math.cos(heading), math.sin(heading)
    return np.array([c * forward - s * left, s * forward + c * left])


def truth_rows(gnss: dict, geometry: dict, lamps: dict, logs: dict) -> tuple[list[dict], dict]:
    """TRUTH_COLUMNS rows, one per log row inside both vehicles' sampled spans, and
    {frame_id: reason} for those left out. lamps: lamps.json's separation_m and height_m."""
    cam, lg = geometry["camera"], geometry["lamps"]
    rows, skipped = [], {}
    for i, fid in enumerate(map(str, logs["frame_id"])):
        t = float(logs["t_frame_s"][i])
        outside = [v for v in VEHICLES if not gnss[v]["t_s"][0] <= t <= gnss[v]["t_s"][-1]]
        if outside:
            skipped[fid] = (
                f"t_frame_s = {t:g} s is outside the reference samples of {' and '.join(outside)}"
            )
            continue
        pe, ve, he = _at(gnss["ego"], t)
        pt, vt, ht = _at(gnss["target"], t)
        c_xy = pe + _rotate(he, cam["forward_m"], cam["left_m"])
        mid = pt + _rotate(ht, lg["forward_m"], lg["left_m"])
        half = _rotate(ht, 0.0, lamps["separation_m"] / 2)
        left, right = mid + half, mid - half
        z_cam, z_lamp = cam["height_m"], lamps["height_m"]
        rows.append(
            {
                "frame_id": fid,
                "track": int(logs["track"][i]) if "track" in logs else -1,
                "frame_index": int(logs["frame_index"][i]) if "frame_index" in logs else -1,
                "t_true_s": t,
                "ego_x_m": pe[0],
                "ego_y_m": pe[1],
                "ego_speed_mps": ve,
                "target_x_m": pt[0],
                "target_y_m": pt[1],
                "target_speed_mps": vt,
                "cam_x_m": c_xy[0],
                "cam_y_m": c_xy[1],
                "cam_z_m": z_cam,
                "lamp_left_x_m": left[0],
                "lamp_left_y_m": left[1],
                "lamp_left_z_m": z_lamp,
                "lamp_right_x_m": right[0],
                "lamp_right_y_m": right[1],
                "lamp_right_z_m": z_lamp,
                "rel_x_m": mid[0] - c_xy[0],
                "rel_y_m": mid[1] - c_xy[1],
                "rel_z_m": z_lamp - z_cam,
            }
        )
    return [
        {k: (float(v) if isinstance(v, np.floating) else v) for k, v in r.items()} for r in rows
    ], skipped
