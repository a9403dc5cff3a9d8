"""The Cramér-Rao bound checked by Monte Carlo (estimate.montecarlo): 200 draws of the
sensor_noise effect's Poisson-Gaussian chain on one noise-free track each (near, far, side
lane), through detection, the lamp fits and both estimators."""

from functools import lru_cache

import numpy as np
import pytest

from effects.library.sensor_noise import SensorNoise
from estimate.pixel_noise import pixel_noise_from_sensor
from estimate.montecarlo import check, noise_draws
from estimate.synthetic import SynthSetup, SynthTrack, render_signal, track_state

pytestmark = pytest.mark.slow

FPS = 36.0
# IMX-like chain (the issue's): 10 000 e- per unit radiance, 5 e- read noise, 16 bit.
SENSOR = dict(
    electrons_per_radiance=10000.0,
    read_noise_e=5.0,
    dark_current_e_per_s=0.0,
    full_well_e=60000.0,
    adc_bits=16.0,
)
SETUP = SynthSetup(radiance=0.3, lamp_height_m=0.5, width_px=240, height_px=160)
TRACKS = {  # lamps ~1.9-2.4 px (near), 0.8 px (far), 1.3 px at +3.5 m (side)
    "near": SynthTrack(ego_speed_mps=15.0, target_speed_mps=0.0, gap_m=9.0, n_frames=3),
    "far": SynthTrack(ego_speed_mps=20.0, target_speed_mps=20.0, gap_m=22.0, n_frames=3),
    "side": SynthTrack(
        ego_speed_mps=20.0, target_speed_mps=10.0, gap_m=14.0, lateral_m=3.5, n_frames=3
    ),
}
EFFECT = SensorNoise(**SENSOR)
DECLARED = pixel_noise_from_sensor(
    SENSOR["electrons_per_radiance"],
    SENSOR["read_noise_e"],
    SENSOR["full_well_e"],
    SENSOR["adc_bits"],
)
LAMPS = {"separation_m": SETUP.separation_m, "diameter_m": SETUP.diameter_m}


@lru_cache(maxsize=None)
def _frame(name: str, k: int):
    """Frame k of a track, noise-free (rendered once for every test), and its true midpoint."""
    tr = TRACKS[name]
    t = tr.t0_s + k / FPS
    meta = SETUP.meta(f"f{k}", t)
    C, L = track_state(SETUP, tr, t)
    return meta, render_signal(SETUP, meta, tr), L.mean(axis=0) - C


def _draws(name: str, n_frames: int, n_draws: int, seed: int) -> dict:
    frames = [_frame(name, k) for k in range(n_frames)]
    logs = [
        {
            "imu_yaw_deg": 0.0,
            "imu_pitch_deg": 0.0,
            "imu_roll_deg": 0.0,
            "speedometer_mps": TRACKS[name].ego_speed_mps,
        }
    ] * n_frames
    res = noise_draws(
        [f[:2] for f in frames],
        logs,
        LAMPS,
        np.array([f[2] for f in frames]),
        lambda s, m, rng: EFFECT.image(s, m, rng),
        DECLARED,
        n_draws=n_draws,
        seed=seed,
    )
    assert res["n_failed"] == 0, res["reasons"]
    return res


@pytest.fixture(scope="module")
def results():
    return {name: check(_draws(name, tr.n_frames, 200, 7)) for name, tr in TRACKS.items()}


@pytest.mark.parametrize("track", list(TRACKS))
def test_continuous_time_spread_is_its_bound(results, track):
    """The efficient estimator: spread within 15 % of its bound at every frame, plus two Monte
    Carlo standard errors of a spread from n draws (1 / sqrt(2 n): 5 % at 200; over seeds 7-11
    the near track gave 1.17, 1.03, 0.91, 1.02, 0.97)."""
    c = results[track]["continuous"]
    lim = 0.15 + 2.0 / np.sqrt(2 * c["n"])
    assert np.all(np.abs(c["spread_over_bound"] - 1.0) <= lim), c["spread_over_bound"]


