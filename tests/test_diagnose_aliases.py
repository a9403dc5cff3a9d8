"""A flicker at a frame-rate alias, fitted jointly with what it stands in for (issue 27, item 2;
diagnose.combinations). LED flicker at 400 Hz and 50 % duty beside a 4 ms exposure (3 ms more
than declared) over a 60 s span, noise on as rendered: searched alone, the flicker is taken at
400 + 2 x 36 fps with a long duty that mimics the exposure's time shift, and forward selection
then adds a lens. Searched again with the exposure in, the flicker lands on 400 Hz; the pair is
kept by its BIC, never a wrong third effect. Data: the small preset (360 x 240), three tracks of
10 frames at t0 = 0, 29.3 and 60 s, and its clean twin.
"""

import numpy as np
import pytest

from _datasets import render_small

# (the drifting-flicker test's 60 s recording: three tracks of 10 frames)
from test_led_pwm_long_recording import SETS  # noqa: E402

PWM = {"freq_hz": 400.0, "duty": 0.5, "phase_cycles": 0.3}
EXTRA_EXPOSURE_S = 0.003
# (the effects a wrong path takes: the lens a flicker alias leaves room for, and the other
# time shifts; the full library is the walk-through's run, docs/diagnosis-results.md)
CANDIDATES = ["led_pwm", "motion_blur", "clock_offset", "lens_distortion"]


def test_the_folds_of_a_frequency_on_both_sides_of_it_negative_ones_folded():
    """f + k fps for k = +-1..+-4 (closed form), f + k fps < 0 folded to its magnitude: a real
    waveform's -f is f; and fold_kind reads each back."""
    from effects.frame_aliases import fold_frequencies, fold_kind

    folds = dict(fold_frequencies(50.0, 36.0, (1.0, 5000.0)))
    assert folds == {
        "+1 x fps": 86.0,
        "-1 x fps": 14.0,
        "+2 x fps": 122.0,
        "-2 x fps, folded": 22.0,
        "+3 x fps": 158.0,
        "-3 x fps, folded": 58.0,
        "+4 x fps": 194.0,
        "-4 x fps, folded": 94.0,
    }
    assert all(fold_kind(f, 50.0, 36.0) == kind for kind, f in folds.items())
    assert fold_kind(50.0 + 36.0 * 2.5, 50.0, 36.0) == "minimum"
    assert "-1 x fps" not in dict(fold_frequencies(50.0, 36.0, (20.0, 5000.0)))


@pytest.mark.slow
def test_a_flicker_alias_is_refitted_beside_the_exposure_and_both_are_found(tmp_path):
    from diagnose.data import load
    from diagnose.fit import full_effect
    from diagnose.ladder import ladder
    from diagnose.problem import Problem
    from diagnose.select import select

    hidden = [
        {"name": "led_pwm", "params": PWM},
        {"name": "motion_blur", "params": {"extra_exposure_s": EXTRA_EXPOSURE_S}},
    ]
    prob = Problem(load(render_small(tmp_path / "both", SETS, hidden)))
    clean = ladder(Problem(load(render_small(tmp_path / "clean", SETS))), [], [])[0]
    sel = select(prob, [], n_null=1, names=CANDIDATES)
    # The flicker searched alone (the first ranking): its alias set on both sides of its best,
    # f + k fps for k = +-1..+-4 within the per-track search's frequency step (1 / (4 T1),
    # T1 = 9 / 36 s: 1 Hz), each with its chi^2 above the best; the truth (400 Hz) among them.
    # fps: the lamps' own sampling rate (their capture instants, which the rolling shutter's
    # rows move: not quite the 36 fps of the stamps), 1 / the median gap along each track.
    t_lamp = np.nanmean(prob.evaluate([])["pred"]["t_lamp"], axis=1)
    gaps = np.concatenate(
        [np.diff(np.sort(t_lamp[prob.obs.track == k])) for k in set(prob.obs.track)]
    )
    fps = 1.0 / np.median(gaps)
    assert fps == pytest.approx(36.0, rel=0.03)
    alone = next(f for f in sel["ranking"] if f.name == "led_pwm")
    f_best = alone.values["freq_hz"]
    for k in (-4, -3, -2, -1, 1, 2, 3, 4):
        near = [a for a in alone.aliases if abs(a["freq_hz"] - (f_best + fps * k)) < 1.0]
        assert near and near[0]["kind"] == f"{k:+d} x fps", (k, alone.aliases)
        assert near[0]["dchi2"] >= -1e-6  # (the best is the best)
    assert any(abs(a["freq_hz"] - PWM["freq_hz"]) < 1.0 for a in alone.aliases), alone.aliases
    chosen = {f.name: f for f in sel["chosen"]}
    tried = [c for c in sel["combinations"] if c.get("note", "").startswith("led_pwm searched")]
    assert any(c["kept"] for c in tried), sel["combinations"]
    assert set(chosen) == {"led_pwm", "motion_blur"}, [(f.name, f.values) for f in sel["chosen"]]
    pwm = chosen["led_pwm"]
    ambiguous = [a["freq_hz"] for a in pwm.aliases if a["ambiguous"]]
    found = abs(pwm.values["freq_hz"] - PWM["freq_hz"]) < 0.01 * PWM["freq_hz"]
    # (either found, or an honest alias set that holds the truth)
    assert found or any(abs(f - PWM["freq_hz"]) < 1.0 for f in ambiguous), (pwm.values, ambiguous)
    if found:
        assert pwm.values["duty"] == pytest.approx(PWM["duty"], rel=0.2)
    exposure = chosen["motion_blur"].values["extra_exposure_s"]
    assert exposure == pytest.approx(EXTRA_EXPOSURE_S, rel=0.2)
    steps = ladder(prob, [], [full_effect(f) for f in sel["chosen"]])
    assert steps[0]["pos_rms_m"] > 2 * clean["pos_rms_m"]
    assert steps[-1]["pos_rms_m"] <= 1.5 * clean["pos_rms_m"], (steps[-1], clean)
