"""What diagnose reports, decided on small constructed inputs (no render, no dataset): a fitted
parameter at its range limit flagged (diagnose.fit), the forward selection's rounds
(diagnose.select.select, diagnose.text.rounds_text), the verdict's "follows" line after effects
fitted but not attributed (diagnose.verdict), and the tidy tables' final-model rows
(diagnose.tables)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from diagnose import select as S, verdict as V
from diagnose.fit import FitResult, bound_flags, fit_effect
from diagnose.joint_fit import refit_jointly
from diagnose.report.page import _verdict
from diagnose.tables import diagnosis_tables
from diagnose.text import ranking_text, rounds_text
from effects.loading import load_library


class SpeedometerProblem:
    """A residual problem whose best speedometer bias, -8 m/s, lies outside its range (-5..5):
    whitened residuals (bias + 8) and 100 (scale - 0.01), 50 of each."""

    def evaluate(self, effects):
        sp = next((e for e in effects if e.name == "speedometer"), None)
        bias, scale = (sp["bias_mps"], sp["scale"]) if sp is not None else (0.0, 0.0)
        r = np.concatenate([np.full(50, bias + 8.0), np.full(50, 100.0 * (scale - 0.01))])
        return {"chi2": float(r @ r), "r": r}


def test_a_parameter_pinned_at_its_range_limit_is_flagged_in_the_ranking():
    fr = fit_effect(SpeedometerProblem(), "speedometer")
    assert fr.values["bias_mps"] == pytest.approx(-5.0)
    assert "at bound: bias_mps = -5 (its lower limit)" in fr.flags, fr.flags
    assert not any("scale" in f for f in fr.flags if f.startswith("at bound")), fr.flags
    assert "at bound: bias_mps = -5 (its lower limit)" in fr.row()["flags"]
    assert "at bound: bias_mps = -5 (its lower limit)" in ranking_text({"ranking": [fr]})
    # a joint refit (the chosen effects, the --add ladder) decides it again at its own values
    (joint,) = refit_jointly(SpeedometerProblem(), [], [fr])
    assert joint.flags.count("at bound: bias_mps = -5 (its lower limit)") == 1, joint.flags


def test_a_limit_that_is_the_null_or_a_phase_wrapping_is_not_a_bound():
    lib = load_library()
    blur, vib = lib["optical_blur"], lib["camera_vibration"]
    # a blur of sigma 0 is the effect absent (its null), not pinned
    assert bound_flags(blur, {"sigma_px": 0.0, "defocus_px": 3.0}, blur().null()) == []
    assert bound_flags(blur, {"sigma_px": 20.0}, blur().null()) == [
        "at bound: sigma_px = 20 (its upper limit)"
    ]
    # a phase's limits are one point of its circle
    assert bound_flags(vib, {"phase_rad": np.pi, "amplitude_deg": 0.1}, vib().null()) == []


def _fit(name, chi2_0, dchi2, joint=()):
    """A FitResult of a candidate: n = 100 values, its first parameter fitted, calibrated p."""
    x = load_library()[name].params[0].name
    fr = FitResult(
        name=name,
        names=(x,),
        values={x: 0.001},
        errors={x: 0.0001},
        corr=[[1.0]],
        chi2_0=chi2_0,
        chi2_1=chi2_0 - dchi2,
        n=100,
        k=1,
        calibrated=True,
    ).rescored()
    fr.p_cal = fr.p_F
    fr.joint = list(joint)
    return fr


def test_the_selections_later_rounds_are_reported(monkeypatch):
    """A first ranking led by speedometer; with it in, lens_distortion leads and is chosen;
    with both in, nothing is worth adding. select's "rounds" say so, round by round."""

    def rank(prob, base, n_null=4, seed=0, names=None, progress=None, label="", along=()):
        if not along:
            return [_fit("speedometer", 1000.0, 500.0), _fit("lens_distortion", 1000.0, 100.0)]
        if len(along) == 1:
            lens = _fit("lens_distortion", 500.0, 300.0)
            lens.joint = [along[0], lens]
            return [lens, _fit("clock_offset", 500.0, 2.0)]
        return [_fit("clock_offset", 250.0, 1.0)]

    monkeypatch.setattr(S, "rank", rank)
    _stub_joint_scores(monkeypatch, chi2_dof=10.0)  # (above the declared noise: ranked on)
    sel = S.select(None, [], names=["speedometer", "lens_distortion", "clock_offset"])
    assert [f.name for f in sel["chosen"]] == ["speedometer", "lens_distortion"]
    rounds = sel["rounds"]
    assert [r["model_effects"] for r in rounds] == [
        [],
        ["speedometer"],
        ["speedometer", "lens_distortion"],
    ]
    assert [r["chosen"] for r in rounds] == ["speedometer", "lens_distortion", None]
    assert rounds[-1]["stop"] == "none worth adding"
    top = rounds[1]["candidates"][0]
    assert top["effect"] == "lens_distortion" and top["delta_chi2"] == pytest.approx(300.0)
    assert top["worth_adding"] and not rounds[2]["candidates"][0]["worth_adding"]
    text = rounds_text(rounds)
    assert "round 2 (with speedometer): lens_distortion dBIC" in text, text
    assert "-> chose lens_distortion" in text and "-> stop: none worth adding" in text, text
    assert rounds_text(rounds[:1]) == ""  # one round: the ranking says it all


