"""Braking and parked targets in one recording: render and model share one kinematics
(scenes.track.kinematics_x), so a hidden braking is found, fitted and fixed without moving the
parked targets (the model once rolled them backwards at the fitted deceleration)."""

import numpy as np
import pytest

from _datasets import render_small
from scenes.config import TrajectoryConfig
from scenes.track import kinematics_x, motion_x_accelerated

# Targets parked (0 m/s) and at 5 m/s ahead of an ego at 10 m/s, 4 frames at 3 fps (1 s):
# braking at -6 m/s^2 the moving target stops 0.83 s into its track, inside the recording.
SETS = [
    "sweep.ego_speeds_mps=[10]",
    "sweep.target_speeds_mps=[0,5]",
    "sweep.gaps_m=[10]",
    "sweep.lateral_offsets_m=[0,1.0]",
    "sweep.n_frames=4",
    "shutter.frame_rate_hz=3",
    "camera.mount_height_m=1.2",
]
BRAKING = -6.0


def test_kinematics_closed_form_stops_at_rest():
    # Written out by hand: 5 m/s at -6 m/s^2 stops after 5/6 s, 25/12 m on.
    x, v = kinematics_x(1.0, 5.0, -6.0, np.array([0.0, 0.5, 5 / 6, 2.0]))
    assert np.allclose(x, [1.0, 1.0 + 2.5 - 0.75, 1.0 + 25 / 12, 1.0 + 25 / 12])
    assert np.allclose(v, [5.0, 2.0, 0.0, 0.0])
    x, v = kinematics_x(3.0, 0.0, -6.0, 1.0)  # parked and braking: stays put
    assert (float(x), float(v)) == (3.0, 0.0)
    x, v = kinematics_x(0.0, 0.0, 2.0, 1.0)  # accelerating from rest
    assert (float(x), float(v)) == (1.0, 2.0)
    # From the start of the track on; before it, the track's own constant speed.
    tr = TrajectoryConfig(start_x_m=0.0, lateral_m=0.0, speed_mps=5.0, accel_mps2=0.0)
    x, v = motion_x_accelerated(tr, np.array([-1.0, 1.0, 3.0]), 1.0, -6.0)
    assert np.allclose(x, [-5.0, 5.0, 5.0 + 25 / 12]) and np.allclose(v, [5.0, 5.0, 0.0])


def _render(root, name, effects):
    return render_small(root / name, SETS, effects)


@pytest.fixture(scope="module")
def braking(tmp_path_factory):
    from diagnose.pipeline import run

    root = tmp_path_factory.mktemp("braking")
    ds_clean = _render(root, "clean", [])
    ds = _render(
        root, "braking", [{"name": "target_acceleration", "params": {"accel_mps2": BRAKING}}]
    )
    # Ranked against the effects that also move lamps along the road or in time (the whole
    # library's ranking is what tests/test_diagnose_hidden.py exercises).
    rivals = [
        "target_acceleration",
        "speedometer",
        "clock_offset",
        "readout_time",
        "camera_attitude",
    ]
    clean = run(
        ds_clean, "paper", root / "r_clean", n_null=1, images=0, quiet=True, candidates=rivals
    )
    hidden = run(ds, "paper", root / "r_braking", n_null=1, images=0, quiet=True, candidates=rivals)
    return clean, hidden, ds_clean, ds


@pytest.mark.slow
def test_parked_and_braking_targets_diagnosed_together(braking):
    clean, hidden, _, _ = braking
    top = hidden["ranking"][0]
    assert top["effect"] == "target_acceleration", [
        (r["effect"], r["delta_bic"]) for r in hidden["ranking"][:3]
    ]
    assert abs(top["values"]["accel_mps2"] - BRAKING) <= 0.05 * abs(BRAKING), top["values"]
    assert hidden["summary"]["verdict"]["attributed"] == ["target_acceleration"]
    e_clean = clean["ladder"][0]["pos_rms_m"]
    assert hidden["ladder"][0]["pos_rms_m"] > 3 * e_clean  # the braking matters
    assert hidden["ladder"][-1]["pos_rms_m"] <= 1.5 * e_clean  # and adding it fixes it
    assert clean["summary"]["verdict"]["attributed"] == []


@pytest.mark.slow
def test_parked_targets_stay_put_in_the_fitted_model(braking):
    # Per target speed: the fitted model's error on the parked tracks and on the braking ones,
    # each against the same tracks rendered clean.
    from diagnose.data import load
    from diagnose.fit import make_effect
    from diagnose.problem import Problem

    _, hidden, ds_clean, ds = braking
    fitted = make_effect("target_acceleration", hidden["chosen"][0]["values"])
    errs = {}
    for key, root, effects in (("clean", ds_clean, []), ("fitted", ds, [fitted])):
        prob = Problem(load(root))
        ev = prob.evaluate(effects)
        v0 = np.array([prob.obs.tracks[t]["target"]["speed_mps"] for t in prob.obs.track])
        e = np.linalg.norm(ev["est"]["err"], axis=1)
        errs[key] = {v: float(np.sqrt((e[v0 == v] ** 2).mean())) for v in (0.0, 5.0)}
    for v in (0.0, 5.0):
        assert errs["fitted"][v] <= 1.5 * errs["clean"][v], errs
