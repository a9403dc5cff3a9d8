"""Forward selection from near-tied first choices (diagnose.select.select): LED flicker hidden
together with a longer exposure than the model believes. The exposure's time shift is nearly
mimicked by other effects alone (a 1 %-duty flicker whose lit instant inside each row's window
moves the row's instant, a clock offset, a readout-time error), so the first ranking is a
near tie; the path from the exposure, then the flicker jointly with it, explains both. Data: the small
preset (360 x 240), 32 frames, 400 Hz at 50 % duty and 3 ms of extra exposure, and a clean twin.
"""

import pytest

from _datasets import WALKTHROUGH_SETS, diagnose_in_this_process, render_small
from diagnose.select import FIRST_CHOICE_SHARE, MAX_FIRST_CHOICES

pytestmark = pytest.mark.slow

BASE = list(WALKTHROUGH_SETS)
PWM = {"freq_hz": 400.0, "duty": 0.5, "phase_cycles": 0.3}
EXPOSURE = {"extra_exposure_s": 0.003}


@pytest.fixture(scope="module")
def diagnosed(tmp_path_factory):
    from diagnose.problem import Problem
    from diagnose.data import load
    from diagnose.ladder import ladder
    from diagnose.pipeline import run

    root = tmp_path_factory.mktemp("selection")
    ds = render_small(
        root / "both",
        BASE,
        [{"name": "led_pwm", "params": PWM}, {"name": "motion_blur", "params": EXPOSURE}],
    )
    clean = ladder(Problem(load(render_small(root / "clean", BASE, []))), [], [])[0]["pos_rms_m"]
    with diagnose_in_this_process():
        return run(ds, "paper", root / "report", n_null=1, images=0, quiet=True), clean


def test_flicker_beside_a_longer_exposure_is_found_from_a_near_tied_first_choice(diagnosed):
    r, clean = diagnosed
    ranking = r["ranking"]
    # Near-tied first choices: the exposure and, depending on the render's own sampling noise,
    # the flicker alone (2026-12-17, one lamp window for both lamps, seed 0) or the clock
    # offset and readout time (one window per lamp, seed 0: both shift each row's instant, as
    # the exposure does). Every one of them starts a path of its own.
    tied = [
        f["effect"]
        for f in ranking[:MAX_FIRST_CHOICES]
        if f["delta_bic"] >= FIRST_CHOICE_SHARE * ranking[0]["delta_bic"]
    ]
    assert len(tied) >= 2 and "motion_blur" in tied, [
        (f["effect"], f["delta_bic"]) for f in ranking[:4]
    ]
    starts = [a["effects"][0] for a in r["selection_alternatives"]] + [r["chosen"][0]["effect"]]
    assert sorted(starts) == sorted(tied), (starts, tied)
    chosen = {c["effect"]: c["values"] for c in r["chosen"]}
    assert set(chosen) == {"led_pwm", "motion_blur"}, chosen
    assert abs(chosen["led_pwm"]["freq_hz"] - PWM["freq_hz"]) <= 0.01 * PWM["freq_hz"], chosen
    assert abs(chosen["led_pwm"]["duty"] - PWM["duty"]) <= 0.1 * PWM["duty"], chosen
    assert (
        abs(chosen["motion_blur"]["extra_exposure_s"] - EXPOSURE["extra_exposure_s"])
        <= 0.2 * EXPOSURE["extra_exposure_s"]
    ), chosen
    assert set(r["summary"]["verdict"]["attributed"]) == {"led_pwm", "motion_blur"}
    steps = r["ladder"]
    assert steps[0]["pos_rms_m"] > 3 * clean
    assert steps[-1]["pos_rms_m"] <= 1.5 * clean, (steps[-1]["pos_rms_m"], clean)
    assert steps[-1]["chi2_dof"] < 2.0
    # kept: the path that started from the exposure, not the one from the flicker alone
    assert r["chosen"][0]["effect"] == "motion_blur", [c["effect"] for c in r["chosen"]]


def test_the_selections_rounds_are_in_the_json_and_the_printed_text(diagnosed):
    """diagnosis.json's "selection_rounds": the kept path round by round (the effects in, the
    leading candidates, the one chosen); the printed block shows the rounds after the first."""
    from diagnose.text import rounds_text

    r, _ = diagnosed
    rounds = r["selection_rounds"]
    chosen = [c["effect"] for c in r["chosen"]]
    assert [x["chosen"] for x in rounds if x["chosen"]] == chosen, rounds
    assert rounds[1]["model_effects"] == chosen[:1], rounds
    assert rounds[1]["candidates"][0]["effect"] == chosen[1], rounds
    assert f"round 2 (with {chosen[0]}): {chosen[1]} dBIC" in rounds_text(rounds)
