"""How sure, and could it be something else (diagnose.identifiability), and held parameters
searched (a Param marked searchable: camera_vibration's frequency). Data: the small preset
(360 x 240, 32 frames, noise on as rendered), with a 5 ms clock offset and a 5 ms readout error
hidden together (both delay each lamp's capture: nearly one effect on lamps that sit on a few
rows), and with a pitch vibration at 22 Hz (the library default is 12 Hz)."""

import json

import numpy as np
import pytest

from _datasets import WALKTHROUGH_SETS, render_small

pytestmark = pytest.mark.slow

BASE = list(WALKTHROUGH_SETS)
TIMING = [
    {"name": "clock_offset", "params": {"offset_s": 0.005}},
    {"name": "readout_time", "params": {"readout_error_s": 0.005}},
]


@pytest.fixture(scope="module")
def timing(tmp_path_factory):
    from diagnose.data import load
    from diagnose.problem import Problem

    root = tmp_path_factory.mktemp("trust")
    return Problem(load(render_small(root / "timing", BASE, TIMING)))


def _independent_covariance(prob, values: dict) -> np.ndarray:
    """The covariance of the clock offset and the readout error from this test's own
    forward-difference Jacobian of the whitened residuals: (J^T J)^-1 x chi^2/dof (at least 1; no
    code of diagnose.identifiability)."""
    from diagnose.fit import make_effect

    def r_at(off, ro):
        effects = [
            make_effect("clock_offset", {"offset_s": off}),
            make_effect("readout_time", {"readout_error_s": ro}),
        ]
        return prob.evaluate(effects)["r"]

    x = np.array([values["clock_offset.offset_s"], values["readout_time.readout_error_s"]])
    h = np.array([2e-6, 2e-6])
    r0 = r_at(*x)
    J = np.stack([(r_at(*(x + h * e)) - r0) / h[i] for i, e in enumerate(np.eye(2))], 1)
    return np.linalg.inv(J.T @ J) * max(float(r0 @ r0) / (r0.size - 2), 1.0)


def _independent_correlation(prob, values: dict) -> float:
    cov = _independent_covariance(prob, values)
    return float(cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1]))


def test_a_confounded_pair_is_named_with_what_would_separate_it(timing):
    from diagnose.fit import fit_effect
    from diagnose.identifiability import identifiability, identifiability_text
    from diagnose.joint_fit import refit_jointly

    prob = timing
    fits = refit_jointly(
        prob, [], [fit_effect(prob, "clock_offset"), fit_effect(prob, "readout_time")]
    )
    ident = identifiability(prob, [], fits)
    labels = ident["labels"]
    assert labels == ["clock_offset.offset_s", "readout_time.readout_error_s"]
    assert ident["scene_unknowns"] == []  # a reference: the scene is known
    r = ident["correlation"][0][1]
    values = dict(zip(labels, ident["values"]))
    assert r == pytest.approx(_independent_correlation(prob, values), abs=0.02)
    assert abs(r) > 0.9
    (group,) = ident["confounded"]
    assert set(group["parameters"]) == set(labels)
    # the lamps all sit near the same rows: other rows would separate the two
    assert group["pairs"][0]["separated_by"]["condition"] is not None
    assert "would separate them" in group["text"]
    for p in ident["parameters"]:
        assert p["inflation"] > 3  # the confounding costs the sigma
        assert p["observable_from"] and p["observable_from"][0]["share"] > 0
    text = identifiability_text(ident)
    assert "clock_offset.offset_s and readout_time.readout_error_s: r = " in text
    # Issue 27's done-when: each within 20 %, or an honest "ambiguous between" holding the truth
    # (5 ms each). The 2-sigma intervals from this test's own covariance: value +- 2 sigma.
    amb = group["ambiguity"]
    sigma = np.sqrt(np.diag(_independent_covariance(prob, values)))
    for lab, s in zip(labels, sigma):
        lo, hi = amb["intervals"][lab]
        assert (lo, hi) == pytest.approx((values[lab] - 2 * s, values[lab] + 2 * s), rel=0.02)
    if amb["ambiguous"]:
        assert all(lo <= 0.005 <= hi for lo, hi in amb["intervals"].values()), amb
        assert "ambiguous between" in group["text"] and "ambiguous between" in text
        # r = +1: the ends of the line move both up together
        lo_end, hi_end = amb["ends"]
        assert all(lo_end[lab] < hi_end[lab] for lab in labels)
    else:
        assert all(abs(values[lab] - 0.005) <= 0.2 * 0.005 for lab in labels), values


