"""Per-target lamp geometry (issue 27, item 5): tracks that follow different target vehicles.

A render's config names target vehicles (scenes.config TargetConfig: a truck's lamps beside
lamps' car) and each track the one it follows (TrackConfig.target_name, the sweep's
target_names); dataset.json declares them per track ("lamps": "per_track": id -> separation,
height, "target"); the renderer moves the lamp disks per track; diagnose reads the per-track
declaration (diagnose.data.frame_targets) and lamp_geometry fits one error per target.

Expected values: the lamp centres' pinhole projection written here (a fronto-parallel disk's
image is a disk centred on its centre's projection), a box-filtered disk integrated here.
"""

import json

import numpy as np
import pytest

from _datasets import WALKTHROUGH_SETS, render_small

TRUCK = {"name": "truck", "separation_m": 1.6, "height_m": 1.0}


def _cfg(overrides):
    from scenes.config import apply_overrides, load_config
    from scenes.presets import preset

    return load_config(apply_overrides(preset("small"), overrides))


def test_targets_in_the_config_are_checked_and_absent_leave_the_config_as_it_was():
    from scenes.config import ConfigError

    base = _cfg([])
    assert "targets" not in base.to_dict() and "target_names" not in base.to_dict()["sweep"]
    two = _cfg([f"targets=[{json.dumps(TRUCK)}]", 'sweep.target_names=["","truck"]'])
    names = [t.target_name for t in two.expanded_tracks()]
    assert names == [""] * 2 + ["truck"] * 2  # the sweep's product, one block per target
    bad = {
        'sweep.target_names=["bus"]': r"sweep\.target_names\[0\] = 'bus'",
        'tracks=[{"target_name": "bus"}]': r"tracks\[0\]\.target_name = 'bus'",
        'targets=[{"name": "truck"}, {"name": "truck"}]': r"targets\[1\]\.name = 'truck'",
        'targets=[{"name": "tiny", "separation_m": 0.05}]': r"targets\[0\]\.separation_m",
    }
    for override, match in bad.items():
        with pytest.raises(ConfigError, match=match):
            _cfg([override])


def test_frame_targets_reads_the_per_track_declaration():
    from diagnose.data import frame_targets

    lamps = {
        "separation_m": 1.0,
        "height_m": 0.8,
        "diameter_m": 0.1,
        "per_track": {"1": {"separation_m": 1.6, "target": "truck"}, "2": {"height_m": 1.1}},
    }
    names, offsets = frame_targets(lamps, [0, 1, 1, 2])
    assert names.tolist() == ["", "truck", "truck", "track 2"]
    assert np.allclose(offsets[1], [[0, 0.8, 0.8], [0, -0.8, 0.8]])
    assert np.allclose(offsets[3], [[0, 0.5, 1.1], [0, -0.5, 1.1]])
    assert frame_targets({"separation_m": 1.0, "height_m": 0.8}, [0, 1]) == (None, None)


def test_a_per_track_target_name_is_checked_and_left_out_of_the_solve(tmp_path):
    from estimate.evaluate import lamps_of_track
    from frames.dataset import open_dataset
    from frames.errors import DatasetError

    lamps = {"separation_m": 1.0, "per_track": {"3": {"separation_m": 1.6, "target": "truck"}}}
    assert lamps_of_track(lamps, {"track": 3}) == {"separation_m": 1.6}
    bad = {"lamps": {"separation_m": 1.0, "per_track": {"3": {"target": 7}}}}
    (tmp_path / "dataset.json").write_text(json.dumps(bad))
    with pytest.raises(DatasetError, match=r"lamps\.per_track.*\['3'\]"):
        open_dataset(tmp_path)


def test_lamp_geometry_per_target_round_trips_and_refuses_a_bad_pair():
    from effects.base import EffectError
    from effects.loading import load_effect
    from scenes.config import LampsConfig

    errs = {"truck": {"separation_error_m": 0.1, "height_error_m": 0.05}}
    spec = {"name": "lamp_geometry", "params": {"target_errors_m": errs}}
    e = load_effect(spec)
    assert load_effect(e.describe()).describe() == e.describe()
    car, truck = e.target_lamps_of(LampsConfig(), ""), e.target_lamps_of(LampsConfig(), "truck")
    assert car.separation_m == pytest.approx(1.1)  # the Params' default 0.1 m: every other target
    assert (truck.separation_m, truck.height_m) == pytest.approx((1.1, 0.85))
    bad = {"truck": {"separation_error_m": 2.0}}
    with pytest.raises(
        EffectError, match=r"target_errors_m\['truck'\] = \{'separation_error_m': 2\.0\}"
    ):
        load_effect({"name": "lamp_geometry", "params": {"target_errors_m": bad}})


