"""The lamp-image fit (estimate.lampfit) against an independent re-implementation of a disk's
pixel-integrated image, over sub-pixel phase, radius and SNR."""

import itertools

import numpy as np
import pytest

from estimate.lamp_model import ellipse_box_area
from estimate.lampfit import fit_lamps
from estimate.pixel_noise import PixelNoise, pixel_noise_from_sensor


def reference_image(u0, v0, a_u, a_v, h, w, n=2000):
    """Independent of lampfit: each pixel column integrated by the midpoint rule over n
    sub-columns, each sub-column's chord [v0 - s, v0 + s] of the ellipse clipped to each row
    exactly. (h, w) pixel areas covered, px^2."""
    img = np.zeros((h, w))
    for j in range(w):
        x = j + (np.arange(n) + 0.5) / n
        s = a_v * np.sqrt(np.clip(1.0 - ((x - u0) / a_u) ** 2, 0.0, None))
        lo = np.maximum(np.arange(h)[:, None], v0 - s[None, :])
        hi = np.minimum(np.arange(h)[:, None] + 1.0, v0 + s[None, :])
        img[:, j] = np.clip(hi - lo, 0.0, None).mean(axis=1)
    return img


def moment_u(img):
    uc = np.arange(img.shape[1]) + 0.5
    return float((img.sum(axis=0) * uc).sum() / img.sum())


def test_ellipse_box_area_matches_quadrature_and_sums_to_the_ellipse():
    rng = np.random.default_rng(3)
    for _ in range(4):
        u0, v0 = rng.uniform(5, 6, 2)
        a_u, a_v = rng.uniform(0.6, 3.5, 2)
        ref = reference_image(u0, v0, a_u, a_v, 12, 12)
        got = ellipse_box_area(
            np.array([u0]),
            np.array([v0]),
            np.array([a_u]),
            np.array([a_v]),
            np.arange(13.0)[None],
            np.arange(13.0)[None],
        )[0]
        assert np.abs(got - ref).max() < 2e-5
        assert got.sum() == pytest.approx(np.pi * a_u * a_v, rel=1e-12)


@pytest.mark.parametrize("radius", [0.8, 1.46, 3.0, 6.0])
def test_noise_free_centres_have_no_pixelisation_bias(radius):
    """Across a sweep of centres over one pixel the fit's centre is exact to 0.002 px, where
    the pixel-centre moment is off by up to ~0.04 px (0.8 px lamps)."""
    h = w = int(2 * radius) + 8
    phases = np.linspace(0.0, 1.0, 5, endpoint=False)
    imgs, truth = [], []
    for pu, pv in itertools.product(phases, phases):
        u0, v0 = w / 2 + pu, h / 2 + pv
        imgs.append(reference_image(u0, v0, radius, radius, h, w, n=600))
        truth.append((u0, v0))
    truth = np.array(truth)
    # The lamps' size is known from their separation (detect passes it): a prior on it.
    fits = fit_lamps(
        np.array(imgs), np.zeros((len(imgs), 2)), PixelNoise(read_var=1e-4), radius_px=radius
    )
    assert all(f.converged for f in fits)
    err = np.array([[f.u, f.v] for f in fits]) - truth
    assert np.abs(err).max() <= 0.002, err
    m_err = np.array([moment_u(im) for im in imgs]) - truth[:, 0]
    if radius < 2:
        assert np.abs(m_err).max() > 0.01  # the bias the fit removes is there


def moving_lamp_image(u0, v0, a, skew, smear, h, w, n_rows=300, n_time=24):
    """Independent of lampfit: a round lamp of radius a read by a rolling shutter while it moves
    in u. Pixel row i is read at one instant (rows later by one line time each): its chords sit
    at u0 + skew (i + 1/2 - v0) + smear t, for n_time instants t evenly over the exposure
    [-1/2, 1/2] (midpoint rule); the row is sampled on n_rows sub-rows, the chord at sub-row v of
    half-width a sqrt(1 - ((v - v0) / a)^2), clipped to each pixel column exactly. (h, w) pixel
    areas covered (time-averaged), px^2."""
    img = np.zeros((h, w))
    t = (np.arange(n_time) + 0.5) / n_time - 0.5
    cols = np.arange(w)[:, None, None]
    for i in range(h):
        v = i + (np.arange(n_rows) + 0.5) / n_rows
        half = a * np.sqrt(np.clip(1.0 - ((v - v0) / a) ** 2, 0.0, None))[:, None]
        c = np.broadcast_to(u0 + skew * (i + 0.5 - v0) + smear * t, (n_rows, n_time))
        lo, hi = np.maximum(cols, c - half), np.minimum(cols + 1.0, c + half)
        img[i] = np.clip(hi - lo, 0.0, None).mean(axis=(1, 2))
    return img


