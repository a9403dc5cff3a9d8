"""Noise floors measured from a dataset (diagnose.noise): closed-form and Monte Carlo checks of
the scatter estimator, no rendering (the full-resolution renders: test_diagnose_fullres.py)."""
from types import SimpleNamespace

import numpy as np
import pytest

from diagnose.noise import CONSTANT, lamp_difference_scatter, second_differences


def test_second_differences_cancel_a_line_and_have_unit_gain_on_white_noise():
    rng = np.random.default_rng(1)
    t = np.cumsum(rng.uniform(0.01, 0.05, 400))            # uneven spacing (dropped frames)
    assert np.allclose(second_differences(t, 3.0 - 7.0 * t), 0.0, atol=1e-12)
    x = rng.normal(size=(400, 2000))
    d = second_differences(t, x)
    # Unit-variance weights: white noise of sd 1 stays sd 1 (2000 draws per triple).
    assert abs(d.std() - 1.0) < 0.01


def _tracks(rng, n_tracks, n_frames, sigma, smooth, common):
    """Per-lamp residuals (N, 2 lamps, 2 axes) of n_tracks tracks at 36 fps: independent noise
    of sd sigma per lamp, a smooth per-lamp drift (quadratic in time, each lamp its own, up to
    `smooth` px) and a frame-to-frame jitter both lamps share (`common` px)."""
    track = np.repeat(np.arange(n_tracks), n_frames)
    t = np.tile(np.arange(n_frames) / 36.0, n_tracks) + 10.0 * track
    tt = np.tile(np.arange(n_frames) / 36.0, n_tracks)[:, None, None]
    a = rng.uniform(-1, 1, (n_tracks, 2, 2))[track]
    drift = smooth * (a * tt + 3 * a * tt**2) / 0.2
    jitter = common * rng.normal(size=(track.size, 1, 2))
    r = sigma * rng.normal(size=(track.size, 2, 2)) + drift + jitter
    return SimpleNamespace(track=track, t_log_s=t), r


@pytest.mark.parametrize("sigma", [0.002, 0.02])
def test_scatter_is_the_lamps_own_noise_not_a_smooth_or_shared_effect(sigma):
    # A smooth effect 25 x the noise and a shared jitter 25 x the noise (camera vibration at
    # a frame rate's worth of phase per frame) do not leak into the measured scatter.
    rng = np.random.default_rng(7)
    est = []
    for _ in range(200):
        obs, r = _tracks(rng, 2, 4, sigma, smooth=25 * sigma, common=25 * sigma)
        sd, n = lamp_difference_scatter(obs, r)
        est.append(sd)
    assert n == 2 * 2 * 2                               # tracks x triples x axes
    # MAD of 8 normal samples: unbiased to a few % in the median over draws, spread ~ 30 %.
    assert abs(np.median(est) / sigma - 1.0) < 0.1, np.median(est) / sigma
    # Without the cancellations (each lamp's raw second differences) the same data read large.
    obs, r = _tracks(rng, 2, 4, sigma, smooth=25 * sigma, common=25 * sigma)
    raw = second_differences(obs.t_log_s[:4], r[:4, 0]).std()
    assert raw > 5 * sigma


def test_too_few_frames_is_nan_and_counted_zero():
    obs = SimpleNamespace(track=np.array([0, 0, 1, 1]), t_log_s=np.array([0.0, 0.03, 5.0, 5.03]))
    sd, n = lamp_difference_scatter(obs, np.zeros((4, 2, 2)))
    assert n == 0 and np.isnan(sd)


def test_constants_stay_available_as_an_explicit_option():
    assert (CONSTANT.floor_px, CONSTANT.size_floor_px, CONSTANT.flux_floor) == (0.02, 0.035, 0.03)
    assert CONSTANT.source.startswith("constant")
