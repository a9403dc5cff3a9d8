"""An unexplained residual stays honest (issue 27, items 6 and 7): the flicker search is no sink
for structured leftovers, and the verdict names parameters pinned at a range limit.

Data: the small preset (360 x 240), 16 frames (8 tracks of 2 at ego 10 and 30 m/s, 8 and 14 m,
lateral 0 and 1 m), sensor noise on, an undeclared sRGB tone curve hidden (pixel_response,
declared linear), or an undeclared RGGB mosaic (color_filter_array, declared grey), hidden and
left out of the candidates: nothing in the library explains it. On those leftovers (after a
blur and the sensor noise take what they can) led_pwm's search finds a "significant" flicker at
some kHz frequency; searched again on each half of the tracks it lands elsewhere, so the
automatic selection does not count it (diagnose.cross_validate).
"""

import pytest

from _datasets import WALKTHROUGH_SETS, render_small
from diagnose.verdict import follows_text

BASE = [s for s in WALKTHROUGH_SETS if not s.startswith("sweep.n_frames")] + ["sweep.n_frames=2"]
NOISE = {"name": "sensor_noise", "params": {}}
# (stage order, ISETCam: the mosaic before the sensor's noise and ADC, the tone curve after)
LEFTOVERS = {
    "srgb": [NOISE, {"name": "pixel_response", "params": {"declared": 0}}],
    "mosaic": [{"name": "color_filter_array", "params": {"declared": 0}}, NOISE],
}
# What the selection had on such frames (2026-12-25, the library less the two pixel effects):
# sRGB: a blur, the sensor noise, then the flicker at 2485 Hz and 73 % duty; the mosaic: the
# flicker first, at 1361 Hz and 11 % duty (halves: 1612 and 1546 Hz, 385 sigma apart). Now the
# sRGB leftover keeps the blur (0.665 and 0.739 px on the halves, -2.9 sigma) and the sensor
# noise (the same on both), both significant on each half: structure, not noise; not attributed.
CANDIDATES = ["optical_blur", "sensor_noise", "led_pwm"]


def test_the_follows_line_names_parameters_pinned_at_a_range_limit():
    unexplained = {
        "follows": [{"condition": "distance_m", "residual": "size", "r": 0.7}],
        "after_unattributed": ["led_pwm"],
        "pinned_at_bound": ["led_pwm: drift_hz_per_s = -1 (its lower limit)"],
    }
    assert follows_text(unexplained) == (
        "follows distance_m (size, r = +0.70), after fitting led_pwm (not attributed); "
        "pinned at a range limit: led_pwm: drift_hz_per_s = -1 (its lower limit)"
    )


@pytest.mark.slow
@pytest.mark.parametrize("hidden", sorted(LEFTOVERS))
def test_a_flicker_fitted_to_a_pixel_effects_leftover_does_not_count(tmp_path, hidden):
    from diagnose.cross_validate import DIFFERENCE_SIGMAS, periodic_reproduces
    from diagnose.data import load
    from diagnose.joint_fit import fit_candidate
    from diagnose.problem import Problem
    from diagnose.select import calibrate, select, significant

    prob = Problem(load(render_small(tmp_path / hidden, BASE, LEFTOVERS[hidden])))
    sel = select(prob, [], n_null=1, names=CANDIDATES)
    names = [f.name for f in sel["chosen"]]
    assert "led_pwm" not in names, [(f.name, f.values) for f in sel["chosen"]]
    last = sel["rounds"][-1]
    assert last["chosen"] is None
    # the sink is there: on the leftover of what was chosen the flicker alone passes the tests
    sink = fit_candidate(prob, "led_pwm", [], along=sel["chosen"])
    calibrate(sink, [])
    assert significant(sink), (sink.values, sink.p_cal, sink.dbic)
    check = periodic_reproduces(prob, [], sel["chosen"], sink)
    assert check["tested"] and not check["reproduced"], check
    assert abs(check["sigmas"]) > DIFFERENCE_SIGMAS or not all(check["significant"]), check
    flagged = [c for r in sel["rounds"] for c in r["candidates"] if c["effect"] == "led_pwm"]
    assert flagged and all(not c["worth_adding"] for c in flagged)
    # Item 7: nothing explains the residual, so each effect kept was fitted on both halves of
    # the tracks and is significant and the same (within DIFFERENCE_SIGMAS) on each; the verdict
    # says so beside "not attributed".
    checks = {c["effect"]: c for c in sel["leftover_halves"]}
    assert set(checks) == set(names) or not names
    # every effect kept: no rung of the ladder repeated for it
    rungs = [tuple(e.name for e in rung) for rung in sel["rungs"]]
    assert len(set(rungs)) == len(rungs), rungs
    for c in checks.values():
        assert c["tested"] and c["reproduced"] and c["significant"] == [True, True], c
        assert all(abs(d) <= DIFFERENCE_SIGMAS for d in c["sigmas"].values()), c
    if names:
        from diagnose.verdict import verdict

        v = verdict(prob, sel, prob.evaluate([]), prob.evaluate(sel["final_effects"]))
        assert not v["attributed"] and v["unexplained"]["halves"] == sel["leftover_halves"]
        assert "significant and the same there" in follows_text(v["unexplained"])