def _stub_joint_scores(monkeypatch, chi2_dof: float):
    """select's scores of the model so far stubbed: each joint fit's effects at chi2_0 1000,
    the model with the chosen effects at chi2_dof, every path's BIC 0."""
    monkeypatch.setattr(
        S,
        "rescored_joint",
        lambda prob, base, joint: [
            dataclasses.replace(f, chi2_0=1000.0, joint=[]).rescored() for f in joint
        ],
    )
    monkeypatch.setattr(S, "_chi2_dof", lambda prob, base, chosen: chi2_dof)
    monkeypatch.setattr(S, "path_bic", lambda prob, base, chosen: 0.0)
    monkeypatch.setattr(S, "honest_leftover", lambda prob, base, chosen: (chosen, []))


def test_the_rest_is_not_ranked_again_at_the_declared_noise_level(monkeypatch):
    """Once the chosen effects bring the model to the declared noise level the selection stops
    whatever a re-ranking would find (it reads the model's chi^2), so the rest is not ranked
    again (issue 28: half of a long recording's diagnosis) unless rank_leftover asks for the
    table; the effects chosen are the same either way."""
    calls = []

    def rank(prob, base, n_null=4, seed=0, names=None, progress=None, label="", along=()):
        calls.append(tuple(f.name for f in along))
        if not along:
            return [_fit("clock_offset", 1000.0, 900.0), _fit("led_pwm", 1000.0, 5.0)]
        return [_fit("led_pwm", 100.0, 40.0)]  # (would be worth adding: the stop wins)

    monkeypatch.setattr(S, "rank", rank)
    _stub_joint_scores(monkeypatch, chi2_dof=0.6)
    names = ["clock_offset", "led_pwm"]
    sel = S.select(None, [], names=names)
    assert calls == [()]
    last = sel["rounds"][-1]
    assert last["chosen"] is None and not last["ranked"] and last["candidates"] == []
    assert last["stop"] == "at the declared noise level (chi2/dof 0.6)"
    assert "the rest not ranked -> stop: at the declared noise level" in rounds_text(sel["rounds"])
    calls.clear()
    full = S.select(None, [], names=names, rank_leftover=True)
    assert calls == [(), ("clock_offset",)]
    assert (
        full["rounds"][-1]["ranked"] and full["rounds"][-1]["candidates"][0]["effect"] == "led_pwm"
    )
    assert [f.name for f in full["chosen"]] == [f.name for f in sel["chosen"]] == ["clock_offset"]


def test_the_follows_line_says_it_is_after_effects_fitted_but_not_attributed(monkeypatch):
    follows = [{"condition": "lateral_m", "residual": "pos y", "r": 0.8}]
    monkeypatch.setattr(V, "structure", lambda prob, ev: follows)
    monkeypatch.setattr(
        V, "noise_level", lambda prob, ev: {"ratio": 1.0, "chi2_dof": 5.0, "noise_chi2_dof": 5.0}
    )
    ev0 = {"chi2": 1000.0, "r": np.zeros(100)}
    ev1 = {"chi2": 500.0, "r": np.zeros(100)}  # chi2/dof 5 after: not attributed
    sel = {"chosen": [_fit("speedometer", 1000.0, 500.0)]}
    v = V.verdict(None, sel, ev0, ev1)
    assert v["attributed"] == [] and v["unexplained"]["after_unattributed"] == ["speedometer"]
    said = "after fitting speedometer (not attributed)"
    assert said in V.follows_text(v["unexplained"])
    assert said in _verdict({"verdict": v})
    # with nothing fitted besides, the line is as before
    v = V.verdict(None, {"chosen": []}, ev0, ev0)
    assert V.follows_text(v["unexplained"]) == "follows lateral_m (pos y, r = +0.80)"


def test_the_tables_hold_the_final_models_rows_beside_the_models():
    def frame(fid, du, err):
        return {"frame_id": fid, "residual_px": [[du, 0.1], [0.2, 0.3]], "pos_err_m": err}

    result = {
        "model": "paper",
        "frames": [
            {**frame("a", 1.0, [0.3, 0.0, 0.4]), "distance_m": 10.0},
            {**frame("b", 2.0, [0.0, 0.0, 1.0]), "distance_m": 20.0},
        ],
        "frames_final": {
            "model": "paper + speedometer",
            "frames": [frame("a", 0.5, [0.0, 0.0, 0.1]), frame("b", 0.25, [0.0, 0.0, 0.2])],
        },
        "ranking": [],
        "ladder": [],
    }
    t = diagnosis_tables(result)
    res, frames = t["residuals"], t["diagnose_frames"]
    assert len(res) == 8 and len(frames) == 4
    base = res[res["model"] == "paper"].set_index(["frame_id", "lamp"])
    assert base.loc[("b", "left"), "residual_u_px"] == 2.0
    after = res[res["model"] == "paper + speedometer"].set_index(["frame_id", "lamp"])
    assert after.loc[("b", "left"), "residual_u_px"] == 0.25
    assert after.loc[("b", "left"), "distance_m"] == 20.0  # the model's conditions, same frames
    err = frames.set_index(["model", "frame_id"])["pos_err_m"]
    assert err[("paper", "a")] == pytest.approx(0.5)
    assert err[("paper + speedometer", "a")] == pytest.approx(0.1)
    # without effects added, the model's rows alone
    del result["frames_final"]
    assert list(diagnosis_tables(result)["residuals"]["model"]) == ["paper"] * 4
