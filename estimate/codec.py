"""A lossy codec the frames went through (the header's codec, frames.header.CODECS), as
detection and the bound take it: its ringing left out of the blobs, its centroid noise added to
each lamp's variance.

Ringing: JPEG and H.264 quantise the DCT coefficients of the 8 x 8 / 16 x 16 blocks a lamp
touches, which lights pixels around it, up to ~20 % of its peak (JPEG q 75) and up to ~17 px
from its centre (effects.library.compression.codec_noise measures both). A blob within that
reach of a brighter blob and under that fraction of its peak (with MARGIN) is the codec's, not
a lamp: it is left out of the pairing and counted. Two lamps of a pair are equally bright, so
neither is ever taken for the other's ringing.
Centroid noise: the codec moves a lamp's centroid by an amount set by where it sits in the
block grid (noise over frames; sd from codec_noise for the lamp's radius and level), which is
independent of the sensor's pixel noise: its variance adds to each lamp's centroid variance,
so the solvers' weights, the bound (estimate.crb) and diagnose's sigmas all carry it. The
bound takes it for the frame's own pair where it can (pair_shift_cov: the pair drawn as
detected, coded at its place in the block grid; the two lamps' shifts correlated, a (4, 4)
covariance) and from the calibration (lamp_noise, independent lamps) otherwise. Predicting
that shift and subtracting it: estimate.codec_shift (measured, off by default).
Units: px (image frame, scenes.coordinates), stored units for levels.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from frames.header import codec_setting

from .codec_ringing import level_key, radius_key

CAL_PAIRS = 32  # two-lamp frames per calibration setting (detected_noise)


def codec_of(meta):
    """The compression effect a frame header declares (found by the codec's kind in the effects
    registry: effects.loading.codec_effect), its full scale the header's white level (1.25 if
    none), its pixel response the header's, or None when not compressed."""
    value = getattr(meta, "codec", "")
    if codec_setting(value) is None:
        return None
    from effects.loading import codec_effect

    white = float(meta.white_level)
    fs = white if math.isfinite(white) and white > 0 else 1.25
    return codec_effect(value, fs, getattr(meta, "pixel_response", "linear"))


def lamp_noise(codec, radius_px: float, peak: float) -> dict:
    """codec_noise for a lamp of radius_px whose brightest pixel stores `peak` (stored units),
    its centroid sd ("centroid_sd_px") that of this package's detection (detected_noise), on
    coarse steps (radius 0.25 px, level 0.1 of full scale) so that a dataset calibrates a few
    settings, not one per lamp."""
    pf = level_key(codec, peak)
    r = radius_key(radius_px)
    moments = codec.noise(r, pf * codec["full_scale"])
    return {
        **moments,
        "moments_centroid_sd_px": moments["centroid_sd_px"],
        "centroid_sd_px": detected_noise(codec.header_value, r, pf, codec.response),
    }


