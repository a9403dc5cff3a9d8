"""Score an evaluation against truth and summarise it: the truth and error columns of each
frame's record, the bins by speed and by distance, each method's error statistics and bias,
the Cramér-Rao bounds beside them, each track's mean error against its bound (summary.json).

Pure functions of the records (estimate.evaluate makes them); the bin edges live here, where
both the summary and the plots (estimate.plots) take them from.
"""

from __future__ import annotations

import math

import numpy as np

from frames.dataset import Dataset

from .crb import MIN_TRACK_DOF

METHODS = ("uncompensated", "compensated", "continuous")
_KEY = {"uncompensated": "unc", "compensated": "comp", "continuous": "ct"}
# |v_rel| bins centred on the multiples of 5 m/s that the sweeps use, m/s.
SPEED_EDGES = (0.0, 2.5, 7.5, 12.5, 17.5, 22.5, 27.5, 32.5, math.inf)
# Longitudinal distance bins, m: the range sets the lamps' size in pixels and the bound.
DISTANCE_EDGES = (0.0, 10.0, 20.0, 30.0, 45.0, 60.0, math.inf)
TRACK_BIAS_GOAL = 0.3

NAN = float("nan")


def score_records(records: list[dict], ds: Dataset) -> bool:
    """Fill truth and error columns from truth.csv; returns False if the dataset has no truth."""
    if ds.truth is None:
        return False
    for r in records:
        t = ds.truth_row(r["frame_id"])
        if t is None:
            continue
        true = np.array([t["rel_x_m"], t["rel_y_m"], t["rel_z_m"]])
        r.update(
            true_x_m=true[0],
            true_y_m=true[1],
            true_z_m=true[2],
            true_v_rel_mps=t["target_speed_mps"] - t["ego_speed_mps"],
        )
        for m in _KEY.values():
            est = np.array([r[f"{m}_x_m"], r[f"{m}_y_m"], r[f"{m}_z_m"]])
            e = est - true
            r.update(
                {
                    f"err_{m}_x_m": e[0],
                    f"err_{m}_y_m": e[1],
                    f"err_{m}_z_m": e[2],
                    f"err_{m}_m": float(np.linalg.norm(e)),
                }
            )
    return True


def speed_bin(v_abs: float) -> str | None:
    return _bin_label(v_abs, SPEED_EDGES)


def _stats(x: np.ndarray) -> dict:
    x = np.abs(np.asarray(x, dtype=np.float64))
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"rms": None, "median": None, "p95": None}
    return {
        "rms": float(np.sqrt(np.mean(x**2))),
        "median": float(np.median(x)),
        "p95": float(np.percentile(x, 95)),
    }


def _frame_speed(r: dict) -> float:
    v = r["true_v_rel_mps"]
    return abs(v) if np.isfinite(v) else abs(r["v_rel_est_mps"])


def _frame_range(r: dict) -> float:
    """Range bin key: the true longitudinal distance, else the continuous (or compensated)
    estimate, m."""
    for k in ("true_x_m", "ct_x_m", "comp_x_m"):
        if np.isfinite(r[k]):
            return abs(r[k])
    return NAN


def _bin_label(x: float, edges) -> str | None:
    if not np.isfinite(x):
        return None
    for lo, hi in zip(edges[:-1], edges[1:]):
        if lo <= x < hi:
            return f"{lo:g}-{hi:g}" if math.isfinite(hi) else f"{lo:g}+"
    return None


def _binned_records(usable: list[dict], key, edges) -> dict:
    """{bin label: records} in the edges' order, plus "all"."""
    bins = {}
    for r in usable:
        b = _bin_label(key(r), edges)
        if b is not None:
            bins.setdefault(b, []).append(r)
    order = [
        _bin_label((lo + hi) / 2 if math.isfinite(hi) else lo + 1, edges)
        for lo, hi in zip(edges[:-1], edges[1:])
    ]
    out = {b: bins[b] for b in order if b in bins}
    out["all"] = usable
    return out