@pytest.mark.parametrize("method", ["continuous", "compensated"])
@pytest.mark.parametrize("track", list(TRACKS))
def test_both_estimators_are_unbiased(results, track, method):
    """Mean error of x (range), y (lateral) and z (height) within 0.1 sigma, plus 2.5 Monte
    Carlo standard errors (0.07 sigma each at 200 draws). The compensated estimator's z bias
    was the rolling shutter's looming shift of v until it took the lamp centres at their rows'
    instants (track.row_shifts; measured 2026-12-17: near 2.45 -> 0.13 sigma, side 0.58 ->
    0.12)."""
    c = results[track][method]
    lim = 0.1 + 2.5 * c["bias_se_over_sigma"]
    assert np.all(np.abs(c["bias_over_sigma"]) <= lim), c["bias_over_sigma"]


@pytest.mark.parametrize("track", list(TRACKS))
def test_compensated_spread_is_the_papers_closed_form(results, track):
    """The paper's compensated estimator is not held to the per-frame bound (v_rel known): its
    target speed, a 3-frame slope here, adds the speed's error through the capture-to-frame
    shift (crb.compensated_cov: 2.1x, 1.6x, 0.9x the bound for equal frames). Its spread is
    that closed form's within 15 % plus two Monte Carlo standard errors, at every frame."""
    c = results[track]["compensated"]
    lim = 0.15 + 2.0 / np.sqrt(2 * c["n"])
    assert np.all(np.abs(c["spread_over_paper_cov"] - 1.0) <= lim), (
        c["spread_over_paper_cov"],
        c["spread_over_bound"],
    )


def test_both_estimators_are_unbiased_on_noise_free_frames_of_a_7_frame_near_track():
    """The frames' content alone (exact images, no noise; the near track's first 3 frames are
    the fixture's): closing at 15 m/s from 9 m to 6.5 m, lamps 0.3 m below the camera, 2.2-3.3
    px, the rolling shutter moves each lamp's image 0.015-0.032 px in v per row and grows it
    0.1-0.17 % per row; the lamp fit's centres sit up to 0.021 px (v) and 0.001 px (u) off the
    lamp at its capture instant, which the continuous-time fit takes from each fit's answer to
    rows that show the lamp at their own instants (row_response.row_time_shift). Its error at every
    frame, x, y and z, is within 0.1 of its bound (measured 2026-12-17: x 0.05-0.08, z 0.04;
    with the centroid's looming formula x 0.28-0.79, z -1.10). Two draws give the bound.
    The paper's compensated estimator, given the same centres moved to their rows' instants
    (track.row_shifts), within 0.2 (measured: z -0.04..0.08, x 0.15 at one frame, whose
    per-frame bound is the track's smallest: 5e-4 px of lamp separation; with the centres as
    detected z reached -7.0)."""
    res = _draws("near", 7, 2, 1)
    for method, lim in (("continuous", 0.1), ("compensated", 0.2)):
        sigma = np.sqrt(np.diagonal(res[method]["bound_cov"], axis1=1, axis2=2))
        ratio = res[method]["clean_error"] / sigma
        assert np.abs(ratio).max() <= lim, (method, ratio)


def test_track_bias_is_the_track_mean_over_the_per_frame_bound():
    """track_bias on made-up draws: a known bias per axis, frames' errors independent with the
    bound's own sigma, so a track mean's spread is sigma / sqrt(n_frames)."""
    from estimate.montecarlo import track_bias

    rng = np.random.default_rng(3)
    n, F = 400, 6
    sig = np.array([0.002, 0.0003, 0.0005])  # m, x y z
    bias = np.array([0.0004, -0.0001, 0.0])
    e = bias + sig * rng.standard_normal((n, F, 3))
    B = np.tile(np.diag(sig**2), (F, 1, 1))
    res = {
        m: {"error": e, "bound_cov": B, "clean_error": np.tile(bias, (F, 1))}
        for m in ("compensated", "continuous")
    }
    tb = track_bias(res)["continuous"]
    want = bias[:2] / sig[:2]  # 0.2, -0.333
    se = 1.0 / np.sqrt(F * n)
    assert np.allclose(tb["se"], se, rtol=0.1)
    assert np.all(np.abs(tb["ratio"] - want) <= 3 * se), (tb["ratio"], want)
    assert np.allclose(tb["clean_ratio"], want)