@functools.lru_cache(maxsize=64)
def detected_noise(
    codec: str, radius_px: float, peak_fraction: float, response: str = "linear"
) -> float:
    """Per-axis sd (px) of the centroid detect_lamps reports (the lamp fit up to
    FIT_MAX_RADIUS_PX, else the moments) moved by the header's codec ("h264:18"): CAL_PAIRS
    frames of two noise-free lamps (disks of radius_px, the codec effect's lamp colour, linear
    light at peak_fraction of the white level, random sub-pixel and block phases, seed 0)
    stored as the effect stores them (its store: the pixel response, 8 bits, the codec; a video
    codec's frames coded as one recording, the pair moving a random step between frames),
    each detected in linear light before and after the codec.
    The effect's own calibration (codec_noise) takes moments over a box around a sharp disk,
    which counts the ringing inside the box: for JPEG q 75 twice what the fit moves."""
    from effects.loading import codec_effect

    from .detect import FIT_MAX_RADIUS_PX, detect_lamps

    effect = codec_effect(codec, 1.0, response)
    rng = np.random.default_rng(0)
    gap = int(2 * np.ceil(radius_px)) + 40  # px between the lamps' centres (beyond ringing)
    size_v, size_u = gap + 16, 2 * gap + 16
    phase = rng.uniform(0, 16, 2)
    lights = []
    for _ in range(CAL_PAIRS):
        if effect.clip:  # a random walk over the block period, reflected at its ends
            phase = np.abs(phase + rng.normal(0.0, 2.0, 2))
            phase = np.where(phase > 16.0, 32.0 - phase, phase)
        else:
            phase = rng.uniform(0, 16, 2)
        u0, v0 = gap / 2 + phase
        cover = np.zeros((size_v, size_u))
        for du, dv in ((0.0, 0.0), (gap + rng.uniform(0, 16), rng.uniform(-0.5, 0.5))):
            cover = cover + _disk(size_v, size_u, u0 + du, v0 + dv, radius_px)
        lights.append(cover[..., None] * np.asarray(effect.lamp_rgb) * peak_fraction)
    shifts = []
    for before, after in effect.store(lights):
        got = []
        for img in (before, after):
            det = detect_lamps(img.astype(np.float32), fit_max_radius_px=FIT_MAX_RADIUS_PX)
            if not det.usable:
                break
            got.append(
                [
                    (b.fit.u, b.fit.v) if b.fit is not None else (b.u, b.v)
                    for b in (det.left, det.right)
                ]
            )
        if len(got) == 2:
            shifts.append(np.subtract(got[1], got[0]).ravel())
    if len(shifts) < CAL_PAIRS // 2:
        raise ValueError(
            f"codec calibration {codec}, lamps of {radius_px} px at {peak_fraction} "
            f"of full scale: the lamps were found in only {len(shifts)} of {CAL_PAIRS} frames"
        )
    return float(np.sqrt(np.mean(np.var(np.array(shifts), axis=0))))


def _disk(size_v, size_u, u0, v0, radius_px) -> np.ndarray:
    """(size_v, size_u) exact pixel areas of a disk (centre u0, v0 px; estimate.lamp_model)."""
    from .lamp_model import ellipse_box_area

    eu, ev = np.arange(size_u + 1.0)[None], np.arange(size_v + 1.0)[None]
    r = np.array([radius_px])
    return ellipse_box_area(np.array([u0]), np.array([v0]), r, r, eu, ev)[0]


def lamp_radius_px(blob) -> float:
    """A lamp blob's radius, px: its fit's semi-axes' mean, else from its above-threshold area
    (which the codec's blur and ringing widen)."""
    f = blob.fit
    if f is not None and np.isfinite(f.a_u) and np.isfinite(f.a_v):
        return 0.5 * (f.a_u + f.a_v)
    return math.sqrt(blob.area_px / math.pi)


def centroid_var_px2(codec, blob) -> float:
    """The codec's centroid variance (px^2, per axis) for this lamp blob."""
    return lamp_noise(codec, lamp_radius_px(blob), blob.peak)["centroid_sd_px"] ** 2


def codec_frame_cov(o, left_m: np.ndarray) -> np.ndarray | None:
    """The codec's share (3, 3), m^2, of one frame's lamp-midpoint covariance, or None when the
    frame's observation (estimate.track.FrameObs) carries none. With the pair's covariance
    measured on the frame (o.codec_cov_px2, (4, 4) px^2: pair_shift_cov) the per-frame solve's
    linearised error, M e with M = (A^T A)^-1 A^T (A: the four centre coordinates' d/d position,
    estimate.crb's rows over depth), gives M C M^T: the lamps' correlation counts (anti-
    correlated u shifts widen the separation, the range). Else estimate.crb's per-frame
    problem with the calibration's variances (o.codec_var_px2, independent lamps). A track
    does not average it down: a lamp that moves less than a block between frames keeps its
    block phase, hence its shift, so the continuous-time bound takes it per frame, as a floor."""
    from .crb import frame_bound
    from .solver import collinearity_rows

    C = getattr(o, "codec_cov_px2", None)
    if C is not None:
        H = collinearity_rows(o.uv, o.R_world_cam, o.K).reshape(4, 3)
        pts = np.stack([left_m, left_m + o.lamp_offset_m])
        A = H / np.repeat(pts @ o.R_world_cam[:, 2], 2)[:, None]  # (4, 3) px / m
        M = np.linalg.pinv(A)  # (3, 4) m / px
        return M @ np.asarray(C, float) @ M.T
    cv = np.asarray(getattr(o, "codec_var_px2", np.zeros(2)), float)
    if not np.any(cv > 0):
        return None
    return frame_bound(o.uv, o.R_world_cam, o.K, left_m, o.lamp_offset_m, cv, cv, 1.0)


