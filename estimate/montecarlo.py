"""The Cramér-Rao bound checked by Monte Carlo: many noise draws of one noise-free track.

A track is rendered once without noise; each draw adds the sensor's noise to every frame (a
function the caller gives, e.g. the sensor_noise effect's image()), then detection, the lamp
fits and both estimators run as in `v2v evaluate`. Over the draws, per frame: the estimators'
mean error (bias) and spread against the bounds they claim - the per-frame bound
(crb.frame_bound, the paper's two centroids and three unknowns) for the compensated estimator,
the track bound (continuous_track's information) for the continuous-time one. Both bounds use
the declared pixel noise (its zero-signal variance scales the variance factors), not a
per-draw measured one, so that the check tests the noise model too.

Quantity: the lamps' midpoint minus the camera centre, world axes, m, at each t_frame_s
(estimate.evaluate).
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from frames.dataset import open_dataset
from frames.errors import DatasetError
from frames.exr import read_frame

from . import crb
from .detect import detect_lamps
from .frame_fit import fit_detections
from .lamp_model import smear_per_skew_of
from .measure import observe_frame
from .track import continuous_track, paper_track


def noise_draws(
    frames,
    logs,
    lamps: dict,
    truth_mid_m: np.ndarray,
    add_noise,
    pixel_noise,
    n_draws: int = 200,
    seed: int = 0,
    window: int = 7,
    crop_margin_px: int = 60,
) -> dict:
    """Run both estimators over n_draws noisy copies of one track.

    frames: list of (FrameMeta, clean signal (H, W)) of one track, in time order; logs: one
    dict per frame (imu_*_deg, speedometer_mps); lamps: {"separation_m", "diameter_m"};
    truth_mid_m: (n_frames, 3) true midpoints, m; add_noise(signal, meta, rng) -> noisy signal;
    pixel_noise: estimate.pixel_noise.PixelNoise the detector is told (declared). crop_margin_px:
    the draws cover the clean frame's lamps plus this margin (a full 3600 x 2400 frame per
    draw would cost seconds); the estimates are in frame coordinates all the same.
    Returns {"compensated": {...}, "continuous": {...}, "n_draws", "n_failed", "reasons"}: per
    estimator "error" (n_ok, n_frames, 3) m and "bound_cov" (n_frames, 3, 3) m^2 (mean over
    draws), and "clean_error" (n_frames, 3) m: the same pipeline on the noise-free frames (the
    declared noise model still weights the fits, without its floor; None if a clean frame is
    unusable): what the frames' content (a render's own sampling noise, the lamp model's
    limits) alone gives. A draw in which a frame is unusable is counted in n_failed with its
    reason, and left out (never silently).
    """
    rng = np.random.default_rng(seed)
    sigma = math.sqrt(pixel_noise.read_var)
    ratio = float(lamps["diameter_m"]) / float(lamps["separation_m"])
    err = {"compensated": [], "continuous": []}
    bound = {"compensated": [], "continuous": []}
    t_cap = []
    reasons: dict[str, int] = {}
    # Detection per draw; the lamp fits of one frame's draws in one batch (same fits as
    # detect_lamps makes with a declared noise model, the per-call overhead shared).
    # Only a box around the lamps is drawn and searched (crop_margin_px of background around
    # them: enough for the background's statistics), then shifted back to frame coordinates.
    dets = []  # (n_frames, n_draws)
    n_moments = 0  # lamps whose fit failed (moments used)
    for meta, clean in frames:
        y0, y1, x0, x1 = _lamp_box(clean, ratio, crop_margin_px)
        crop = np.ascontiguousarray(clean[y0:y1, x0:x1])
        imgs = [add_noise(crop, meta, rng) for _ in range(n_draws)] + [crop]
        row = [detect_lamps(im, lamp_size_ratio=ratio, fit_max_radius_px=0) for im in imgs]
        ok = [k for k, d in enumerate(row) if d.usable]
        # The noise-free frame (last) is fitted without the noise's floor: it has no noise
        # for the ADC to clip, and a dark pixel exactly at the floor is not the floor's mean.
        for sel, noise in (
            ([k for k in ok if k < n_draws], pixel_noise),
            ([k for k in ok if k == n_draws], replace(pixel_noise, floor=None)),
        ):
            if sel:
                fit_detections(
                    [imgs[k] for k in sel],
                    [row[k] for k in sel],
                    noise,
                    [0.5 * ratio * abs(row[k].right.u - row[k].left.u) for k in sel],
                    smear_per_skew_of(meta),
                )
        for d in row:
            _shift(d, x0, y0)
        n_moments += sum(
            b.fit is None for d in row[:n_draws] if d.usable for b in (d.left, d.right)
        )
        dets.append(row)
    clean_err = None
    for j in range(n_draws + 1):  # the last "draw" is the noise-free frame itself
        obs = []
        for (meta, _), log, row in zip(frames, logs, dets):
            det = row[j]
            if not det.usable:
                if j < n_draws:
                    reasons[det.status] = reasons.get(det.status, 0) + 1
                break
            obs.append(observe_frame(det, meta, log, lamps))
        if len(obs) < len(frames):
            continue
        paper = paper_track(obs, window=window)
        ct = continuous_track(obs)
        comp = np.array([p["comp"] for p in paper])
        if j == n_draws:
            clean_err = {"compensated": comp - truth_mid_m, "continuous": ct["mid"] - truth_mid_m}
            continue
        t_cap.append([o.t_capture_s.mean() for o in obs])
        err["compensated"].append(comp - truth_mid_m)
        err["continuous"].append(ct["mid"] - truth_mid_m)
        bound["compensated"].append(
            np.array(
                [
                    crb.frame_bound(
                        o.uv,
                        o.R_world_cam,
                        o.K,
                        c - 0.5 * o.lamp_offset_m,
                        o.lamp_offset_m,
                        o.var_u,
                        o.var_v,
                        sigma,
                    )
                    for o, c in zip(obs, comp)
                ]
            )
        )
        J = ct["J1"] / sigma**2
        bound["continuous"].append(np.array([crb.bound_cov(J, G) for G in ct["G"]]))
    out = {
        "n_draws": n_draws,
        "n_failed": n_draws - len(err["continuous"]),
        "reasons": reasons,
        "n_lamps_on_moments": n_moments,
    }
    for m in err:
        e = np.array(err[m])
        out[m] = {
            "error": e,
            "bound_cov": np.mean(bound[m], axis=0) if bound[m] else None,
            "clean_error": None if clean_err is None else clean_err[m],
        }
    if bound["compensated"]:
        # What the paper's method attains when every frame is efficient (its speed's error
        # through the capture-to-frame shift): crb.compensated_cov.
        out["compensated"]["paper_cov"] = crb.compensated_cov(
            out["compensated"]["bound_cov"],
            np.array([m.t_frame_s for m, _ in frames]),
            np.mean(t_cap, axis=0),
            window,
        )
    return out


def _lamp_box(clean: np.ndarray, ratio: float, margin: int) -> tuple[int, int, int, int]:
    """(y0, y1, x0, x1) of the clean frame's two lamps grown by margin px, clipped to it."""
    det = detect_lamps(clean, lamp_size_ratio=ratio, fit_max_radius_px=0)
    if det.left is None:
        raise ValueError(f"the noise-free frame shows no lamp pair ({det.status}: {det.reason})")
    H, W = clean.shape
    bx = [det.left.bbox, det.right.bbox]
    x0 = max(0, min(b[0] for b in bx) - margin)
    x1 = min(W, max(b[0] + b[2] for b in bx) + margin)
    y0 = max(0, min(b[1] for b in bx) - margin)
    y1 = min(H, max(b[1] + b[3] for b in bx) + margin)
    return y0, y1, x0, x1


