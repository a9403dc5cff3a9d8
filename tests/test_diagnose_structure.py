"""Residual structure for what the library cannot explain (diagnose.structure): user effects of
different shapes, outside the library, rendered on 360 x 240 frames of six tracks spread over
3 s of recording; the condition each residual follows is named correctly, and an excess is
flagged against the dataset's own frame-to-frame noise level."""

import json
import textwrap

import pytest

from _datasets import render_small
from test_diagnose_hidden import FOCAL

pytestmark = pytest.mark.slow

# A user's effect files (V2V_EFFECTS_PATH): the hidden-effect tests' magnification (FOCAL) and
# three IMU pitch faults of different shapes in time and speed. None is in the library; none is
# fittable.
USER_EFFECTS = textwrap.dedent("""
    from effects.base import Effect, Param, register

    class _PitchLog(Effect):
        params = (Param("rate", 0.0, "deg per unit", -10.0, 10.0, "pitch error slope"),)
        fittable = False

        def logs(self, cfg, frame, row):
            return {**row, "imu_pitch_deg": row["imu_pitch_deg"] + self["rate"] * self.unit(cfg, frame, row)}

    @register
    class PitchDriftRecording(_PitchLog):
        name = "pitch_drift_recording"       # a gyro drifting over the recording, deg/s
        def unit(self, cfg, frame, row):
            return frame.t_frame_s

    @register
    class PitchRampTrack(_PitchLog):
        name = "pitch_ramp_track"            # reset at each track's start, deg/s
        def unit(self, cfg, frame, row):
            return frame.t_frame_s - cfg.expanded_tracks()[frame.track].t0_s

    @register
    class PitchWithSpeed(_PitchLog):
        name = "pitch_with_speed"            # the body squats with speed, deg per m/s
        def unit(self, cfg, frame, row):
            return row["speedometer_mps"]
""")

# Six tracks, 4 frames each, 0.6 s apart in the recording: distance, lateral offset, ego and
# target speed varied independently of time and of each other.
TRACKS = [  # t0 s, ego m/s, target m/s, gap m, lateral m
    (0.0, 10.0, 0.0, 6.0, 0.0),
    (0.6, 20.0, 5.0, 15.0, 1.0),
    (1.2, 15.0, 15.0, 18.0, -1.0),
    (1.8, 25.0, 10.0, 9.0, 0.5),
    (2.4, 10.0, 5.0, 16.0, -0.5),
    (3.0, 20.0, 0.0, 12.0, 1.0),
]

EFFECTS = {  # dataset -> (effects, the condition its residual must be named by)
    "focal": ([{"name": "focal_scale_test", "params": {"scale": 1.01}}], "distance_m"),
    "drift": ([{"name": "pitch_drift_recording", "params": {"rate": 0.2}}], "recording_time_s"),
    "ramp": ([{"name": "pitch_ramp_track", "params": {"rate": 6.0}}], "track_time_s"),
    "speed": ([{"name": "pitch_with_speed", "params": {"rate": 0.02}}], "ego_speed_mps"),
}
# The drift again, 50 times fainter: chi2/dof below 2, yet far above the data's own noise.
FAINT = [{"name": "pitch_drift_recording", "params": {"rate": 0.0045}}]


def _tracks():
    return [
        {
            "t0_s": t0,
            "n_frames": 4,
            "ego": {"start_x_m": 0.0, "speed_mps": ve},
            "target": {"start_x_m": gap + (ve - vt) * t0, "speed_mps": vt, "lateral_m": lat},
        }
        for t0, ve, vt, gap, lat in TRACKS
    ]


def _render(root, name, effects):
    return render_small(
        root / name, ["camera.mount_height_m=1.2", f"tracks={json.dumps(_tracks())}"], effects
    )


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    """Each dataset (and a clean one, and the faint drift) rendered once, loaded and scored
    against the paper model."""
    from diagnose.data import load
    from diagnose.problem import Problem
    from effects.base import REGISTRY
    from effects.loading import load_library

    load_library()  # the library registered before the snapshot the user's effects leave
    root = tmp_path_factory.mktemp("structure")
    (root / "user").mkdir()
    (root / "user" / "structure_effects.py").write_text(USER_EFFECTS)
    (root / "user" / "focal_scale_test.py").write_text(FOCAL)
    before = dict(REGISTRY)
    out = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("V2V_EFFECTS_PATH", str(root / "user"))
        try:
            sets = {"clean": [], "faint": FAINT, **{k: e for k, (e, _) in EFFECTS.items()}}
            for name, effects in sets.items():
                prob = Problem(load(_render(root, name, effects)))
                out[name] = (prob, prob.evaluate([]))
        finally:
            REGISTRY.clear()
            REGISTRY.update(before)
    return out


