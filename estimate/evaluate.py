"""Run detection and the estimators over a dataset; score against truth; write results.

Per frame: status (estimate.detect.STATUSES), image coordinates, capture times, three estimates of
the lamps' midpoint relative to the camera centre in world axes at the frame timestamp t_frame_s
(uncompensated, the paper's compensated, continuous-time), their Cramér-Rao bounds, the truth and
the errors. A bad frame is a status with a reason, never an exception; it is kept in the CSV and
counted in the summary, and only ``usable`` frames enter the error statistics. Scoring and the
summary's statistics: estimate.scoring; the figures: estimate.plots, drawn from the results.

Outputs (results/<dataset>/): frames.csv, tidy Parquet tables (estimate.tables), summary.json,
fig3_error_vs_speed.png, error_long_lat.png, error_vs_distance.png (estimate.plots). Every file
is written atomically.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from frames.atomic import write_text_atomic
from frames.dataset import Dataset, open_dataset
from frames.errors import DatasetError
from frames.exr import read_signal_rows
from frames.sensor import saturation_threshold
from frames.tables import write_table
from scenes.coordinates import R_world_camera

from . import crb
from .crb import MIN_TRACK_DOF
from .detect import FIT_MAX_RADIUS_PX, Detection, detect_lamps, rows_to_read
from .lamp_model import smear_per_skew_of
from .plots import write_plots
from .scoring import jsonable, score_records, summarize
from .solver import capture_time_s, intrinsics
from .tables import write_evaluation_tables
from .track import FrameObs, continuous_track, group_tracks, paper_track

NAN = float("nan")

CSV_COLUMNS = [
    "frame_id",
    "track",
    "frame_index",
    "t_frame_s",
    "status",
    "usable",
    "reason",
    "n_blobs",
    "background",
    "noise",
    "threshold",
    "lamp_centres",
    "n_saturated",
    "u_left_px",
    "v_left_px",
    "u_right_px",
    "v_right_px",
    "rows_left",
    "rows_right",
    "t_cap_left_s",
    "t_cap_right_s",
    "speedometer_mps",
    "v_target_est_mps",
    "v_rel_est_mps",
    "v_rel_ct_mps",
    "v_target_source",
    "unc_x_m",
    "unc_y_m",
    "unc_z_m",
    "comp_x_m",
    "comp_y_m",
    "comp_z_m",
    "ct_x_m",
    "ct_y_m",
    "ct_z_m",
    "crb_frame_x_m",
    "crb_frame_y_m",
    "crb_frame_pos_m",
    "crb_ct_x_m",
    "crb_ct_y_m",
    "crb_ct_pos_m",
    "true_x_m",
    "true_y_m",
    "true_z_m",
    "true_v_rel_mps",
    "err_unc_x_m",
    "err_unc_y_m",
    "err_unc_z_m",
    "err_unc_m",
    "err_comp_x_m",
    "err_comp_y_m",
    "err_comp_z_m",
    "err_comp_m",
    "err_ct_x_m",
    "err_ct_y_m",
    "err_ct_z_m",
    "err_ct_m",
]


def _blank(fid: str) -> dict:
    r = {c: NAN for c in CSV_COLUMNS}
    r.update(
        frame_id=fid,
        track=-1,
        frame_index=-1,
        status="",
        usable=False,
        reason="",
        n_blobs=0,
        rows_left="",
        rows_right="",
        v_target_source="",
        lamp_centres="",
        n_saturated=0,
    )
    return r


def observe_frame(det: Detection, meta, log: dict, lamps: dict) -> FrameObs:
    """A usable frame's detection + header timing + logs -> the estimators' input.

    Capture times: the frame timestamp plus the weighted mean over each blob's rows of the
    declared row start (FrameMeta.row_start_s(), header timing) plus half the exposure.
    """
    starts = meta.row_start_s()
    rows, tcap, uv, var_u, var_v, spread_v, v_resp = [], [], [], [], [], [], []
    for b in (det.left, det.right):
        f = b.fit
        c = (f.u, f.v) if f is not None else (b.u, b.v)
        t = meta.t_frame_s + capture_time_s(c[1], starts, meta.exposure_s)
        tcap.append(t)
        uv.append(c)
        if f is not None:
            # A fitted lamp is one observation: its centre at the instant its centre row was
            # read (the fitted ellipse is symmetric about it); variances relative to the noise
            # model's zero-signal pixel variance, so that sigma_px keeps its meaning.
            ref = det.pixel_noise.read_var
            var_u.append(f.var_u / ref)
            var_v.append(f.var_v / ref)
            rows.append(
                (np.array([t]), np.array([f.u]), np.array([f.v]), np.array([f.var_u / ref]))
            )
            spread_v.append(f.a_v**2 / 4.0 + 1.0 / 12.0)  # a uniform ellipse's var of v, + box
            v_resp.append(f.row_response)
        else:
            var_u.append(b.var_u)
            var_v.append(b.var_v)
            rows.append(
                (
                    meta.t_frame_s + starts[b.rows] + meta.exposure_s / 2.0,
                    b.row_u,
                    b.rows + 0.5,
                    b.row_var_u,
                )
            )
            spread_v.append(b.spread_v)
            v_resp.append(None)
    return FrameObs(
        frame_id=meta.frame_id,
        t_frame_s=meta.t_frame_s,
        K=intrinsics(meta.fx_px, meta.fy_px, meta.cx_px, meta.cy_px),
        R_world_cam=R_world_camera(log["imu_yaw_deg"], log["imu_pitch_deg"], log["imu_roll_deg"]),
        lamp_offset_m=np.array([0.0, -float(lamps["separation_m"]), 0.0]),
        v_ego_mps=float(log["speedometer_mps"]),
        uv=np.array(uv),
        t_capture_s=np.array(tcap),
        var_u=np.array(var_u),
        var_v=np.array(var_v),
        rows=rows,
        line_dt_s=float(starts[1] - starts[0]) if starts.size > 1 else 0.0,
        spread_v=np.array(spread_v),
        v_response=v_resp,
    )


def measure_frame(
    fid: str,
    path,
    log: dict | None,
    lamps: dict,
    saturation_level: float | None = None,
    pixel_noise=None,
) -> tuple[dict, FrameObs | None]:
    """Read one frame, detect its lamps and turn them into an observation for the solvers.

    Returns (record, obs): the frame's CSV record (status, reason, centroids, capture times) and
    its FrameObs, or None when the frame is unusable (the record says why). Never raises for a
    bad frame: an unreadable file is the status "unreadable". Pure per frame, so it can run on
    a Dask worker (estimate_dataset(..., scheduler=...)). pixel_noise: the camera's declared
    estimate.pixel_noise.PixelNoise, or None to measure it per frame.
    """
    rec = _blank(fid)
    if log is not None:
        rec["speedometer_mps"] = log["speedometer_mps"]
        rec["t_frame_s"] = log["t_frame_s"]
        rec["track"] = log.get("track", -1)
        rec["frame_index"] = log.get("frame_index", -1)
    try:
        # Given, or the header's declared white level (if any).
        def level_of(meta):
            return (
                saturation_level
                if saturation_level is not None
                else saturation_threshold(meta.white_level)
            )  # noqa: E731

        # Only the lamps' rows are decoded where the header carries the signal's statistics.
        meta, signal, stats = read_signal_rows(
            path, lambda st, meta: rows_to_read(st, saturation_level=level_of(meta))
        )
        saturation_level = level_of(meta)
    except DatasetError as e:
        rec.update(status="unreadable", reason=str(e))
        return rec, None
    rec["t_frame_s"] = meta.t_frame_s
    if rec["track"] == -1:
        rec["track"], rec["frame_index"] = meta.track, meta.frame_index
    det = detect_lamps(
        signal,
        saturation_level=saturation_level,
        lamp_size_ratio=float(lamps["diameter_m"]) / float(lamps["separation_m"]),
        pixel_noise=pixel_noise,
        fit_max_radius_px=FIT_MAX_RADIUS_PX,
        stats=stats,
        smear_per_skew=smear_per_skew_of(meta),
    )
    del signal
    rec.update(
        status=det.status,
        reason=det.reason,
        usable=det.usable,
        n_blobs=len(det.blobs),
        background=det.background,
        noise=det.noise,
        threshold=det.threshold,
        n_saturated=det.n_saturated,
    )
    if det.left is not None:
        for side, b in (("left", det.left), ("right", det.right)):
            rec[f"u_{side}_px"], rec[f"v_{side}_px"] = b.u, b.v
            rec[f"rows_{side}"] = f"{b.rows[0]}-{b.rows[-1]}" if b.rows.size else ""
        fitted = [b.fit is not None for b in (det.left, det.right)]
        rec["lamp_centres"] = (
            "fit" if all(fitted) else ("fit+moments" if any(fitted) else "moments")
        )
    if log is None:
        rec.update(
            status="no_log_row",
            usable=False,
            reason=f"logs.csv has no row for {fid}: no attitude or speed"
            + (f"; {det.reason}" if det.reason else ""),
        )
        return rec, None
    if not det.usable:
        return rec, None
    o = observe_frame(det, meta, log, lamps)
    rec["t_cap_left_s"], rec["t_cap_right_s"] = o.t_capture_s - meta.t_frame_s
    return rec, o


def _measure_on_cluster(jobs, lamps, saturation_level, pixel_noise, scheduler: str):
    """measure_frame on a Dask cluster, results in job order. The workers read the frames
    themselves: the dataset must be on a filesystem they share (docs/cluster.md)."""
    from distributed import Client

    with Client(scheduler, timeout="10s") as client:
        futures = [
            client.submit(
                measure_frame,
                fid,
                str(path),
                log,
                lamps,
                saturation_level,
                pixel_noise,
                key=f"measure-{fid}",
                pure=False,
            )
            for fid, path, log in jobs
        ]
        for fut in futures:
            yield fut.result()


def estimate_dataset(
    ds: Dataset,
    *,
    saturation_level: float | None = None,
    window: int = 7,
    progress=None,
    scheduler: str | None = None,
    pixel_noise=None,
) -> tuple[list[dict], dict]:
    """Detect and estimate every frame of an open dataset (truth is not used).

    scheduler: a Dask scheduler address to spread the per-frame work (measure_frame) over, or
    None to run here; the track-level solves always run here. pixel_noise: the camera's
    declared photon-transfer curve (estimate.pixel_noise.PixelNoise; its white level also censors
    clipped pixels), or None to measure it frame by frame.

    Returns (records, info): one dict per frame (CSV_COLUMNS; truth/error columns NaN) in frame
    id order, and info with the measured centroid noise and notes.
    """
    records, obs_of = [], {}
    has_track_col = "track" in ds.logs
    ids = list(ds.frame_paths)
    jobs = [(fid, ds.frame_paths[fid], ds.log_row(fid)) for fid in ids]
    if scheduler:
        results = _measure_on_cluster(jobs, ds.lamps, saturation_level, pixel_noise, scheduler)
    else:
        results = (
            measure_frame(fid, path, log, ds.lamps, saturation_level, pixel_noise)
            for fid, path, log in jobs
        )
    for n, (rec, o) in enumerate(results):
        if progress:
            progress(n + 1, len(ids))
        records.append(rec)
        if o is not None:
            obs_of[rec["frame_id"]] = o
    # Log rows without a frame file are reported, not dropped.
    frame_set = set(ids)
    for fid in ds.logs["frame_id"]:
        if fid not in frame_set:
            rec = _blank(str(fid))
            rec.update(
                status="missing_frame",
                reason=f"logs.csv names {fid} but frames/{fid}.exr does not exist",
            )
            records.append(rec)
    # Tracks of usable frames.
    use = [r for r in records if r["frame_id"] in obs_of]
    key = None
    if use and (has_track_col or all(r["track"] >= 0 for r in use)):
        key = [r["track"] for r in use]
    groups = group_tracks(
        [r["frame_id"] for r in use],
        [r["t_frame_s"] for r in use],
        key,
        [r["frame_index"] for r in use] if key is not None else None,
    )
    resid, facs, dofs, ct_of, track_sigma = [], [], 0, {}, []
    notes = list(ds.notes)
    for g in groups:
        recs = [use[i] for i in g]
        obs = [obs_of[r["frame_id"]] for r in recs]
        for r, p in zip(recs, paper_track(obs, window=window)):
            r.update(
                unc_x_m=p["unc"][0],
                unc_y_m=p["unc"][1],
                unc_z_m=p["unc"][2],
                comp_x_m=p["comp"][0],
                comp_y_m=p["comp"][1],
                comp_z_m=p["comp"][2],
                v_target_est_mps=p["v_target_mps"],
                v_rel_est_mps=p["v_rel_mps"],
                v_target_source=p["v_target_source"],
            )
            sol_left = (
                np.array([p["comp"][0], p["comp"][1], p["comp"][2]])
                - 0.5 * obs_of[r["frame_id"]].lamp_offset_m
            )
            r["_left"] = sol_left
        try:
            ct = continuous_track(obs)
        except np.linalg.LinAlgError as e:
            notes.append(f"continuous-time fit failed for track {recs[0]['track']}: {e}")
            continue
        for k, r in enumerate(recs):
            r.update(
                ct_x_m=ct["mid"][k, 0],
                ct_y_m=ct["mid"][k, 1],
                ct_z_m=ct["mid"][k, 2],
                v_rel_ct_mps=float(ct["theta"][3]),
            )
            ct_of[r["frame_id"]] = (ct, k)
        resid.append(ct["residual_px"])
        facs.append(ct["var_factor"])
        dofs += len(ct["residual_px"]) - ct["n_params"]
        sig_t, dof_t = crb.measured_sigma(ct["residual_px"], ct["var_factor"], ct["n_params"])
        ct["sigma_px"] = sig_t if dof_t >= MIN_TRACK_DOF else None
        track_sigma.append(
            {
                "track": recs[0]["track"],
                "first_frame": recs[0]["frame_id"],
                "sigma_px": sig_t,
                "dof": dof_t,
            }
        )
    sigma = NAN
    if dofs > 0:
        r_all, f_all = np.concatenate(resid), np.concatenate(facs)
        sigma = float(np.sqrt((r_all**2 / f_all).sum() / dofs))
    # The bounds' noise: the declared camera's when every usable frame's centres come from the
    # lamp fits (whose variances that noise model sets); else the measured scale, which also
    # takes up what the noise model misses (render sampling noise, model errors).
    declared = (
        pixel_noise is not None and bool(use) and all(r["lamp_centres"] == "fit" for r in use)
    )
    sigma_measured = sigma
    if declared:
        sigma = math.sqrt(pixel_noise.read_var)
    for r in use:
        o = obs_of[r["frame_id"]]
        left = r.pop("_left", None)
        if not np.isfinite(sigma) or left is None:
            continue
        cov = crb.frame_bound(
            o.uv, o.R_world_cam, o.K, left, o.lamp_offset_m, o.var_u, o.var_v, sigma
        )
        r.update(
            crb_frame_x_m=math.sqrt(cov[0, 0]),
            crb_frame_y_m=math.sqrt(cov[1, 1]),
            crb_frame_pos_m=math.sqrt(np.trace(cov)),
        )
        if r["frame_id"] in ct_of:
            ct, k = ct_of[r["frame_id"]]
            s_t = sigma if declared else (ct["sigma_px"] or sigma)
            cov = crb.bound_cov(ct["J1"] / s_t**2, ct["G"][k])
            r.update(
                crb_ct_x_m=math.sqrt(cov[0, 0]),
                crb_ct_y_m=math.sqrt(cov[1, 1]),
                crb_ct_pos_m=math.sqrt(np.trace(cov)),
            )
    for r in records:
        r.pop("_left", None)
    centres = {}
    for r in records:
        if r["lamp_centres"]:
            centres[r["lamp_centres"]] = centres.get(r["lamp_centres"], 0) + 1
    info = {
        "sigma_px": sigma_measured,
        "sigma_dof": dofs,
        "bound_noise": {
            "source": "declared" if declared else "measured",
            "sigma_px": sigma,
            "measured_over_declared": (sigma_measured / sigma) if declared else None,
        },
        "n_tracks": len(groups),
        "notes": notes,
        "track_sigma": track_sigma,
        "pixel_noise": {
            "source": pixel_noise.source
            if pixel_noise is not None
            else "measured per frame (background spread, lamps' residuals)",
            "read_var": getattr(pixel_noise, "read_var", None),
            "shot_per_unit": getattr(pixel_noise, "shot_per_unit", None),
            "white_level": getattr(pixel_noise, "white_level", None),
            "frames_by_lamp_centres": centres,
            "meaning": "lamp_centres: fit = both lamps' maximum-likelihood "
            "image fits (estimate.lampfit), moments = intensity-"
            "weighted centroids (lamps above "
            f"{FIT_MAX_RADIUS_PX} px or a fit that failed)",
        },
    }
    return records, info


def evaluate(
    dataset_dir: Path,
    out_dir: Path | None = None,
    *,
    saturation_level=None,
    window: int = 7,
    plots: bool = True,
    progress=None,
    scheduler: str | None = None,
    pixel_noise=None,
) -> tuple[dict, Path]:
    """Estimate, score and write results/<dataset>/; returns (summary, out_dir).

    Raises DatasetError if the dataset itself cannot be opened (missing folder, logs.csv, ...).
    """
    ds = open_dataset(Path(dataset_dir))
    out = Path(out_dir) if out_dir is not None else Path("results") / ds.name
    records, info = estimate_dataset(
        ds,
        saturation_level=saturation_level,
        window=window,
        progress=progress,
        scheduler=scheduler,
        pixel_noise=pixel_noise,
    )
    has_truth = score_records(records, ds)
    summary = summarize(records, info, ds.name, has_truth)
    out.mkdir(parents=True, exist_ok=True)
    write_table(out / "frames.csv", CSV_COLUMNS, records)
    summary["tables"] = write_evaluation_tables(out, records)  # tidy Parquet beside the CSV
    if plots:
        summary["plots"] = write_plots(records, summary, out)
    write_text_atomic(out / "summary.json", json.dumps(jsonable(summary), indent=1) + "\n")
    return summary, out