def _pinhole_uv(cfg, centre_world_m):
    """(u, v) px of a world point for a level camera at the ego origin + mount (x forward, y
    left, z up; image u right, v down; pixel i covers [i, i + 1))."""
    cam = cfg.camera
    fx = cam.focal_mm / (cam.sensor_width_mm / cam.width_px)
    fy = cam.focal_mm / (cam.sensor_height_mm / cam.height_px)
    d = np.asarray(centre_world_m) - [cam.mount_forward_m, cam.mount_left_m, cam.mount_height_m]
    return cam.width_px / 2 + fx * -d[1] / d[0], cam.height_px / 2 + fy * -d[2] / d[0]


def _centroid(img, uv, half=6):
    u0, v0 = int(uv[0]), int(uv[1])
    win = img[v0 - half : v0 + half + 1, u0 - half : u0 + half + 1].astype(float)
    w = np.where(win > 0.05 * win.max(), win, 0.0)
    vv, uu = np.mgrid[v0 - half : v0 + half + 1, u0 - half : u0 + half + 1] + 0.5
    return (w * uu).sum() / w.sum(), (w * vv).sum() / w.sum()


def test_each_track_renders_its_own_targets_lamps(tmp_path):
    """A parked car (lamps 1.0 m) and a parked truck (declared 1.6 m, 1.0 m up; lamp_geometry
    makes it really 1.7 m, 1.05 m up): each frame's lamp centroids at the pinhole projection of
    its own target's true lamp centres; dataset.json and truth.csv declare the truck's 1.6 m."""
    from frames.dataset import open_dataset
    from frames.exr import read_frame

    tracks = [
        {"target": {"start_x_m": 10.0}, "n_frames": 1},
        {"target": {"start_x_m": 10.0, "lateral_m": 0.5}, "n_frames": 1, "target_name": "truck"},
    ]
    sets = [f"targets=[{json.dumps(TRUCK)}]", f"tracks={json.dumps(tracks)}"]
    wider = {
        "separation_error_m": 0.0,
        "target_errors_m": {"truck": {"separation_error_m": 0.1, "height_error_m": 0.05}},
    }
    ds_dir = render_small(tmp_path / "two", sets, [{"name": "lamp_geometry", "params": wider}])
    cfg = _cfg(sets)
    info = json.loads((ds_dir / "dataset.json").read_text())
    assert info["lamps"]["per_track"] == {
        "1": {"separation_m": 1.6, "height_m": 1.0, "target": "truck"}
    }
    true = {0: (0.0, 1.0, 0.8), 1: (0.5, 1.7, 1.05)}  # lateral, separation, height (m)
    ds = open_dataset(ds_dir)
    for k, (lat, sep, h) in true.items():
        img = read_frame(ds.frame_paths[f"t{k:03d}_f00000"]).signal
        for side, dy in (("left", sep / 2), ("right", -sep / 2)):
            want = _pinhole_uv(cfg, [10.0, lat + dy, h])
            got = _centroid(img, want)
            assert np.allclose(got, want, atol=0.05), (k, side, got, want)
    row = ds.truth_row("t001_f00000")  # truth.csv: the declared lamps, what the estimator is told
    assert row["lamp_left_y_m"] - row["lamp_right_y_m"] == pytest.approx(1.6)
    assert row["lamp_left_z_m"] == pytest.approx(1.0)


def _flat_disk(shape, centre, r, sub=16):
    """A box-filtered disk of level 1: each pixel's covered share, by sub x sub points."""
    H, W = shape
    s = (np.arange(sub) + 0.5) / sub
    vv, uu = np.mgrid[0:H, 0:W]
    du = uu[..., None, None] + s[None, None, None, :] - centre[0]
    dv = vv[..., None, None] + s[None, None, :, None] - centre[1]
    return ((du**2 + dv**2) < r * r).mean(axis=(2, 3))


