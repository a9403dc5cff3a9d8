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
from .codec import codec_frame_cov
from .detect import FIT_MAX_RADIUS_PX
from .measure import CSV_COLUMNS, blank_record, measure_frame, previous_pair
from .plots import write_plots
from .scoring import jsonable, score_records, summarize
from .tables import write_evaluation_tables
from .track import group_tracks
from .track_fits import continuous_fits_info, estimate_tracks


def lamps_of_track(lamps: dict, log: dict | None) -> dict:
    """The lamp geometry (m) a frame is solved with: lamps.json's, with the "per_track" entry of
    the frame's track (its logs.csv track id as a string, e.g. {"per_track": {"3":
    {"separation_m": 1.6, "target": "truck"}}}: a truck among cars) over it; a frame of a track without an entry
    (or a frame without a track) takes lamps.json's own."""
    per_track = lamps.get("per_track") or {}
    own = {k: v for k, v in lamps.items() if k != "per_track"}
    track = (log or {}).get("track")
    if track is None or not per_track:
        return own
    key = str(int(track)) if float(track).is_integer() else str(track)
    # (its "target" names the vehicle for diagnose's lamp_geometry: no geometry)
    return {**own, **{k: v for k, v in per_track.get(key, {}).items() if k != "target"}}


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


def _measure_records(ds: Dataset, saturation_level, pixel_noise, scheduler, progress):
    """Every frame measured (here or on a Dask cluster), in frame id order: (records, obs_of)
    with obs_of {frame_id: FrameObs} for the usable ones. The only part that reads frames."""
    ids = list(ds.frame_paths)
    jobs = [(fid, ds.frame_paths[fid], ds.log_row(fid)) for fid in ids]
    if scheduler:
        results = _measure_on_cluster(jobs, ds.lamps, saturation_level, pixel_noise, scheduler)
    else:
        results = _measure_in_order(jobs, ds.lamps, saturation_level, pixel_noise)
    records, obs_of = [], {}
    for n, (rec, o) in enumerate(results):
        if progress:
            progress(n + 1, len(ids))
        records.append(rec)
        if o is not None:
            obs_of[rec["frame_id"]] = o
    return records, obs_of


def missing_frame_records(logged_ids, frame_ids) -> list[dict]:
    """A record for each logs.csv row without a frame file: reported, not dropped."""
    have = set(frame_ids)
    out = []
    for fid in logged_ids:
        if fid not in have:
            rec = blank_record(str(fid))
            rec.update(
                status="missing_frame",
                reason=f"logs.csv names {fid} but frames/{fid}.exr does not exist",
            )
            out.append(rec)
    return out


def track_groups(use: list[dict], has_track_col: bool) -> list[list[int]]:
    """Indices into use (the usable frames' records) per track, each sorted in time: by the
    logs' (or headers') track and frame_index where every frame has one, else by time gaps."""
    key = None
    if use and (has_track_col or all(r["track"] >= 0 for r in use)):
        key = [r["track"] for r in use]
    return group_tracks(
        [r["frame_id"] for r in use],
        [r["t_frame_s"] for r in use],
        key,
        [r["frame_index"] for r in use] if key is not None else None,
    )


def pooled_sigma(fits: list[dict]) -> tuple[float, int]:
    """(sigma_px, dof) pooled over the tracks' continuous fits' weighted residuals; NaN, 0
    without any degree of freedom."""
    dofs = sum(len(ct["residual_px"]) - ct["n_params"] for ct in fits)
    if dofs <= 0:
        return math.nan, dofs
    r_all = np.concatenate([ct["residual_px"] for ct in fits])
    f_all = np.concatenate([ct["var_factor"] for ct in fits])
    return float(np.sqrt((r_all**2 / f_all).sum() / dofs)), dofs


