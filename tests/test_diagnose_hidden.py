"""Hidden-effect tests: data rendered (360x240, small preset) with an effect the paper's model
lacks; diagnose must rank it first, fit it within 20 %, and adding it must bring the position
error to within 1.5 x the error on the same frames rendered without it."""

import json
import os
import textwrap

import numpy as np
import pytest

from _datasets import WALKTHROUGH_SETS, dataset_pool, diagnose_in_this_process, render_small

pytestmark = pytest.mark.slow

BASE = list(WALKTHROUGH_SETS)

HIDDEN = {
    "speedometer": {"bias_mps": 1.0, "scale": 0.05},
    "clock_offset": {"offset_s": 0.005},
    "readout_time": {"readout_error_s": 0.005},
    "camera_attitude": {"pitch_error_deg": 0.5, "roll_error_deg": 0.0},
    # rows read bottom to top while the header says top to bottom
    "readout_direction": {"reversed": 1.0},
}

# Effects whose hidden-effect test checks the fit and the ladder but not "the error grew 3x":
# target acceleration at a moderate 3 m/s^2 doubles the error, lens distortion at realistic k1
# moves the centroids little, and an optical blur widens the lamps without moving them at all.
HIDDEN_MILD = {
    "target_acceleration": ({"accel_mps2": 3.0}, 1.5),
    "lens_distortion": ({"k1": -0.05, "k2": 0.0, "p1": 0.0, "p2": 0.0}, 1.5),
    "motion_blur": ({"extra_exposure_s": 0.009}, 3.0),
    "optical_blur": ({"sigma_px": 1.0, "defocus_px": 0.0}, None),
    # 0.05 deg at 12 Hz: about 0.3 px of pitch jitter at f = 350 px
    "camera_vibration": ({"amplitude_deg": 0.05, "freq_hz": 12.0, "phase_rad": 0.0}, 1.3),
    "principal_point": ({"offset_u_px": 1.0, "offset_v_px": 0.0}, 3.0),
}

# Effects seen in other conditions than BASE's, each rendered with a clean twin:
# vignetting needs lamps away from the centre (lateral +-1.6 m at 10-16 m: r / r_corner to 0.4);
# sensor noise is measured in the lamps' flat interiors, which 360 x 240 lamps (2-4 px) lack.
HIDDEN_OWN = {
    "vignetting": (
        {"falloff": 0.5},
        [
            "sweep.ego_speeds_mps=[10,20]",
            "sweep.gaps_m=[10,16]",
            "sweep.lateral_offsets_m=[-1.6,0,1.6]",
        ],
    ),
    "sensor_noise": (
        {"electrons_per_radiance": 4800.0, "read_noise_e": 5.0},
        ["camera.width_px=720", "camera.height_px=480"],
    ),
}

# 200 Hz at 50 % duty against 1 ms exposures: bright and dark bands across the lamps.
HIDDEN_PWM = {"freq_hz": 200.0, "duty": 0.5, "phase_cycles": 0.3}

FOCAL = textwrap.dedent("""
    import numpy as np
    from effects.base import Effect, Param, register

    @register
    class FocalScale(Effect):
        name = "focal_scale_test"
        summary = "image magnified about the principal point (not in the library)"
        source = "test"
        params = (Param("scale", 1.01, "1", 0.9, 1.1, "magnification"),)
        fittable = False

        def image(self, rgb, meta, rng):
            import cv2
            s = self["scale"]
            M = np.array([[s, 0, meta.cx_px * (1 - s) + 0.5 * (s - 1)],
                          [0, s, meta.cy_px * (1 - s) + 0.5 * (s - 1)]])
            return cv2.warpAffine(rgb, M, (rgb.shape[1], rgb.shape[0]), flags=cv2.INTER_LINEAR)
""")


def _render(root, name, effects, extra=()):
    return render_small(root / name, BASE + list(extra), effects)


@pytest.fixture(scope="session")
def results(tmp_path_factory):
    # The user's effect file is on V2V_EFFECTS_PATH only while these datasets are made and
    # diagnosed: neither the variable nor the registered effect outlives the fixture.
    from effects.base import REGISTRY

    root = tmp_path_factory.mktemp("hidden")
    user = root / "user"
    user.mkdir()
    (user / "focal_scale_test.py").write_text(FOCAL)
    before, env_before = dict(REGISTRY), os.environ.get("V2V_EFFECTS_PATH")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("V2V_EFFECTS_PATH", str(user))
        try:
            out = _hidden_results(root)
        finally:
            REGISTRY.clear()
            REGISTRY.update(before)
    assert "focal_scale_test" not in REGISTRY and os.environ.get("V2V_EFFECTS_PATH") == env_before
    return out