@pytest.mark.parametrize("name", sorted(EFFECTS))
def test_out_of_library_effect_named_by_its_condition(evaluated, name):
    """The leading entry is the position error's, named by the fault's condition (for a pitch
    fault range-scaled: the height error is distance x pitch error); the image residual of a
    pitch fault, v, follows the plain condition."""
    from diagnose.structure import structure

    prob, ev = evaluated[name]
    want = EFFECTS[name][1]
    st = structure(prob, ev)
    assert st[0]["block"] == "pos" and st[0]["condition"] in (want, f"{want}_x_distance"), st[:4]
    assert abs(st[0]["r"]) > 0.95 and st[0]["delta_chi2"] > 100, st[0]
    if name != "focal":
        v = next(r for r in st if r["residual"] == "v_px")
        assert v["condition"] == want and abs(v["r"]) > 0.99, v


def test_position_error_proportional_to_distance_is_named_distance(evaluated):
    """The issue's case: a magnification s makes the range error proportional to range (slope
    -(s - 1) / s = -0.0099 m/m, closed form); the lamps' separation error of the same fault goes
    as 1 / distance (the lamps' row is 1 / distance here too: all lamps at one height), their
    u error as the image column (or the bearing, the same here)."""
    from diagnose.structure import structure

    prob, ev = evaluated["focal"]
    st = {r["residual"]: r for r in structure(prob, ev)}
    assert st["pos_x_m"]["condition"] == "distance_m"
    assert st["pos_x_m"]["slope"] == pytest.approx(-0.01 / 1.01, rel=0.15)
    assert st["separation_px"]["condition"] in ("inv_distance_per_m", "row_px")
    assert st["u_px"]["condition"] in ("col_px", "lateral_over_distance")


def test_excess_flagged_against_the_datasets_own_noise_level(evaluated):
    """The faint drift sits below chi2/dof 2 (the old fixed level) and is flagged by the
    selection's verdict against the data's own frame-to-frame scatter; the clean data are not."""
    from diagnose import select
    from diagnose.verdict import verdict
    from diagnose.structure import EXCESS_RATIO

    flags = {}
    for name in ("clean", "faint"):
        prob, ev0 = evaluated[name]
        sel = select.select(prob, [], n_null=1, names=["camera_attitude", "clock_offset"])
        v = verdict(prob, sel, ev0, prob.evaluate(sel["final_effects"]))
        flags[name] = v
    clean, faint = flags["clean"], flags["faint"]
    assert clean["excess_after"]["ratio"] < EXCESS_RATIO and clean["unexplained"] is None, clean
    assert faint["chi2_dof_after"] < 2.0 and faint["excess_after"]["flagged"], faint
    assert faint["unexplained"]["follows"][0]["condition"].startswith("recording_time_s"), faint


# A newcomer's effect (issue 26): a file on V2V_EFFECTS_PATH that imports nothing of diagnose/,
# only effects.base and effects.fitting, with a fit_starts hook that uses the FitContext alone:
# the model side of the focal dataset's magnification, started where the lamps' measured
# separation over the predicted one puts it.
NEWCOMER = textwrap.dedent("""
    import numpy as np
    from effects.base import Effect, Param, register
    from effects.fitting import FitContext, Starts

    @register
    class FocalFit(Effect):
        name = "focal_fit_newcomer"
        summary = "image magnified about the principal point (the model side of focal_scale_test)"
        source = "test"
        params = (Param("scale", 1.0, "1", 0.9, 1.1, "magnification"),)

        def null(self):
            return {"scale": 1.0}

        def model(self, fm):
            s, distort, undistort = self["scale"], fm.distort, fm.undistort
            fm.distort = lambda x, y: tuple(s * c for c in distort(x, y))
            fm.undistort = lambda xd, yd: undistort(xd / s, yd / s)

        def fit_starts(self, ctx: FitContext, base, names, x0, search):
            if not search:
                return Starts((x0,))
            sep = lambda uv: np.abs(uv[:, 1, 0] - uv[:, 0, 0])
            predicted = ctx.evaluate(list(base))["pred"]["uv"]
            start = float(np.median(sep(ctx.obs.uv) / sep(predicted)))
            return Starts((np.array([start]),), trials=1)
""")


def test_a_newcomers_effect_needs_only_the_fit_context(evaluated, tmp_path):
    from diagnose.fit import fit_effect
    from effects.base import REGISTRY
    from effects.fitting import FitContext

    (tmp_path / "focal_fit_newcomer.py").write_text(NEWCOMER)
    assert "diagnose" not in NEWCOMER
    prob, _ = evaluated["focal"]
    assert isinstance(prob, FitContext)  # diagnose's Problem offers every member of the protocol
    before = dict(REGISTRY)
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("V2V_EFFECTS_PATH", str(tmp_path))
        try:
            fr = fit_effect(prob, "focal_fit_newcomer")
        finally:
            REGISTRY.clear()
            REGISTRY.update(before)
    assert abs(fr.values["scale"] - 1.01) < 0.002, fr.row()
    assert fr.dchi2 > 0.5 * fr.chi2_0 and fr.trials == 1, fr.row()
