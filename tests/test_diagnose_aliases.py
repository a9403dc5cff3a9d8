"""A flicker at a frame-rate alias, fitted jointly with what it stands in for (issue 27, item 2;
diagnose.combinations). LED flicker at 400 Hz and 50 % duty beside a 4 ms exposure (3 ms more
than declared) over a 60 s span, noise on as rendered: searched alone, the flicker is taken at
400 + 2 x 36 fps with a long duty that mimics the exposure's time shift, and forward selection
then adds a lens. Searched again with the exposure in, the flicker lands on 400 Hz; the pair is
kept by its BIC, never a wrong third effect. Data: the small preset (360 x 240), three tracks of
10 frames at t0 = 0, 29.3 and 60 s, and its clean twin.
"""

import pytest

from _datasets import render_small

pytestmark = pytest.mark.slow

# (the drifting-flicker test's 60 s recording: three tracks of 10 frames)
from test_led_pwm_long_recording import SETS  # noqa: E402

PWM = {"freq_hz": 400.0, "duty": 0.5, "phase_cycles": 0.3}
EXTRA_EXPOSURE_S = 0.003
# (the effects a wrong path takes: the lens a flicker alias leaves room for, and the other
# time shifts; the full library is the walk-through's run, docs/diagnosis-results.md)
CANDIDATES = ["led_pwm", "motion_blur", "clock_offset", "lens_distortion"]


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
