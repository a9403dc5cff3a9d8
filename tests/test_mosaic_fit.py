"""The lamp fit on a colour mosaic: every site weighed by its own gain (issue 25, item 2).

A sharp disk lamp on an RGGB mosaic (site gains R 1, G 0.1, B 0.03, a red LED), Gaussian
Poisson-like noise of the sensor at each site's stored value, equalised (divided by the site
gain) as frames.response.linear_frame hands it to the fit. Expected values from an independent
re-implementation here: the disk's pixel coverage by 64 x 64 sub-samples, its derivatives in the
centre from the closed-form chords (moving a disk by du changes a pixel's covered area by the
chord on its left edge minus the chord on its right edge), and the Fisher information of
(u, v, r, L, B, skew) under the per-site noise var(g m) / g^2 with the fit's size prior. Monte Carlo
over noise draws: the per-site fit attains that bound, unbiased, and reports it; weighing every
site alike (the old fit) scatters several times more; a lamp on the R sites alone keeps its
centre and its size.
"""

import numpy as np
import pytest

from estimate.lampfit import RADIUS_PRIOR_REL, fit_lamps
from estimate.lampfit_core import SKEW_PRIOR_SD
from estimate.pixel_noise import PixelNoise
from frames.response import site_gain_map

GAINS = (1.0, 0.1, 0.03)
READ_VAR = 25.0  # e-^2 (5 e- read noise); the frame's units are electrons here
SHOT = 1.0  # e-^2 per e-
H = W = 14
U0, V0, R0, L0 = 6.83, 7.21, 1.8, 1500.0  # px, px, px, e- per covered pixel at an R site


def coverage(u0, v0, r, n=64):
    """(H, W) area of each pixel box covered by a disk, from n x n sub-samples per pixel."""
    s = (np.arange(n) + 0.5) / n
    y = (np.arange(H)[:, None] + s[None, :]).reshape(-1)
    x = (np.arange(W)[:, None] + s[None, :]).reshape(-1)
    inside = (x[None, :] - u0) ** 2 + (y[:, None] - v0) ** 2 <= r * r
    return inside.reshape(H, n, W, n).mean(axis=(1, 3))


def chord_in(c, lo, hi, centre_along, centre_across, r):
    """Length of the disk's chord on the line (across = c) lying within [lo, hi] along it."""
    s = np.sqrt(np.clip(r * r - (c - centre_across) ** 2, 0.0, None))
    return np.clip(np.minimum(hi, centre_along + s) - np.maximum(lo, centre_along - s), 0.0, None)


def fisher_bound(gains_map):
    """Independent bound on (u, v), px^2: the inverse Fisher information of (u, v, r, L, B, skew)
    for the equalised mosaic, each site's variance (READ_VAR + SHOT g m) / g^2, plus the fit's
    Gaussian priors on the size (sd RADIUS_PRIOR_REL r) and the skew (row i shifted along u by
    skew (i + 1/2 - v): on a mosaic, whose lit rows are every other one, it takes from v)."""
    j = np.arange(W)[None, :] * np.ones((H, 1))
    i = np.arange(H)[:, None] * np.ones((1, W))
    d_u = chord_in(j, i, i + 1, V0, U0, R0) - chord_in(j + 1, i, i + 1, V0, U0, R0)
    d_v = chord_in(i, j, j + 1, U0, V0, R0) - chord_in(i + 1, j, j + 1, U0, V0, R0)
    h = 0.05
    d_r = (coverage(U0, V0, R0 + h) - coverage(U0, V0, R0 - h)) / (2 * h)
    area = coverage(U0, V0, R0)
    d_skew = L0 * d_u * (i + 0.5 - V0)
    G = np.stack([L0 * d_u, L0 * d_v, L0 * d_r, area, np.ones_like(area), d_skew], -1)
    G = G.reshape(-1, 6)
    g = gains_map.reshape(-1)
    var = (READ_VAR + SHOT * g * L0 * area.reshape(-1)) / g**2
    J = (G / var[:, None]).T @ G
    J[2, 2] += 1.0 / (RADIUS_PRIOR_REL * R0) ** 2
    J[5, 5] += 1.0 / SKEW_PRIOR_SD**2
    return np.linalg.inv(J)[:2, :2]


def noisy_equalised(gains, n, seed):
    """n noise draws of the lamp on a mosaic, equalised: (windows, site-gain windows)."""
    g = site_gain_map("RGGB", gains, (H, W))
    stored = g * L0 * coverage(U0, V0, R0)
    rng = np.random.default_rng(seed)
    draws = stored + rng.standard_normal((n, H, W)) * np.sqrt(READ_VAR + SHOT * stored)
    return draws / g, np.broadcast_to(g, (n, H, W)).copy()


def fit(wins, gains):
    """fit_lamps from a start off the truth (as the grey image's moments would give it: the
    per-site windows' own moments are the pipeline's business, estimate.frame_fit)."""
    n = wins.shape[0]
    start = np.tile([U0 + 0.08, V0 - 0.06, 1.08 * R0, 1.0, 0.9 * L0, 0.0, 0.0], (n, 1))
    return fit_lamps(
        wins,
        np.zeros((n, 2)),
        PixelNoise(READ_VAR, SHOT),
        start=start,
        radius_px=R0,
        site_gain=gains,
    )


def errors(fits, converged=0.95):
    ok = [f for f in fits if f.converged]
    assert len(ok) >= converged * len(fits)  # (the rest: moments, in the pipeline)
    return np.array([[f.u - U0, f.v - V0] for f in ok]), ok


def test_per_site_fit_attains_the_mosaic_bound_and_weighing_alike_does_not():
    wins, gains = noisy_equalised(GAINS, 240, seed=1)
    bound = fisher_bound(gains[0])
    sd = np.sqrt(np.diag(bound))
    err, ok = errors(fit(wins, gains))
    rms = np.sqrt((err**2).mean(axis=0))
    # unbiased (3 standard errors of the mean of 240 draws: 0.19 sd) and at the bound
    assert np.all(np.abs(err.mean(axis=0)) < 0.19 * sd), (err.mean(axis=0), sd)
    assert np.all((rms > 0.85 * sd) & (rms < 1.2 * sd)), (rms, sd)
    # the fit's own covariance is that bound (what evaluate's error over bound is made of)
    reported = np.sqrt([np.mean([f.var_u for f in ok]), np.mean([f.var_v for f in ok])])
    np.testing.assert_allclose(reported, sd, rtol=0.1)
    # every site weighed alike, on the same draws: the weak sites' amplified noise dominates
    alike, _ = errors(fit(wins, None), converged=0.8)
    assert np.all(np.sqrt((alike**2).mean(axis=0)) > 1.5 * rms)


def test_lamp_on_r_sites_only_keeps_its_centre_and_size():
    # G and B carry no light (gain 0 -> frames.response.MIN_SITE_GAIN, weight 1e-4): their
    # equalised noise, 100 x amplified, must bias neither the centre nor the size.
    wins, gains = noisy_equalised((1.0, 0.0, 0.0), 200, seed=2)
    bound = fisher_bound(gains[0])
    err, ok = errors(fit(wins, gains))
    sd = np.sqrt(np.diag(bound))
    assert np.all(np.abs(err.mean(axis=0)) < 0.2 * sd)
    assert np.all(np.sqrt((err**2).mean(axis=0)) < 1.25 * sd)
    a = np.array([f.a_u for f in ok])
    assert a.mean() == pytest.approx(R0, rel=0.03)