def test_photon_transfer_keeps_a_wider_pairs_lamp_edges_out_of_its_interior():
    """Two flat disks of radius 3.75 px 120 px apart: what a 1.6 m truck's pair looks like
    through lamps declared 1.0 m x 0.1 m (the separation then says a 6 px radius). The lamps'
    interiors hold only their flat pixels: a noise-free spread of zero, not the edges' ramp."""
    from diagnose.measure import photon_transfer
    from estimate.detect import detect_lamps
    from scenes.config import LampsConfig

    img = _flat_disk((40, 200), (40.3, 20.2), 3.75) + _flat_disk((40, 200), (160.3, 20.2), 3.75)
    img = img.astype(np.float32)
    lamps = LampsConfig(diameter_m=0.1, separation_m=1.0)
    det = detect_lamps(img, lamp_size_ratio=0.1)
    assert det.usable
    level, sd, n = photon_transfer(img, det, det.background, lamps)
    for k in range(2):
        assert n[k] >= 4 and level[k] == pytest.approx(1.0)
        assert sd[k] < 1e-6, (level, sd, n)


BASE = [s for s in WALKTHROUGH_SETS if not s.startswith("sweep.n_frames")] + ["sweep.n_frames=2"]
TWO = BASE + [f"targets=[{json.dumps(TRUCK)}]", 'sweep.target_names=["","truck"]']
NOISE = {"name": "sensor_noise", "params": {}}


@pytest.mark.slow
def test_two_targets_one_mis_declared_are_each_found(tmp_path):
    """32 frames, sensor noise on: 8 tracks behind a car (lamps 1.0 m, right) and 8 behind a
    truck declared 1.6 m whose lamps are really 1.7 m apart. lamp_geometry fits the truck's
    separation within 2 % and the car's error near zero, both with standard errors; the fitted
    model's position error within 1.5 x the clean twin's (no wrong lamps), chi2/dof too. It ranks
    ahead of a lens and the timing effects, and a sampled reference (truth.csv only) finds the
    same."""
    import shutil

    from diagnose.data import load
    from diagnose.fit import fit_effect, full_effect
    from diagnose.ladder import ladder
    from diagnose.problem import Problem
    from diagnose.select import rank

    wrong = {"separation_error_m": 0.0, "target_errors_m": {"truck": {"separation_error_m": 0.1}}}
    ds = render_small(tmp_path / "two", TWO, [{"name": "lamp_geometry", "params": wrong}, NOISE])
    clean_ds = render_small(tmp_path / "clean", TWO, [NOISE])
    prob = Problem(load(ds))
    assert sorted(set(prob.obs.target)) == ["", "truck"]
    fr = fit_effect(prob, "lamp_geometry")
    truck = fr.profiled["target_errors_m"]["truck"]
    assert 1.6 + truck["separation_error_m"] == pytest.approx(1.7, rel=0.02)
    assert abs(truck["height_error_m"]) < 0.01
    assert abs(fr.values["separation_error_m"]) < 0.01 and abs(fr.values["height_error_m"]) < 0.01
    for key in ("separation_error_m", "target_errors_m.truck.separation_error_m"):
        assert 0 < fr.errors[key] < 0.005, fr.errors
    assert fr.k == 4
    shown = fr.reported_values()  # (the ranking's "fitted values +- 1 sigma", diagnose.text)
    assert shown["target_errors_m.truck.separation_error_m"] == truck["separation_error_m"]
    steps = ladder(prob, [], [full_effect(fr)])
    clean = ladder(Problem(load(clean_ds)), [], [])[0]
    assert steps[0]["pos_rms_m"] > 10 * clean["pos_rms_m"]  # the truck's 6 % short range
    assert steps[1]["pos_rms_m"] <= 1.5 * clean["pos_rms_m"]
    assert steps[1]["chi2_dof"] <= 1.5 * clean["chi2_dof"]
    names = ["lamp_geometry", "lens_distortion", "clock_offset", "camera_attitude"]
    ranked = rank(prob, [], n_null=0, names=names, workers=1)
    assert ranked[0].name == "lamp_geometry", [(f.name, f.dbic) for f in ranked]
    sampled = shutil.copytree(ds, tmp_path / "sampled")
    (sampled / "truth.json").unlink()
    obs = load(sampled)
    assert obs.reference == "truth.csv"
    assert np.allclose(obs.lamp_offsets, [[0, 0.5, 0.8], [0, -0.5, 0.8]])  # the car's, declared
    again = fit_effect(Problem(obs), "lamp_geometry")
    again_truck = again.profiled["target_errors_m"]["truck"]
    assert again_truck == pytest.approx(truck, abs=1e-3)