def _hidden_results(root):
    """Every hidden dataset rendered and diagnosed, in parallel worker processes (one per core,
    each diagnosing in itself: _datasets.dataset_pool; V2V_EFFECTS_PATH is inherited). The same
    seeds give the same results as one after another."""
    jobs = {"clean": ([], (), False)}
    jobs.update({n: ([{"name": n, "params": p}], (), False) for n, p in HIDDEN.items()})
    jobs.update({n: ([{"name": n, "params": p}], (), False) for n, (p, _) in HIDDEN_MILD.items()})
    jobs["two"] = (
        [
            {"name": "speedometer", "params": HIDDEN["speedometer"]},
            {"name": "camera_attitude", "params": HIDDEN["camera_attitude"]},
        ],
        (),
        False,
    )
    jobs["led_pwm"] = ([{"name": "led_pwm", "params": HIDDEN_PWM}], (), False)
    jobs["outlib"] = ([{"name": "focal_scale_test", "params": {"scale": 1.01}}], (), False)
    jobs.update(
        {
            n: ([{"name": n, "params": p}], tuple(extra), True)
            for n, (p, extra) in HIDDEN_OWN.items()
        }
    )
    # The longest jobs first (a flicker model in every re-rank evaluation, two effects chosen,
    # a clean twin to render): none is left running alone at the end.
    longest = ("led_pwm", "two", "sensor_noise", "vignetting")
    order = [n for n in longest if n in jobs] + [n for n in jobs if n not in longest]
    with dataset_pool() as pool:
        futures = {n: pool.submit(_diagnose_hidden, root, n, *jobs[n]) for n in order}
        return {n: f.result() for n, f in futures.items()}


def _diagnose_hidden(root, name, effects, extra, clean_twin):
    from diagnose.pipeline import run

    ds = _render(root, name, effects, extra)
    out = run(ds, "paper", root / f"report_{name}", n_null=1, images=0, quiet=True)
    out["report_dir"] = str(root / f"report_{name}")
    if clean_twin:
        out["clean_twin_pos_rms_m"] = _model_pos_rms(_render(root, f"clean_{name}", [], extra))
    return out


def _model_pos_rms(ds):
    """The paper model's position RMS (m) on a dataset, as the ladder's first step reports it."""
    from diagnose.ladder import ladder
    from diagnose.data import load
    from diagnose.problem import Problem

    return ladder(Problem(load(ds)), [], [])[0]["pos_rms_m"]


@pytest.mark.parametrize("effect", sorted(HIDDEN))
def test_hidden_effect_found_fitted_and_fixed(results, effect):
    r = results[effect]
    top = r["ranking"][0]
    assert top["effect"] == effect
    for k, true in HIDDEN[effect].items():
        if true != 0:
            assert abs(top["values"][k] - true) <= 0.2 * abs(true), (k, top["values"][k], true)
    assert r["summary"]["verdict"]["attributed"] == [effect]
    ladder = r["ladder"]
    clean = results["clean"]["ladder"][0]["pos_rms_m"]
    assert ladder[0]["pos_rms_m"] > 3 * clean  # the effect matters
    assert ladder[-1]["pos_rms_m"] <= 1.5 * clean  # and adding it fixes it


@pytest.mark.parametrize("effect", sorted(HIDDEN_MILD))
def test_more_hidden_effects_found_fitted_and_fixed(results, effect):
    params, grows = HIDDEN_MILD[effect]
    r = results[effect]
    top = r["ranking"][0]
    assert top["effect"] == effect
    for k, true in params.items():
        if true != 0 and k in top["values"]:  # (vibration's frequency is given, not fitted)
            assert abs(top["values"][k] - true) <= 0.2 * abs(true), (k, top["values"][k], true)
    assert r["summary"]["verdict"]["attributed"] == [effect]
    clean = results["clean"]["ladder"][0]["pos_rms_m"]
    if grows is not None:
        assert r["ladder"][0]["pos_rms_m"] > grows * clean  # the effect matters
    assert r["ladder"][-1]["pos_rms_m"] <= 1.5 * clean  # and adding it fixes it


@pytest.mark.parametrize("effect", sorted(HIDDEN_OWN))
def test_hidden_effects_in_their_own_conditions(results, effect):
    # Neither moves the centroids: the position error does not grow, and adding them keeps it.
    params, _ = HIDDEN_OWN[effect]
    r = results[effect]
    top = r["ranking"][0]
    assert top["effect"] == effect, [(x["effect"], x["delta_bic"]) for x in r["ranking"][:3]]
    main = next(iter(params))  # vignetting's falloff, the sensor's conversion gain
    assert abs(top["values"][main] - params[main]) <= 0.2 * params[main], top["values"]
    assert r["summary"]["verdict"]["attributed"] == [effect]
    assert r["ladder"][-1]["pos_rms_m"] <= 1.5 * r["clean_twin_pos_rms_m"]


