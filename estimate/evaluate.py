"""Run detection and the estimators over a dataset; score against truth; write results.

Per frame (estimate.measure: the record and the observation): status (estimate.detect.STATUSES),
image coordinates, capture times; here, per track: three estimates of the lamps' midpoint
relative to the camera centre in world axes at the frame timestamp t_frame_s (uncompensated, the
paper's compensated, continuous-time), their Cramér-Rao bounds, the truth and the errors. A bad
frame is a status with a reason, never an exception; it is kept in the CSV and counted in the
summary, and only ``usable`` frames enter the error statistics. Scoring and the summary's
statistics: estimate.scoring; the figures: estimate.plots, drawn from the results.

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
from frames.tables import write_table

from . import crb
from .crb import MIN_TRACK_DOF
from .detect import FIT_MAX_RADIUS_PX
from .measure import CSV_COLUMNS, blank_record, measure_frame, previous_pair
from .plots import write_plots
from .scoring import jsonable, score_records, summarize
from .tables import write_evaluation_tables
from .track import continuous_track, group_tracks, paper_track


def lamps_of_track(lamps: dict, log: dict | None) -> dict:
    """The lamp geometry (m) a frame is solved with: lamps.json's, with the "per_track" entry of
    the frame's track (its logs.csv track id as a string, e.g. {"per_track": {"3":
    {"separation_m": 1.6}}}: a truck among cars) over it; a frame of a track without an entry
    (or a frame without a track) takes lamps.json's own."""
    per_track = lamps.get("per_track") or {}
    own = {k: v for k, v in lamps.items() if k != "per_track"}
    track = (log or {}).get("track")
    if track is None or not per_track:
        return own
    key = str(int(track)) if float(track).is_integer() else str(track)
    return {**own, **per_track.get(key, {})}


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
                lamps_of_track(lamps, log),
                saturation_level,
                pixel_noise,
                key=f"measure-{fid}",
                pure=False,
            )
            for fid, path, log in jobs
        ]
        for fut in futures:
            yield fut.result()


def _measure_in_order(jobs, lamps, saturation_level, pixel_noise):
    """measure_frame frame by frame here, each handed its predecessor's lamp pair when that is
    the previous frame of the same track (track continuity among other lights)."""
    rec = None
    for fid, path, log in jobs:
        prev = previous_pair(rec, log)
        rec, o = measure_frame(
            fid, path, log, lamps_of_track(lamps, log), saturation_level, pixel_noise, prev
        )
        yield rec, o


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
        results = _measure_in_order(jobs, ds.lamps, saturation_level, pixel_noise)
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
            rec = blank_record(str(fid))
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
    sigma = math.nan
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
