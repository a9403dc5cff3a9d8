"""Diagnosis at the paper camera's full resolution (3600 x 2400): the noise floors are measured
on the data (diagnose.noise), a clock offset that moves the lamps by ~3 x the measured centroid
floor is flagged (the 360 x 240 constants miss it; the clean data flag nothing), and lens distortion and a clock offset
hidden together are found and fixed (position error after <= 1.5 x the clean data's).

Three datasets of 8 frames (two tracks of four frames: 8 m and 40 m ahead, 1 m to the side,
ego at 30 m/s toward a parked target), rendered once for the module; the ranking is over the
effects that move the lamps like these (the full library ranking adds nothing at this size but
time)."""

import numpy as np
import pytest

from _datasets import render_preset

pytestmark = [pytest.mark.slow, pytest.mark.fullres]

SETS = [
    "sweep.ego_speeds_mps=[30]",
    "sweep.target_speeds_mps=[0]",
    "sweep.gaps_m=[8,40]",
    "sweep.lateral_offsets_m=[1.0]",
    "sweep.n_frames=4",
    "camera.mount_height_m=1.2",
]
LENS = {"k1": -0.05, "k2": 0.0, "p1": 0.0, "p2": 0.0}
CLOCK = {"offset_s": 1e-3}
# 12 us: the lamps at 8 m cross the image at up to 6000 px/s; RMS displacement ~0.031 px.
SMALL_CLOCK = {"offset_s": 1.2e-5}
CANDIDATES = ["clock_offset", "readout_time", "lens_distortion", "camera_attitude"]
DATASETS = {
    "clean": [],
    "small_clock": [{"name": "clock_offset", "params": SMALL_CLOCK}],
    "lens_clock": [
        {"name": "lens_distortion", "params": LENS},
        {"name": "clock_offset", "params": CLOCK},
    ],
}


@pytest.fixture(scope="module")
def obs(tmp_path_factory):
    from diagnose.data import load

    root = tmp_path_factory.mktemp("fullres")
    return {n: load(render_preset(root / n, "paper", SETS, eff)) for n, eff in DATASETS.items()}


def _pos_rms(prob, effects=()):
    from diagnose.ladder import ladder

    return ladder(prob, [], list(effects))[-1]["pos_rms_m"]


def test_floors_are_measured_below_the_360x240_constants_and_not_widened_by_effects(obs):
    from diagnose.problem import Problem

    floors = {n: Problem(o).noise for n, o in obs.items()}
    clean = floors["clean"]
    assert clean.source.startswith("measured")
    # The centroid floor is the 0.01 px allowance (+) 2.5 x a scatter of 0.001-0.006 px, the
    # size floor 0.15-0.55 x its constant: the spread over render seeds of these 8 frames
    # (2026-12-17, seeds 0-2 with one lamp window for both lamps and with one per lamp: floors
    # 0.0104-0.0185 px, size floors 0.0054-0.0194 px, scatter 0.0012-0.0062 px). Measured, not
    # the constant: below it whatever the seed.
    assert 0.01 <= clean.floor_px < 0.95 * 0.02, clean.describe()
    assert clean.size_floor_px < 0.6 * 0.035, clean.describe()
    assert 0 < clean.measured["centroid_px"] < 0.007, clean.measured
    # A lens moving the lamps by 2.4 px and a 1 ms clock offset leave the floors where the clean
    # data put them (the slowest frame triples, right minus left, second differences).
    for n in ("small_clock", "lens_clock"):
        f = floors[n]
        assert f.floor_px < 1.2 * clean.floor_px, (n, f.describe())
        assert f.size_floor_px < 1.5 * clean.size_floor_px, (n, f.describe())
        assert f.flux_floor < 3 * clean.flux_floor, (n, f.describe())


def test_an_effect_of_three_times_the_centroid_floor_is_flagged(obs):
    from diagnose import predict as P, select
    from diagnose.fit import make_effect
    from diagnose.frame_model import frame_model
    from diagnose.noise import Noise
    from diagnose.problem import Problem

    o = obs["small_clock"]
    prob = Problem(o)
    # What the hidden offset moves the lamps by, from the model (RMS over lamps and frames).
    move = (
        P.predict(o, frame_model(o, [make_effect("clock_offset", SMALL_CLOCK)]))["uv"]
        - P.predict(o, frame_model(o, []))["uv"]
    )
    rms = float(np.sqrt((np.linalg.norm(move, axis=-1) ** 2).mean()))
    assert 2.0 < rms / prob.noise.floor_px < 4.0, (rms, prob.noise.floor_px)
    ranked = select.rank(prob, [], n_null=2, names=CANDIDATES)
    assert select.significant(ranked[0]), ranked[0].row()
    # The clock offset is among the significant effects (the top one may be a lens), fitted
    # without the predictor's old timing bias (its first-order rolling-shutter model read the
    # clean data as a -4.4 us offset, and this one as 7.6 us; now 12.36 us, docs/diagnose.md).
    clock = next(f for f in ranked if f.name == "clock_offset")
    assert select.significant(clock), clock.row()
    assert abs(clock.values["offset_s"] - SMALL_CLOCK["offset_s"]) < 2e-6, clock.values
    # The constants calibrated at 360 x 240 do not see it.
    const = select.rank(Problem(o, Noise()), [], n_null=2, names=CANDIDATES)[0]
    assert not select.significant(const), const.row()
    # ... and the clean data, with the measured floors, flag nothing.
    assert not select.significant(
        select.rank(Problem(obs["clean"]), [], n_null=2, names=CANDIDATES)[0]
    )


def test_lens_distortion_and_clock_offset_found_and_fixed_at_full_resolution(obs):
    from diagnose.problem import Problem
    from diagnose.select import select

    prob = Problem(obs["lens_clock"])
    sel = select(prob, [], max_effects=2, n_null=2, names=CANDIDATES)
    vals = {c.name: c.values for c in sel["chosen"]}
    assert {"lens_distortion", "clock_offset"} <= set(vals), list(vals)
    assert abs(vals["lens_distortion"]["k1"] - LENS["k1"]) < 0.05 * abs(LENS["k1"]), vals
    assert abs(vals["clock_offset"]["offset_s"] - CLOCK["offset_s"]) < 0.1 * CLOCK["offset_s"], vals
    clean = _pos_rms(Problem(obs["clean"]))
    before, after = _pos_rms(prob), _pos_rms(prob, sel["final_effects"])
    assert before > 3 * clean
    assert after <= 1.5 * clean, (after, clean)
