"""A lamp's second moments on frames with a black-level pedestal and zero-mean (so partly
negative) read noise: diagnose.measure's window moments are unbiased. Clipping the
background-subtracted window at zero, as they once did, turned the read noise in the window's
tails into a positive second moment (issue 27: a 0.123 px optical blur attributed on a null
recording at 3600 x 2400). The disk is made here by supersampling, its moments computed here;
then the null at the paper's resolution end to end."""

from types import SimpleNamespace

import numpy as np
import pytest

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


# The null at the paper's resolution (issue 27: a 0.123 px blur, dBIC 159, was attributed on
# such frames): 3600 x 2400, two frames of a parked target 12 m ahead (ego at 15 m/s), sensor
# noise with a 500 DN pedestal in a 16-bit ADC and 5 e- read noise (about 55 DN), so that the
# stored (pedestal-subtracted) background is about half negative; nothing else hidden.
FULLRES_SETS = [
    "sweep.ego_speeds_mps=[15]",
    "sweep.target_speeds_mps=[0]",
    "sweep.gaps_m=[12]",
    "sweep.lateral_offsets_m=[0]",
    "sweep.n_frames=2",
]
RAW_NOISE = {"black_level_dn": 500.0, "adc_bits": 16.0, "read_noise_e": 5.0}


@pytest.mark.slow
@pytest.mark.fullres
def test_nothing_is_attributed_on_a_full_resolution_null_with_a_pedestal(tmp_path):
    from _datasets import render_preset
    from diagnose.data import load
    from diagnose.fit import make_effect
    from diagnose.problem import Problem
    from diagnose.select import calibrate, rank, significant
    from frames.exr import read_frame

    ds = render_preset(
        tmp_path / "null", "paper", FULLRES_SETS, [{"name": "sensor_noise", "params": RAW_NOISE}]
    )
    frame = read_frame(sorted((ds / "frames").glob("*.exr"))[0])
    assert frame.meta.black_level_dn == 500.0 and frame.rgb.shape[:2] == (2400, 3600)
    assert (frame.rgb[..., 1] < 0).mean() > 0.3  # the read noise about the removed pedestal
    model = [make_effect("sensor_noise", RAW_NOISE)]  # (the frames' own sensor, declared)
    (blur,) = rank(Problem(load(ds)), model, n_null=0, names=["optical_blur"], workers=1)
    calibrate(blur, [])  # (p before the noise-only runs: a lower bound, enough to fail)
    assert not significant(blur), (blur.values, blur.dbic, blur.p_cal)
    assert blur.dbic < 10 and blur.values["sigma_px"] < 0.1, (blur.values, blur.dbic)