@pytest.mark.parametrize("radius,skew", [(2.5, 0.06), (5.3, 0.1)])
def test_rolling_shutter_shear_and_exposure_smear_of_a_moving_lamp(radius, skew):
    """A lamp moving in u (a side-lane lamp at 11 m on a 1200 x 800 camera: 5.3 px, 0.1 px per
    row; exposure 8 line times, so it smears ~1 px): the noise-free fit's centre and skew within
    0.0005 (px, px/row; measured 2026-12-16: < 0.00006), its model within 0.001 of a pixel's
    area; without the smear (smear_per_skew 0) the model misses by many times that."""
    h = w = int(2 * radius) + 8
    u0, v0 = w / 2 + 0.37, h / 2 + 0.21
    img = moving_lamp_image(u0, v0, radius, skew, 8.0 * skew, h, w)
    kw = dict(radius_px=radius, start=None)
    fit = fit_lamps(
        img[None], np.zeros((1, 2)), PixelNoise(read_var=1e-4), smear_per_skew=8.0, **kw
    )[0]
    assert fit.converged
    assert abs(fit.u - u0) <= 5e-4 and abs(fit.v - v0) <= 5e-4, (fit.u - u0, fit.v - v0)
    assert fit.skew == pytest.approx(skew, abs=5e-4)
    rms = np.sqrt(fit.chi2 * 1e-4 / fit.n_pixels)  # residual rms, px^2 per pixel
    sharp = fit_lamps(img[None], np.zeros((1, 2)), PixelNoise(read_var=1e-4), **kw)[0]
    rms_sharp = np.sqrt(sharp.chi2 * 1e-4 / sharp.n_pixels)
    assert rms <= 0.001 and rms_sharp >= 4 * rms, (rms, rms_sharp)


@pytest.mark.parametrize("radius,electrons", [(0.8, 20000.0), (1.46, 3000.0), (4.0, 800.0)])
def test_noisy_centres_are_unbiased_and_efficient(radius, electrons):
    """Poisson-Gaussian draws (IMX-like: 5 e- read noise) at two sub-pixel phases: the mean
    error is within 0.1 sigma (+ the Monte Carlo's own 2.5 standard errors), and the spread
    matches the fit's own Fisher covariance within 15 %."""
    read_e, n_draws = 5.0, 300
    noise = PixelNoise(read_var=(read_e / electrons) ** 2, shot_per_unit=1.0 / electrons)
    h = w = int(2 * radius) + 8
    rng = np.random.default_rng(int(radius * 100))
    for ph in (0.25, 0.6):
        u0, v0 = w / 2 + ph, h / 2 + 0.2
        clean = reference_image(u0, v0, radius, radius, h, w)
        e = rng.poisson(clean[None] * electrons, (n_draws, h, w)) + rng.normal(
            0.0, read_e, (n_draws, h, w)
        )
        fits = fit_lamps(e / electrons, np.zeros((n_draws, 2)), noise, radius_px=radius)
        assert np.mean([f.converged for f in fits]) > 0.98
        u = np.array([f.u for f in fits if f.converged])
        sd, sd_fisher = u.std(), np.sqrt(np.median([f.var_u for f in fits if f.converged]))
        bias = u.mean() - u0
        assert abs(bias) <= 0.1 * sd + 2.5 * sd / np.sqrt(u.size), (ph, bias, sd)
        assert sd == pytest.approx(sd_fisher, rel=0.15), (ph, sd, sd_fisher)


def clipped_sensor_draws(clean, electrons, n_draws, rng, read_e=5.0, gain=60000.0 / 65535.0):
    """Independent of lampfit and of the sensor_noise effect: Poisson electrons plus Gaussian
    read noise, rounded to DN of `gain` e- and clipped at DN 0 (a 16-bit ADC on a 60 000 e-
    well, no black-level pedestal), back in units of the signal (clean: covered area)."""
    e = rng.poisson(clean[None] * electrons, (n_draws,) + clean.shape) + rng.normal(
        0.0, read_e, (n_draws,) + clean.shape
    )
    return np.clip(np.round(e / gain), 0, None) * gain / electrons