def _mean(values) -> float | None:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else None


def _method_stats(bins: dict, has_truth: bool) -> dict:
    """Per method and bin: count; with truth the RMS / median / p95 of the position,
    longitudinal and lateral errors and the bias (mean signed error per axis, m)."""
    methods = {}
    for m in METHODS:
        k = _KEY[m]
        per = {}
        for b, rs in bins.items():
            ok = [r for r in rs if np.isfinite(r[f"{k}_x_m"])]
            entry = {"count": len(ok)}
            if has_truth:
                entry["position"] = _stats([r[f"err_{k}_m"] for r in ok])
                entry["longitudinal"] = _stats([r[f"err_{k}_x_m"] for r in ok])
                entry["lateral"] = _stats([r[f"err_{k}_y_m"] for r in ok])
                entry["bias_m"] = {a: _mean([r[f"err_{k}_{a}_m"] for r in ok]) for a in "xyz"}
            per[b] = entry
        methods[m] = per
    return methods


def _bound_stats(bins: dict, methods: dict, has_truth: bool) -> dict:
    bound = {}
    for b, rs in bins.items():
        entry = {}
        for name, col in (("frame", "crb_frame"), ("continuous", "crb_ct")):
            for comp, suffix in (
                ("position", "pos_m"),
                ("longitudinal", "x_m"),
                ("lateral", "y_m"),
            ):
                v = np.array([r[f"{col}_{suffix}"] for r in rs], dtype=np.float64)
                v = v[np.isfinite(v)]
                entry.setdefault(name, {})[comp] = float(np.sqrt(np.mean(v**2))) if v.size else None
        if has_truth:
            ct_rms = methods["continuous"][b].get("position", {}).get("rms")
            lim = entry["continuous"]["position"]
            entry["continuous_rms_over_bound"] = (
                (ct_rms / lim) if ct_rms is not None and lim else None
            )
            comp_rms = methods["compensated"][b].get("position", {}).get("rms")
            lim_f = entry["frame"]["position"]
            entry["compensated_rms_over_frame_bound"] = (
                (comp_rms / lim_f) if comp_rms is not None and lim_f else None
            )
        bound[b] = entry
    return bound


def track_bias(usable: list[dict]) -> list[dict]:
    """Per track: its mean error per axis for the compensated and continuous estimates against
    its per-frame bound (RMS of crb_frame over its frames), m. A bias is what averaging frames
    cannot remove: the goal is |mean error| <= TRACK_BIAS_GOAL x the per-frame bound."""
    out = []
    for t in sorted({r["track"] for r in usable}, key=float):
        rs = [r for r in usable if r["track"] == t and np.isfinite(r["err_comp_x_m"])]
        if not rs:
            continue
        row = {"track": t, "count": len(rs), "range_m": _mean([_frame_range(r) for r in rs])}
        worst = None
        for a in "xy":
            b = np.array([r[f"crb_frame_{a}_m"] for r in rs], dtype=np.float64)
            b = float(np.sqrt(np.mean(b[np.isfinite(b)] ** 2))) if np.isfinite(b).any() else None
            row[f"frame_bound_{a}_m"] = b
            for k in ("comp", "ct"):
                e = _mean([r[f"err_{k}_{a}_m"] for r in rs])
                row[f"mean_err_{k}_{a}_m"] = e
                if e is not None and b:
                    ratio = abs(e) / b
                    row[f"mean_err_{k}_{a}_over_bound"] = ratio
                    worst = ratio if worst is None else max(worst, ratio)
        row["worst_ratio"] = worst
        out.append(row)
    return out


