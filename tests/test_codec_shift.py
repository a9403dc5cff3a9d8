"""The codec's predicted shift of a frame's own lamp pair (estimate.codec_shift): subtracted from
centres measured on pairs coded here (closed-form disks, sensor noise, through libx264 by PyAV
directly), it must take out most of the codec's error on a moving pair (random block phases)
and on a still one (one phase, fresh noise each frame), and the remainder's covariance must
state what is left."""

import dataclasses

import numpy as np
import pytest

from effects.loading import codec_effect
from estimate import codec_shift
from estimate.codec_shift import (
    CODED_ALONE,
    PairShift,
    pair_codec_shift,
    subtract_shift,
    subtracting,
)
from estimate.detect import detect_lamps
from estimate.measure import pair_centres
from estimate.track import FrameObs
from test_codec_pair_bound import DET, disk_pair, x264_intra


def coded_errors(header: str, code, radius_px: float, phases) -> tuple:
    """For each (u0, v0) px: the pair (0.8 of full scale, noise sd 0.004) detected before and
    after `code` (the codec, called here directly), the codec's error (4,) px, and
    pair_codec_shift's PairShift for the coded frame's detection (subtraction on). Returns
    (errors (n, 4), [PairShift])."""
    codec = codec_effect(header, 1.0, "linear")
    rng = np.random.default_rng(11)
    errs, shifts = [], []
    for u0, v0 in phases:
        clean = 0.8 * disk_pair(u0, v0, radius_px=radius_px) + rng.normal(0.0, 0.004, (128, 224))
        before = pair_centres(clean.astype(np.float32), DET)
        det = detect_lamps(code(clean).astype(np.float32), **DET, codec=codec)
        assert before is not None and det.usable, det.reason
        after = [
            (b.fit.u, b.fit.v) if b.fit is not None else (b.u, b.v) for b in (det.left, det.right)
        ]
        errs.append(np.subtract(after, before).ravel())
        with subtracting(CODED_ALONE):
            shifts.append(
                pair_codec_shift(det, codec, lambda w: pair_centres(w, {**DET, "codec": codec}))
            )
    return np.array(errs), shifts


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.mark.slow
@pytest.mark.parametrize(
    "radius_px, most_left",
    [
        # fitted lamps: measured 0.060 -> 0.019 px (0.32x), stated 1.04x the rms left
        (3.8, 0.5),
        # above the fit's 6.5 px, moments: drawn as disks from their spread, the codec's
        # widening in them (0.92x left); one step back through the codec (precodec_lamps)
        # measured 0.026 -> 0.018 px (0.67x), stated 0.90x
        (7.7, 0.85),
    ],
)
def test_subtracting_the_predicted_shift_takes_out_a_moving_pairs_codec_error(radius_px, most_left):
    """8 frames at random sub-pixel and block phases (a moving pair; seed 4) through libx264
    intra: the error's rms over the four centre coordinates after subtraction under most_left
    x before, and the remainder's stated sd within 0.6-1.6x of the rms left. (JPEG q 75 on
    3.8 px: 0.95x, stated 0.44x: off for JPEG, the module's docstring.)"""
    rng = np.random.default_rng(4)
    phases = 40 + rng.uniform(0, 16, (8, 2))
    errs, shifts = coded_errors("h264i:23", x264_intra, radius_px, phases)
    assert all(s is not None and s.subtracted and s.n_draws >= 5 for s in shifts)
    left = errs - np.array([s.shift_px for s in shifts])
    assert rms(left) < most_left * rms(errs), (rms(left), rms(errs))
    stated = np.sqrt(np.mean([np.trace(s.cov_px2) / 4 for s in shifts]))
    assert 0.6 < stated / rms(left) < 1.6, (stated, rms(left))


@pytest.mark.slow
def test_a_still_pairs_codec_bias_is_taken_out():
    """A still pair repeats one block phase (6 frames, fresh noise each): the codec's error is
    a bias that a track does not average down; after subtraction the mean error over the
    frames (rms over the four coordinates) under 0.5x the one before (measured 0.047 -> 0.013
    px, 0.27x)."""
    errs, shifts = coded_errors("h264i:23", x264_intra, 3.8, [(45.3, 49.7)] * 6)
    left = errs - np.array([s.shift_px for s in shifts])
    assert rms(left.mean(axis=0)) < 0.5 * rms(errs.mean(axis=0)), (left.mean(0), errs.mean(0))


@pytest.mark.slow
def test_nothing_is_subtracted_when_off_nor_ever_on_a_video():
    """Off (subtracting(set())), and a video's P and B frames ("h264:23") depend on frames the
    window cannot redraw: nothing subtracted, the covariance pair_shift_cov's (about zero);
    asking to subtract on a video is an error naming the kind."""
    clean = 0.8 * disk_pair(44.2, 47.6) + np.random.default_rng(2).normal(0.0, 0.004, (128, 224))
    for header, kinds in (("h264i:23", set()), ("h264:23", CODED_ALONE)):
        codec = codec_effect(header, 1.0, "linear")
        det = detect_lamps(x264_intra(clean).astype(np.float32), **DET, codec=codec)
        with subtracting(kinds):
            got = pair_codec_shift(det, codec, lambda w: pair_centres(w, {**DET, "codec": codec}))
        assert got is not None and not got.subtracted and not np.any(got.shift_px), header
        assert got.cov_px2.shape == (4, 4) and np.all(np.diag(got.cov_px2) > 0)
    with pytest.raises(ValueError, match="h264"):
        with subtracting({"h264"}):
            pass


def test_subtract_shift_moves_centres_and_rows_and_nothing_else():
    """The observation's centres and row observations move by -shift per lamp; times,
    variances and the rest are kept; a PairShift that subtracts nothing returns o itself."""
    K = np.array([[1000.0, 0, 600], [0, 1000.0, 400], [0, 0, 1]])
    uv = np.array([[500.0, 300.0], [600.0, 301.0]])
    rows = [
        (np.array([0.1, 0.2]), np.array([500.0, 500.5]), np.array([299.5, 300.5]), np.ones(2)),
        (np.array([0.3]), np.array([600.0]), np.array([301.0]), np.array([2.0])),
    ]
    o = FrameObs("f", 0.0, K, np.eye(3), np.zeros(3), 0.0, uv, np.zeros(2), np.ones(2), np.ones(2))
    o = dataclasses.replace(o, rows=rows)
    s = np.array([0.1, -0.2, 0.3, 0.05])
    got = subtract_shift(o, PairShift(s, np.eye(4), 9, True))
    assert np.allclose(got.uv, uv - s.reshape(2, 2))
    assert np.allclose(got.rows[0][1], rows[0][1] - 0.1) and np.allclose(
        got.rows[0][2], rows[0][2] + 0.2
    )
    assert np.allclose(got.rows[1][1], [599.7]) and np.allclose(got.rows[1][2], [300.95])
    assert got.rows[0][0] is rows[0][0] and got.rows[1][3] is rows[1][3] and o.uv is uv
    assert subtract_shift(o, PairShift(np.zeros(4), np.eye(4), 0, False)) is o
    assert subtract_shift(o, None) is o


def test_subtracting_restores_the_codecs_it_found():
    before = set(codec_shift.SUBTRACT_KINDS)
    with subtracting(set()):
        assert codec_shift.SUBTRACT_KINDS == set()
    assert codec_shift.SUBTRACT_KINDS == before == {"h264i"}
