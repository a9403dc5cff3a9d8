"""A recording that mixes everything, as a field recording does: parked, braking, closing,
opening and side-lane tracks spread over a minute, with two hidden effects at once (the targets
brake, and the frame clock is late). Both the automatic diagnosis and the user's --add ladder
must find them and bring the position error down, step by step, to the clean twin's level."""

import json

import pytest

from _datasets import render_small
from test_diagnose_hidden import _model_pos_rms

pytestmark = pytest.mark.slow

FPS = 3.0  # frames 1/3 s apart: 4 frames span a second, 6 tracks a minute
N_FRAMES = 4
# (ego m/s, target m/s, gap at the track's middle frame m, lateral m, track start s)
TRACKS = [
    (10.0, 0.0, 10.0, 0.0, 0.0),  # parked target: braking cannot move it
    (10.0, 8.0, 10.0, 0.0, 12.0),  # braking target ahead
    (15.0, 5.0, 12.0, 1.0, 24.0),  # closing fast
    (5.0, 12.0, 10.0, 0.0, 36.0),  # opening
    (10.0, 10.0, 12.0, 3.5, 48.0),  # left lane
    (10.0, 6.0, 12.0, -3.5, 60.0),
]  # right lane, closing
HIDDEN = [
    {"name": "target_acceleration", "params": {"accel_mps2": -4.0}},
    {"name": "clock_offset", "params": {"offset_s": 0.005}},
]


def _tracks() -> list[dict]:
    """Explicit tracks; each target starts where the gap at its middle frame is the one asked
    (the ego drives from x = 0 at t = 0, so late tracks start far down the road)."""
    out = []
    for ve, vt, gap, lat, t0 in TRACKS:
        t_mid = t0 + (N_FRAMES - 1) / 2 / FPS
        out.append(
            {
                "ego": {"start_x_m": 0.0, "speed_mps": ve},
                "target": {"start_x_m": gap + (ve - vt) * t_mid, "lateral_m": lat, "speed_mps": vt},
                "n_frames": N_FRAMES,
                "t0_s": t0,
            }
        )
    return out


SETS = [
    f"shutter.frame_rate_hz={FPS}",
    "camera.mount_height_m=1.2",
    f"tracks={json.dumps(_tracks())}",
]


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    from diagnose.pipeline import run

    root = tmp_path_factory.mktemp("mixed")
    clean, ds = render_small(root / "clean", SETS), render_small(root / "mixed", SETS, HIDDEN)
    auto = run(ds, "paper", root / "r_auto", n_null=2, images=0, quiet=True)
    added = run(
        ds,
        "paper",
        root / "r_add",
        images=0,
        quiet=True,
        add=["target_acceleration", "clock_offset"],
    )
    return {"clean_pos_rms_m": _model_pos_rms(clean), "auto": auto, "added": added}


def _check_ladder(steps, clean_pos_rms_m):
    pos = [s["pos_rms_m"] for s in steps]
    chi2 = [s["chi2_dof"] for s in steps]
    assert all(a > b for a, b in zip(pos, pos[1:])) and all(
        a > b for a, b in zip(chi2, chi2[1:])
    ), (pos, chi2)
    assert not any(s["worse_than_previous"] for s in steps)
    assert pos[0] > 3 * clean_pos_rms_m, (pos, clean_pos_rms_m)  # the two effects matter
    assert pos[-1] <= 1.5 * clean_pos_rms_m, (pos, clean_pos_rms_m)  # and the ladder fixes them
    final = {e["name"]: e["params"] for e in steps[-1]["effects"]}
    assert abs(final["target_acceleration"]["accel_mps2"] + 4.0) <= 0.1 * 4.0, final
    assert abs(final["clock_offset"]["offset_s"] - 0.005) <= 0.2 * 0.005, final


def test_the_automatic_diagnosis_finds_both_effects(mixed):
    auto = mixed["auto"]
    assert sorted(auto["summary"]["verdict"]["attributed"]) == [
        "clock_offset",
        "target_acceleration",
    ], [(r["effect"], r["delta_bic"]) for r in auto["ranking"][:4]]
    _check_ladder(auto["ladder"], mixed["clean_pos_rms_m"])


def test_the_add_ladder_falls_step_by_step(mixed):
    steps = mixed["added"]["ladder"]
    assert [s["step"] for s in steps] == ["model", "+ target_acceleration", "+ clock_offset"]
    _check_ladder(steps, mixed["clean_pos_rms_m"])