@pytest.mark.slow
def test_a_truck_declared_as_a_car_is_diagnosed_as_lamp_geometry(tmp_path):
    """A 1.6 m truck's lamps (lamp_geometry's render face: the scene's lamps 0.6 m wider than
    lamps.json's 1.0 m) rank lamp_geometry first, ahead of a lens and the timing effects, its
    separation within 2 %: one target's geometry (per target: tests/test_targets.py)."""
    from diagnose.data import load
    from diagnose.problem import Problem
    from diagnose.select import rank

    truck = [{"name": "lamp_geometry", "params": {"separation_error_m": 0.6}}]
    prob = Problem(load(render_small(tmp_path / "truck", BASE, truck)))
    names = ["lamp_geometry", "lens_distortion", "clock_offset", "camera_attitude"]
    ranked = rank(prob, [], n_null=0, names=names, workers=1)
    assert ranked[0].name == "lamp_geometry", [(f.name, f.dbic) for f in ranked]
    assert 1.0 + ranked[0].values["separation_error_m"] == pytest.approx(1.6, rel=0.02)


@pytest.mark.slow
def test_evaluate_takes_a_per_track_lamp_geometry(tmp_path):
    """lamps.json's "per_track" (a truck's 1.6 m among the declared 1.0 m): the tracks it names
    are solved with their own separation, the range then right to the clean error's order; the
    others keep the declared 1.0 m and stay 37.5 % short (range x 1.0 / 1.6, the closed form of
    solving a 1.6 m pair as a 1.0 m one)."""
    import json

    import numpy as np

    from estimate.evaluate import estimate_dataset
    from estimate.scoring import score_records
    from frames.dataset import open_dataset

    truck = [{"name": "lamp_geometry", "params": {"separation_error_m": 0.6}}]
    ds_dir = render_small(tmp_path / "truck", BASE, truck)
    meta = json.loads((ds_dir / "dataset.json").read_text())
    tracks = sorted({int(t) for t in open_dataset(ds_dir).logs["track"]})
    named = tracks[::2]
    meta["lamps"]["per_track"] = {str(t): {"separation_m": 1.6} for t in named}
    (ds_dir / "dataset.json").write_text(json.dumps(meta))
    ds = open_dataset(ds_dir)
    records, _ = estimate_dataset(ds)
    assert score_records(records, ds)
    ok = [r for r in records if np.isfinite(r.get("err_comp_m", np.nan))]
    assert ok
    for r in ok:
        truth = r["true_x_m"]
        if r["track"] in named:
            assert r["err_comp_m"] < 0.02 * truth, r
        else:
            assert r["err_comp_x_m"] == pytest.approx(-0.375 * truth, rel=0.1), r
