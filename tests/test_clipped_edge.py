"""Large saturated lamps (issue 25): a disk far past the well, drained or bloomed along its
columns, is measured on its unclipped edge (estimate.lampfit_clipped through
estimate.lampfit.fit_lamps), and a bloom that is not what the model says is refused.

The lamps are drawn here, independently of the code under test: a disk supersampled 32 x 32
per pixel (its centre known; 8 x 8 leaves coverage steps that move an 8 px disk by ~0.005 px),
shot and read noise, then the well: clipped (drained) or its excess spilled (a share to the row
neighbours, the rest along the column, filling pixels up to the well beyond the clipped run,
split between up and down by a given fraction).
"""

from __future__ import annotations

import numpy as np
import pytest

from estimate.lampfit import fit_lamps
from estimate.lampfit_clipped import refusal
from estimate.pixel_noise import PixelNoise

WELL = 0.5
RADIUS_PX = 8.0
NOISE = PixelNoise((5 / 4800) ** 2, 1 / 4800)  # 4800 e- per unit, 5 e- read noise


def supersampled_disk(u0: float, v0: float, r: float, h: int, w: int, ss: int = 32):
    """Pixel coverage (h, w) of a disk of radius r px centred at (u0, v0), pixel (0, 0) spanning
    [0, 1] x [0, 1]: the mean of ss x ss point samples per pixel."""
    x = (np.arange(w * ss) + 0.5) / ss
    y = (np.arange(h * ss) + 0.5) / ss
    inside = (x[None, :] - u0) ** 2 + (y[:, None] - v0) ** 2 <= r * r
    return inside.reshape(h, ss, w, ss).mean(axis=(1, 3))


def spill(e: np.ndarray, well: float, row_share: float, up: float) -> np.ndarray:
    """e (h, w) after the well: row_share of each pixel's excess to its two row neighbours
    (halves), the rest (and a neighbour's own overflow) along its column, `up` of each
    column's charge filling the pixels above the column's clipped run, the rest below."""
    x = np.clip(e - well, 0.0, None)
    e = np.minimum(e, well)
    e[:, 1:] += 0.5 * row_share * x[:, :-1]
    e[:, :-1] += 0.5 * row_share * x[:, 1:]
    x = (1.0 - row_share) * x + np.clip(e - well, 0.0, None)
    e = np.minimum(e, well)
    for c in np.flatnonzero(x.sum(axis=0) > 0):
        full = np.flatnonzero(x[:, c] > 0)
        for charge, rows in (
            (up * x[:, c].sum(), range(full[0], -1, -1)),
            ((1 - up) * x[:, c].sum(), range(full[-1], e.shape[0])),
        ):
            for y in rows:
                room = well - e[y, c]
                put = min(room, charge)
                e[y, c] += put
                charge -= put
    return e


def saturated_lamp(rng, bloom: bool, up: float = 0.5):
    h, w = int(5 * RADIUS_PX) + 8, int(2 * RADIUS_PX) + 10
    u0, v0 = w / 2 + rng.uniform(-0.5, 0.5), h / 2 + rng.uniform(-0.5, 0.5)
    e = 0.01 + 2.0 * WELL * supersampled_disk(u0, v0, RADIUS_PX, h, w)  # twice the well
    e = e + rng.normal(size=e.shape) * np.sqrt(NOISE.variance(e))
    img = spill(e, WELL, 0.1, up) if bloom else np.minimum(e, WELL)
    return img, (u0, v0)


def fit_one(img):
    clipped = img >= WELL * (1 - 1e-9)
    (f,) = fit_lamps(
        img[None],
        np.zeros((1, 2)),
        NOISE,
        radius_px=RADIUS_PX,
        censored=clipped[None],
        censor_level=np.array([WELL]),
    )
    return f


@pytest.mark.parametrize("bloom", [False, True], ids=["drained", "bloomed"])
def test_a_lamp_at_twice_the_well_is_measured_on_its_edge(bloom):
    rng = np.random.default_rng(7 + bloom)
    err, sd = [], []
    for _ in range(6):
        img, truth = saturated_lamp(rng, bloom)
        f = fit_one(img)
        assert f.converged and refusal(f) == "", refusal(f)
        assert f.centre == ("charge centroid" if bloom else "fit")
        err.append([f.u - truth[0], f.v - truth[1]])
        sd.append([np.sqrt(f.var_u), np.sqrt(f.var_v)])
    err, sd = np.array(err), np.array(sd)
    # A clean 8 px disk's centroid under this noise: sd ~0.004 px per axis (the sum over its
    # pixels of (x - x0)^2 var / flux^2). Drained, the edge fit does better (the position is
    # in the edge: ~0.002 px); bloomed, u is the charge centroid's (the spill conserves it),
    # v loses what the columns' spill ends quantise (their scatter, in the sd).
    rms = np.sqrt((err**2).mean(axis=0))
    assert rms[0] < (0.005 if not bloom else 0.012)
    assert rms[1] < (0.005 if not bloom else 0.05)
    assert (np.abs(err) < 4 * sd + 0.002).all()


def test_a_bloom_running_mostly_one_way_is_refused():
    """Charge spilled 80 % down, 20 % up moves the charge centroid down by several tenths of
    a pixel: the bloom-free edge fit refuses it, so the lamp is not called measured."""
    rng = np.random.default_rng(3)
    refused = 0
    for _ in range(4):
        img, truth = saturated_lamp(rng, True, up=0.2)
        f = fit_one(img)
        if not f.converged or refusal(f):
            refused += 1
        else:  # whatever is accepted must still be right
            assert abs(f.v - truth[1]) < 0.05
    assert refused >= 3
