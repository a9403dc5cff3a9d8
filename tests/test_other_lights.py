"""The target among other lights: street lamps, a wet road's mirror images, other vehicles.

Pure tests of the pairing (estimate.pairing) on blob lists projected here with the pinhole
closed form u = cx - f Y / X, v = cy - f dz / X (zero attitude: scenes.coordinates), and rendered
tests (Mitsuba, 360 x 240, 4 frames): the right pair in every frame (truth.csv tells), the error
with other lights as without them, and two equal targets reported as ambiguous and left out.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass

import numpy as np
import pytest

from estimate.pairing import PairGeometry, candidate_pairs, choose_pair
from scenes.config import ConfigError, apply_overrides, load_config
from scenes.other_lights import Light, mirror_image
from scenes.presets import preset

F, CX, CY = 350.0, 180.0, 120.0  # the small preset's camera, px
CAM_H, LAMP_H, SEP, DIAM = 0.8, 0.8, 1.0, 0.1


@dataclass
class Spot:
    """A synthetic blob: what the pairing reads of one (estimate.blob.Blob's fields)."""

    u: float
    v: float
    flux: float
    spread_v: float  # intensity-weighted var(v), px^2


def project(x_m, y_m, z_m, flux=1.0, diameter_m=DIAM):
    """Pinhole image of a round light at a world point (camera level at height CAM_H): its
    centre and the row variance of a uniform disk of image diameter d, d^2 / 16 + 1 / 12."""
    d = F * diameter_m / x_m
    return Spot(CX - F * y_m / x_m, CY - F * (z_m - CAM_H) / x_m, flux, d * d / 16 + 1 / 12)


def vehicle(x_m, y_m, z_m=LAMP_H, sep=SEP, flux=1.0):
    return [project(x_m, y_m + sep / 2, z_m, flux), project(x_m, y_m - sep / 2, z_m, flux)]


# Level camera: its x (right) is -y_W, its y (down) -z_W, its z (optical axis) x_W.
R_LEVEL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
GEOM = PairGeometry(F, F, CX, CY, R_LEVEL, SEP, LAMP_H, DIAM)


def test_geometry_matrix_is_the_level_camera():
    from scenes.coordinates import R_world_camera

    assert np.allclose(GEOM.R_world_cam, R_world_camera(0, 0, 0))


def test_candidate_range_and_lateral_from_the_closed_form():
    for x, y, z in ((12.0, 0.0, 0.8), (25.0, 3.5, 1.0), (8.0, -2.0, 0.6)):
        (c,) = candidate_pairs(GEOM, vehicle(x, y, z))
        assert c.range_m == pytest.approx(x, rel=1e-9)
        assert c.lateral_m == pytest.approx(y, abs=1e-9)
        assert c.dz_m == pytest.approx(z - CAM_H, abs=1e-9)
        assert (c.left, c.right) == (0, 1)  # left = +y = smaller u


def test_reflections_and_street_lamps_are_rejected():
    target = vehicle(12.0, 0.0)
    mirror = vehicle(12.0, 0.0, z_m=-LAMP_H, flux=0.3)  # mirror point (x, y, -z)
    street = [project(30.0, y, 6.0, 3.0, 0.4) for y in (5.0, -5.0)]  # both sides of the road
    street_mirror = [project(30.0, y, -6.0, 1.0, 0.4) for y in (5.0, -5.0)]
    blobs = street + mirror + target + street_mirror
    assert [(c.left, c.right) for c in candidate_pairs(GEOM, blobs)] == [(4, 5)]
    got = choose_pair(GEOM, blobs)
    assert got.status == "ok" and got.pair == (4, 5), got.reason


def test_two_street_lamps_on_one_row_are_too_small_for_their_implied_range():
    # Near and far lamps that line up on one row imply a range of a few metres (baseline),
    # and the height allows it there; lamps that close would look several times larger.
    near, far = project(15.0, 3.0, 2.5, 1.0, 0.2), project(45.0, -5.0, 6.0, 1.0, 0.4)
    far.v = near.v  # aligned by chance
    geom_no_size = PairGeometry(F, F, CX, CY, R_LEVEL, SEP, LAMP_H, DIAM, size_min_px=1e9)
    (c,) = candidate_pairs(geom_no_size, [near, far])
    assert c.range_m < 4.0 and abs(c.dz_m) < GEOM.height_tol_m
    assert candidate_pairs(GEOM, [near, far]) == []
    target = vehicle(12.0, 0.0)
    assert choose_pair(GEOM, [near, far] + target).pair == (2, 3)


def test_lamps_of_two_vehicles_on_one_row_are_not_paired_across():
    # Camera at the lamps' height: every vehicle's lamps lie on the horizon row, so crossed
    # pairs fit the height too; one pair per vehicle (and nothing between a pair) sorts them.
    blobs = vehicle(20.0, 3.5) + vehicle(12.0, 0.0) + vehicle(30.0, -3.5)
    got = choose_pair(GEOM, blobs)
    assert got.status == "ok" and got.pair == (2, 3), got.reason
    assert sorted(round(c.range_m, 6) for c in got.candidates) == [12.0, 20.0, 30.0]


def test_two_equal_targets_are_ambiguous_unless_continuity_tells():
    a, b = vehicle(12.0, 1.75), vehicle(12.0, -1.75)
    blobs = a + b
    got = choose_pair(GEOM, blobs)
    assert got.status == "ambiguous" and got.pair is None, got.reason
    prev = ((b[0].u + 0.3, b[0].v), (b[1].u + 0.3, b[1].v))  # last frame: the right one
    got = choose_pair(GEOM, blobs, previous=prev)
    assert got.status == "ok" and got.pair == (2, 3), got.reason


def test_continuity_keeps_the_target_when_a_nearer_vehicle_appears():
    target, near = vehicle(15.0, 0.0), vehicle(9.0, 3.5)
    prev = ((target[0].u - 0.5, target[0].v), (target[1].u + 0.5, target[1].v))
    assert choose_pair(GEOM, near + target).pair == (0, 1)  # without a past: the nearest
    assert choose_pair(GEOM, near + target, previous=prev).pair == (2, 3)


def test_mirror_image_point_and_flux():
    lamp = Light("l", "vehicle_lamp", "world", "disk", (10.0, 1.0, 0.8), 0.05, (1.0, 0.5, 0.0))
    m = mirror_image(lamp, 0.3, 0.02)
    assert m.centre_m == (10.0, 1.0, -0.8) and m.radius_m == pytest.approx(0.07)
    flux = [c * math.pi * m.radius_m**2 for c in m.radiance_rgb]
    assert flux == pytest.approx([0.3 * c * math.pi * 0.05**2 for c in lamp.radiance_rgb])


def test_config_keys_default_off_and_checked():
    cfg = load_config(preset("small"))
    assert not cfg.other_lights.any and "other_lights" not in cfg.to_dict()
    lit = load_config(preset("small-other-lights"))
    assert lit.other_lights.any and load_config(lit.to_dict()) == lit
    bad = apply_overrides(preset("small"), ['other_lights.vehicles=[{"diameter_m": 2.0}]'])
    with pytest.raises(ConfigError, match=r"other_lights\.vehicles\[0\]\.diameter_m"):
        load_config(bad)


# ---------------------------------------------------------------------------------------------
# Rendered (Mitsuba): the right pair in every frame, the clean error, the ambiguous frames.

STREET = [
    {"x_m": 30.0, "y_m": 5.0, "height_m": 6.0},
    {"x_m": 45.0, "y_m": -5.0, "height_m": 6.0},
    {"x_m": 15.0, "y_m": 3.0, "height_m": 2.5, "diameter_m": 0.2},  # near: rolling-shutter test
]
EGO_MPS, READOUT_S = 25.0, 0.025


def _config(other_lights: dict | None, target_y: float = 0.0) -> dict:
    d = preset("small")
    d.update(
        name="other-lights",
        shutter={**d["shutter"], "readout_s": READOUT_S, "allow_readout_overrun": False},
        tracks=[
            {
                "ego": {"speed_mps": EGO_MPS},
                "target": {"start_x_m": 12.0, "lateral_m": target_y, "speed_mps": 2.0},
                "n_frames": 4,
            }
        ],
    )
    if other_lights:
        d["other_lights"] = other_lights
    return d


def _render_and_evaluate(tmp, name, d):
    from estimate.evaluate import evaluate
    from render.dataset import render_dataset

    out = tmp / name
    render_dataset(load_config(d), out, quiet=True)
    summary, res = evaluate(out, tmp / f"res-{name}", plots=False)
    rows = list(csv.DictReader(open(res / "frames.csv")))
    return out, summary, rows


@pytest.fixture(scope="module")
def scenes(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("other-lights")
    others = {
        "street_lamps": STREET,
        "vehicles": [{"gap_to_target_m": 8.0, "lateral_m": 3.5, "speed_mps": 5.0}],
        "wet_road_reflection": 0.3,
        "reflection_blur_m": 0.02,
    }
    return {
        "clean": _render_and_evaluate(tmp, "clean", _config(None)),
        "others": _render_and_evaluate(tmp, "others", _config(others)),
    }


@pytest.mark.slow
def test_the_right_pair_in_every_frame(scenes):
    from scenes.camera import project as pinhole

    out, summary, rows = scenes["others"]
    cfg = load_config(json.loads((out / "dataset.json").read_text())["config"])
    truth = {r["frame_id"]: r for r in csv.DictReader(open(out / "truth.csv"))}
    lights = json.loads((out / "truth.json").read_text())["other_lights"]["lights"]
    assert {lt["kind"] for lt in lights} == {"street_lamp", "vehicle_lamp", "reflection"}
    assert len(rows) == 4 and all(r["usable"] == "True" for r in rows), summary["status_counts"]
    for r in rows:
        t = truth[r["frame_id"]]
        C = np.array([t["cam_x_m"], t["cam_y_m"], t["cam_z_m"]], dtype=float)
        for side in ("left", "right"):
            P = np.array([t[f"lamp_{side}_{a}_m"] for a in "xyz"], dtype=float)
            uv, _ = pinhole(P, C, cfg_R(cfg), cfg.camera)
            got = (float(r[f"u_{side}_px"]), float(r[f"v_{side}_px"]))
            # within a lamp radius (1.5 px): the rolling shutter moves it ~0.1 px here
            assert math.dist(got, uv) < 1.5, (r["frame_id"], side, got, uv, r["reason"])
        assert int(r["n_blobs"]) > 2 and "lamp pair" in r["reason"]


def cfg_R(cfg):
    from scenes.track import R_world_cam

    return R_world_cam(cfg)


@pytest.mark.slow
def test_error_with_other_lights_equals_the_clean_one(scenes):
    def rms(rows):
        return math.sqrt(np.mean([float(r["err_ct_m"]) ** 2 for r in rows]))

    clean, others = rms(scenes["clean"][2]), rms(scenes["others"][2])
    crb = np.mean([float(r["crb_ct_pos_m"]) for r in scenes["clean"][2]])
    # The target's own passes keep their seeds: the same pixels but where other lights add.
    assert abs(others - clean) < 0.25 * crb + 0.05 * clean, (clean, others, crb)


@pytest.mark.slow
def test_two_equal_targets_are_reported_ambiguous_and_left_out(tmp_path):
    twin = {"vehicles": [{"gap_to_target_m": 0.0, "lateral_m": -1.75, "speed_mps": 2.0}]}
    _, summary, rows = _render_and_evaluate(tmp_path, "twins", _config(twin, target_y=1.75))
    assert summary["status_counts"] == {"ambiguous": 4}, summary["status_counts"]
    assert summary["n_usable"] == 0
    assert all(r["usable"] == "False" and "either could be" in r["reason"] for r in rows)


@pytest.mark.slow
def test_a_street_lamp_is_seen_through_the_rolling_shutter(scenes):
    """The near street lamp (fixed in the world) where its own row was read: re-derived here,
    row r starts at r T / H after the timestamp (first_row_start), seen at + exposure / 2."""
    from estimate.detect import detect_lamps
    from frames.exr import read_signal

    out, _, rows = scenes["others"]
    P = np.array([15.0, 3.0, 2.5])
    for r in rows:
        meta, signal = read_signal(out / "frames" / f"{r['frame_id']}.exr")
        t_frame = float(r["t_frame_s"])

        def seen_at(t):  # pinhole, level camera at (EGO_MPS t, 0, 0.8)
            X, Y, Z = P - np.array([EGO_MPS * t, 0.0, CAM_H])
            return np.array([CX - F * Y / X, CY - F * Z / X])

        glob = seen_at(t_frame)
        roll = glob
        for _ in range(5):
            roll = seen_at(t_frame + (roll[1] - 0.5) * READOUT_S / 240 + meta.exposure_s / 2)
        blobs = detect_lamps(signal).blobs
        got = min(((b.u, b.v) for b in blobs), key=lambda uv: math.dist(uv, roll))
        assert math.dist(glob, roll) > 0.8  # the test can tell them apart
        assert math.dist(got, roll) < 0.25, (r["frame_id"], got, roll, glob)
