"""A lossy codec declared (issue 25): the header's codec, its ringing left out of detection and
counted, its centroid noise in the bound and the diagnosis' floors; auto exposure fitted per
segment from the data. Frames encoded through the real codecs (OpenCV, PyAV); lamps drawn here
from the disk's exact pixel areas; expected values from closed forms or measured in the test."""

from __future__ import annotations

import math

import numpy as np
import pytest

from _datasets import render_small


def _exact_disk(h, w, u0, v0, r):
    """(h, w) exact pixel areas of a disk (estimate.lamp_model's closed form)."""
    from estimate.lamp_model import ellipse_box_area

    eu, ev = np.arange(w + 1.0)[None], np.arange(h + 1.0)[None]
    return ellipse_box_area(np.array([u0]), np.array([v0]), np.array([r]), np.array([r]), eu, ev)[0]


def test_the_header_codec_is_written_read_and_checked(tmp_path):
    from frames.errors import DatasetError
    from frames.exr import read_frame, write_frame
    from frames.header import codec_setting
    from test_frame_io import _meta, read_raw_header

    assert codec_setting("") is None and codec_setting("h264:23") == ("h264", 23.0)
    for bad in ("jpeg", "jpeg:0", "h264:60", "png:5"):
        with pytest.raises(ValueError, match="expected '' or jpeg:Q"):
            codec_setting(bad)
    plain, coded = tmp_path / "a.exr", tmp_path / "b.exr"
    write_frame(plain, _meta(), np.zeros((24, 32, 3), np.float32))
    assert "codec" not in read_raw_header(plain)  # the default: not written (same bytes)
    write_frame(coded, _meta(codec="jpeg:75"), np.zeros((24, 32, 3), np.float32))
    assert read_frame(coded).meta.codec == "jpeg:75"
    write_frame(coded, _meta(codec="jpeg:200"), np.zeros((24, 32, 3), np.float32))
    with pytest.raises(DatasetError, match=r"b\.exr: header attribute codec 'jpeg:200'"):
        read_frame(coded)


def test_camera_json_declares_the_codec_and_names_a_bad_one():
    from frames.camera_desc import check_camera
    from frames.errors import DatasetError

    cam = {"width_px": 64, "height_px": 48, "fx_px": 50.0, "fy_px": 50.0, "cx_px": 32.0}
    cam.update(cy_px=24.0, shutter_mode="rolling", readout_s=0.01, exposure_s=0.001)
    assert check_camera([("camera.json", {**cam, "codec": "h264:23"})])["codec"] == "h264:23"
    assert check_camera([("camera.json", cam)])["codec"] == ""
    with pytest.raises(DatasetError, match=r"camera.json: codec = 'mp4': expected"):
        check_camera([("camera.json", {**cam, "codec": "mp4"})])


def _jpeg_scene(q=75):
    """Two tail lamps (r 2.2 px, 44 px apart) and a dim street lamp 60 px above (0.12 of
    their level, 6 px), JPEG-encoded through OpenCV: the decoded R plane (full scale 1)."""
    import cv2

    h, w = 120, 160
    lamps = _exact_disk(h, w, 57.3, 80.6, 2.2) + _exact_disk(h, w, 101.7, 80.2, 2.2)
    street = 0.12 * _exact_disk(h, w, 80.0, 20.0, 6.0)
    red = np.round((lamps + street) * 0.8 * 255)
    bgr = np.stack([red * 0.01, red * 0.02, red], -1).round().clip(0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, q])
    return cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., 2].astype(np.float32) / 255.0


def test_jpeg_ringing_is_left_out_and_counted_a_dim_far_lamp_is_not():
    from effects.library.compression import Compression
    from estimate.detect import detect_lamps

    img = _jpeg_scene()
    plain = detect_lamps(img)
    assert len(plain.blobs) > 3  # the ringing makes blobs of its own
    det = detect_lamps(img, codec=Compression(quality=75, full_scale=1.0))
    assert det.usable and det.n_ringing == len(plain.blobs) - 3
    assert "left out as the codec's ringing" in det.reason
    # What is left: the two lamps and the street lamp (60 px away: beyond any block's reach).
    want = [(57.3, 80.6), (80.0, 20.0), (101.7, 80.2)]
    got = sorted((b.u, b.v) for b in det.blobs)
    assert np.hypot(*np.subtract(got, want).T).max() < 0.6, got


def test_auto_exposure_is_fitted_per_segment_from_frames_made_here():
    """Frames not made by the renderer: two lamps drawn here, a range closing at 20 m/s from
    15 m (flux ~ 1 / Z^2), an exposure schedule of irregular segments (3, 5, 2, 4 frames at
    0, +1, +0.5, -1 EV), ids that are not the renderer's; the flux detected in each frame."""
    from effects.library.auto_exposure import fitted_segments
    from estimate.detect import detect_lamps

    ev = np.repeat([0.0, 1.0, 0.5, -1.0], [3, 5, 2, 4])
    t = np.arange(ev.size) / 30.0
    z = 15.0 - 20.0 * t
    flux = []
    for zi, e in zip(z, ev):
        r, sep = 30.0 / zi, 300.0 / zi  # px
        img = _exact_disk(40, 80, 40 - sep / 2, 20.3, r) + _exact_disk(
            40, 80, 40 + sep / 2, 20.3, r
        )
        det = detect_lamps((img * 0.2 * 2.0**e).astype(np.float32))
        flux.append(det.left.flux + det.right.flux)
    g = fitted_segments(np.zeros(ev.size, int), t, np.array(flux))
    assert np.log2(g) == pytest.approx(ev, abs=0.06)