def test_sensor_noise_read_noise_from_the_dark_background(results):
    # The background's spread at black (read noise through a 5.9 e-/DN ADC, clipped at 0) pins
    # the read noise once the lamps' shot noise has fixed the conversion gain.
    top = results["sensor_noise"]["ranking"][0]
    assert abs(top["values"]["read_noise_e"] - 5.0) <= 0.3 * 5.0, top["values"]


def test_no_hidden_effect_nothing_flagged(results):
    v = results["clean"]["summary"]["verdict"]
    assert not v["model_fails"] and v["attributed"] == [] and v["unexplained"] is None
    assert results["clean"]["chosen"] == []


def test_two_hidden_effects(results):
    r = results["two"]
    assert set(r["summary"]["verdict"]["attributed"]) == {"speedometer", "camera_attitude"}
    vals = {c["effect"]: c["values"] for c in r["chosen"]}
    assert abs(vals["camera_attitude"]["pitch_error_deg"] - 0.5) < 0.1
    assert abs(vals["speedometer"]["bias_mps"] - 1.0) < 0.2
    assert r["ladder"][-1]["pos_rms_m"] <= 1.5 * results["clean"]["ladder"][0]["pos_rms_m"]


def test_out_of_library_effect_not_attributed(results):
    v = results["outlib"]["summary"]["verdict"]
    assert v["model_fails"]
    assert v["attributed"] == []
    assert v["unexplained"] and v["unexplained"]["follows"]


def test_report_files_written(results):
    import json
    from pathlib import Path

    r = results["speedometer"]
    out = Path(r["report_dir"])
    written = json.loads((out / "diagnosis.json").read_text())
    assert written["schema"] == "v2v-diagnosis/1" and written["ranking"] and written["frames"]
    assert written["ranking"][0]["effect"] == r["ranking"][0]["effect"]
    assert len(written["frames"]) == r["summary"]["frames"]
    html = (out / "report.html").read_text()
    assert "speedometer" in html
    # every figure the page shows is embedded (one self-contained file) and is the non-empty
    # PNG of the same name beside it
    import base64
    import re

    shown = re.findall(
        r'<img alt="([^"]+\.png)" src="data:image/png;base64,([A-Za-z0-9+/=]+)"', html
    )
    assert shown, html[:500]
    for name, b64 in shown:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000, name
        assert base64.b64decode(b64) == data, name


def test_diagnosis_json_lists_the_final_models_parameters(results):
    """diagnosis.json's "parameters" (effects.base.traverse of the final model): one row per
    parameter of every chosen effect, fitted ones at their fitted values."""
    import json
    from pathlib import Path

    r = results["two"]
    chosen = {c["effect"]: c["values"] for c in r["chosen"]}
    rows = r["parameters"]
    assert chosen and {row["effect"] for row in rows} == set(chosen)
    assert all(
        row["value"] == chosen[row["effect"]][row["parameter"]]
        for row in rows
        if row["role"] == "fitted"
    )
    assert {"effect", "parameter", "value", "unit", "lo", "hi", "role"} <= set(rows[0])
    written = json.loads((Path(r["report_dir"]) / "diagnosis.json").read_text())
    assert written["parameters"] == json.loads(json.dumps(rows))


def test_confounded_effects_are_flagged_not_hidden(results):
    # All lamps sit on nearly the same rows: a clock offset and a readout error both shift every
    # capture time, so the data can barely tell them apart and the ranking must say so.
    top = results["clock_offset"]["ranking"][0]
    assert top["effect"] == "clock_offset"
    assert any(f.startswith("confounded with readout_time") for f in top["flags"]), top["flags"]


def test_image_level_prediction_shows_a_timing_error(results):
    # The model's rendered prediction of a frame: with the clock offset missing the lamps sit
    # in the wrong place and the difference image shows it; with it, the difference vanishes.
    from pathlib import Path
    from diagnose.pipeline import render_predictions
    from diagnose.data import load
    from diagnose.fit import make_effect
    from frames.exr import read_frame

    ds = Path(results["clock_offset"]["dataset"])
    fid = "t001_f00003"  # ego at 30 m/s, last frame of its track
    measured = read_frame(ds / "frames" / f"{fid}.exr").signal
    obs = load(ds)
    wrong = render_predictions(obs, [], [fid])[fid]
    right = render_predictions(obs, [make_effect("clock_offset", {"offset_s": 0.005})], [fid])[fid]
    d_wrong, d_right = np.abs(measured - wrong).sum(), np.abs(measured - right).sum()
    assert d_wrong > 1.0  # a real, visible difference
    assert d_right < 0.1 * d_wrong, (d_right, d_wrong)


