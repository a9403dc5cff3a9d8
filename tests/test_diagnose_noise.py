"""Noise floors measured from a dataset (diagnose.noise): closed-form and Monte Carlo checks of
the scatter estimator, no rendering (the full-resolution renders: test_diagnose_fullres.py)."""

from types import SimpleNamespace

import numpy as np
import pytest

from diagnose.noise import CONSTANT, lamp_difference_scatter, second_differences


def test_second_differences_cancel_a_line_and_have_unit_gain_on_white_noise():
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.01, 0.05, 400))  # uneven spacing (dropped frames)
    assert np.allclose(second_differences(t, 3.0 - 7.0 * t), 0.0, atol=1e-12)
    x = rng.normal(size=(400, 2000))
    d = second_differences(t, x)
    # Unit-variance weights: white noise of sd 1 stays sd 1 (2000 draws per triple).
    assert abs(d.std() - 1.0) < 0.01


def _tracks(rng, n_tracks, n_frames, sigma, smooth, common, lens=0.0):
    """Per-lamp residuals (N, 2 lamps, 2 axes) of n_tracks tracks at 36 fps: independent noise
    of sd sigma per lamp, a drift (an offset and a slope in time, each lamp its own, up to
    `smooth` px), a frame-to-frame jitter both lamps share (`common` px) and a lens-like error
    fixed to the image (lens x (u / 1000 px)^3, each lamp at its own u). Track 0's lamps cross
    the image at 3 px per frame (a far target), track k > 0's at 150 k px per frame."""
    track = np.repeat(np.arange(n_tracks), n_frames)
    f = np.tile(np.arange(n_frames), n_tracks)
    t = f / 36.0 + 10.0 * track
    tt = (f / 36.0)[:, None, None]
    a = rng.uniform(-1, 1, (n_tracks, 2, 2))[track]
    drift = smooth * (a + a[..., ::-1] * tt / 0.1)
    jitter = common * rng.normal(size=(track.size, 1, 2))
    u = (
        1800.0
        + np.array([-500.0, 300.0])[None, :]
        - (np.where(track == 0, 3.0, 150.0 * track) * f)[:, None]
    )
    uv = np.stack([u, np.full_like(u, 1300.0)], -1)
    r = sigma * rng.normal(size=(track.size, 2, 2)) + drift + jitter
    r[..., 0] += lens * ((u - 1800.0) / 1000.0) ** 3
    return SimpleNamespace(track=track, t_log_s=t, uv=uv), r


@pytest.mark.parametrize("sigma", [0.002, 0.02])
def test_scatter_is_the_lamps_own_noise_not_a_smooth_or_shared_effect(sigma):
    # A drift 25 x the noise and a shared jitter 25 x the noise (camera vibration at a frame
    # rate's worth of phase per frame) leave the measured scatter where the noise alone puts
    # it, draw by draw (a curvature in time would leak as curvature x frame interval^2).
    for seed in range(50):
        obs, r = _tracks(
            np.random.default_rng(seed), 2, 4, sigma, smooth=25 * sigma, common=25 * sigma
        )
        _, r0 = _tracks(np.random.default_rng(seed), 2, 4, sigma, smooth=0.0, common=0.0)
        (sd, n), (sd0, _) = lamp_difference_scatter(obs, r), lamp_difference_scatter(obs, r0)
        assert n == 4  # the slow track's 2 triples x 2 axes
        assert abs(sd / sd0 - 1.0) < 1e-6, (seed, sd, sd0)
    # Without the cancellations (each lamp's raw second differences) the same data read large.
    raw = second_differences(obs.t_log_s[:4], r[:4, 0]).std()
    assert raw > 5 * sigma


def test_scatter_is_the_noise_sd_with_enough_frames():
    # 2 tracks of 40 frames: 1.4826 MAD / sqrt(2) of the right-left second differences is the
    # one-lamp sd (to a few % in the median over draws). With 4 values (two tracks of four
    # frames, as the full-resolution test) it reads low, 0.78 x in the median: what the floors'
    # margin (2.5 x) is for.
    rng = np.random.default_rng(5)
    est = [lamp_difference_scatter(*_tracks(rng, 2, 40, 0.01, 0.0, 0.0))[0] for _ in range(200)]
    assert abs(np.median(est) / 0.01 - 1.0) < 0.05, np.median(est)


def test_an_error_fixed_to_the_image_does_not_leak_through_fast_tracks():
    # A lens-like error of 0.5 px at the frame's edge: along a fast track (150 px per frame)
    # its second differences are ~6 x the noise; the slowest half of the triples (here
    # the slow track's) keep it out. (Where most tracks are fast, some leaks in: the floors
    # stay below the 360 x 240 constants.)
    rng = np.random.default_rng(3)
    sigma = 0.002
    est, every = [], []  # every: the fast track's own |second differences|
    for _ in range(200):
        obs, r = _tracks(rng, 2, 4, sigma, smooth=0.0, common=0.0, lens=0.5)
        est.append(lamp_difference_scatter(obs, r)[0])
        d = r[:, 1] - r[:, 0]
        fast = obs.track == 1
        every.append(np.median(np.abs(second_differences(obs.t_log_s[fast], d[fast]))))
    assert 0.6 < np.median(est) / sigma < 1.1, np.median(est) / sigma  # (4 values: reads low)
    assert np.median(every) > 4 * sigma  # what the fast track's triples read (5.8 x)


def test_too_few_frames_is_nan_and_counted_zero():
    obs = SimpleNamespace(track=np.array([0, 0, 1, 1]), t_log_s=np.array([0.0, 0.03, 5.0, 5.03]))
    sd, n = lamp_difference_scatter(obs, np.zeros((4, 2, 2)))
    assert n == 0 and np.isnan(sd)


def test_constants_stay_available_as_an_explicit_option():
    assert (CONSTANT.floor_px, CONSTANT.size_floor_px, CONSTANT.flux_floor) == (0.02, 0.035, 0.03)
    assert CONSTANT.source.startswith("constant")
