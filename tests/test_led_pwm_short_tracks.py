"""LED flicker over a recording of short tracks spread over 60 s, each vehicle's driver with a
phase of its own (issue 14, 2): ten tracks of 4 frames (36 fps, the small preset, 360 x 240),
6.7 s apart over 60.4 s; the driver runs at 610 Hz at t = 0 and drifts by -0.05 Hz/s (3 Hz over the
recording). No phase links the tracks, and a track of 4 frames (0.08 s) resolves the frequency
to ~3 Hz alone: led_pwm's search with a phase per track (find_flicker_tracks) sums the tracks'
periodograms over frequency x drift; the fit profiles each track's phase."""

import json

import numpy as np
import pytest

from _datasets import flicker_fit_and_ladders

pytestmark = pytest.mark.slow

FPS = 36.0
T0 = [round(6.7 * k, 2) for k in range(10)]
GEOMETRY = [
    (10.0 + 5 * (k % 3), 9.0 + 2 * (k % 4), (k % 3) - 1.0) for k in range(10)
]  # ego m/s, gap m, lateral m
TRACKS = [
    {
        "ego": {"speed_mps": v},
        "target": {"start_x_m": g + v * t0, "lateral_m": y, "speed_mps": 0.0},
        "n_frames": 4,
        "t0_s": t0,
    }
    for t0, (v, g, y) in zip(T0, GEOMETRY)
]
PHASES = [0.08, 0.77, 0.29, 0.41, 0.59, 0.12, 0.70, 0.24, 0.13, 0.95]  # cycles at t = 0
PWM = {"freq_hz": 610.0, "duty": 0.5, "drift_hz_per_s": -0.05, "track_phase_cycles": PHASES}
SETS = ["camera.mount_height_m=1.2", f"tracks={json.dumps(TRACKS)}"]


def phase_mid_track(freq_hz, drift, phases):
    """Each track's waveform phase (cycles, mod 1) at its middle, t0 + 1.5 frames: written here
    from the waveform's definition, c(t) = phase + f t + drift t^2 / 2."""
    t = np.array(T0) + 1.5 / FPS
    return (np.asarray(phases) + freq_hz * t + 0.5 * drift * t * t) % 1.0


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    from diagnose.fit import fit_effect

    prob, fr, steps, clean = flicker_fit_and_ladders(
        tmp_path_factory.mktemp("pwm_short"), SETS, PWM
    )
    held = fit_effect(
        prob, "led_pwm", hold={"freq_hz": PWM["freq_hz"]}
    )  # --add led_pwm:freq_hz=610
    return fr, steps, clean, held


def test_flicker_with_a_phase_per_track_is_found_and_fitted(fitted):
    fr, _, _, _ = fitted
    v = fr.values
    assert "phase_cycles" not in v and len(fr.profiled["track_phase_cycles"]) == len(TRACKS)

    # What each track measures is its own frequency (over its 0.08 s, the phases free): a line
    # through them gives the frequency and the drift (measured 2026-12-17: 610.043 Hz,
    # -0.0546 Hz/s, duty 0.501; 0.10 Hz low at the recording's middle)
    def f_mid(f0, a):
        return f0 + a * 30.0

    assert f_mid(v["freq_hz"], v["drift_hz_per_s"]) == pytest.approx(
        f_mid(PWM["freq_hz"], PWM["drift_hz_per_s"]), abs=0.25
    ), v
    assert v["freq_hz"] == pytest.approx(PWM["freq_hz"], abs=0.5), v
    assert v["drift_hz_per_s"] == pytest.approx(PWM["drift_hz_per_s"], abs=0.015), v
    assert v["duty"] == pytest.approx(PWM["duty"], abs=0.03), v
    got = phase_mid_track(v["freq_hz"], v["drift_hz_per_s"], fr.profiled["track_phase_cycles"])
    want = phase_mid_track(PWM["freq_hz"], PWM["drift_hz_per_s"], PHASES)
    assert np.abs((got - want + 0.5) % 1.0 - 0.5).max() < 0.05, (got, want)  # 0.019 measured
    assert fr.k == 3 + len(TRACKS)  # each track's phase counted against the fit
    assert fr.trials > 1000


def test_phase_per_track_fit_brings_the_errors_to_the_clean_level(fitted):
    _, steps, clean, _ = fitted
    assert steps[0]["pos_rms_m"] > 1.3 * clean["pos_rms_m"]  # the flicker matters
    assert steps[0]["chi2_dof"] > 20 * steps[2]["chi2_dof"]
    # measured 2026-12-17: chi^2/dof 42.2 -> 0.741 (0.755 at the true waveform, 0.311 clean),
    # position RMS 1.076 -> 0.875 cm (0.877 at the true waveform, 0.784 clean: the flicker
    # model's own limit, its stripes' row quantisation and chord centroids)
    assert steps[1]["chi2_dof"] <= 1.1 * steps[2]["chi2_dof"], (
        steps[1]["chi2_dof"],
        steps[2]["chi2_dof"],
    )
    assert steps[1]["pos_rms_m"] <= 1.03 * steps[2]["pos_rms_m"], (
        steps[1]["pos_rms_m"],
        steps[2]["pos_rms_m"],
    )
    assert steps[1]["pos_rms_m"] <= 1.2 * clean["pos_rms_m"], (
        steps[1]["pos_rms_m"],
        clean["pos_rms_m"],
    )


def test_a_given_frequency_keeps_the_search_to_it(fitted):
    # with freq_hz given, the search scans only where the drift may take it (+-(1 Hz + span x
    # 1 Hz/s)): 120 trials instead of 4687 measured, the rest fitted as before
    fr, _, _, held = fitted
    assert held.held == {"freq_hz": PWM["freq_hz"]} and held.trials < fr.trials / 10
    assert held.values["drift_hz_per_s"] == pytest.approx(PWM["drift_hz_per_s"], abs=0.015), (
        held.values
    )
    got = phase_mid_track(
        PWM["freq_hz"], held.values["drift_hz_per_s"], held.profiled["track_phase_cycles"]
    )
    want = phase_mid_track(PWM["freq_hz"], PWM["drift_hz_per_s"], PHASES)
    assert np.abs((got - want + 0.5) % 1.0 - 0.5).max() < 0.05, (got, want)