def test_led_pwm_flicker_is_found_from_the_lamps_flux(results):
    # Found, fitted and chosen; it explains most of chi^2 and brings the position error back to
    # the clean level. Frames whose lamps the dark phase cuts to a sliver of rows are dropped
    # with a reason (a chord's centroid is not the lamp's: such frames took the error to 1.54 x
    # clean before) and counted; most frames stay.
    r = results["led_pwm"]
    top = r["ranking"][0]
    assert top["effect"] == "led_pwm"
    assert abs(top["values"]["freq_hz"] - 200.0) <= 0.05 * 200.0, top["values"]
    assert abs(top["values"]["duty"] - 0.5) <= 0.2 * 0.5, top["values"]
    assert "led_pwm" in [c["effect"] for c in r["chosen"]]
    dropped = r["summary"]["dropped"]
    assert any(why.startswith("partial_lamps") for why in dropped.values()), dropped
    assert r["summary"]["frames"] >= 16 and r["summary"]["frames"] + len(dropped) == 32
    assert r["ladder"][1]["chi2_dof"] < 0.2 * r["ladder"][0]["chi2_dof"]
    assert r["ladder"][1]["pos_rms_m"] < 0.6 * r["ladder"][0]["pos_rms_m"]
    assert r["ladder"][-1]["pos_rms_m"] <= 1.5 * results["clean"]["ladder"][0]["pos_rms_m"]


def test_real_camera_layout_with_a_sampled_reference(results, tmp_path):
    # What a real recording brings: frames, logs and a reference trajectory sampled per frame
    # (truth.csv, e.g. RTK GNSS), no truth.json and no scene config. The hidden speedometer
    # error is still found and fitted from the samples' fitted trajectories.
    import shutil
    from pathlib import Path
    from diagnose.pipeline import run

    src = Path(results["speedometer"]["dataset"])
    ds = tmp_path / "recorded"
    shutil.copytree(src, ds)
    (ds / "truth.json").unlink()
    info = json.loads((ds / "dataset.json").read_text())
    (ds / "dataset.json").write_text(json.dumps({"schema": info["schema"], "lamps": info["lamps"]}))
    with diagnose_in_this_process():
        r = run(ds, "paper", tmp_path / "report", n_null=2, images=1, quiet=True)
    notes = r["summary"]["notes"]
    assert any("truth.json not found: trajectories fitted to truth.csv" in n for n in notes), notes
    assert "not rendered" in r["summary"]["image_prediction"]
    top = r["ranking"][0]
    assert top["effect"] == "speedometer"
    for k, true in HIDDEN["speedometer"].items():
        assert abs(top["values"][k] - true) <= 0.2 * abs(true), (k, top["values"][k], true)
    assert r["summary"]["verdict"]["attributed"] == ["speedometer"]
    assert r["ladder"][-1]["pos_rms_m"] <= 1.5 * results["clean"]["ladder"][0]["pos_rms_m"]


def test_no_truth_at_all_is_a_clear_error(results, tmp_path):
    import shutil
    from pathlib import Path
    from diagnose.data import load
    from frames.errors import DatasetError

    ds = tmp_path / "bare"
    shutil.copytree(Path(results["clean"]["dataset"]), ds)
    (ds / "truth.json").unlink()
    (ds / "truth.csv").unlink()
    with pytest.raises(DatasetError, match="neither truth.json nor truth.csv"):
        load(ds)


def test_a_frame_without_a_reference_row_is_dropped_and_the_rest_line_up(results, tmp_path):
    import shutil
    from pathlib import Path
    from diagnose.data import load

    ds = tmp_path / "gappy"
    shutil.copytree(Path(results["clean"]["dataset"]), ds)
    (ds / "truth.json").unlink()
    lines = (ds / "truth.csv").read_text().splitlines(keepends=True)
    gone = lines[5].split(",")[0]
    (ds / "truth.csv").write_text("".join(lines[:5] + lines[6:]))
    obs = load(ds)
    assert obs.dropped == {gone: "no row in truth.csv"}
    assert obs.n == 31 and gone not in obs.frame_id
    assert len(obs.track) == len(obs.uv) == len(obs.t_log_s) == obs.n