def test_every_ranking_row_carries_its_correlations_and_observability(timing):
    from diagnose.fit import fit_effect
    from diagnose.identifiability import ranking_identifiability, with_alternatives
    from diagnose.select import calibrate, significant
    from diagnose.text import ranking_text

    prob = timing
    chosen = [fit_effect(prob, "clock_offset")]
    ranking = chosen + [fit_effect(prob, n) for n in ("readout_time", "principal_point")]
    for fr in ranking:
        calibrate(fr, [])  # (p before the noise-only runs: enough here)
    rows = ranking_identifiability(prob, [], chosen, ranking)
    assert [set(r["observability"]) for r in rows] == [
        {"offset_s"},
        {"readout_error_s"},
        {"offset_u_px", "offset_v_px"} & set(ranking[2].names),
    ]
    ro = rows[1]["correlations"]["readout_error_s"]
    assert abs(ro["clock_offset.offset_s"]) > 0.9
    named = with_alternatives({"confounded": []}, ranking, rows, significant)["confounded"]
    assert [g["alternative"] for g in named] == ["readout_time"]
    text = ranking_text({"ranking": ranking}, rows)
    assert "readout_error_s: r = " in text and "with clock_offset.offset_s" in text
    assert text.count("seen in track") == 3


VIBRATION = {"amplitude_deg": 0.05, "freq_hz": 22.0, "phase_rad": 0.5}


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    return render_small(tmp_path_factory.mktemp("clean") / "clean", BASE)


@pytest.fixture(scope="module")
def vibrating(tmp_path_factory):
    root = tmp_path_factory.mktemp("vib")
    return render_small(root / "vib", BASE, [{"name": "camera_vibration", "params": VIBRATION}])


def test_a_vibration_off_its_default_frequency_is_found_by_the_search(vibrating):
    from diagnose.data import load
    from diagnose.fit import fit_effect, full_effect
    from diagnose.ladder import ladder
    from diagnose.problem import Problem
    from effects.base import traverse
    from effects.loading import load_effect

    vib = load_effect({"name": "camera_vibration"})
    # the frequency is fitted (searchable), not held at its 12 Hz default
    assert "freq_hz" in vib.fitted_names()
    assert {r["parameter"]: r["role"] for r in traverse([vib])}["freq_hz"] == "fitted"
    prob = Problem(load(vibrating))
    fr = fit_effect(prob, "camera_vibration")
    assert fr.values["freq_hz"] == pytest.approx(22.0, rel=0.05)
    assert fr.values["amplitude_deg"] == pytest.approx(0.05, rel=0.2)
    # the grid's cells over the frames' span (1/(4 T) steps from 1/T to 200 Hz), counted
    t = np.nanmean(prob.evaluate([])["pred"]["t_lamp"], axis=1)
    T = np.ptp(t)
    assert fr.trials == pytest.approx((200.0 - 1.0 / T) * T, rel=0.05, abs=2)
    assert fr.aliases and all(not a["ambiguous"] for a in fr.aliases)
    steps = ladder(prob, [], [full_effect(fr)])
    assert steps[1]["chi2_dof"] < 0.1 * steps[0]["chi2_dof"]


def test_a_confounded_pair_is_tried_jointly_and_kept_when_it_pays(timing):
    """Forward selection stops after the clock offset (the model is then at the declared noise
    level); the readout error, confounded with it in the first ranking, is re-ranked jointly
    with it and kept: both near the truth (5 ms each), within their joint sigmas."""
    from diagnose.fit import fit_effect
    from diagnose.select import calibrate, flag_confounded, path_bic, try_combinations

    prob = timing
    first = [fit_effect(prob, n) for n in ("clock_offset", "readout_time")]
    for fr in first:
        calibrate(fr, [])
    first.sort(key=lambda f: -f.dbic)
    flag_confounded(first)
    kept = first[:1]
    chosen, tried = try_combinations(
        prob, [], first, kept, path_bic(prob, [], kept), 3, n_null=2, progress=None
    )
    assert [t["kept"] for t in tried] == [True]
    assert {f.name for f in chosen} == {"clock_offset", "readout_time"}
    by = {f.name: f for f in chosen}
    for name, p in (("clock_offset", "offset_s"), ("readout_time", "readout_error_s")):
        v, s = by[name].values[p], by[name].errors[p]
        assert abs(v - 0.005) < max(3 * s, 0.2 * 0.005), (name, v, s)


