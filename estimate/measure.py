"""One frame measured: read it, detect its lamps, and make its record and observation.

The record is one row of frames.csv (CSV_COLUMNS): status (estimate.detect.STATUSES), reason,
image coordinates, capture times; the dataset driver (estimate.evaluate) fills in the
estimates, bounds, truth and errors. The observation (estimate.track.FrameObs) is what the
solvers take from a usable frame: its lamp centres, their capture times and variances, the
camera's intrinsics and attitude. A bad frame is a status with a reason, never an exception.
Pure per frame, so measure_frame can run on a Dask worker.
"""

from __future__ import annotations

import numpy as np

from frames.errors import DatasetError
from frames.exr import read_signal, read_signal_rows
from frames.response import linearize_frame, pixel_format
from frames.sensor import saturation_threshold
from scenes.coordinates import R_world_camera

from .codec import centroid_var_px2, codec_of
from .codec_shift import pair_codec_shift, subtract_shift
from .detect import FIT_MAX_RADIUS_PX, Detection, detect_lamps, rows_to_read
from .lamp_model import smear_per_skew_of
from .pairing import geometry_of
from .solver import capture_time_s, intrinsics
from .track import FrameObs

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


def blank_record(fid: str) -> dict:
    """A frame's record before anything is known of it: NaN numbers, empty text, unusable."""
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


def pair_centres(win, det_kwargs: dict):
    """The lamp pair's centres ((u_l, v_l), (u_r, v_r)) px detect_lamps finds in a window (its
    fits', else its moments'), or None where it finds no usable pair."""
    d = detect_lamps(win, **det_kwargs)
    if not d.usable:
        return None
    return [(b.fit.u, b.fit.v) if b.fit is not None else (b.u, b.v) for b in (d.left, d.right)]


def observe_frame(
    det: Detection, meta, log: dict, lamps: dict, codec=None, codec_cov=None
) -> FrameObs:
    """A usable frame's detection + header timing + logs -> the estimators' input.

    Capture times: the frame timestamp plus the weighted mean over each blob's rows of the
    declared row start (FrameMeta.row_start_s(), header timing) plus half the exposure.
    codec: the header's compression effect (estimate.codec.codec_of) or None: each lamp's
    codec centroid variance (px^2) goes with the observation for the bound; codec_cov: the
    pair's (4, 4) px^2 for the frame's own pair (estimate.codec.pair_shift_cov), which replaces
    it where given (its diagonal per lamp for the per-frame bound).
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
        codec_var_px2=(
            np.array(
                [
                    centroid_var_px2(codec, b) if codec is not None else 0.0
                    for b in (det.left, det.right)
                ]
            )
            if codec_cov is None
            else np.diag(codec_cov).reshape(2, 2).mean(axis=1)
        ),
        codec_cov_px2=codec_cov,
    )


def _attitude(log: dict | None) -> np.ndarray:
    """The camera attitude the logs' IMU angles say (level without a log row)."""
    if log is None:
        return R_world_camera(0.0, 0.0, 0.0)
    return R_world_camera(log["imu_yaw_deg"], log["imu_pitch_deg"], log["imu_roll_deg"])


def previous_pair(rec: dict | None, log: dict | None):
    """The lamp pair of rec, the previous frame's record, for the frame whose log row is log:
    ((u, v) left, (u, v) right) px when rec is that frame's predecessor in the same track and
    holds a pair; else None (track continuity, estimate.pairing)."""
    if rec is None or log is None or not np.isfinite(rec["u_left_px"]):
        return None
    if rec["track"] != log.get("track", -2) or log.get("frame_index", -2) != rec["frame_index"] + 1:
        return None
    return ((rec["u_left_px"], rec["v_left_px"]), (rec["u_right_px"], rec["v_right_px"]))


def measure_frame(
    fid: str,
    path,
    log: dict | None,
    lamps: dict,
    saturation_level: float | None = None,
    pixel_noise=None,
    previous=None,
) -> tuple[dict, FrameObs | None]:
    """Read one frame, detect its lamps and turn them into an observation for the solvers.

    Returns (record, obs): the frame's CSV record (status, reason, centroids, capture times) and
    its FrameObs, or None when the frame is unusable (the record says why). Never raises for a
    bad frame: an unreadable file is the status "unreadable". Pure per frame, so it can run on
    a Dask worker (estimate.evaluate.estimate_dataset(..., scheduler=...)). pixel_noise: the
    camera's declared estimate.pixel_noise.PixelNoise, or None to measure it per frame.
    previous: the previous frame's lamp pair in the same track, ((u, v) left, (u, v) right) px,
    for choosing the target among other lights (estimate.pairing), or None.
    """
    rec = blank_record(fid)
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
        sites = None
        if not pixel_format(meta).linear_grey:
            # Encoded or mosaic pixels: the whole frame made linear grey light before any
            # statistic, threshold, moment or fit (frames.response); clipped pixels +inf; a
            # mosaic's lamps fitted site by site (frames.response.SiteSampling).
            meta, signal = read_signal(path)
            (signal, sites), stats = linearize_frame(signal, meta, saturation_level), None
            saturation_level = None
    except DatasetError as e:
        rec.update(status="unreadable", reason=str(e))
        return rec, None
    rec["t_frame_s"] = meta.t_frame_s
    codec = codec_of(meta)
    if rec["track"] == -1:
        rec["track"], rec["frame_index"] = meta.track, meta.frame_index
    det_kwargs = dict(
        saturation_level=saturation_level,
        lamp_size_ratio=float(lamps["diameter_m"]) / float(lamps["separation_m"]),
        pixel_noise=pixel_noise,
        fit_max_radius_px=FIT_MAX_RADIUS_PX,
        smear_per_skew=smear_per_skew_of(meta),
        codec=codec,
    )
    det = detect_lamps(
        signal,
        **det_kwargs,
        stats=stats,
        geometry=geometry_of(meta, _attitude(log), lamps),
        previous=previous,
        sites=sites,
    )
    codec_pair = None  # the codec's shift of this pair, predicted (estimate.codec_shift)
    if codec is not None and det.usable:
        codec_pair = pair_codec_shift(det, codec, lambda w: pair_centres(w, det_kwargs))
    del signal, sites
    rec.update(
        status=det.status,
        reason=det.reason,
        usable=det.usable,
        n_blobs=len(det.blobs),
        background=det.background,
        noise=det.noise,
        threshold=det.threshold,
        n_saturated=det.n_saturated,
        _n_ringing=det.n_ringing,  # (estimate_dataset sums it into its info, not frames.csv)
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
    o = observe_frame(det, meta, log, lamps, codec, codec_pair and codec_pair.cov_px2)
    o = subtract_shift(o, codec_pair)
    rec["t_cap_left_s"], rec["t_cap_right_s"] = o.t_capture_s - meta.t_frame_s
    return rec, o