# The codec's noise for the frame's own lamp pair (pair_shift_cov): draws, the margin (px) kept
# around the pair (beyond the ringing's reach), and the block period the shifts span (px: H.264's
# 16 x 16 macroblocks, JPEG's 8 x 8 blocks twice over, 4:2:0 chroma's 16 px).
SELF_MARGIN_PX = 32
BLOCK_PERIOD_PX = 16
NEAR_PX = 2  # px: the pair drawn at the frame's own block offset and around it (pair_offsets)


def pair_offsets(clip: bool, seed: int = 0) -> list:
    """Integer offsets (du, dv) px at which pair_shift_cov draws the pair: its own position
    and the 8 around it at 1 px (the codec's shift is set by the position in the block grid,
    which the frame's lamps give: the shift at the lamps' own offset is the frame's), and, for
    a video (clip: coded as one recording), 8 more on a random walk from there (seed; steps of
    up to NEAR_PX) as the recording's neighbouring frames would be."""
    out = [(0, 0)] + [(du, dv) for du in (-1, 0, 1) for dv in (-1, 0, 1) if du or dv]
    if clip:
        rng = np.random.default_rng(seed)
        at = np.zeros(2, int)
        for _ in range(8):
            at = np.clip(at + rng.integers(-1, 2, 2), -NEAR_PX, NEAR_PX)
            out.append((int(at[0]), int(at[1])))
    return out


def pair_shift_cov(det, codec, detect, seed: int = 0) -> np.ndarray | None:
    """(4, 4) px^2: the second moments of the codec's shifts of a frame's lamp centres (u_l,
    v_l, u_r, v_r; image frame, scenes.coordinates), for the frame's own lamp pair.

    Why not the calibration alone (lamp_noise): the codec moves the two lamps of a pair by one
    encoder's decisions on one picture, set by where they sit in the block grid, their
    sub-pixel phases and their separation; the calibration's pairs of independent sharp disks
    at random phases average that away. On the rendered default dataset (H.264 crf 23 intra,
    lamps 3.9 px, 1200 x 800, noise on; the frames coded at 16 integer block offsets each) the
    lamps' u shifts were anti-correlated (-0.4, -0.9 on the two tracks) and up to 5x v's, the
    separation's sd 0.033 and 0.147 px against 0.095 from the calibration's independent lamps;
    lamps drawn from the frames' own fits (no noise) and coded the same way gave 0.034 and
    0.137 (-0.47, -0.84), a crop of the frame the same as the whole frame (2026-12-25).
    The codec's shift is set by the pair's place in the block grid, which the frame gives:
    at 2400 x 1600 (lamps 7.7 px, moments) the moving track's lamps sat where the codec moved
    their separation by 0.09 px (the pipeline: 0.086-0.12) against 0.033 over random offsets;
    the pair drawn at its own offset gave 0.085. So: both lamps drawn as detected (drawn_lamp;
    estimate.lamp_model, no noise) in the window of their blobs + SELF_MARGIN_PX, on the
    frame's block grid, at pair_offsets (their own place and around it), stored through the
    codec as the header says (codec.store: the response, 8 bits, the codec) and detected
    (detect(window) -> ((u_l, v_l), (u_r, v_r)) px in the window, or None); each draw's
    centres minus those of the same window not coded are the shifts, their mean square about
    zero (a bias counts) the estimate. None where the pair was found in fewer than 5 draws
    (the calibration, lamp_noise, then). Measured (tools/pixel_costs.py, continuous-time
    error over bound, 2026-12-25): 1200 x 800, 9 tracks x 4 frames, 0.82 (the calibration
    alone 1.01); 2400 x 1600, 9 x 2, intra 1.75 (1.92), a video's I/P/B frames 1.14."""
    window = pair_window(det)
    if window is None:
        return None
    P, smear, w, h = window
    offsets = np.array(pair_offsets(codec.clip, seed), float)  # (n, 2) px, both lamps
    lights = draw_pairs(P, smear, w, h, offsets[:, None, :], codec.lamp_rgb)
    got = [d for d in coded_shifts(lights, codec, detect) if d is not None]
    if len(got) < 5:
        return None
    d = np.array(got)  # (n, 4) px
    return d.T @ d / len(d)