@pytest.mark.parametrize("bits,well", [(16, 60000.0), (14, 60000.0), (10, 6000.0)])
def test_clipped_dark_noise_moments_match_the_sensor_chain(bits, well):
    """The fit's model of a dark pixel's clipped noise (PixelNoise.observed, a continuous
    Gaussian clipped at the floor) against the sensor_noise effect's DN-by-DN sum of the same
    chain: within 0.05 sigma in the mean and 5 % in the spread from 0 to 40 e- (measured
    2026-12-24: 0.001 / 0.1 % at 16 bit, 0.017 / 1.9 % at 14, 0.044 / 4.5 % at 10: the DN
    step, 5.9 e- there, is what the continuous model leaves out)."""
    from effects.library.sensor_noise import pixel_stats

    k = 3000.0
    noise = pixel_noise_from_sensor(k, 5.0, well, bits)
    assert noise.floor == 0.0
    level = np.linspace(0.0, 40.0, 41) / k
    mean, sd = pixel_stats(level, 0.001, k, 5.0, 0.0, well, bits)
    expected, var, slope = noise.observed(level)
    assert np.abs(expected - mean).max() <= 0.05 * np.sqrt(noise.read_var)
    assert np.abs(np.sqrt(var) / sd - 1.0).max() <= 0.05
    assert expected[0] > 0.3 * np.sqrt(noise.read_var)  # the clip raises the dark mean
    assert np.all(np.diff(slope) > 0) and 0.4 < slope[0] < 0.6


@pytest.mark.parametrize("v_phase", [0.3, 0.4, 0.6, 0.7])
def test_a_small_lamp_pair_under_clipped_noise_is_unbiased_across_row_phases(v_phase):
    """Two 0.8 px lamps of one frame at 3000 e- per unit signal, the dark pixels' noise clipped
    at DN 0: one lamp on a column edge (it lies in two columns: its pixels show its flux and
    its splits, not its size), the other a quarter pixel off one (its columns show the size).
    v phases where the disk lights exactly two rows (0.4, 0.6: its v centre then follows the
    row split only given the size) or touches a third (0.3, 0.7). Mean error of u and v of
    both lamps within 0.1 sigma + 2.5 standard errors; spread within 15 % of the fit's Fisher
    sd; the background's mean within 0.05 read sigma. Measured 2026-12-24 (600 draws): the lone
    column-edge lamp's v bias -0.38 / +0.36 sigma at 0.4 / 0.6 without the shared size; B
    +2 e- (0.4 read sigma) without the clip modelled."""
    electrons, radius, n_draws = 3000.0, 0.8, 400
    noise = pixel_noise_from_sensor(electrons, 5.0, 60000.0, 16)
    h = w = 9
    rng = np.random.default_rng(int(v_phase * 10))
    centres = [(5.0, 4.5 + v_phase), (4.75, 4.5 + v_phase)]
    draws = [
        clipped_sensor_draws(reference_image(u0, v0, radius, radius, h, w), electrons, n_draws, rng)
        for u0, v0 in centres
    ]
    partner = np.concatenate([np.arange(n_draws) + n_draws, np.arange(n_draws)])
    fits = fit_lamps(
        np.concatenate(draws),
        np.zeros((2 * n_draws, 2)),
        noise,
        radius_px=radius,
        same_size_as=partner,
    )
    for k, (u0, v0) in enumerate(centres):
        mine = [f for f in fits[k * n_draws : (k + 1) * n_draws] if f.converged]
        assert len(mine) >= 0.98 * n_draws
        for name, truth, var in (("u", u0, "var_u"), ("v", v0, "var_v")):
            x = np.array([getattr(f, name) for f in mine])
            sd = x.std()
            assert abs(x.mean() - truth) <= (0.1 + 2.5 / np.sqrt(x.size)) * sd, (
                k,
                name,
                x.mean() - truth,
                sd,
            )
            fisher = np.sqrt(np.median([getattr(f, var) for f in mine]))
            assert sd == pytest.approx(fisher, rel=0.15 + 2.0 / np.sqrt(2 * x.size)), (
                k,
                name,
                sd,
                fisher,
            )
        # The true background is 0: the clipped dark pixels' mean (+0.4 read sigma) is the
        # floor's, not the background's.
        bg = np.array([f.background for f in mine])
        assert abs(bg.mean()) <= 0.05 * np.sqrt(noise.read_var) + 2.5 * bg.std() / np.sqrt(
            bg.size
        ), bg.mean()


