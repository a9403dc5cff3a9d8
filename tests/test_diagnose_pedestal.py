"""A lamp's second moments on frames with a black-level pedestal and zero-mean (so partly
negative) read noise: diagnose.measure's window moments are unbiased. Clipping the
background-subtracted window at zero, as they once did, turned the read noise in the window's
tails into a positive second moment (issue 27: a 0.123 px optical blur attributed on a null
recording at 3600 x 2400). The disk is made here by supersampling, its moments computed here."""

from types import SimpleNamespace

import numpy as np

from diagnose.measure import _moments

PEDESTAL_DN = 500.0
READ_NOISE_DN = 20.0
LAMP_DN = 2000.0
RADIUS_PX = 3.0
SIZE = 41  # window side, px: a lamp's box grown as diagnose.measure grows it


def _disk(size, r, sub=16):
    """The box-filtered disk of radius r px centred in a size x size image (sub x sub points per
    pixel): each pixel's covered share."""
    c = size / 2.0
    s = (np.arange(size * sub) + 0.5) / sub
    inside = ((s[None, :] - c) ** 2 + (s[:, None] - c) ** 2 <= r * r).astype(float)
    return inside.reshape(size, sub, size, sub).mean(axis=(1, 3))


def test_window_moments_are_unbiased_under_a_pedestal_and_read_noise():
    clean = PEDESTAL_DN + LAMP_DN * _disk(SIZE, RADIUS_PX)
    grow = 3
    blob = SimpleNamespace(bbox=(grow, grow, SIZE - 2 * grow, SIZE - 2 * grow))
    truth = np.array(_moments(clean, blob, PEDESTAL_DN, grow))
    # the box-filtered disk: r^2 / 4 + 1/12 per axis, to the pixel sampling's few 0.01 px^2
    # (pixel-centre moments of a 3 px disk)
    assert np.allclose(truth, RADIUS_PX**2 / 4 + 1 / 12, atol=0.05)
    rng = np.random.default_rng(0)
    draws = np.array(
        [
            _moments(clean + rng.normal(0, READ_NOISE_DN, clean.shape), blob, PEDESTAL_DN, grow)
            for _ in range(300)
        ]
    )
    bias = draws.mean(0) - truth
    sem = draws.std(0) / np.sqrt(len(draws))
    assert np.all(np.abs(bias) < 4 * sem + 1e-3), (bias, sem)
    # what clipping at zero did: each tail pixel's clipped noise has mean sigma / sqrt(2 pi)
    d2 = (np.arange(SIZE) + 0.5 - SIZE / 2) ** 2
    tail = (clean - PEDESTAL_DN) < 1e-9
    clipped_bias = (
        (READ_NOISE_DN / np.sqrt(2 * np.pi))
        * (tail * d2[None, :]).sum()
        / (LAMP_DN * np.pi * RADIUS_PX**2)
    )
    assert clipped_bias > 0.05  # (px^2: the size of what was attributed to a blur)
    assert np.all(np.abs(bias) < 0.1 * clipped_bias)