def bound_columns(o, left, sigma, ct_k, declared) -> dict:
    """A usable frame's Cramér-Rao bound columns: the per-frame solve's at its compensated left
    lamp position (m, world) and, where its track has a continuous fit (ct_k = (ct, k)), the
    track's; sigma: the pooled (or declared) pixel-noise scale, px. A declared codec's centroid
    variance (o.codec_var_px2, estimate.codec) adds to the pixel noise's in both."""
    cv = o.codec_var_px2 / sigma**2
    cov = crb.frame_bound(
        o.uv, o.R_world_cam, o.K, left, o.lamp_offset_m, o.var_u + cv, o.var_v + cv, sigma
    )
    cols = {
        "crb_frame_x_m": math.sqrt(cov[0, 0]),
        "crb_frame_y_m": math.sqrt(cov[1, 1]),
        "crb_frame_pos_m": math.sqrt(np.trace(cov)),
    }
    if ct_k is not None:
        ct, k = ct_k
        s_t = sigma if declared else (ct["sigma_px"] or sigma)
        cov = crb.bound_cov(ct["J1"] / s_t**2, ct["G"][k])
        codec = codec_frame_cov(o, left)
        cov = cov if codec is None else cov + codec
        cols.update(
            crb_ct_x_m=math.sqrt(cov[0, 0]),
            crb_ct_y_m=math.sqrt(cov[1, 1]),
            crb_ct_pos_m=math.sqrt(np.trace(cov)),
        )
    return cols


def lamp_centre_counts(records: list[dict]) -> dict:
    """{lamp_centres kind: frames} over the frames that have lamp centres."""
    centres = {}
    for r in records:
        if r["lamp_centres"]:
            centres[r["lamp_centres"]] = centres.get(r["lamp_centres"], 0) + 1
    return centres


def pixel_noise_info(pixel_noise, records: list[dict]) -> dict:
    """summary.json's pixel_noise entry: the declared noise model (or that it was measured)."""
    return {
        "source": pixel_noise.source
        if pixel_noise is not None
        else "measured per frame (background spread, lamps' residuals)",
        "read_var": getattr(pixel_noise, "read_var", None),
        "shot_per_unit": getattr(pixel_noise, "shot_per_unit", None),
        "white_level": getattr(pixel_noise, "white_level", None),
        "frames_by_lamp_centres": lamp_centre_counts(records),
        "meaning": "lamp_centres: fit = both lamps' maximum-likelihood "
        "image fits (estimate.lampfit), moments = intensity-"
        "weighted centroids (lamps above "
        f"{FIT_MAX_RADIUS_PX} px or a fit that failed)",
    }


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
    records, obs_of = _measure_records(ds, saturation_level, pixel_noise, scheduler, progress)
    records += missing_frame_records(ds.logs["frame_id"], ds.frame_paths)
    use = [r for r in records if r["frame_id"] in obs_of]
    groups = track_groups(use, "track" in ds.logs)
    notes = list(ds.notes)
    est = estimate_tracks(use, obs_of, groups, window, notes)
    fits_info = continuous_fits_info(len(groups), est["refused"])
    if fits_info["refused"]:
        kinds = ", ".join(f"{k} {n}" for k, n in sorted(fits_info["refused"].items()))
        notes.append(
            f"continuous-time fit refused for {len(est['refused'])} of {len(groups)} tracks "
            f"({kinds}; summary.json continuous_fits says which)"
        )
    sigma_measured, dofs = pooled_sigma(est["fits"])
    # The bounds' noise: the declared camera's when every usable frame's centres come from the
    # lamp fits (whose variances that noise model sets); else the measured scale, which also
    # takes up what the noise model misses (render sampling noise, model errors).
    declared = (
        pixel_noise is not None and bool(use) and all(r["lamp_centres"] == "fit" for r in use)
    )
    sigma = math.sqrt(pixel_noise.read_var) if declared else sigma_measured
    if np.isfinite(sigma):
        for r in use:
            fid = r["frame_id"]
            r.update(
                bound_columns(obs_of[fid], est["left"][fid], sigma, est["ct_of"].get(fid), declared)
            )
    # Blobs detection left out as a codec's ringing (estimate.codec), over all frames.
    ringing = sum(int(r.pop("_n_ringing", 0) or 0) for r in records)
    info = {
        "sigma_px": sigma_measured,
        "sigma_dof": dofs,
        "bound_noise": {
            "source": "declared" if declared else "measured",
            "sigma_px": sigma,
            "measured_over_declared": (sigma_measured / sigma) if declared else None,
            # Usable frames whose bounds also carry a declared codec's centroid noise.
            "codec_frames": sum(bool(np.any(obs_of[r["frame_id"]].codec_var_px2 > 0)) for r in use),
        },
        "n_tracks": len(groups),
        "codec_ringing_blobs": ringing,
        "notes": notes,
        "track_sigma": est["track_sigma"],
        "continuous_fits": fits_info,
        "pixel_noise": pixel_noise_info(pixel_noise, records),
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
