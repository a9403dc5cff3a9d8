"""A declared lossy codec's noise and widening of the lamps, for the diagnosis (the headers'
codec, Observations.codec, and the pixel response the frames were stored with before it,
Observations.codec_response). The effect that models the codec is found by its kind
(effects.loading.codec_effect); it measures them through the real codec with the moments
diagnose measures, the lamps stored as the header says (a dashcam's sRGB before the codec; a
video's H.264 as one recording of I, P and B frames). diagnose.noise adds the noise to the
floors; codec_model (called by diagnose.frame_model) predicts the widening as a blur and adds a
lamp interior's codec spread to the pixel spread (the photon-transfer block).
Units: px, natural-log flux, radiance.
"""

from __future__ import annotations

import numpy as np


def codec_floors(obs) -> dict | None:
    """The declared codec's noise (module docstring) for obs's lamps, or None if none is
    declared: {"centroid_px", "size_px", "flux_log", "m2_change_px2" (the codec's widening of
    the lamps' second moments, which diagnose.frame_model predicts as a blur), "radius_px",
    "peak_fraction"}."""
    if not getattr(obs, "codec", "") or not obs.n:
        return None
    from effects.loading import codec_effect

    fs = obs.codec_full_scale if np.isfinite(obs.codec_full_scale) else 1.25
    c = codec_effect(obs.codec, fs, getattr(obs, "codec_response", "linear"))
    m2 = float(np.nanmedian(np.asarray(obs.m2, float)))  # px^2, per axis
    radius = 2.0 * np.sqrt(max(m2 - 1.0 / 12.0, 0.04))  # a uniform disk's var is r^2 / 4
    level = float(np.nanmedian(np.asarray(obs.flux, float))) / (np.pi * radius**2)
    pf = min(max(round(level / fs * 10.0) / 10.0, 0.1), 1.0)  # (0.1 steps: cached settings)
    n = c.noise(round(radius * 4.0) / 4.0, pf * fs)
    return {
        "centroid_px": n["centroid_sd_px"],
        "size_px": n["size_sd_px"],
        "m2_change_px2": n["m2_change_px2"],
        "flux_log": n["flux_rel_sd"],
        "interior_sd_rel": n["interior_sd_rel"],
        "radius_px": float(radius),
        "peak_fraction": pf,
    }


def codec_model(obs, fm) -> None:
    """What a declared codec does to the frame model (diagnose.frame_model.FrameModel): the
    lamps widened (psf_var_px2 + the codec's m2 change) and a lamp interior's pixel spread
    raised by the codec's (interior_sd_rel x the level, radiance, in quadrature with the
    sensor's; a noise-free sensor gets the codec's alone)."""
    c = codec_floors(obs)
    if c is None:
        return
    fm.psf_var_px2 = fm.psf_var_px2 + max(c["m2_change_px2"], 0.0)
    rel = c["interior_sd_rel"]
    if not np.isfinite(rel) or rel <= 0:
        return
    inner = fm.pixel_stats

    def stats(level, exposure_s):
        level = np.asarray(level, float)
        if inner is None:
            return level, rel * level
        m, s = inner(level, exposure_s)
        return m, np.hypot(s, rel * np.asarray(m, float))

    fm.pixel_stats = stats