def summarize(records: list[dict], info: dict, dataset_name: str, has_truth: bool) -> dict:
    """summary.json content: status counts, measured noise, per method by speed bin and by
    distance bin (RMS, median, p95 and bias), bounds, per-track bias against the bound."""
    counts = {}
    for r in records:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    usable = [r for r in records if r["usable"] and np.isfinite(r["unc_x_m"])]
    bins = _binned_records(usable, _frame_speed, SPEED_EDGES)
    methods = _method_stats(bins, has_truth)
    bound = _bound_stats(bins, methods, has_truth)
    dbins = _binned_records(usable, _frame_range, DISTANCE_EDGES)
    d_methods = _method_stats(dbins, has_truth)
    by_distance = {
        "bins": "longitudinal distance |x| in m from truth (estimated if no truth)",
        "methods": d_methods,
        "cramer_rao_bound": _bound_stats(dbins, d_methods, has_truth),
    }
    goal = tracks = track_goal = None
    if has_truth:
        ratios = [bound[b]["continuous_rms_over_bound"] for b in bins if b != "all"]
        ratios = [x for x in ratios if x is not None]
        goal = {
            "target": "continuous-time RMS position error <= 1.5 x its Cramér-Rao bound in "
            "every speed bin",
            "worst_ratio": max(ratios) if ratios else None,
            "met": bool(ratios) and max(ratios) <= 1.5,
        }
        tracks = track_bias(usable)
        worst = [t["worst_ratio"] for t in tracks if t["worst_ratio"] is not None]
        track_goal = {
            "target": f"every track's mean error (x, y; compensated and continuous) "
            f"<= {TRACK_BIAS_GOAL} x its per-frame bound",
            "worst_ratio": max(worst) if worst else None,
            "met": bool(worst) and max(worst) <= TRACK_BIAS_GOAL,
        }
    return {
        "schema": "v2v-results/1",
        "dataset": dataset_name,
        "quantity": "lamps' midpoint minus camera optical centre, world axes (x longitudinal, "
        "y lateral, z up), metres, at each frame's timestamp t_frame_s",
        "errors": "estimate minus truth.csv rel_*; position = 3-D norm, longitudinal = |x|, "
        "lateral = |y|; rms, median, p95 over usable frames; bias_m = mean signed "
        "error per axis",
        "speed_bins": "|v_rel| = |v_target - v_ego| in m/s from truth (estimated if no truth)",
        "n_frames": len(records),
        "n_usable": len(usable),
        "status_counts": counts,
        "has_truth": has_truth,
        "measured_centroid_noise": {
            "sigma_px": info["sigma_px"],
            "dof": info["sigma_dof"],
            "meaning": "pixel-noise scale from the continuous-time fits' weighted residuals, "
            "pooled over the dataset; a centroid's sigma is sigma_px * sqrt(variance "
            "factor). Each track's bound uses that track's own value (per_track) when "
            f"it has >= {MIN_TRACK_DOF} degrees of freedom, else the pooled one",
            "per_track": info.get("track_sigma", []),
        },
        "bound_noise": info.get("bound_noise"),
        "continuous_fits": info.get("continuous_fits"),
        "codec_ringing_blobs": info.get("codec_ringing_blobs", 0),
        "methods": methods,
        "cramer_rao_bound": bound,
        "goal": goal,
        "by_distance": by_distance,
        "per_track_bias": tracks,
        "track_bias_goal": track_goal,
        "pixel_noise": info.get("pixel_noise"),
        "notes": info["notes"],
        "method_descriptions": {
            "uncompensated": "paper Eq. 1 linear least squares, lamps assumed seen at t_frame",
            "compensated": "paper: each lamp at its capture time (rows + line timing), ego speed "
            "from the speedometer, target speed from a local linear LSQ fit over "
            "the track (window 7 frames), 3 iterations",
            "continuous": "every row of each blob at its own timestamp, constant relative "
            "velocity over the whole track, weighted LSQ in pixel space",
        },
    }


def jsonable(x):
    """x for json.dumps: numpy arrays and scalars as lists and numbers, NaN and +-inf as null
    (JSON has no NaN)."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x