def _shift(det, dx: int, dy: int) -> None:
    """Move a detection made on a crop to the frame's coordinates (px), in place."""
    for b in det.blobs:
        b.u += dx
        b.v += dy
        b.row_u = b.row_u + dx
        b.rows = b.rows + dy
        b.bbox = (b.bbox[0] + dx, b.bbox[1] + dy, b.bbox[2], b.bbox[3])
        if b.fit is not None:
            b.fit.u += dx
            b.fit.v += dy


def check(result: dict) -> dict:
    """Per estimator and frame: spread / bound (3-D: sqrt of the covariance traces), and the
    mean error of each axis in units of that axis' spread, with its Monte Carlo standard error
    (1 / sqrt(n)). Plain numbers for a report or a test."""
    out = {}
    for m in ("compensated", "continuous"):
        e, B = result[m]["error"], result[m]["bound_cov"]
        n = e.shape[0]
        spread = np.sqrt(
            np.trace(
                np.einsum("dfi,dfj->fij", e - e.mean(axis=0), e - e.mean(axis=0)) / (n - 1),
                axis1=1,
                axis2=2,
            )
        )
        lim = np.sqrt(np.trace(B, axis1=1, axis2=2))
        sd = e.std(axis=0, ddof=1)  # (n_frames, 3)
        out[m] = {
            "spread_over_bound": spread / lim,
            "spread_m": spread,
            "bound_m": lim,
            "bias_over_sigma": e.mean(axis=0) / sd,
            "bias_m": e.mean(axis=0),
            "bias_se_over_sigma": 1.0 / math.sqrt(n),
            "n": n,
        }
        if "paper_cov" in result[m]:
            out[m]["spread_over_paper_cov"] = spread / np.sqrt(
                np.trace(result[m]["paper_cov"], axis1=1, axis2=2)
            )
    return out


