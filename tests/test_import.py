"""A real camera's recording brought into the layout (v2v import-frames): images with no
header, a camera description, the vehicle's logs and a sampled reference. Stand-in for the
camera: rendered frames written as 16-bit PNGs (quantised, headerless, BGR on disk)."""

import json
import shutil
import subprocess

import numpy as np
import pytest

from _datasets import DN_PER_RADIANCE, WALKTHROUGH_SETS, export_as_camera as _export_as_camera


pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    from render.dataset import render_dataset
    from scenes.config import apply_overrides, load_config
    from scenes.presets import preset

    root = tmp_path_factory.mktemp("import")
    cfg = load_config(
        apply_overrides(
            preset("small"),
            [
                *WALKTHROUGH_SETS,
                'effects=[{"name": "speedometer", "params": {"bias_mps": 1.0, "scale": 0.05}}]',
            ],
        )
    )
    render_dataset(cfg, root / "rendered", quiet=True)
    _export_as_camera(root / "rendered", root / "rec")
    return root


def _import(v2v_cmd, root, out, *extra):
    return subprocess.run(
        v2v_cmd
        + [
            "import-frames",
            "--images",
            str(root / "rec" / "images"),
            "--camera",
            str(root / "rec" / "camera.json"),
            "--logs",
            str(root / "rec" / "logs.csv"),
            "--out",
            str(out),
            "--quiet",
            *extra,
        ],
        capture_output=True,
        text=True,
    )


def test_imported_recording_verifies_and_diagnoses(v2v_cmd, recording, tmp_path):
    from diagnose.pipeline import run
    from frames.exr import read_frame
    from frames.verify import verify_dataset

    out = tmp_path / "imported"
    p = _import(
        v2v_cmd,
        recording,
        out,
        "--truth",
        str(recording / "rec" / "truth.csv"),
        "--lamps",
        str(recording / "rec" / "lamps.json"),
    )
    assert p.returncode == 0, p.stderr
    assert "imported 32 frames, skipped 0" in p.stdout
    rep = verify_dataset(out)
    assert rep.ok, [str(x) for x in rep.problems]
    a = read_frame(recording / "rendered" / "frames" / "t001_f00002.exr")
    b = read_frame(out / "frames" / "t001_f00002.exr")
    assert b.meta.t_frame_s == a.meta.t_frame_s and b.meta.line_time_s == pytest.approx(
        a.meta.line_time_s
    )
    assert np.abs(b.rgb - a.rgb).max() <= 0.5 / DN_PER_RADIANCE + 1e-3  # 16-bit + half-float
    # The hidden speedometer error is found from the imported frames and the sampled reference.
    r = run(out, "paper", tmp_path / "report", n_null=2, images=0, quiet=True)
    top = r["ranking"][0]
    assert top["effect"] == "speedometer"
    assert abs(top["values"]["bias_mps"] - 1.0) < 0.2 and abs(top["values"]["scale"] - 0.05) < 0.01
    assert r["summary"]["verdict"]["attributed"] == ["speedometer"]


def test_bad_images_are_skipped_and_counted(v2v_cmd, recording, tmp_path):
    rec = tmp_path / "rec"
    shutil.copytree(recording / "rec", rec)
    (rec / "images" / "t000_f00000.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    shutil.copy(rec / "images" / "t000_f00001.png", rec / "images" / "unlogged.png")
    import cv2

    cv2.imwrite(str(rec / "images" / "t000_f00002.png"), np.zeros((10, 12), np.uint16))
    out = tmp_path / "imported"
    p = subprocess.run(
        v2v_cmd
        + [
            "import-frames",
            "--images",
            str(rec / "images"),
            "--camera",
            str(rec / "camera.json"),
            "--logs",
            str(rec / "logs.csv"),
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 1
    assert "imported 30 frames, skipped 3" in p.stdout
    assert "t000_f00000.png: not a readable PNG/TIFF image" in p.stderr
    assert "unlogged.png: no row in" in p.stderr
    assert "t000_f00002.png: 12 x 10 px, expected 360 x 240" in p.stderr
    assert "skipped unlogged" in (out / "import.log").read_text()
    assert len(list((out / "frames").glob("*.exr"))) == 30


@pytest.mark.parametrize(
    "change, message",
    [
        ({"fx_px": None}, "missing field 'fx_px'"),
        (
            {"shutter_mode": "electronic"},
            "shutter_mode = 'electronic': expected one of rolling, global",
        ),
        ({"exposure_s": -1.0}, "exposure_s must be > 0"),
        ({"gain": 2.0}, "unknown field(s) gain"),
    ],
)
def test_bad_camera_description_is_a_clear_error(v2v_cmd, recording, tmp_path, change, message):
    cam = json.loads((recording / "rec" / "camera.json").read_text())
    for k, v in change.items():
        if v is None:
            cam.pop(k)
        else:
            cam[k] = v
    (tmp_path / "camera.json").write_text(json.dumps(cam))
    p = subprocess.run(
        v2v_cmd
        + [
            "import-frames",
            "--images",
            str(recording / "rec" / "images"),
            "--camera",
            str(tmp_path / "camera.json"),
            "--logs",
            str(recording / "rec" / "logs.csv"),
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2
    assert "camera.json" in p.stderr and message in p.stderr, p.stderr


def test_a_lossy_stream_without_a_declared_codec_gets_a_note():
    # A video's codec name or a bag's CompressedImage format says the pixels went through a
    # lossy codec; without camera.json's "codec" its noise is on no floor, so the import says
    # what to declare. Declared, or lossless (PNG, raw), nothing is said.
    from frames.camera_desc import undeclared_codec_note

    note = undeclared_codec_note("h264", "yuv420p", "")
    assert note and "h264-coded" in note and '"codec"' in note
    bag = "sensor_msgs/msg/CompressedImage"
    assert "jpeg-coded" in undeclared_codec_note(bag, "jpeg", "")
    assert "jpeg-coded" in undeclared_codec_note(bag, "rgb8; jpeg compressed bgr8", "")
    assert undeclared_codec_note("h264", "yuv420p", "h264:18") is None
    assert undeclared_codec_note(bag, "png", "") is None
    assert undeclared_codec_note("exr", "", "") is None
