"""Auto exposure: the exposure and the gain change frame to frame, in segments.

Stage (ISETCam): sensor (exposure, analog gain), before the noise and the well.
Physics: an auto-exposure loop holds the exposure for segment_frames frames, then steps it:
frame n of a track (segment k = n // segment_frames) is exposed for
    T_n = T_0 * 2^(ev_step * (k mod 2))
(T_0 the configured exposure: alternate segments one ev_step brighter), which changes each
row's motion blur (du/dt * T_n) and how a PWM lamp's stripes average (the lit share of T_n).
The stored value is the collected signal times the gain: radiance * (T_n / T_0) * g_n with
g_n = (T_n / T_0)^-compensate (compensate 1: the loop's gain holds the stored brightness, 0:
the stored brightness follows the exposure). With declared = 1 the header carries each frame's
T_n (a camera's per-frame metadata: the estimator uses it as given); with declared = 0 it
carries T_0 and the exposure is to be fitted per segment.
Model side: with declared = 1 the header already says each frame's exposure (a camera's
metadata: frames.importer takes a source's per-frame exposure and gain), nothing to change.
With declared = 0 the exposure is fitted per segment from the data, not from frame ids or a
pattern (fitted_segments): along each track in time order, a change of the lamps' log flux
between consecutive frames that departs from the track's median change (the range's own) by
more than STEP_LOG starts a segment; each step's size is the jump less the median of the
other changes, and their running sum is each frame's log brightness gain g_n relative
to the track's first segment (whose exposure the header names). The model then believes the
exposure T_n = T_0 g_n^(1 / (1 - compensate)) (the blur, the PWM average) and the flux g_n;
with compensate = 1 the brightness does not move and only the blur could tell (not fitted).
Default magnitude: a one-EV step every 10 frames (night driving: street lamps passing),
uncompensated (the gain held, a common dashcam setting); declared, as most cameras' metadata do.
"""

from __future__ import annotations

import numpy as np

from effects.base import Effect, Param, register

# ln flux step, beyond the track's typical frame-to-frame change, that starts an exposure
# segment: a quarter EV (the range's change itself varies by < 0.1 between frames of a track
# closing at 20 m/s from 15 to 6 m; cameras step by 1/3 EV or more).
STEP_LOG = 0.25 * np.log(2.0)


def exposure_scale(frame_index, ev_step: float, segment_frames: float) -> np.ndarray:
    """T_n / T_0 of frames with these indices within their track (module docstring)."""
    k = np.asarray(frame_index, dtype=np.int64) // max(int(round(segment_frames)), 1)
    return np.exp2(ev_step * (k % 2))


def frame_indices(frame_ids) -> np.ndarray:
    """Each frame's index in its track from its id ("t000_f00012" -> 12, scenes.track.frame_id);
    ValueError naming an id of another form."""
    out = []
    for fid in frame_ids:
        try:
            out.append(int(str(fid).rsplit("_f", 1)[1]))
        except (IndexError, ValueError):
            raise ValueError(
                f"auto_exposure: frame id {fid!r}: expected tTTT_fNNNNN (scenes.track.frame_id)"
            ) from None
    return np.array(out, dtype=np.int64)


@register
class AutoExposure(Effect):
    name = "auto_exposure"
    summary = "exposure steps by ev_step every segment_frames frames; gain compensates a share"
    source = "night auto exposure: one EV every 10 frames (street lamps passing)"
    params = (
        Param("ev_step", 1.0, "EV", -4.0, 4.0, "exposure step of alternate segments (log2)"),
        Param("segment_frames", 10.0, "frames", 1.0, 1e6, "frames the loop holds an exposure"),
        Param(
            "compensate", 0.0, "1", 0.0, 1.0, "share of the exposure's brightness the gain undoes"
        ),
        Param("declared", 1.0, "1", 0.0, 1.0, "1: the header carries each frame's exposure"),
    )
    fit_params = ("ev_step",)
    # Not a ranked candidate (yet): with segment_frames held, ev_step moves nothing on
    # recordings shorter than two segments (the test datasets' 3-10 frames per track), a flat
    # direction in every ranking. Given with --add, or declared (the usual case).
    fittable = False

    def null(self) -> dict:
        return {"ev_step": 0.0, "segment_frames": 10.0, "compensate": 0.0, "declared": 0.0}

    def _scale(self, index) -> np.ndarray:
        return exposure_scale(index, self["ev_step"], self["segment_frames"])

    def plan(self, cfg, track, plan):
        return plan.with_(exposure_s=plan.exposure_s * float(self._scale(plan.frame.index)))

    def image(self, rgb, meta, rng):
        gain = float(self._scale(meta.frame_index)) ** (1.0 - self["compensate"])
        return (np.asarray(rgb, np.float32) * np.float32(gain)).astype(np.float32)

    def declared(self, meta_kwargs: dict) -> dict:
        if self["declared"] < 0.5:
            return meta_kwargs
        s = float(self._scale(meta_kwargs["frame_index"]))
        return {**meta_kwargs, "exposure_s": float(meta_kwargs["exposure_s"]) * s}

    def model(self, fm) -> None:
        if self["declared"] >= 0.5:
            return  # the header's per-frame exposure is already the model's
        obs = fm.obs
        g = fitted_segments(obs.track, obs.t_log_s, np.nansum(obs.flux, axis=1))
        if self["compensate"] < 1.0:
            fm.exposure_s = fm.exposure_s * g ** (1.0 / (1.0 - self["compensate"]))
        inner = fm.flux_gain
        fm.flux_gain = lambda u, v: inner(u, v) * g.reshape((-1,) + (1,) * (np.ndim(u) - 1))


def fitted_segments(track, t_s, flux, step_log: float = STEP_LOG) -> np.ndarray:
    """Each frame's brightness gain g_n (N,) relative to its track's first exposure segment,
    from the lamps' flux (N,) per frame (module docstring): track (N,) ids, t_s (N,) frame
    times. Frames without a finite positive flux keep their segment's gain."""
    track, t_s = np.asarray(track), np.asarray(t_s, float)
    logf = np.log(np.where(np.asarray(flux, float) > 0, flux, np.nan))
    out = np.ones(track.shape[0])
    for k in np.unique(track):
        idx = np.flatnonzero(track == k)
        idx = idx[np.argsort(t_s[idx], kind="stable")]
        d = np.diff(logf[idx])
        d = np.where(np.isfinite(d), d, 0.0)
        step = np.abs(d - np.median(d)) > step_log if d.size else d > 0
        trend = float(np.median(d[~step])) if np.any(~step) else 0.0
        step = np.abs(d - trend) > step_log
        out[idx] = np.exp(np.concatenate([[0.0], np.cumsum(np.where(step, d - trend, 0.0))]))
    return out