def pair_window(det):
    """The frame's lamp pair as pair_shift_cov draws it: (P, smear, w, h) with P (2,
    N_PARAMS) both lamps' lamp_model parameters (drawn_lamp) in a window of w x h px (the
    blobs' boxes + SELF_MARGIN_PX, its corner on the block grid, so that the window's blocks are
    the frame's), smear (2,) their smear_per_skew; None where a lamp has no finite model."""
    blobs = (det.left, det.right)
    P = np.array([drawn_lamp(b) for b in blobs])  # (2, N_PARAMS), lamp_model's order
    if not np.all(np.isfinite(P)):
        return None
    boxes = [b.bbox for b in blobs]
    x0 = max(min(b[0] for b in boxes) - SELF_MARGIN_PX, 0) // BLOCK_PERIOD_PX * BLOCK_PERIOD_PX
    y0 = max(min(b[1] for b in boxes) - SELF_MARGIN_PX, 0) // BLOCK_PERIOD_PX * BLOCK_PERIOD_PX
    w = max(b[0] + b[2] for b in boxes) + SELF_MARGIN_PX - x0
    h = max(b[1] + b[3] for b in boxes) + SELF_MARGIN_PX - y0
    w, h = -(-w // 2) * 2, -(-h // 2) * 2  # (yuv420p: even sizes)
    P[:, 0] -= x0
    P[:, 1] -= y0
    smear = np.array([b.fit.smear_per_skew if b.fit is not None else 0.0 for b in blobs])
    return P, smear, w, h


def draw_pairs(P, smear, w: int, h: int, moves, lamp_rgb) -> list:
    """Linear-light RGB windows (h, w, 3), one per draw: both lamps (P, pair_window) drawn
    noise-free with lamp_model, each moved by moves[k] (n, 2 lamps, (du, dv)) px on the fixed
    pixel grid, in the lamps' colour lamp_rgb (3,)."""
    from .lamp_model import lamp_model

    ue, ve = np.arange(w + 1.0)[None].repeat(2, 0), np.arange(h + 1.0)[None].repeat(2, 0)
    out = []
    for move in np.asarray(moves, float):
        Q = P.copy()
        Q[:, :2] += move
        light = lamp_model(Q, ue, ve, smear).sum(axis=0)
        out.append(np.clip(light, 0.0, None)[..., None] * np.asarray(lamp_rgb))
    return out


def coded_shifts(lights: list, codec, detect) -> list:
    """Each window stored through the codec (codec.store) and detected before and after
    (detect(window) -> ((u_l, v_l), (u_r, v_r)) px or None): the codec's shifts, (4,) px each
    (u_l, v_l, u_r, v_r), in the windows' order; None for a window whose pair was not found
    before or after."""
    out = []
    for before, after in codec.store(lights):
        c0, c1 = detect(before.astype(np.float32)), detect(after.astype(np.float32))
        ok = c0 is not None and c1 is not None
        out.append((np.asarray(c1, float) - np.asarray(c0, float)).ravel() if ok else None)
    return out


def drawn_lamp(blob) -> np.ndarray:
    """(N_PARAMS,) lamp_model parameters of a detected lamp with the background 0: its fit's,
    else a disk at its moments' centre with the radius its v spread says (a uniform disk's
    variance r^2 / 4, + 1/12 for the pixel) and its flux (NaN where there is none)."""
    from .lampfit_core import lamp_params

    if blob.fit is not None:
        p = lamp_params(blob.fit)
        p[5] = 0.0
        return p
    r = 2.0 * math.sqrt(max(blob.spread_v - 1.0 / 12.0, 0.04))
    amp = blob.flux / (math.pi * r * r) if blob.flux > 0 else float("nan")
    return np.array([blob.u, blob.v, r, 1.0, amp, 0.0, 0.0])
