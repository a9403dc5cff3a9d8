"""The codec's centroid shift for the frame's own lamp pair, predicted and taken out of the
measured centres, the bound keeping only what the prediction cannot know. On for H.264 intra
frames, off for JPEG (SUBTRACT_KINDS: measured, below), never on a video's P and B frames.

Why: an intra codec moves a lamp's centroid by an amount set by where the pair sits in the
block grid and by its shape, which the frame gives: at 2400 x 1600 (lamps 7.7 px, moments) the
pair drawn at its own place and coded moved the separation by 0.085 px where the pipeline's
frames moved it by 0.09 (estimate.codec.pair_shift_cov).

How (pair_codec_shift): both lamps drawn as detected (estimate.codec.pair_window: their fits,
else disks at their moments; no noise) on the frame's block grid, coded through the header's
codec and detected, minus the same window not coded: the shift at the pair's own place, (4,)
px (u_l, v_l, u_r, v_r; image frame, scenes.coordinates). A moments lamp's disk has the size
and level the coded frame shows, which the codec widened and dimmed (7.88 px, 0.757 where the
truth was 7.7, 0.8), and the shift follows the shape: it is taken one step back through the
codec first (precodec_lamps) and drawn again. Then REMAINDER_DRAWS more windows, each lamp
moved by a normal draw of its position sd per axis (sqrt(pixel variance + that shift^2), at
least SD_FLOOR_PX), with the frame's background noise (none where the codec left none). The
prediction is the draws' mean shift (on synthetic pairs it beat the own place's alone: 0.032
against 0.051 px rms left, 5.8 px lamps with shot noise), the remainder's (4, 4) px^2
covariance their spread about it (times 1 + 1/n for the mean's own error), which replaces the
pair's covariance in the bound (estimate.codec.codec_frame_cov); subtract_shift moves the
frame's observation (estimate.track.FrameObs) by -prediction.

Measured (2026-12-25). On disk pairs coded here (tests/test_codec_shift.py; H.264 crf 23
intra, noise 0.004 of full scale, 8 moving frames): fitted lamps of 3.8 px, the codec's error
0.060 -> 0.019 px rms per coordinate (a still pair's bias 0.047 -> 0.013), the stated remainder
0.020; moments lamps of 7.7 px 0.026 -> 0.018, stated 0.016 (drawn as detected, without the
step back: 0.024); JPEG q 75 on 3.8 px 0.099 -> 0.094, stated 0.042. On rendered frames
(tools/pixel_costs.py, 2400 x 1600, 9 tracks x 2 frames; continuous-time error as x clean,
error/bound; the same frames without / with subtraction): H.264 intra 4.78x (1.75) -> 3.77x
(1.71) (drawn as detected: 4.54x, 2.03); 1800 x 1200 (lamps 5.8 px, fitted) 9.62x (3.26) ->
7.17x (2.32) (the own place's shift alone: 9.92x, 3.65); JPEG q 75 at 2400 x 1600 10.1x (1.95)
-> 11.9x (2.78): off, its ringing (up to 20 % of the peak) leaves the drawn shape too far from
the lamp's.
A video file's P and B frames (header "h264") are predicted from neighbouring frames the
window cannot redraw: never subtracted (CODED_ALONE), the pair covariance as before.
Units: px, image frame; the windows in the frame's linear light (stored units).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, replace

import numpy as np

from .codec import coded_shifts, draw_pairs, pair_shift_cov, pair_window

REMAINDER_DRAWS = 8  # coded windows around the pair's own place (the remainder's spread)
MIN_REMAINDER_DRAWS = 4  # fewer found: the prediction is not trusted (pair_shift_cov instead)
SD_FLOOR_PX = 0.02  # px: the least position sd a draw moves a lamp by (a noise-free frame)
# Header codec kinds (frames.header.CODECS) whose shift is subtracted: H.264 intra frames, as
# measured (module docstring: JPEG's got worse); subtracting(kinds) sets them for a block.
SUBTRACT_KINDS: set = {"h264i"}
CODED_ALONE = frozenset({"jpeg", "h264i"})  # (a video's P and B frames are not: "h264")


@dataclass(frozen=True)
class PairShift:
    """The codec's part of a frame's lamp centres (u_l, v_l, u_r, v_r), px: shift_px (4,) the
    predicted shift, subtracted from the measured centres (zeros: not subtracted), cov_px2
    (4, 4) the second moments of what is left (the bound's codec share), n_draws the coded
    windows behind it."""

    shift_px: np.ndarray
    cov_px2: np.ndarray
    n_draws: int
    subtracted: bool


def header_kind(codec) -> str:
    """The header's codec kind of a compression effect ("h264i:23" -> "h264i")."""
    return codec.header_value.partition(":")[0]


@contextlib.contextmanager
def subtracting(kinds):
    """Within the block, subtract the shift for these header codec kinds (some of CODED_ALONE;
    set(): none): tools/pixel_costs.py measures the same frames both ways in one process.
    ValueError for another kind."""
    global SUBTRACT_KINDS
    bad = set(kinds) - CODED_ALONE
    if bad:
        raise ValueError(f"subtracting {sorted(bad)}: expected some of {sorted(CODED_ALONE)}")
    old, SUBTRACT_KINDS = SUBTRACT_KINDS, set(kinds)
    try:
        yield
    finally:
        SUBTRACT_KINDS = old


def position_sd_px(det) -> np.ndarray:
    """(2 lamps, 2 axes) px: each detected lamp centre's sd from the frame's pixel noise (its
    moments' variance factors times the frame's background noise, estimate.blob.Blob; 0 for a
    frame whose codec left no background noise: H.264 crf 23 under 8 bits' step). Not the
    lamp fit's covariance: on such a frame the fit falls back to unit weights, no noise scale."""
    var = [(b.var_u * det.noise**2, b.var_v * det.noise**2) for b in (det.left, det.right)]
    return np.sqrt(np.nan_to_num(np.maximum(np.array(var, float), 0.0)))


def noisy(lights: list, noise_sd: float, rng) -> list:
    """The windows with i.i.d. normal pixel noise of noise_sd (the frame's background noise,
    every channel), or unchanged where it is 0 or not finite."""
    if not (np.isfinite(noise_sd) and noise_sd > 0):
        return lights
    return [x + rng.normal(0.0, noise_sd, x.shape) for x in lights]


def precodec_lamps(P, smear, w: int, h: int, codec, own) -> np.ndarray:
    """(2, N_PARAMS) lamp_model parameters of the pair before the codec, one step back from
    P (pair_window: what the coded frame shows): P drawn and stored through the codec, each
    lamp's flux and second moments (u, v; minus a pixel's 1/12) over a box of its semi-axis + 3
    px compared before and after; its semi-axes divided by the codec's widening, its level by
    the flux's change over the area's, its centre moved back by the codec's shift own (4,) px
    (u_l, v_l, u_r, v_r)."""
    ((before, after),) = codec.store(
        draw_pairs(P, smear, w, h, np.zeros((1, 2, 2)), codec.lamp_rgb)
    )
    Q = P.copy()
    for i in range(2):
        m = int(np.ceil(P[i, 2] * max(1.0, P[i, 3]))) + 3  # px: the lamp's larger semi-axis + 3
        box = (max(int(P[i, 1]) - m, 0), min(int(P[i, 1]) + m + 1, h))
        box += (max(int(P[i, 0]) - m, 0), min(int(P[i, 0]) + m + 1, w))
        (f0, su0, sv0), (f1, su1, sv1) = box_moments(before, box), box_moments(after, box)
        if not (f0 > 0 and f1 > 0):
            continue
        ku = np.sqrt(max(su0 - 1 / 12, 1e-3) / max(su1 - 1 / 12, 1e-3))
        kv = np.sqrt(max(sv0 - 1 / 12, 1e-3) / max(sv1 - 1 / 12, 1e-3))
        Q[i, 2] = P[i, 2] * ku
        Q[i, 3] = P[i, 3] * kv / ku
        Q[i, 4] = P[i, 4] * f0 / f1 / (ku * kv)
        Q[i, :2] = P[i, :2] - own.reshape(2, 2)[i]
    return Q


def box_moments(img: np.ndarray, box: tuple) -> tuple[float, float, float]:
    """(flux, var_u, var_v) px^2 of img's non-negative part over box (v0, v1, u0, u1) px,
    pixel centres at +0.5 (the image frame); (0, 0, 0) where it holds no light."""
    v0, v1, u0, u1 = box
    x = np.clip(img[v0:v1, u0:u1], 0.0, None)
    f = float(x.sum())
    if not f > 0:
        return 0.0, 0.0, 0.0
    uu, vv = np.arange(u0, u1) + 0.5, np.arange(v0, v1) + 0.5
    pu, pv = x.sum(axis=0) / f, x.sum(axis=1) / f
    cu, cv = pu @ uu, pv @ vv
    return f, float(pu @ (uu - cu) ** 2), float(pv @ (vv - cv) ** 2)


def pair_codec_shift(det, codec, detect, seed: int = 0) -> PairShift | None:
    """The codec's shift of the frame's detected pair (det: estimate.detect.Detection, usable)
    predicted, and its remainder's covariance; codec the header's compression effect
    (estimate.codec.codec_of); detect(window) -> ((u_l, v_l), (u_r, v_r)) px or None, the
    pipeline's detection on a window. A lamp without a fit (moments) is first taken one step
    back through the codec (precodec_lamps). For a codec kind not in SUBTRACT_KINDS (a video's
    P and B frames), or where the prediction or fewer than MIN_REMAINDER_DRAWS draws were
    found: the pair covariance about zero (pair_shift_cov), nothing subtracted. None where
    neither works (the calibration's variances then, estimate.codec.lamp_noise). Same seed,
    same draws."""
    kind = header_kind(codec)
    window = pair_window(det) if kind in SUBTRACT_KINDS and kind in CODED_ALONE else None
    if window is not None:
        P, smear, w, h = window
        rng = np.random.default_rng(seed)

        def own_shift(P):  # (4,) px: the pair P coded at its own place, or None
            lights = draw_pairs(P, smear, w, h, np.zeros((1, 2, 2)), codec.lamp_rgb)
            return coded_shifts(lights, codec, detect)[0]

        own = own_shift(P)
        moments = np.array([b.fit is None for b in (det.left, det.right)])
        if own is not None and moments.any():
            P = np.where(moments[:, None], precodec_lamps(P, smear, w, h, codec, own), P)
            own = own_shift(P)
        if own is not None:
            sd = np.sqrt(position_sd_px(det) ** 2 + own.reshape(2, 2) ** 2)
            sd = np.maximum(sd, SD_FLOOR_PX)
            moves = rng.normal(0.0, 1.0, (REMAINDER_DRAWS, 2, 2)) * sd
            lights = noisy(draw_pairs(P, smear, w, h, moves, codec.lamp_rgb), det.noise, rng)
            rest = [d for d in coded_shifts(lights, codec, detect) if d is not None]
            if len(rest) >= MIN_REMAINDER_DRAWS:
                d = np.array([own, *rest])  # (n, 4) px
                m = d.mean(axis=0)
                r = d - m  # (the mean's own error: a factor 1 + 1/n)
                return PairShift(m, r.T @ r / (len(d) - 1) * (1 + 1 / len(d)), len(d), True)
    cov = pair_shift_cov(det, codec, detect, seed)
    if cov is None:
        return None
    return PairShift(np.zeros(4), cov, 0, False)


def subtract_shift(o, pair: PairShift | None):
    """The frame's observation (estimate.track.FrameObs) with the predicted shift taken out of
    both lamps' centres (uv) and row observations (rows: (t, u, v, var) per lamp; the bound's
    codec share, pair.cov_px2, is observe_frame's codec_cov); o itself where pair is None or
    subtracts nothing."""
    if pair is None or not pair.subtracted:
        return o
    s = pair.shift_px.reshape(2, 2)  # (lamp, (du, dv)) px
    rows = [(t, u - s[i, 0], v - s[i, 1], var) for i, (t, u, v, var) in enumerate(o.rows)]
    return replace(o, uv=o.uv - s, rows=rows)