def test_a_frame_whose_noise_goes_below_the_floor_is_fitted_without_it():
    """A declared floor is the ADC's; a window with pixels below it (a float frame whose noise
    was never clipped) cannot come from that ADC, and its dark pixels' mean is the
    background's own: fitted as clipped it would read the background 0.4 read sigma low."""
    electrons, radius, n_draws, read_e = 3000.0, 1.46, 300, 5.0
    noise = pixel_noise_from_sensor(electrons, read_e, 60000.0, 16)
    clean = reference_image(6.3, 6.6, radius, radius, 12, 12)
    rng = np.random.default_rng(11)
    e = rng.poisson(clean[None] * electrons, (n_draws, 12, 12)) + rng.normal(
        0.0, read_e, (n_draws, 12, 12)
    )
    fits = fit_lamps(e / electrons, np.zeros((n_draws, 2)), noise, radius_px=radius)
    bg = np.array([f.background for f in fits if f.converged])
    assert bg.size >= 0.98 * n_draws
    assert abs(bg.mean()) <= 0.05 * read_e / electrons + 2.5 * bg.std() / np.sqrt(bg.size), (
        bg.mean()
    )
    v = np.array([f.v for f in fits if f.converged])
    assert abs(v.mean() - 6.6) <= (0.1 + 2.5 / np.sqrt(v.size)) * v.std()


def test_declared_sensor_noise_is_its_photon_transfer_curve():
    n = pixel_noise_from_sensor(4800.0, 5.0, 6000.0, 10)
    gain = 6000.0 / 1023.0
    assert n.variance(np.array([0.0]))[0] == pytest.approx((25 + gain**2 / 12) / 4800.0**2)
    assert n.variance(np.array([0.5]))[0] - n.variance(np.array([0.0]))[0] == pytest.approx(
        0.5 / 4800.0
    )
    assert n.white_level == pytest.approx(6000.0 / 4800.0)
    with pytest.raises(ValueError, match="electrons_per_radiance"):
        pixel_noise_from_sensor(0.0, 5.0, 6000.0, 10)


def test_declared_noise_file_and_its_errors(tmp_path):
    from estimate.pixel_noise import read_declared_noise

    assert read_declared_noise(tmp_path / "none.json") is None
    good = tmp_path / "camera_noise.json"
    good.write_text(
        '{"sensor_noise": {"electrons_per_radiance": 4800, "read_noise_e": 5, '
        '"full_well_e": 6000, "adc_bits": 10}}'
    )
    n = read_declared_noise(good)
    assert n.shot_per_unit == pytest.approx(1 / 4800) and "camera_noise.json" in n.source
    assert n.floor == 0.0  # no pedestal: DN 0 is radiance 0
    good.write_text(
        '{"electrons_per_radiance": 4800, "read_noise_e": 5, "full_well_e": 6000, '
        '"adc_bits": 10, "gain_e_per_dn": 6, "black_level_dn": 64}'
    )
    n = read_declared_noise(good)
    assert n.floor == pytest.approx(-64 * 6 / 4800)  # DN 0 sits 64 DN below black
    assert n.white_level == pytest.approx((1023 - 64) * 6 / 4800)
    bad = tmp_path / "bad.json"
    bad.write_text(
        '{"electrons_per_radiance": 4800, "read_noise_e": -1, "full_well_e": 6000, "adc_bits": 10}'
    )
    with pytest.raises(ValueError, match="bad.json: read_noise_e = -1"):
        read_declared_noise(bad)
    bad.write_text(
        '{"electrons_per_radiance": 4800, "read_noise_e": 5, "full_well_e": 6000, '
        '"adc_bits": 10, "black_level_dn": "64"}'
    )
    with pytest.raises(
        ValueError, match="bad.json: black_level_dn = '64': expected a finite number >= 0"
    ):
        read_declared_noise(bad)
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        read_declared_noise(bad)