@pytest.mark.slow
def test_a_declared_codec_leaves_out_its_ringing_and_bounds_the_error(tmp_path):
    """Small preset, sensor noise, JPEG q 75 declared by the effect: every frame usable (the
    ringing blobs counted, none paired), the error within the bound that carries the codec's
    centroid noise, and diagnose's floors carrying it (chi^2/dof of the true model near 1)."""
    from diagnose.data import load
    from diagnose.problem import Problem
    from estimate.evaluate import estimate_dataset
    from estimate.scoring import score_records
    from frames.dataset import open_dataset

    noise = {
        "name": "sensor_noise",
        "params": {"full_well_e": 1e6, "adc_bits": 16.0, "gain_e_per_dn": 1.0},
    }
    sets = [
        "sweep.gaps_m=[8]",
        "sweep.ego_speeds_mps=[0,20]",
        "sweep.lateral_offsets_m=[0]",
        "sweep.n_frames=4",
    ]
    root = render_small(tmp_path / "jpeg", sets, [noise, {"name": "compression", "params": {}}])
    ds = open_dataset(root)
    records, info = estimate_dataset(ds)
    score_records(records, ds)
    assert all(r["usable"] for r in records) and info["codec_ringing_blobs"] >= len(records)
    err = np.array([r["err_ct_m"] for r in records])
    bound = np.array([r["crb_ct_pos_m"] for r in records])
    ratio = math.sqrt(np.mean(err**2) / np.mean(bound**2))
    assert 0.4 < ratio < 2.0, ratio
    # Diagnose: the codec's noise in the floors, its widening predicted (a still lamp's block
    # phase does not change: the scatter alone reads the floors ~5x low, chi^2/dof ~5).
    prob = Problem(load(root))
    assert prob.noise.measured["codec"]["centroid_px"] > 0.05
    ev = prob.evaluate([])
    assert ev["chi2"] / len(ev["r"]) < 2.0


def test_a_dashcam_folder_imports_with_its_codec_and_per_frame_exposure(tmp_path):
    """Frames made here the way a dashcam stores them (JPEG q 75 through OpenCV, kept as 8-bit
    PNG), each frame's exposure in frame_metadata.csv (the auto exposure's metadata), the codec
    declared in camera.json: the headers carry both, the white level is the 8-bit top code,
    and detection on the imported frame leaves the ringing out and finds the two lamps."""
    import json

    import cv2

    from estimate.codec import codec_of
    from estimate.detect import detect_lamps
    from frames.exr import read_frame
    from frames.importer import import_recording

    (tmp_path / "img").mkdir()
    exposures = [0.001, 0.001, 0.002, 0.002, 0.0005]
    rows = ["frame_id,t_s,exposure_s"]
    for i, e in enumerate(exposures):
        red = np.round(_jpeg_scene() * 255.0 * (e / 0.002)).clip(0, 255).astype(np.uint8)
        cv2.imwrite(str(tmp_path / "img" / f"f{i:05d}.png"), red)
        rows.append(f"f{i:05d},{1.7e9 + i / 30.0!r},{e!r}")
    (tmp_path / "img" / "frame_metadata.csv").write_text("\n".join(rows) + "\n")
    cam = {"width_px": 160, "height_px": 120, "fx_px": 200.0, "fy_px": 200.0, "cx_px": 80.0}
    cam.update(cy_px=60.0, shutter_mode="rolling", readout_s=0.02, exposure_s=0.001)
    (tmp_path / "camera.json").write_text(json.dumps({**cam, "codec": "jpeg:75"}))
    logs = ["t_s,speedometer_mps"] + [f"{1.7e9 + i / 30.0 - 0.1!r},10.0" for i in range(8)]
    (tmp_path / "logs.csv").write_text("\n".join(logs) + "\n")
    import_recording(
        tmp_path / "img",
        tmp_path / "ds",
        camera=tmp_path / "camera.json",
        logs=tmp_path / "logs.csv",
        attitude_deg=(0.0, 0.0, 0.0),
        quiet=True,
    )
    frames = [read_frame(p) for p in sorted((tmp_path / "ds" / "frames").glob("*.exr"))]
    assert [f.meta.exposure_s for f in frames] == exposures
    assert {(f.meta.codec, f.meta.white_level) for f in frames} == {("jpeg:75", 255.0)}
    det = detect_lamps(frames[2].signal, codec=codec_of(frames[2].meta))
    assert det.usable and det.n_ringing > 0
