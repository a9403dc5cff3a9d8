"""The renderer against an independent analytic pinhole + rolling-shutter projection.

Everything analytic here is re-derived in this file from the config's numbers (not taken from
scenes/ or render/): camera at the ego's mount, lamps on the target's rear face, row i exposed
from t_frame + i * readout / H (top to bottom, T/H convention) for exposure_s. With zero camera
attitude the lamp disks are parallel to the image plane, so each projects to an exact circle.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from frames.exr import read_frame
from render.dataset import render_dataset
from scenes.config import ConfigError, load_config, apply_overrides
from scenes.presets import preset


def _cfg(name, *overrides):
    return load_config(apply_overrides(preset(name), list(overrides)))


def analytic_centroids(cfg, track, t_frame, n_sub=64, n_exp=8):
    """Coverage-weighted centroids (u, v) of both lamps, (2, 2) px, by integrating the
    projected circle's chord over sub-rows, each sub-row at its own row's time."""
    cam, sh, lp = cfg.camera, cfg.shutter, cfg.lamps
    f = cam.focal_mm / (cam.sensor_width_mm / cam.width_px)
    cx, cy = cam.width_px / 2, cam.height_px / 2
    H = cam.height_px
    out = []
    for side in (+1, -1):
        su = sv = sa = 0.0
        for i in range(H):
            for e in range(n_exp):
                t = t_frame + i * sh.readout_s / H + (e + 0.5) / n_exp * sh.exposure_s
                ego_x = track.ego.start_x_m + track.ego.speed_mps * t
                tgt_x = track.target.start_x_m + track.target.speed_mps * t
                Z = tgt_x - (ego_x + cam.mount_forward_m)  # forward distance
                X = -(track.target.lateral_m + side * lp.separation_m / 2 - cam.mount_left_m)
                Y = -(lp.height_m - cam.mount_height_m)  # image y is down
                uc, vc, r = cx + f * X / Z, cy + f * Y / Z, f * lp.diameter_m / 2 / Z
                if abs(i + 0.5 - vc) > r + 1:
                    continue
                y = i + (np.arange(n_sub) + 0.5) / n_sub
                half = np.sqrt(np.clip(r**2 - (y - vc) ** 2, 0, None))
                a = 2 * half / n_sub / n_exp
                su += np.sum(a * uc)
                sv += np.sum(a * y)
                sa += np.sum(a)
        out.append((su / sa, sv / sa))
    return np.array(out)


def measured_centroids(rgb, expected, half=None):
    """Intensity-weighted centroids of R in windows around the expected lamp centres."""
    R = rgb[..., 0].astype(np.float64)
    out = []
    for u, v in expected:
        h = half or 40
        r0, c0 = int(v) - h, int(u) - h
        win = R[r0 : r0 + 2 * h, c0 : c0 + 2 * h]
        jj, ii = np.meshgrid(np.arange(win.shape[1]) + c0 + 0.5, np.arange(win.shape[0]) + r0 + 0.5)
        s = win.sum()
        out.append(((win * jj).sum() / s, (win * ii).sum() / s))
    return np.array(out)


def _render_one(tmp_path, name, *overrides):
    cfg = _cfg(name, *overrides)
    render_dataset(cfg, tmp_path / "ds", quiet=True)
    return cfg, tmp_path / "ds"


@pytest.mark.slow
@pytest.mark.fullres
def test_full_resolution_centroids_match_analytic_rolling_shutter(tmp_path):
    # Closing at 30 m/s: lamps 15 m ahead shift by ~12 px between global and rolling shutter.
    cfg, ds = _render_one(
        tmp_path,
        "paper",
        "sweep.ego_speeds_mps=[30]",
        "sweep.target_speeds_mps=[0]",
        "sweep.n_frames=1",
        "sweep.gaps_m=[15]",
    )
    track = cfg.expanded_tracks()[0]
    frame = read_frame(ds / "frames" / "t000_f00000.exr")
    expected = analytic_centroids(cfg, track, 0.0)
    got = measured_centroids(frame.rgb, expected, half=30)
    # What a global shutter at t_frame would show: the rolling shutter must move it a lot.
    assert np.abs(got[:, 0] - expected[:, 0]).max() < 0.05, (got, expected)
    assert np.abs(got[:, 1] - expected[:, 1]).max() < 0.05, (got, expected)
    sep_rolling = got[0, 0] - got[1, 0]
    sep_at_t0 = 3500 * 1.0 / track.target.start_x_m
    assert abs(abs(sep_rolling) - sep_at_t0) > 5.0  # the effect being tested is really there


@pytest.mark.parametrize("direction", ["top_to_bottom", "bottom_to_top"])
def test_small_frame_rows_follow_readout_direction(tmp_path, direction):
    cfg, ds = _render_one(
        tmp_path,
        "small",
        "sweep.ego_speeds_mps=[30]",
        "sweep.n_frames=1",
        f'shutter.direction="{direction}"',
    )
    frame = read_frame(ds / "frames" / "t000_f00000.exr")
    t_rows = frame.rendered_row_start_s
    H = cfg.camera.height_px
    k = np.arange(H) if direction == "top_to_bottom" else H - 1 - np.arange(H)
    np.testing.assert_allclose(t_rows, k * 0.1 / H, atol=1e-7)
    assert frame.meta.readout_direction == direction


def _band_error(tmp_path, band):
    cfg, ds = _render_one(
        tmp_path / f"b{band}",
        "small",
        "sweep.ego_speeds_mps=[30]",
        "sweep.n_frames=1",
        f"shutter.band_rows={band}",
        # lamps on rows far from a band's centre make the band error visible
        "camera.mount_height_m=1.4",
    )
    frame = read_frame(ds / "frames" / "t000_f00000.exr")
    expected = analytic_centroids(cfg, cfg.expanded_tracks()[0], 0.0, n_sub=16, n_exp=4)
    return np.abs(measured_centroids(frame.rgb, expected, half=10) - expected).max()


@pytest.mark.slow
def test_coarser_bands_converge_to_one_row_bands(tmp_path):
    errs = {b: _band_error(tmp_path, b) for b in (120, 30, 8, 1)}
    assert errs[1] < 0.05, errs
    assert errs[120] > errs[30] > errs[1], errs
    assert errs[8] < errs[120], errs


def test_static_scene_is_the_same_with_rolling_and_global_shutter(tmp_path):
    _, a = _render_one(tmp_path / "r", "small", "sweep.ego_speeds_mps=[0]", "sweep.n_frames=1")
    _, b = _render_one(
        tmp_path / "g",
        "small",
        "sweep.ego_speeds_mps=[0]",
        "sweep.n_frames=1",
        'shutter.mode="global"',
    )
    fa, fb = (read_frame(d / "frames" / "t000_f00000.exr") for d in (a, b))
    assert fa.meta.shutter_mode == "rolling" and fb.meta.shutter_mode == "global"
    # Nothing moves, so every row sees the same scene: identical sample sequences, same image.
    np.testing.assert_allclose(fa.rgb, fb.rgb, atol=1e-6)
    assert fa.rgb[..., 0].sum() > 10  # the lamps are there


def _digests(folder):
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted((folder / "frames").glob("*.exr"))
    }


@pytest.mark.slow
def test_same_seed_gives_identical_bytes_and_another_seed_does_not(tmp_path):
    cfg = _cfg("small", "sweep.n_frames=2")
    render_dataset(cfg, tmp_path / "a", quiet=True)
    render_dataset(cfg, tmp_path / "b", quiet=True)
    render_dataset(_cfg("small", "sweep.n_frames=2", "render.seed=7"), tmp_path / "c", quiet=True)
    a, b, c = (_digests(tmp_path / x) for x in "abc")
    assert len(a) == 4 and a == b
    assert all(a[k] != c[k] for k in a)
    for name in ("logs.csv", "truth.csv", "truth.json", "checksums.sha256"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()


def test_frames_are_self_describing(tmp_path):
    cfg, ds = _render_one(tmp_path, "small", "sweep.n_frames=1")
    f = read_frame(ds / "frames" / "t000_f00000.exr")
    m = f.meta
    assert (m.width_px, m.height_px) == (360, 240)
    assert m.fx_px == pytest.approx(350.0) and (m.cx_px, m.cy_px) == (180.0, 120.0)
    assert m.readout_s == 0.1 and m.line_time_s == pytest.approx(0.1 / 240)
    assert m.line_time_convention == "T/H" and m.timestamp_ref == "first_row_start"
    assert json.loads(m.provenance)["software"]["mitsuba"].startswith("3.")
    mask = f.layers["lamp_mask"].astype(np.float64)
    # Two disks of radius 350 * 0.05 / 8 px: the mask's area is their area.
    assert mask.sum() == pytest.approx(2 * np.pi * (350 * 0.05 / 8) ** 2, rel=0.05)
    info = json.loads((ds / "dataset.json").read_text())
    assert info["frame_ids"] == ["t000_f00000", "t001_f00000"]


@pytest.mark.parametrize(
    "override, words",
    [
        ("shutter.readout_s=-0.1", "shutter.readout_s"),
        ('shutter.exposure_s="fast"', "expected a number"),
        ("camera.zoom=2", "unknown key"),
        ("sweep.gaps_m=[-3]", "behind"),
        ("sweep.lateral_offsets_m=[40]", "outside"),
        ("shutter.allow_readout_overrun=false", "frame period"),
        ("render.spp_background=128", "spp_background"),
        ("render.spp=50", "perfect square"),
    ],
)
def test_bad_configs_are_rejected_with_the_value_named(tmp_path, override, words):
    with pytest.raises(ConfigError, match=words):
        render_dataset(_cfg("small", override), tmp_path / "x", quiet=True)
    assert not (tmp_path / "x").exists()  # nothing written for a config that cannot be rendered


@pytest.mark.slow
def test_paper_preset_warns_loudly_about_its_readout(v2v_cmd, tmp_path):
    import subprocess

    r = subprocess.run(
        v2v_cmd
        + [
            "render-dataset",
            "--preset",
            "small",
            "--out",
            str(tmp_path / "d"),
            "--quiet",
            "--set",
            "sweep.n_frames=1",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    assert "READOUT OVERRUN" in r.stderr and "0.1 s is longer than the frame period" in r.stderr


@pytest.mark.slow
def test_scalar_variant_is_a_working_last_resort(v2v_cmd, tmp_path):
    # A separate process: Mitsuba cannot switch variants inside one.
    import subprocess

    r = subprocess.run(
        v2v_cmd
        + [
            "render-dataset",
            "--preset",
            "small",
            "--quiet",
            "--out",
            str(tmp_path / "s"),
            "--set",
            'render.variant="scalar"',
            "--set",
            "camera.width_px=36",
            "--set",
            "camera.height_px=24",
            "--set",
            "sweep.n_frames=1",
            "--set",
            "sweep.ego_speeds_mps=[0]",
            "--set",
            "sweep.gaps_m=[3]",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    mask = read_frame(tmp_path / "s" / "frames" / "t000_f00000.exr").layers["lamp_mask"]
    assert mask.astype(float).sum() == pytest.approx(2 * np.pi * (35 * 0.05 / 3) ** 2, rel=0.1)


def _touched_pixels(cfg, track, t_frame, side, n_exp=4):
    """Pixels (row, col) of the image that lamp `side` (+1 left, -1 right) covers in some row's
    exposure, re-derived here as in analytic_centroids; also whether it crosses the image's edge
    (covers pixels both inside and outside it)."""
    cam, sh, lp = cfg.camera, cfg.shutter, cfg.lamps
    f = cam.focal_mm / (cam.sensor_width_mm / cam.width_px)
    cx, cy, W, H = cam.width_px / 2, cam.height_px / 2, cam.width_px, cam.height_px
    px, out = set(), False
    for i in range(H):
        for e in range(n_exp + 1):
            t = t_frame + i * sh.readout_s / H + e / n_exp * sh.exposure_s
            Z = (
                track.target.start_x_m
                + track.target.speed_mps * t
                - track.ego.start_x_m
                - track.ego.speed_mps * t
                - cam.mount_forward_m
            )
            X = -(track.target.lateral_m + side * lp.separation_m / 2 - cam.mount_left_m)
            uc, vc = cx + f * X / Z, cy - f * (lp.height_m - cam.mount_height_m) / Z
            r = f * lp.diameter_m / 2 / Z
            dy = max(abs(vc - (i + 0.5)) - 0.5, 0.0)  # nearest point of row i to the centre
            if dy >= r:
                continue
            half = np.sqrt(r**2 - dy**2)
            cols = range(int(np.floor(uc - half)), int(np.ceil(uc + half)))
            out |= cols.start < 0 or cols.stop > W
            px |= {(i, c) for c in cols if 0 <= c < W}
    return px, out and bool(px)


def test_each_lamp_lies_inside_its_own_high_spp_window():
    # Three frames on one 360 x 240 dataset (f = 350 px): lamps 5.8 px apart at 60 m, closing
    # at 30 m/s (their windows overlap), a side lane at 8 m whose left lamp crosses the image's
    # left edge, and one whose left lamp is out of the image (no window for it). Rendered without the dataset
    # writer, as diagnose renders, since a dataset refuses lamps out of view.
    from render.dataset_renderer import DatasetRenderer
    from render.plan import place_windows
    from scenes.presets import closing_track

    d = preset("small")
    d["render"] = {**d["render"], "spp": 16, "spp_background": 1, "lamp_window_margin_px": 2}
    d["tracks"] = [
        closing_track(60.0, 0.0, n_frames=1, ego_mps=30.0),
        closing_track(8.0, 3.6, n_frames=1, ego_mps=0.0),
        closing_track(8.0, 4.2, n_frames=1, ego_mps=0.0),
    ]
    cfg = load_config(d)
    m = cfg.render.lamp_window_margin_px
    W, H = cfg.camera.width_px, cfg.camera.height_px
    r = DatasetRenderer(cfg, [])
    from scenes.track import frame_schedule

    cuts, n_windows = [], []
    for f in frame_schedule(cfg):
        _, rgb, mask, info = r.render_radiance(f)
        wins = info["windows"]
        n_windows.append(len(wins))
        assert all(w["window"][2:] == list(r.window) for w in wins)
        in_window = np.zeros((H, W), bool)
        for w in wins:
            c, rw, ww, hh = w["window"]
            assert 0 <= c and c + ww <= W and 0 <= rw and rw + hh <= H
            in_window[rw : rw + hh, c : c + ww] = True
        # What the renderer shows: no lamp sample outside a high-spp window.
        assert mask[~in_window].max() == 0.0, f.frame_id
        track = cfg.expanded_tracks()[f.track]
        for k, side in enumerate((+1, -1)):
            px, cut = _touched_pixels(cfg, track, f.t_frame_s, side)
            cuts.append(cut)
            own = [w["window"] for w in wins if w["lamp"] == ("left", "right")[k]]
            if not px:
                assert own == [] and info["lamp_boxes"][k] is None
                continue
            rows, cols = np.array(sorted(px)).T
            assert len(own) == 1, (f.frame_id, own)
            c, rw, ww, hh = own[0]
            # Every pixel it covers inside its own window, with the margin where the image allows.
            assert c + min(m, cols.min()) <= cols.min() and cols.max() < c + ww - min(
                m, W - 1 - cols.max()
            )
            assert rw + min(m, rows.min()) <= rows.min() and rows.max() < rw + hh - min(
                m, H - 1 - rows.max()
            )
            assert mask[rows, cols].max() > 0.0  # and the render saw the lamp there
    assert n_windows == [2, 2, 1] and cuts == [False, False, True, False, False, False], cuts
    # A box larger than the window (a frame at another instant than the dataset's) is tiled.
    tiles = place_windows(cfg, (100, 50, 150, 60), (20, 18))
    cover = np.zeros((H, W), bool)
    for c, rw in tiles:
        cover[rw : rw + 18, c : c + 20] = True
    assert cover[50 - m : 60 + m, 100 - m : 150 + m].all() and len(tiles) == 3
