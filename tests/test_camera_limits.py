"""What a real camera's limits do to the lamps, as effects (issue 25): saturation and blooming,
compression through the real codec, auto exposure; and a clock offset said in the camera's
terms. Expected values from closed forms or re-implemented here (the codec's Monte Carlo, the
lamps' exact area, the conventions' offsets), not from the code under test."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from _datasets import render_small

# --- item 5: a clock offset in the camera's terms ------------------------------------------


def _obs(ref_index: int, H=240, readout=0.1, exposure=0.001, n=6):
    return SimpleNamespace(
        line_time_s=np.full(n, readout / H),
        exposure_s=np.full(n, exposure),
        ts_ref=np.full(n, ref_index),
        H=H,
    )


def test_a_clock_offset_of_half_a_readout_reads_as_mid_frame_stamps():
    from diagnose.verdict import clock_offset_in_camera_terms

    # Header: mid-frame stamps (mean_row_mid); the stamps really mark the first row's start.
    # The first row starts (H - 1) L / 2 + T / 2 before a mid-frame stamp: the model places
    # it right only with the stamp moved that much earlier, offset = -((H - 1) L + T) / 2.
    H, readout, T = 240, 0.1, 0.001
    want = -((H - 1) * readout / H + T) / 2
    got = clock_offset_in_camera_terms(want + 0.0002, 0.0005, _obs(1, H, readout, T))
    assert got["match"] == "first_row_start" and got["declared"] == "mean_row_mid"
    c = {x["ref"]: x["offset_s"] for x in got["candidates"]}
    assert c["first_row_start"] == pytest.approx(want, abs=1e-12)
    assert c["last_row_end"] == pytest.approx(-want, abs=1e-12)
    assert "-(readout + exposure)/2" in got["message"] and "first row" in got["message"]
    # End-of-frame stamps declared as first-row-start: + (H - 1) L + T.
    end = clock_offset_in_camera_terms((H - 1) * readout / H + T, 0.001, _obs(0, H, readout, T))
    assert end["match"] == "last_row_end" and "end of frame" in end["message"]
    # A plain 5 ms offset is no convention.
    plain = clock_offset_in_camera_terms(0.005, 0.0005, _obs(0))
    assert plain["match"] is None and "not a stamp convention" in plain["message"]


def test_the_convention_is_said_in_text_html_and_json(tmp_path):
    from diagnose.report.page import _verdict
    from diagnose.text import summary_text
    from diagnose.verdict import clock_offset_in_camera_terms

    stamps = clock_offset_in_camera_terms(-0.0503, 0.0004, _obs(1))
    v = {
        "model_fails": True,
        "chi2_dof_before": 40.0,
        "chi2_dof_after": 1.1,
        "attributed": ["clock_offset"],
        "unexplained": None,
        "ranking_skipped": False,
        "timestamp_convention": stamps,
    }
    summary = {
        "dataset": "d",
        "model": "paper",
        "frames": 6,
        "dropped": {},
        "notes": [],
        "centroid_rms_px": 0.1,
        "centroid_worst_px": 0.2,
        "worst_frame": "t000_f00000",
        "chi2_dof": 40.0,
        "pos_rms_m": 0.5,
        "verdict": v,
    }
    result = {"dataset": "d", "model": "paper", "summary": summary, "ladder": []}
    text = summary_text(result, "noise", "ranking", "ladder", tmp_path)
    assert "clock offset in the camera's terms: offset -50.3" in text
    assert "first row's exposure start" in _verdict(summary)
    back = json.loads(json.dumps(summary))["verdict"]["timestamp_convention"]
    assert back["match"] == "first_row_start" and back["message"] == stamps["message"]


# --- saturation and blooming ----------------------------------------------------------------


def test_bloom_spills_along_the_column_and_a_share_sideways():
    from frames.sensor import bloom

    img = np.zeros((9, 5))
    img[4, 2] = 5.0  # 4 above a well of 1
    out = bloom(img, 1.0, row_share=0.1)
    # Sideways 0.1 * 4 / 2 = 0.2 each; along the column 0.9 * 4 / 2 = 1.8 each way: the next
    # pixel fills (1.0), the one after takes the 0.8 left.
    assert out[4, 1] == pytest.approx(0.2) and out[4, 3] == pytest.approx(0.2)
    assert out[3:6, 2] == pytest.approx([1.0, 1.0, 1.0])
    assert out[2, 2] == pytest.approx(0.8) and out[6, 2] == pytest.approx(0.8)
    assert out.sum() == pytest.approx(5.0) and out.max() <= 1.0


def test_clipped_pixel_stats_match_monte_carlo():
    from effects.library.saturation import clip_stats

    rng = np.random.default_rng(3)
    for mean in (0.8, 1.0, 1.2):
        y = np.minimum(rng.normal(mean, 0.1, 400_000), 1.0)
        m, s = clip_stats(np.array([mean]), np.array([0.1]), 1.0)
        assert m[0] == pytest.approx(y.mean(), abs=1e-3)
        assert s[0] == pytest.approx(y.std(), abs=1e-3)


# --- compression --------------------------------------------------------------------------


def _exact_disk(size, u0, v0, r):
    """Exact pixel areas of a disk (estimate.lamp_model's closed form, not the effect's
    supersampling)."""
    from estimate.lamp_model import ellipse_box_area

    e = np.arange(size + 1.0)[None]
    return ellipse_box_area(np.array([u0]), np.array([v0]), np.array([r]), np.array([r]), e, e)[0]


def test_jpeg_centroid_noise_matches_a_monte_carlo_through_the_codec():
    import cv2

    from effects.library.compression import Compression

    q, r = 75, 2.2
    model = Compression(quality=q, full_scale=1.0).noise(r, 0.8)
    rng = np.random.default_rng(11)
    du = []
    for _ in range(120):
        u0, v0 = 20 + rng.uniform(0, 16), 20 + rng.uniform(0, 16)
        red = np.round(_exact_disk(56, u0, v0, r) * 0.8 * 255)
        bgr = np.stack([red * 0.01, red * 0.02, red], -1).round().clip(0, 255).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, q])
        dec = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., 2].astype(float)
        j0, i0 = int(u0) - 5, int(v0) - 5  # the lamp's extent and 2 px more
        for img in (red, dec):
            w = img[i0 : i0 + 11, j0 : j0 + 11]
            du.append(
                [
                    (w.sum(0) * (np.arange(j0, j0 + 11) + 0.5)).sum() / w.sum(),
                    (w.sum(1) * (np.arange(i0, i0 + 11) + 0.5)).sum() / w.sum(),
                ]
            )
    d = np.array(du[1::2]) - np.array(du[0::2])
    sd = math.sqrt(0.5 * (d[:, 0].var() + d[:, 1].var()))
    assert model["centroid_sd_px"] == pytest.approx(sd, rel=0.3)
    # Far above what the 8-bit rounding alone moves (1/255 of a level on ~15 pixels).
    assert sd > 0.03


def test_h264_round_trip_keeps_a_lamp_where_it_was():
    from effects.library.compression import roundtrip

    red = _exact_disk(64, 30.3, 31.7, 3.0)
    rgb = np.stack([red, red * 0.02, red * 0.01], -1) * 0.8
    out = roundtrip(rgb, "h264", 23, 1.0)
    assert out.shape == rgb.shape and out.dtype == np.float32
    assert out[..., 0].sum() == pytest.approx(rgb[..., 0].sum(), rel=0.1)
    c = np.arange(64) + 0.5
    assert (out[..., 0].sum(0) * c).sum() / out[..., 0].sum() == pytest.approx(30.3, abs=0.3)


# --- auto exposure --------------------------------------------------------------------------


def test_auto_exposure_segments_and_model():
    from effects.library.auto_exposure import AutoExposure, exposure_scale, frame_indices

    assert exposure_scale(np.arange(6), 1.0, 2).tolist() == [1, 1, 2, 2, 1, 1]
    assert frame_indices(["t000_f00003", "t012_f00010"]).tolist() == [3, 10]
    with pytest.raises(ValueError, match="frame id 'frame7'"):
        frame_indices(["frame7"])
    # Undeclared: fitted per segment from the lamps' flux (not from the ids), gain held.
    fm = SimpleNamespace(
        exposure_s=np.full(4, 0.001),
        flux_gain=lambda u, v: np.ones(np.shape(u)),
        obs=SimpleNamespace(
            track=np.zeros(4, int),
            t_log_s=np.arange(4) / 36.0,
            flux=np.array([[1.0, 1.0], [1.0, 1.0], [0.5, 0.5], [0.5, 0.5]]),
        ),
    )
    AutoExposure(segment_frames=2, declared=0.0).model(fm)
    assert fm.exposure_s == pytest.approx([0.001, 0.001, 0.0005, 0.0005])
    assert fm.flux_gain(np.zeros((4, 2)), np.zeros((4, 2)))[:, 0] == pytest.approx([1, 1, 0.5, 0.5])


# --- rendered (Mitsuba, small preset) -----------------------------------------------------

# Shot and read noise on a sensor that does not clip the lamps itself (tools/camera_limits_
# costs.py): the saturation effect does.
NOISE = {
    "name": "sensor_noise",
    "params": {"full_well_e": 1e6, "adc_bits": 16.0, "gain_e_per_dn": 1.0, "black_level_dn": 100.0},
}
NEAR = [
    "sweep.gaps_m=[8]",
    "sweep.lateral_offsets_m=[0]",
    "sweep.ego_speeds_mps=[0,20]",
    "sweep.n_frames=4",
]


def _position_rms(root, saturation_level=None) -> tuple[float, list]:
    from estimate.evaluate import estimate_dataset
    from estimate.scoring import score_records
    from frames.dataset import open_dataset

    ds = open_dataset(root)
    records, _ = estimate_dataset(ds, saturation_level=saturation_level)
    score_records(records, ds)
    e = np.array([r["err_comp_m"] for r in records if r["usable"]], float)
    return float(np.sqrt(np.mean(e**2))), records


@pytest.mark.slow
def test_lamps_saturated_at_short_range_are_flagged_and_fitted_on_their_edge(tmp_path):
    from frames.sensor import bloom
    from frames.exr import read_frame

    clean = render_small(tmp_path / "clean", NEAR, [NOISE])
    e_clean, _ = _position_rms(clean)
    for b, ignored_min, modelled_max in ((0.0, 3.0, 1.6), (1.0, None, 2.0)):
        sat = {"name": "saturation", "params": {"well_level": 0.5, "bloom": b}}
        root = render_small(tmp_path / f"sat{b:g}", NEAR, [NOISE, sat])
        e_lin, _ = _position_rms(root, saturation_level=1e30)  # the white level ignored
        e_mod, recs = _position_rms(root)
        # Every frame flagged (its lamps reach the declared white level) and fitted.
        assert {r["status"] for r in recs} == {"saturated_fitted"}
        assert all(r["n_saturated"] > 0 for r in recs)
        assert e_mod < modelled_max * e_clean, (b, e_mod, e_clean)
        if ignored_min is not None:  # drained: the clipped core fitted as linear fails
            assert e_lin > ignored_min * e_clean and e_mod < 0.5 * e_lin, (e_lin, e_mod)
    # The render face is the model face's bloom() of the same noisy pixels.
    a = read_frame(sorted((clean / "frames").glob("*.exr"))[0]).rgb[..., 0].astype(float)
    s = read_frame(sorted((tmp_path / "sat1" / "frames").glob("*.exr"))[0]).rgb[..., 0]
    assert np.abs(bloom(a, 0.5, 0.1) - s).max() < 2e-3


@pytest.mark.slow
def test_diagnose_drops_saturated_lamps_saying_why(tmp_path):
    from diagnose.measure import measure_image
    from scenes.config import LampsConfig

    sat = {"name": "saturation", "params": {"well_level": 0.5, "bloom": 1.0}}
    root = render_small(tmp_path / "sat", ["sweep.gaps_m=[8]", "sweep.n_frames=1"], [sat])
    frame = sorted((root / "frames").glob("*.exr"))[0]
    got = measure_image(frame, LampsConfig())
    assert got["dropped"].startswith("saturated")


@pytest.mark.slow
def test_auto_exposure_is_recovered_per_frame(tmp_path):
    from estimate.detect import detect_lamps
    from frames.exr import read_frame

    still = ["sweep.ego_speeds_mps=[0]", "sweep.gaps_m=[10]", "sweep.n_frames=4"]
    for declared in (1.0, 0.0):
        ae = {
            "name": "auto_exposure",
            "params": {"ev_step": 1.0, "segment_frames": 2, "declared": declared},
        }
        root = render_small(tmp_path / f"ae{declared:g}", still, [ae])
        frames = [read_frame(p) for p in sorted((root / "frames").glob("*.exr"))]
        want = 0.001 * np.array([1, 1, 2, 2])
        head = np.array([f.meta.exposure_s for f in frames])
        assert head == pytest.approx(want if declared else np.full(4, 0.001))
        # From the data: a still lamp's stored flux follows the exposure (gain held).
        flux = np.array(
            [
                sum(b.flux for b in (d.left, d.right))
                for d in (detect_lamps(f.rgb[..., 0]) for f in frames)
            ]
        )
        assert flux / flux[0] * 0.001 == pytest.approx(want, rel=0.02)
