"""The estimators over one dataset's tracks: the paper's per frame and the continuous-time fit
per track (estimate.track), the columns they fill in evaluate's records, and the checks that
keep a continuous fit that is no measurement out of the results (refused, counted, reported).

Positions: the lamps' midpoint relative to the camera centre, world axes, metres
(scenes.coordinates), at each frame's timestamp t_frame_s. No I/O: estimate.evaluate reads the
frames and writes the results.
"""

from __future__ import annotations

import numpy as np

from . import crb
from .crb import MIN_TRACK_DOF
from .track import CT_MIN_INSTANTS, CT_N_PARAMS, continuous_track, paper_track

# A continuous fit whose range at some frame is outside [1/F, F] x the track's per-frame solves'
# ranges is a failed fit, not a measurement: both see the same lamp images, and a factor F = 2
# in range is a factor 2 in the lamps' image separation, far beyond any centroid noise.
RANGE_SANITY_FACTOR = 2.0


def paper_columns(p: dict) -> dict:
    """A frame's record columns from its paper_track row (uncompensated, compensated, speeds)."""
    return {
        "unc_x_m": p["unc"][0],
        "unc_y_m": p["unc"][1],
        "unc_z_m": p["unc"][2],
        "comp_x_m": p["comp"][0],
        "comp_y_m": p["comp"][1],
        "comp_z_m": p["comp"][2],
        "v_target_est_mps": p["v_target_mps"],
        "v_rel_est_mps": p["v_rel_mps"],
        "v_target_source": p["v_target_source"],
    }


def continuous_columns(ct: dict, k: int) -> dict:
    """Frame k's record columns from its track's continuous_track result."""
    return {
        "ct_x_m": ct["mid"][k, 0],
        "ct_y_m": ct["mid"][k, 1],
        "ct_z_m": ct["mid"][k, 2],
        "v_rel_ct_mps": float(ct["theta"][3]),
    }


def track_noise(ct: dict, recs: list[dict]) -> dict:
    """A track's own pixel-noise scale from its continuous fit's residuals; sets ct["sigma_px"]
    (None below MIN_TRACK_DOF degrees of freedom: the pooled scale is used instead)."""
    sig_t, dof_t = crb.measured_sigma(ct["residual_px"], ct["var_factor"], ct["n_params"])
    ct["sigma_px"] = sig_t if dof_t >= MIN_TRACK_DOF else None
    return {
        "track": recs[0]["track"],
        "first_frame": recs[0]["frame_id"],
        "sigma_px": sig_t,
        "dof": dof_t,
    }


def continuous_refusal(obs: list) -> tuple[str, str] | None:
    """(kind, reason) when a track cannot have a continuous-time fit: frames at fewer than
    CT_MIN_INSTANTS distinct times (estimate.track); else None."""
    n = len({o.t_frame_s for o in obs})
    if n >= CT_MIN_INSTANTS:
        return None
    return (
        "too_few_frames",
        f"usable frames at {n} instant(s); its {CT_N_PARAMS} unknowns (position, speed) "
        f"need frames at >= {CT_MIN_INSTANTS} instants",
    )


def implausible_range(mid_m, frame_mid_m, factor: float = RANGE_SANITY_FACTOR) -> str | None:
    """Why a continuous fit's midpoints mid_m (n, 3) m are no measurement, or None: a range
    (3-D norm) that is not finite or outside [1/factor, factor] x the range span of the same
    frames' own solves frame_mid_m (n, 3) m (camera to lamps' midpoint, world axes)."""
    r_ct = np.linalg.norm(np.asarray(mid_m, dtype=np.float64), axis=1)
    r_f = np.linalg.norm(np.asarray(frame_mid_m, dtype=np.float64), axis=1)
    r_f = r_f[np.isfinite(r_f)]
    if not np.isfinite(r_ct).all():
        return "range not finite"
    if r_f.size == 0:
        return "no finite per-frame range to check it against"
    lo, hi = r_f.min() / factor, r_f.max() * factor
    bad = (r_ct < lo) | (r_ct > hi)
    if not bad.any():
        return None
    return (
        f"range {r_ct[bad][0]:.4g} m outside {lo:.4g}-{hi:.4g} m (1/{factor:g} to {factor:g} x "
        "the frames' own solves' ranges)"
    )


def continuous_fits_info(n_tracks: int, refused: list[dict]) -> dict:
    """summary.json's continuous_fits entry: tracks fitted, refused by kind, and which."""
    kinds = {}
    for t in refused:
        kinds[t["status"]] = kinds.get(t["status"], 0) + 1
    return {
        "n_tracks": n_tracks,
        "fitted": n_tracks - len(refused),
        "refused": kinds,
        "refused_tracks": refused,
        "min_instants": CT_MIN_INSTANTS,
        "range_factor": RANGE_SANITY_FACTOR,
        "meaning": "a track's continuous-time fit is refused (its ct_* columns left empty, its "
        "residuals kept out of the pooled noise) with fewer usable frame instants than "
        "min_instants (too_few_frames), a failed solve (degenerate) or a range that is not "
        "finite or outside 1/range_factor to range_factor x its frames' own solves' "
        "(implausible_range)",
    }


def _fit_continuous(obs, unc) -> tuple[dict | None, tuple[str, str] | None]:
    """(ct, None) for a track's continuous fit that passes the checks, else (None, (kind,
    reason)); unc: the frames' own (uncompensated) midpoints (n, 3) m."""
    refusal = continuous_refusal(obs)
    if refusal is not None:
        return None, refusal
    try:
        ct = continuous_track(obs)
    except np.linalg.LinAlgError as e:
        return None, ("degenerate", str(e))
    why = implausible_range(ct["mid"], unc)
    return (ct, None) if why is None else (None, ("implausible_range", why))


def estimate_tracks(use: list[dict], obs_of: dict, groups, window: int, notes: list) -> dict:
    """Both estimators over every track, filling the usable frames' records in place.

    Returns {"left": {frame_id: compensated left lamp position (3,) m}, "ct_of": {frame_id:
    (ct, k)}, "fits": the continuous fits, "track_sigma": their per-track noise rows,
    "refused": the tracks without one (continuous_fits_info)}; such a track keeps its paper
    estimates; a failed solve also gets a note in notes.
    """
    left, ct_of, fits, track_sigma, refused = {}, {}, [], [], []
    for g in groups:
        recs = [use[i] for i in g]
        obs = [obs_of[r["frame_id"]] for r in recs]
        paper = paper_track(obs, window=window)
        for r, o, p in zip(recs, obs, paper):
            r.update(paper_columns(p))
            comp = np.array([p["comp"][0], p["comp"][1], p["comp"][2]])
            left[r["frame_id"]] = comp - 0.5 * o.lamp_offset_m
        ct, refusal = _fit_continuous(obs, np.array([p["unc"] for p in paper]))
        if refusal is not None:
            kind, reason = refusal
            if kind == "degenerate":
                notes.append(f"continuous-time fit failed for track {recs[0]['track']}: {reason}")
            refused.append(
                {
                    "track": recs[0]["track"],
                    "first_frame": recs[0]["frame_id"],
                    "n_frames": len(recs),
                    "status": kind,
                    "reason": reason,
                }
            )
            continue
        for k, r in enumerate(recs):
            r.update(continuous_columns(ct, k))
            ct_of[r["frame_id"]] = (ct, k)
        fits.append(ct)
        track_sigma.append(track_noise(ct, recs))
    return {
        "left": left,
        "ct_of": ct_of,
        "fits": fits,
        "track_sigma": track_sigma,
        "refused": refused,
    }
