"""The flicker search is no sink for leftovers (issue 27, item 6): its leftover null (the recording
without the fitted periodic part, diagnose.leftover_null) and an alias on one half being the same
line (diagnose.cross_validate.same_line).

Expected values: closed forms. Taking out of the measurements what an effect changes in the
prediction leaves, under the model without it, the residuals the model with it had on the
recording (centroid and size differences, log flux ratios: exactly; the estimator's position
error through its own solve: not compared). Frame-rate folds: f + k x fps written here.
"""

import numpy as np
import pytest

from _datasets import reference, render_small

PWM = {"name": "led_pwm", "params": {"freq_hz": 523.0, "duty": 0.4, "phase_cycles": 0.2}}


def test_the_recording_without_a_fit_is_what_the_model_with_it_left():
    from diagnose.data import load
    from diagnose.leftover_null import without_fit
    from diagnose.problem import Problem
    from effects.loading import load_effect

    prob = Problem(load(reference()))
    flicker = load_effect(PWM)
    null = without_fit(prob, [], flicker)
    with_it, without = prob.evaluate([flicker]), null.evaluate([])
    for block in ("uv", "size", "flux"):
        assert np.allclose(without[block], with_it[block], atol=1e-9), block
    # the flicker changes the data it is taken out of (else the test shows nothing)
    assert not np.allclose(null.obs.flux, prob.obs.flux, rtol=1e-3)
    assert null.obs is not prob.obs and prob.evaluate([])["chi2"] != without["chi2"]


def _sf4(x: float) -> float:
    """The chi^2 survival function for 4 degrees of freedom: exp(-x/2) (1 + x/2)."""
    return float(np.exp(-x / 2) * (1 + x / 2))


def test_a_searched_periodic_fit_is_the_one_calibrated_on_its_leftover_null():
    from diagnose.fit import FitResult
    from diagnose.leftover_null import needs_leftover_null
    from diagnose.significance import calibrate

    def fit(name, values, trials):
        return FitResult(name, tuple(values), values, {}, [], 1000.0, 400.0, 500, 4, trials=trials)

    pwm = fit("led_pwm", {"freq_hz": 900.0, "duty": 0.1}, 180)
    assert needs_leftover_null(pwm)
    assert not needs_leftover_null(fit("led_pwm", {"freq_hz": 900.0}, 1))  # (held: no search)
    assert not needs_leftover_null(fit("optical_blur", {"sigma_px": 0.3}, 1))
    # the larger of the white-noise and the leftover factor: chi^2_4 of 600 / c, c = 50 / 4
    calibrate(pwm, [4.0], [50.0])

    assert pwm.p_cal == pytest.approx(min(1.0, 180 * _sf4(600.0 / 12.5)), rel=1e-6)
    assert pwm.structured_null_dchi2 == [50.0]
    calibrate(pwm, [4.0])  # (the leftover null kept where not given again)
    assert pwm.p_cal == pytest.approx(min(1.0, 180 * _sf4(600.0 / 12.5)), rel=1e-6)
    calibrate(pwm, [4.0], [])  # (cleared: the white factor 1)
    assert pwm.p_cal == pytest.approx(180 * _sf4(600.0), rel=1e-6)


def test_an_alias_on_one_half_is_the_same_line():
    from diagnose.cross_validate import same_line

    fps = 36.0
    aliases = [{"freq_hz": 400.0 + k * fps, "kind": f"{k:+d} x fps"} for k in (-2, -1, 1, 2, 3, 4)]
    assert same_line(400.0, 400.0 + 2 * fps, aliases) == "+2 x fps"
    assert same_line(400.0, 400.0 - 3 * fps + 0.1, aliases) == "-3 x fps"
    assert same_line(400.0, 400.05, aliases) == "the same frequency"
    assert same_line(400.0, 400.0 + 2.5 * fps, aliases) is None  # (between two folds)
    assert same_line(400.0, 1361.0, aliases) is None
    assert same_line(400.0, 400.0 + 5 * fps, aliases) is None  # (beyond the folds reported)
    assert same_line(400.0, 472.0, []) is None  # (no alias set: no frame rate to fold by)
    # a fold through zero: 50 - 2 x 36 = -22 Hz is 22 Hz in the mirrored phase
    assert same_line(50.0, 22.0, [{"freq_hz": 86.0, "kind": "+1 x fps"}]) == "-2 x fps, folded"
    # the alias set searched about another best (half B's own): its frame rate all the same
    assert same_line(400.0, 472.0, [{"freq_hz": 508.0, "kind": "+1 x fps"}], 472.0) == "+2 x fps"


@pytest.mark.slow
@pytest.mark.parametrize("hidden", ["mosaic", "flicker"])
def test_a_sink_for_a_mosaics_leftover_is_calibrated_away_and_a_real_flicker_is_not(
    tmp_path, hidden
):
    """16 frames (8 tracks of 2, the small preset): an undeclared RGGB mosaic with sensor noise
    (nothing in the candidates explains it), or a 400 Hz, 50 % flicker. Searched alone on the
    model, led_pwm takes a part of the mosaic's leftover at some kHz frequency, significant
    against the white-noise runs alone (they take nothing: a PWM has no small amplitude); its
    search on the recording without that fit finds another such "line" (measured 2026-12-25:
    1144 against 21 in units of chi2/dof): not significant. The flicker is found at 400 Hz
    (within 1 %) and stays significant (its leftover null: 133 against 51 739)."""
    import copy

    from diagnose.data import load
    from diagnose.problem import Problem
    from diagnose.select import rank
    from diagnose.significance import calibrate, significant
    from test_diagnose_honest import BASE, LEFTOVERS

    pwm = {"freq_hz": 400.0, "duty": 0.5, "phase_cycles": 0.3}
    effects = LEFTOVERS["mosaic"] if hidden == "mosaic" else [{"name": "led_pwm", "params": pwm}]
    prob = Problem(load(render_small(tmp_path / hidden, BASE, effects)))
    fr = rank(prob, [], n_null=1, names=["led_pwm"], workers=1)[0]
    assert fr.structured_null_dchi2, fr.row()
    white_only = copy.copy(fr)
    white_only.structured_null_dchi2 = []
    calibrate(white_only, fr.null_dchi2, [])
    assert significant(white_only), white_only.row()
    if hidden == "mosaic":
        assert not significant(fr), (fr.values, fr.p_cal, fr.structured_null_dchi2)
        assert any(f.startswith("calibrated on its leftover") for f in fr.flags), fr.flags
    else:
        assert significant(fr), (fr.values, fr.p_cal, fr.structured_null_dchi2)
        assert fr.values["freq_hz"] == pytest.approx(400.0, rel=0.01)
