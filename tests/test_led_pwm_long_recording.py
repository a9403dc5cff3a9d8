"""LED flicker from a drifting driver over a recording whose tracks span 60 s (issue 14, 2):
three tracks of 10 frames (36 fps, the small preset, 360 x 240) at t0 = 0, 29.3 and 60 s; the
driver runs at 650 Hz at t = 0 and drifts by -0.04 Hz/s (2.4 Hz over the recording; the drift
alone moves the phase by 72 cycles). A steady-frequency model has chi^2 minima every
1 / 60 s = 0.017 Hz apart; led_pwm's search finds the frequency and the drift, and the fit
brings chi^2 and the position error to the clean twin's level."""

import json

import pytest

from _datasets import flicker_fit_and_ladders

pytestmark = pytest.mark.slow

T0 = [0.0, 29.3, 60.0]
GEOMETRY = [(10.0, 12.0, 0.0), (20.0, 14.0, 1.0), (10.0, 10.0, 1.0)]  # ego m/s, gap m, lateral m
TRACKS = [
    {
        "ego": {"speed_mps": v},
        "target": {"start_x_m": g + v * t0, "lateral_m": y, "speed_mps": 0.0},
        "n_frames": 10,
        "t0_s": t0,
    }
    for t0, (v, g, y) in zip(T0, GEOMETRY)
]
SETS = ["camera.mount_height_m=1.2", f"tracks={json.dumps(TRACKS)}"]
PWM = {"freq_hz": 650.0, "duty": 0.5, "phase_cycles": 0.3, "drift_hz_per_s": -0.04}


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    _, fr, steps, clean = flicker_fit_and_ladders(tmp_path_factory.mktemp("pwm_long"), SETS, PWM)
    return fr, steps, clean


def test_drifting_flicker_over_60_s_is_found_and_fitted(fitted):
    fr, steps, clean = fitted
    assert fr.values["freq_hz"] == pytest.approx(PWM["freq_hz"], abs=0.5), fr.values
    assert fr.values["drift_hz_per_s"] == pytest.approx(PWM["drift_hz_per_s"], abs=0.01), fr.values
    assert fr.values["duty"] == pytest.approx(PWM["duty"], abs=0.1), fr.values
    # the search's size, counted against it: frequency cells over the band (50-5000 Hz at
    # the 1 / T of a 10-frame track, T = 9 / 36 s) x the 12 peaks followed up x (frequency,
    # drift) cells around each (at least one; how many follows the data: 2.6 to 8 000 over
    # render seeds, 2026-12-17)
    assert fr.trials >= (5000.0 - 50.0) * (9 / 36.0) * 12, fr.trials


def test_drifting_flicker_fit_brings_the_errors_to_the_clean_level(fitted):
    _, steps, clean = fitted
    assert steps[0]["chi2_dof"] > 20 * clean["chi2_dof"]  # the flicker matters
    # near the true waveform (0.47 against 0.41 measured; the flicker model's own limit: its stripes' row
    # quantisation and chord centroids leave chi^2/dof above the clean data's)
    assert steps[1]["chi2_dof"] <= 1.25 * steps[2]["chi2_dof"], (
        steps[1]["chi2_dof"],
        steps[2]["chi2_dof"],
    )
    assert steps[1]["chi2_dof"] < 0.05 * steps[0]["chi2_dof"]
    assert steps[1]["pos_rms_m"] <= 1.5 * clean["pos_rms_m"], (
        steps[1]["pos_rms_m"],
        clean["pos_rms_m"],
    )