def test_a_wider_lamp_separation_is_found_and_fixes_the_range(tmp_path, clean):
    """The target's lamps 1.04 m apart, declared 1.0 m (lamps.json): the estimator's range is 4 %
    short (about 40 cm here); lamp_geometry is fitted within 2 % of the separation and brings
    the error to within 1.5 x the clean render's."""
    from diagnose.data import load
    from diagnose.fit import fit_effect, full_effect
    from diagnose.ladder import ladder
    from diagnose.problem import Problem

    wide = [{"name": "lamp_geometry", "params": {"separation_error_m": 0.04}}]
    ds = render_small(tmp_path / "wide", BASE, wide)
    assert json.loads((ds / "dataset.json").read_text())["lamps"]["separation_m"] == 1.0
    prob = Problem(load(ds))
    fr = fit_effect(prob, "lamp_geometry")
    assert 1.0 + fr.values["separation_error_m"] == pytest.approx(1.04, rel=0.02)
    assert abs(fr.values["height_error_m"]) < 0.02
    assert fr.errors["separation_error_m"] < 0.01
    steps = ladder(prob, [], [full_effect(fr)])
    clean = ladder(Problem(load(clean)), [], [])[0]
    # the model's error: the range 4 % short
    assert steps[0]["pos_rms_m"] > 10 * clean["pos_rms_m"]
    assert steps[1]["pos_rms_m"] <= 1.5 * clean["pos_rms_m"]


def test_cross_validation_confirms_a_vibration_and_not_a_fit_to_noise(vibrating, clean):
    """A real 22 Hz vibration: each half's fit predicts the other half, its frequency within
    3 sigma across the halves: counted. On the clean render the same search still finds a
    sliver of 'vibration' (0.002 deg at some frequency): the other half's fit predicts worse
    than the model alone, and nothing counts. With nothing chosen (a null recording) both
    halves' predictions are the model's own."""
    from diagnose.cross_validate import DIFFERENCE_SIGMAS, cross_validate, reproduces_on_halves
    from diagnose.data import load
    from diagnose.fit import fit_effect
    from diagnose.problem import Problem

    prob = Problem(load(vibrating))
    cv = cross_validate(prob, [], [fit_effect(prob, "camera_vibration")])
    assert cv["frames"] == [16, 16] and cv["counted"] == ["camera_vibration"]
    assert abs(cv["differences_sigma"]["camera_vibration.freq_hz"]) < DIFFERENCE_SIGMAS
    for half in cv["halves"]:
        assert half["chi2_dof_predicted"] < 0.1 * half["chi2_dof_model"]
        assert half["fit"][0]["values"]["freq_hz"] == pytest.approx(22.0, rel=0.05)
    # a flicker fitted to the vibration's structure (issue 27: led_pwm as a sink for leftovers,
    # here about 1.8 kHz at 6 % duty, significant on its own): its frequency does not reproduce
    sink = cross_validate(prob, [], [fit_effect(prob, "led_pwm")])
    assert sink["periodic_not_reproduced"] == ["led_pwm"] and sink["counted"] == []
    null = Problem(load(clean))
    spurious = cross_validate(null, [], [fit_effect(null, "camera_vibration")])
    assert spurious["counted"] == [] and spurious["prediction_worse"]
    # the honest-leftover gate (item 7) on a blur fitted to clean frames: not significant on
    # either half, not reproduced
    blur = reproduces_on_halves(null, [], [], fit_effect(null, "optical_blur"))
    assert blur["tested"] and not blur["reproduced"] and blur["significant"] == [False, False]
    nothing = cross_validate(null, [], [])
    assert nothing["counted"] == [] and not nothing["prediction_worse"]
    for half in nothing["halves"]:
        assert half["chi2_dof_predicted"] == half["chi2_dof_fit"] == half["chi2_dof_model"]


def test_without_a_reference_the_scene_unknowns_enter_the_joint_covariance(timing, tmp_path):
    """The same frames without truth.json: the target's trajectory per track and the camera
    height are fitted too (diagnose.reference_free), and they are in the joint covariance."""
    import shutil

    from diagnose.data import load
    from diagnose.fit import fit_effect
    from diagnose.identifiability import identifiability
    from diagnose.reference_free import Problem as ReferenceFree

    ds = shutil.copytree(timing.obs.root, tmp_path / "no_reference")
    (ds / "truth.json").unlink()
    (ds / "truth.csv").unlink(missing_ok=True)
    prob = ReferenceFree(load(ds, without_reference=True))
    ident = identifiability(prob, [], [fit_effect(prob, "camera_attitude")])
    n_tracks = len(set(prob.obs.track.tolist()))
    assert len(ident["scene_unknowns"]) == 1 + 3 * n_tracks
    assert ident["scene_unknowns"][0] == "scene.camera_height_m"
    k = len(ident["labels"])
    corr = np.array(ident["correlation"])
    assert corr.shape == (k, k) and np.allclose(corr, corr.T, atol=1e-3)
    assert [p["parameter"] for p in ident["parameters"]] == [
        "camera_attitude.pitch_error_deg",
        "camera_attitude.roll_error_deg",
    ]
    # the camera height and the pitch both move the lamps' rows: not independent
    pitch = ident["labels"].index("camera_attitude.pitch_error_deg")
    assert abs(corr[pitch, ident["labels"].index("scene.camera_height_m")]) > 0.1
