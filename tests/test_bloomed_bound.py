"""A bloomed lamp's charge-centroid variance (estimate.lampfit_clipped.charge_centroid with its
shot slope from the column totals, estimate.bloom_noise) against its spread over noise draws:
two lamps at twice the well drawn here (closed-form disks, Poisson shot and Gaussian read
noise, the spill written here column by column), detected with the frame's noise measured."""

import numpy as np
import pytest

from estimate.detect import detect_lamps

H, W, SEP_PX, RADIUS_PX = 64, 128, 60.0, 4.5
WELL, E_PER_UNIT, READ_E = 0.5, 4800.0, 5.0  # stored units, e- per stored unit, e-


def disk_pair(u0: float, v0: float, sub: int = 8) -> np.ndarray:
    """(H, W) coverage of two disks of RADIUS_PX, SEP_PX apart in u, the left at (u0, v0) px
    (pixel (i, j) spans [j, j + 1] x [i, i + 1]), sub x sub samples per pixel."""
    s = (np.arange(sub) + 0.5) / sub
    x = (np.arange(W)[:, None] + s).ravel()
    y = (np.arange(H)[:, None] + s).ravel()
    d = lambda c: (x[None, :] - c) ** 2 + (y[:, None] - v0) ** 2 <= RADIUS_PX**2  # noqa: E731
    return (d(u0) | d(u0 + SEP_PX)).reshape(H, sub, W, sub).mean(axis=(1, 3))


def spill(charge: np.ndarray, well: float, row_share: float = 0.1) -> np.ndarray:
    """Charge above the well: row_share of it to the two row neighbours by halves (what that
    fills past the well spills on too), the rest by halves up and down its column, each pixel
    on the way filled to the well; charge that runs off the window is lost."""
    out = np.minimum(charge, well)
    over = np.clip(charge - well, 0.0, None)
    out[:, 1:] += 0.5 * row_share * over[:, :-1]
    out[:, :-1] += 0.5 * row_share * over[:, 1:]
    over2 = np.clip(out - well, 0.0, None)
    out = np.minimum(out, well)
    give = 0.5 * ((1.0 - row_share) * over + over2)
    for j in range(charge.shape[1]):
        for rows in (range(charge.shape[0]), range(charge.shape[0] - 1, -1, -1)):
            carried = 0.0
            for i in rows:
                took = min(carried, well - out[i, j])
                out[i, j] += took
                carried += give[i, j] - took
    return out


@pytest.mark.slow
def test_bloomed_lamps_u_sd_matches_its_spread_over_noise_draws():
    """30 draws (seed 5) of the pair: the charge centroids' u spread over the draws against
    the rms of the sd each frame's fit states, both lamps pooled (60 centres: the ratio's sd
    ~0.1; measured 0.92); was 2.9 (the frame's shot slope 0: read noise alone). The lamps
    must be bloomed, fitted by their charge centroid, in every draw."""
    rng = np.random.default_rng(5)
    u0, v0 = 30.3, 31.6
    light = 2.0 * WELL * disk_pair(u0, v0)
    du, stated = [], []
    for _ in range(30):
        e = rng.poisson(light * E_PER_UNIT) + rng.normal(0.0, READ_E, light.shape)
        img = spill(e / E_PER_UNIT, WELL).astype(np.float32)
        det = detect_lamps(
            img,
            saturation_level=WELL * (1 - 1e-4),
            lamp_size_ratio=2 * RADIUS_PX / SEP_PX,
            fit_max_radius_px=6.5,
        )
        assert det.usable, det.reason
        fits = [det.left.fit, det.right.fit]
        assert all(f is not None and f.centre == "charge centroid" for f in fits), det.reason
        du.append([fits[0].u - u0, fits[1].u - (u0 + SEP_PX)])
        stated.append([f.cov[0, 0] for f in fits])
    du = np.array(du)
    spread = np.sqrt(np.mean((du - du.mean(axis=0)) ** 2) * 60 / 58)
    ratio = spread / np.sqrt(np.mean(stated))
    assert 0.7 < ratio < 1.3, ratio