def track_bias(result: dict) -> dict:
    """Per estimator: the track's mean error per axis (x, y) over all its frames and draws -
    what averaging frames cannot remove - against its per-frame bound (RMS over the frames of
    crb.frame_bound, the compensated result's bound_cov; the same yardstick for both estimators,
    as estimate.scoring.track_bias uses), with the Monte Carlo standard error of that ratio
    (the spread over draws of each draw's track mean / sqrt(n)). Plain numbers for a report or
    a test: {"compensated": {"ratio": (2,), "se": (2,), "bias_m": (2,), "frame_bound_m": (2,),
    "clean_ratio": (2,) the noise-free frames' track mean over the same bound (no Monte Carlo
    error: the frames' content alone)}, "continuous": {...}}."""
    B = result["compensated"]["bound_cov"]
    frame_bound = np.sqrt(np.mean(np.diagonal(B, axis1=1, axis2=2)[:, :2], axis=0))  # (2,)
    out = {}
    for m in ("compensated", "continuous"):
        per_draw = result[m]["error"][:, :, :2].mean(axis=1)  # (n, 2), m
        n = per_draw.shape[0]
        bias = per_draw.mean(axis=0)
        clean = result[m].get("clean_error")
        out[m] = {
            "ratio": bias / frame_bound,
            "bias_m": bias,
            "frame_bound_m": frame_bound,
            "se": per_draw.std(axis=0, ddof=1) / math.sqrt(n) / frame_bound,
            "n": n,
            "clean_ratio": None if clean is None else clean[:, :2].mean(axis=0) / frame_bound,
        }
    return out


def dataset_noise_draws(
    dataset_dir,
    add_noise,
    pixel_noise,
    n_draws: int = 200,
    seed: int = 0,
    window: int = 7,
    on_track=None,
) -> list[dict]:
    """noise_draws + check for every track of a noise-free dataset (rendered once, e.g. by
    `v2v render-dataset` without sensor_noise): per track its first frame id, range (m), lateral
    offset (m), true v_rel (m/s), check()'s numbers and track_bias(), and frames_left_out
    ({frame id: why}: no log or truth row, an unreadable frame; a track with none left is
    listed with only that); on_track(done, total) before the first track and after each (a
    progress bar). Needs truth.csv. Raises frames.errors.DatasetError for a
    dataset that cannot be opened, ValueError without truth."""
    ds = open_dataset(Path(dataset_dir))
    if ds.truth is None:
        raise ValueError(f"{dataset_dir}: no truth.csv: the Monte Carlo check needs the truth")
    by_track: dict = {}
    left_out: dict = {}  # track (None: not known) -> {frame id: why}, never silent
    for fid, path in ds.frame_paths.items():
        log = ds.log_row(fid)
        truth = ds.truth_row(fid)
        track = None if log is None else log.get("track")
        if log is None or truth is None:
            left_out.setdefault(track, {})[fid] = (
                f"no row in {'logs.csv' if log is None else 'truth.csv'}"
            )
            continue
        try:
            frame = read_frame(path)
        except DatasetError as e:  # one bad frame leaves its track shorter, not the run dead
            left_out.setdefault(track, {})[fid] = str(e)
            continue
        by_track.setdefault(track if track is not None else frame.meta.track, []).append(
            (frame.meta.t_frame_s, frame.meta, frame.signal, log, truth)
        )
    out = [
        {
            "track": t,
            "n_failed": n_draws,
            "reasons": {"no usable frame": n_draws},
            "frames_left_out": why,
        }
        for t, why in left_out.items()
        if t not in by_track
    ]
    if on_track is not None:
        on_track(0, len(by_track))
    for k, (track, items) in enumerate(sorted(by_track.items(), key=lambda kv: float(kv[0]))):
        items.sort(key=lambda it: it[0])
        frames = [(it[1], it[2]) for it in items]
        logs = [it[3] for it in items]
        truth = np.array([[it[4]["rel_x_m"], it[4]["rel_y_m"], it[4]["rel_z_m"]] for it in items])
        res = noise_draws(
            frames, logs, ds.lamps, truth, add_noise, pixel_noise, n_draws, seed + k, window
        )
        t0 = items[0][4]
        out.append(
            {
                "track": track,
                "first_frame": items[0][1].frame_id,
                "range_m": float(np.mean(truth[:, 0])),
                "lateral_m": float(truth[0, 1]),
                "v_rel_mps": float(t0["target_speed_mps"] - t0["ego_speed_mps"]),
                "n_failed": res["n_failed"],
                "reasons": res["reasons"],
                "frames_left_out": left_out.get(track, {}),
                **(
                    {**check(res), "track_bias": track_bias(res)}
                    if res["n_failed"] < n_draws - 2
                    else {}
                ),
            }
        )
        if on_track is not None:
            on_track(k + 1, len(by_track))
    return out
