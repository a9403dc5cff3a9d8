"""`v2v import SOURCE` on a folder source: raw frames (a DNG written here, byte by byte, from the
TIFF/DNG specification; a 16-bit mosaic TIFF with a declared pattern), encoded 8-bit values,
logs at 50 Hz on a clock offset from the camera's, stamps that mark mid-exposure, frames the logs
do not cover, constant memory, and the bad input that must be one clear line. Expected values
are re-derived here (closed forms, numpy written out in the test), not taken from the importer.
"""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from frames.errors import DatasetError
from frames.exr import read_frame, read_header

ROOT = Path(__file__).resolve().parents[1]
H, W = 24, 32  # rawpy (LibRaw) refuses raw files under 22 px a side
T0 = 1.7e9  # an absolute (Unix) camera-clock time, s, as real recordings stamp them
FPS = 36.0


def camera(**extra) -> dict:
    return {
        "width_px": W,
        "height_px": H,
        "fx_px": 40.0,
        "fy_px": 40.0,
        "cx_px": W / 2,
        "cy_px": H / 2,
        "shutter_mode": "rolling",
        "readout_s": 0.012,
        "exposure_s": 0.002,
        **extra,
    }


def write_dng(path: Path, mosaic: np.ndarray, pattern: str, black: int, white: int) -> None:
    """A minimal uncompressed DNG (TIFF 6 + DNG 1.4 tags: CFA photometric, CFARepeatPatternDim,
    CFAPattern, BlackLevel, WhiteLevel, ColorMatrix1), little-endian, one strip."""
    h, w = mosaic.shape
    data = mosaic.astype("<u2").tobytes()
    codes = {"R": 0, "G": 1, "B": 2}
    fmt = {1: "B", 3: "H", 4: "I"}
    tags = []

    def tag(code, typ, values):
        if typ == 2:  # ASCII
            raw, n = values.encode() + b"\0", len(values) + 1
        elif typ == 10:  # SRATIONAL pairs
            raw, n = b"".join(struct.pack("<ii", *v) for v in values), len(values)
        else:
            raw, n = struct.pack("<" + fmt[typ] * len(values), *values), len(values)
        tags.append((code, typ, n, raw))

    tag(254, 4, [0])
    tag(256, 4, [w])
    tag(257, 4, [h])
    tag(258, 3, [16])
    tag(259, 3, [1])
    tag(262, 3, [32803])  # PhotometricInterpretation: CFA
    tag(271, 2, "Test")
    tag(272, 2, "Mosaic")
    tag(273, 4, [0])  # StripOffsets: patched below
    tag(277, 3, [1])
    tag(278, 4, [h])
    tag(279, 4, [len(data)])
    tag(284, 3, [1])
    tag(33421, 3, [2, 2])  # CFARepeatPatternDim
    tag(33422, 1, [codes[c] for c in pattern])  # CFAPattern
    tag(50706, 1, [1, 4, 0, 0])  # DNGVersion
    tag(50708, 2, "Test Mosaic")
    tag(50714, 4, [black])
    tag(50717, 4, [white])
    tag(50721, 10, [(1, 1), (0, 1), (0, 1), (0, 1), (1, 1), (0, 1), (0, 1), (0, 1), (1, 1)])
    tags.sort()
    ifd_at = 8
    extra_at = ifd_at + 2 + 12 * len(tags) + 4
    ifd, extra = struct.pack("<H", len(tags)), b""
    for code, typ, n, raw in tags:
        if len(raw) <= 4:
            ifd += struct.pack("<HHI", code, typ, n) + raw.ljust(4, b"\0")
        else:
            extra += b"\0" * (len(extra) % 2)
            ifd += struct.pack("<HHII", code, typ, n, extra_at + len(extra))
            extra += raw
    extra += b"\0" * (len(extra) % 2)
    out = bytearray(b"II*\0" + struct.pack("<I", ifd_at) + ifd + struct.pack("<I", 0) + extra)
    strip = [i for i, t in enumerate(tags) if t[0] == 273][0]
    out[ifd_at + 2 + 12 * strip + 8 : ifd_at + 2 + 12 * strip + 12] = struct.pack("<I", len(out))
    path.write_bytes(bytes(out) + data)


def per_frame_logs(path: Path, ids, t) -> None:
    lines = ["frame_id,t_frame_s,speedometer_mps,imu_yaw_deg,imu_pitch_deg,imu_roll_deg"]
    lines += [f"{f},{ti!r},10.0,0.0,0.0,0.0" for f, ti in zip(ids, t)]
    path.write_text("\n".join(lines) + "\n")


def run_import(src, out, **kw):
    from frames.importer import import_recording

    return import_recording(src, out, quiet=True, **kw)


def v2v(*args):
    return subprocess.run(
        [sys.executable, "-m", "v2vcli", *map(str, args)], cwd=ROOT, capture_output=True, text=True
    )


def test_dng_mosaic_lands_as_recorded_with_its_pattern_and_levels(tmp_path):
    rng = np.random.default_rng(3)
    (tmp_path / "raw").mkdir()
    plane = rng.integers(64, 4096, (H, W)).astype(np.uint16)
    write_dng(tmp_path / "raw" / "f0.dng", plane, "GRBG", black=64, white=4095)
    (tmp_path / "camera.json").write_text(json.dumps(camera(radiance_per_dn=0.5)))
    per_frame_logs(tmp_path / "logs.csv", ["f0"], [T0])
    rep = run_import(
        tmp_path / "raw",
        tmp_path / "ds",
        camera=tmp_path / "camera.json",
        logs=tmp_path / "logs.csv",
    )
    assert rep["imported"] == ["f0"] and not rep["skipped"]
    fr = read_frame(tmp_path / "ds" / "frames" / "f0.exr")
    assert fr.meta.cfa_pattern == "GRBG" and fr.meta.pixel_response == "linear"
    assert fr.meta.black_level_dn == 64 and fr.meta.white_level == (4095 - 64) * 0.5
    expect = (plane.astype(np.float64) - 64) * 0.5  # one plane, not demosaiced
    for c in range(3):
        np.testing.assert_array_equal(fr.rgb[..., c], expect.astype(np.float32))


def test_mosaic_tiff_with_declared_pattern_and_srgb_png_keep_their_values(tmp_path):
    rng = np.random.default_rng(4)
    for name in ("tiff", "png8"):
        (tmp_path / name).mkdir()
    plane = rng.integers(0, 65536, (H, W)).astype(np.uint16)
    assert cv2.imwrite(str(tmp_path / "tiff" / "a.tif"), plane)
    bgr = rng.integers(0, 256, (H, W, 3)).astype(np.uint8)
    assert cv2.imwrite(str(tmp_path / "png8" / "a.png"), bgr)
    per_frame_logs(tmp_path / "logs.csv", ["a"], [T0])
    (tmp_path / "mosaic.json").write_text(json.dumps(camera(cfa_pattern="BGGR", adc_bits=16)))
    (tmp_path / "srgb.json").write_text(json.dumps(camera(pixel_response="srgb")))
    run_import(
        tmp_path / "tiff",
        tmp_path / "m",
        camera=tmp_path / "mosaic.json",
        logs=tmp_path / "logs.csv",
    )
    run_import(
        tmp_path / "png8", tmp_path / "s", camera=tmp_path / "srgb.json", logs=tmp_path / "logs.csv"
    )
    m = read_frame(tmp_path / "m" / "frames" / "a.exr")
    assert m.meta.cfa_pattern == "BGGR" and m.meta.white_level == 65535
    np.testing.assert_array_equal(m.rgb[..., 1], plane.astype(np.float32))
    s = read_frame(tmp_path / "s" / "frames" / "a.exr")
    assert s.meta.pixel_response == "srgb" and s.meta.cfa_pattern == "none"
    assert s.meta.white_level == 255  # an encoded 8-bit value's top code
    np.testing.assert_array_equal(s.rgb, bgr[..., ::-1].astype(np.float32))  # as recorded, RGB
    # The declared mosaic on a colour file: that frame is skipped, with the reason.
    (tmp_path / "png8" / "b.png").write_bytes((tmp_path / "png8" / "a.png").read_bytes())
    per_frame_logs(tmp_path / "logs.csv", ["a", "b"], [T0, T0 + 1])
    with pytest.raises(DatasetError, match="3 colour channels where a BGGR mosaic"):
        run_import(
            tmp_path / "png8",
            tmp_path / "x",
            camera=tmp_path / "mosaic.json",
            logs=tmp_path / "logs.csv",
        )


def test_linear_grey_import_is_the_frame_written_from_its_closed_form(tmp_path):
    """Byte for byte: what import-frames always wrote (header without the pixel-format fields)."""
    import OpenEXR

    from frames.exr import write_frame
    from frames.header import FrameMeta

    (tmp_path / "img").mkdir()
    dn = np.random.default_rng(5).integers(0, 4096, (H, W)).astype(np.uint16)
    cv2.imwrite(str(tmp_path / "img" / "g.png"), dn)
    cam = camera(black_level_dn=10, radiance_per_dn=0.25)
    (tmp_path / "camera.json").write_text(json.dumps(cam))
    per_frame_logs(tmp_path / "logs.csv", ["g"], [0.5])
    p = v2v(
        "import-frames",
        "--images",
        tmp_path / "img",
        "--camera",
        tmp_path / "camera.json",
        "--logs",
        tmp_path / "logs.csv",
        "--out",
        tmp_path / "ds",
        "--quiet",
    )
    assert p.returncode == 0, p.stderr
    meta = FrameMeta(
        frame_id="g",
        t_frame_s=0.5,
        width_px=W,
        height_px=H,
        fx_px=40.0,
        fy_px=40.0,
        cx_px=W / 2,
        cy_px=H / 2,
        shutter_mode="rolling",
        readout_s=0.012,
        line_time_s=0.012 / H,
        line_time_convention="T/H",
        readout_direction="top_to_bottom",
        timestamp_ref="first_row_start",
        exposure_s=0.002,
        provenance='{"imported": true}',
        black_level_dn=10.0,
    )
    grey = ((dn.astype(np.float64) - 10) * 0.25).astype(np.float32)
    # One plane: the file's single channel Y, float (12-bit codes x 0.25 need 12 significant
    # bits, more than a half float holds), PIZ compressed.
    write_frame(tmp_path / "expect.exr", meta, grey, compression="piz")
    got = tmp_path / "ds" / "frames" / "g.exr"
    assert got.read_bytes() == (tmp_path / "expect.exr").read_bytes()
    with OpenEXR.File(str(got)) as f:
        chans = {k: np.array(c.pixels) for k, c in f.channels().items()}
    assert list(chans) == ["Y"] and chans["Y"].dtype == np.float32
    np.testing.assert_array_equal(chans["Y"], grey)
    info = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert info["timestamp_ref"] == {"value": "first_row_start", "from": "default"}


def timed_folder(root: Path, n: int, start: float = T0) -> list[float]:
    """n tiny grey frames with their stamps (CLOCK_FILE) in frame_metadata.csv, 36 fps."""
    (root / "img").mkdir(parents=True)
    t = [start + i / FPS for i in range(n)]
    rows = ["frame_id,t_s,exposure_s,gain"]
    for i, ti in enumerate(t):
        cv2.imwrite(str(root / "img" / f"f{i:05d}.png"), np.full((H, W), i % 200, np.uint8))
        rows.append(f"f{i:05d},{ti!r},0.001,2.0")
    (root / "img" / "frame_metadata.csv").write_text("\n".join(rows) + "\n")
    return t


def test_logs_at_50hz_on_an_offset_clock_and_frames_they_do_not_cover(tmp_path):
    """Speed linear in time and a yaw passing through +-180 deg: linear interpolation is then
    exact, so each frame's value is the closed form at its camera time minus the offset."""
    t_cam = timed_folder(tmp_path, 30)
    offset = 0.3  # camera time = vehicle t_s + offset
    t_veh = np.arange(t_cam[0] - offset - 0.05, t_cam[27] - offset + 0.001, 1 / 50.0)
    drop = (t_veh > t_cam[6] - offset - 0.05) & (t_veh < t_cam[6] - offset + 0.25)
    t_veh = t_veh[~drop]  # a 0.3 s dropout of the log
    speed = lambda tv: 12.0 + 2.0 * (tv - T0)  # noqa: E731
    yaw = lambda tv: 179.0 + 40.0 * (tv - T0)  # noqa: E731  (unwrapped, deg)
    lines = ["t_s,speedometer_mps,imu_yaw_deg,imu_pitch_deg,imu_roll_deg,can_id"]
    lines += [
        f"{tv!r},{speed(tv)!r},{(yaw(tv) + 180) % 360 - 180!r},1.5,-0.5,7" for tv in t_veh.tolist()
    ]
    (tmp_path / "logs.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "camera.json").write_text(json.dumps(camera(gain_e_per_dn=4.0)))
    rep = run_import(
        tmp_path / "img",
        tmp_path / "ds",
        camera=tmp_path / "camera.json",
        logs=tmp_path / "logs.csv",
        logs_offset_s=offset,
    )
    # Which frames the 0.2 s tolerance keeps, worked out here from the samples around each.
    cam_samples = t_veh + offset
    kept, gap, beyond = [], [], []
    for i, t in enumerate(t_cam):
        before, after = cam_samples[cam_samples <= t], cam_samples[cam_samples >= t]
        if not before.size or not after.size:
            beyond.append(f"f{i:05d}")
        elif max(t - before[-1], after[0] - t) > 0.2:
            gap.append(f"f{i:05d}")
        else:
            kept.append(f"f{i:05d}")
    assert len(gap) >= 3 and {"f00028", "f00029"} <= set(beyond)
    assert rep["imported"] == kept and sorted(rep["skipped"]) == sorted(gap + beyond)
    assert all("apart around it" in rep["skipped"][f] for f in gap)
    assert all("no extrapolation" in rep["skipped"][f] for f in beyond)
    from frames.tables import read_logs

    logs = read_logs(tmp_path / "ds" / "logs.csv")
    tv = logs["t_frame_s"] - offset
    np.testing.assert_allclose(logs["speedometer_mps"], speed(tv), atol=1e-6)
    want_yaw = (yaw(tv) + 180) % 360 - 180
    assert np.all(np.abs((logs["imu_yaw_deg"] - want_yaw + 180) % 360 - 180) < 1e-5)
    assert logs["t_frame_s"].tolist() == [t_cam[int(f[1:])] for f in kept]
    meta = read_header(tmp_path / "ds" / "frames" / "f00003.exr")
    assert meta.time_clock == "file metadata" and meta.t_frame_s == t_cam[3]
    assert meta.exposure_s == 0.001 and meta.gain_e_per_dn == 2.0  # 4 e-/DN at gain 1, gain 2
    info = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert info["clocks"]["frames"] == "file metadata"
    assert (
        info["clocks"]["speedometer_mps"].startswith("vehicle clock")
        and "+ 0.3 s" in info["clocks"]["speedometer_mps"]
    )
    assert info["resampling"]["max_gap_s"] == 0.2


def test_stamps_that_mark_mid_exposure(tmp_path):
    """timestamp_ref mean_row_mid: row k starts at t + k lt - ((H - 1) lt + exposure) / 2."""
    timed_folder(tmp_path, 2)
    (tmp_path / "camera.json").write_text(json.dumps(camera(timestamp_ref="mean_row_mid")))
    lines = ["t_s,speedometer_mps", f"{T0 - 1!r},5.0", f"{T0 + 1!r},5.0"]
    (tmp_path / "logs.csv").write_text("\n".join(lines) + "\n")
    rep = run_import(
        tmp_path / "img",
        tmp_path / "ds",
        camera=tmp_path / "camera.json",
        logs=tmp_path / "logs.csv",
        attitude_deg=(0.0, 1.0, 0.0),
        max_gap_s=2.0,
    )
    assert len(rep["imported"]) == 2
    meta = read_header(tmp_path / "ds" / "frames" / "f00000.exr")
    lt = 0.012 / H
    k = np.arange(H)
    np.testing.assert_allclose(meta.row_start_s(), k * lt - ((H - 1) * lt + 0.001) / 2, atol=1e-15)
    info = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert info["timestamp_ref"]["value"] == "mean_row_mid"
    assert info["timestamp_ref"]["from"].endswith("camera.json")
    assert info["clocks"]["imu_pitch_deg"] == "constant (--attitude)"


@pytest.mark.slow
def test_frames_stream_in_constant_memory(tmp_path):
    """Peak traced memory of 240 frames is that of 60: no list of the frames' pixels."""
    import tracemalloc

    peaks = {}
    for n in (60, 240):
        root = tmp_path / f"n{n}"
        timed_folder(root, n)
        lines = ["t_s,speedometer_mps", f"{T0 - 1!r},5.0", f"{T0 + 10!r},5.0"]
        (root / "logs.csv").write_text("\n".join(lines) + "\n")
        (root / "camera.json").write_text(json.dumps(camera()))
        tracemalloc.start()
        rep = run_import(
            root / "img",
            root / "ds",
            camera=root / "camera.json",
            logs=root / "logs.csv",
            attitude_deg=(0, 0, 0),
            max_gap_s=20.0,
        )
        peaks[n] = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert len(rep["imported"]) == n
    frame_bytes = H * W * 3 * 8  # one frame as float64 RGB
    assert peaks[240] - peaks[60] < 40 * frame_bytes, peaks


@pytest.mark.slow
def test_bad_input_is_one_clear_line(tmp_path):
    timed_folder(tmp_path, 3)
    (tmp_path / "camera.json").write_text(json.dumps({"width_px": W, "height_px": H}))
    (tmp_path / "logs.csv").write_text(f"t_s,speedometer_mps\n{T0!r},1\n{T0 + 1!r},1\n")
    # Everything missing about the camera, in one error.
    with pytest.raises(DatasetError) as e:
        run_import(
            tmp_path / "img",
            tmp_path / "o",
            camera=tmp_path / "camera.json",
            logs=tmp_path / "logs.csv",
        )
    for field in ("fx_px", "cy_px", "shutter_mode", "readout_s", "exposure_s"):
        assert f"missing field {field!r}" in str(e.value)
    # No attitude anywhere: one error naming the columns and where they can come from.
    with pytest.raises(DatasetError, match="imu_yaw_deg .*--attitude"):
        run_import(
            tmp_path / "img",
            tmp_path / "o",
            logs=tmp_path / "logs.csv",
            camera_fields={**camera(), "width_px": None},
        )
    # A stamp going backwards: that frame skipped, the others kept, exit status 1.
    side = tmp_path / "img" / "frame_metadata.csv"
    side.write_text(side.read_text().replace(f"{T0 + 2 / FPS!r}", f"{T0 - 5!r}"))
    (tmp_path / "logs.csv").write_text(f"t_s,speedometer_mps\n{T0 - 9!r},1\n{T0 + 1!r},1\n")
    args = ["import", tmp_path / "img", "--out", tmp_path / "ds", "--logs", tmp_path / "logs.csv"]
    args += ["--attitude", "0,0,0", "--max-gap", "20", "--shutter", "global", "--readout-s", "0"]
    args += ["--exposure-s", "0.001", "--camera", tmp_path / "cam2.json", "--quiet"]
    p = v2v(*args)
    assert p.returncode == 2 and "cam2.json: not a readable JSON" in p.stderr
    (tmp_path / "cam2.json").write_text(
        json.dumps({k: v for k, v in camera().items() if "px" in k})
    )
    p = v2v(*args)
    assert p.returncode == 1, p.stderr
    assert "imported 2 frames, skipped 1" in p.stdout
    assert "f00002.png: stamp" in p.stderr and "goes backwards" in p.stderr
    assert "timestamps mark first_row_start (default)" in p.stderr
    # Not a recording; an option of another kind of source: exit 2, one line.
    for args, said in (
        ((tmp_path / "logs.csv",), "not a recording this reads; expected a folder"),
        ((tmp_path / "img", "--video-start", "3"), "video_start_s do(es) not apply to a folder"),
    ):
        p = v2v("import", *args, "--out", tmp_path / "o2", "--quiet")
        assert p.returncode == 2 and said in p.stderr and len(p.stderr.strip().splitlines()) == 1


def test_inspect_lists_the_folder_and_what_import_takes(tmp_path):
    timed_folder(tmp_path, 5)
    (tmp_path / "logs.csv").write_text(
        "t_s,speedometer_mps\n" + "".join(f"{T0 + i / 50!r},3\n" for i in range(20))
    )
    from frames.inspect_cli import format_inspection, inspect_source

    d = inspect_source(tmp_path / "img", logs=tmp_path / "logs.csv")
    images = d["streams"][0]
    assert images["count"] == 5 and images["clock"] == "file metadata"
    # (stamps near 1.7e9 s are float64 to 0.24 us: rates to ~1e-6)
    assert images["rate_hz"] == pytest.approx(FPS, rel=1e-5)
    assert images["max_gap_s"] == pytest.approx(1 / FPS, rel=1e-4)
    assert d["takes"]["images"] == "images" and d["takes"]["speed"] is None
    assert d["logs"]["rate_hz"] == pytest.approx(50.0) and d["logs"]["samples"] == 20
    text = format_inspection(d)
    assert "frame_metadata.csv" in text and "(from --logs" in text
    p = v2v("inspect", tmp_path / "img", "--json")
    assert p.returncode == 0 and json.loads(p.stdout)["streams"][0]["count"] == 5
    assert math.isclose(json.loads(p.stdout)["streams"][0]["rate_hz"], FPS, rel_tol=1e-5)


def test_gnss_reference_with_absolute_times_for_a_timed_source(tmp_path):
    """Ego at 10 m/s, target 20 m ahead at 10 m/s, both heading +x: each frame's truth row is the
    closed form at its camera stamp; a frame after the reference's last sample is left out."""
    t_cam = timed_folder(tmp_path, 6)
    (tmp_path / "camera.json").write_text(json.dumps(camera()))
    (tmp_path / "logs.csv").write_text(f"t_s,speedometer_mps\n{T0 - 1!r},10\n{T0 + 1!r},10\n")
    rows = ["vehicle,t_s,x_m,y_m,speed_mps,heading_deg"]
    for veh, x0 in (("ego", 0.0), ("target", 20.0)):
        rows += [f"{veh},{T0 + dt!r},{x0 + 10 * dt!r},0.5,10,0" for dt in (-0.5, 0.0, 0.1)]
    (tmp_path / "gnss.csv").write_text("\n".join(rows) + "\n")
    geometry = {
        "camera": {"forward_m": 1.5, "left_m": 0.0, "height_m": 1.2},
        "lamps": {"forward_m": -2.0, "left_m": 0.0},
    }
    (tmp_path / "vehicle.json").write_text(json.dumps(geometry))
    rep = run_import(
        tmp_path / "img",
        tmp_path / "ds",
        camera=tmp_path / "camera.json",
        logs=tmp_path / "logs.csv",
        attitude_deg=(0, 0, 0),
        max_gap_s=2.0,
        gnss=tmp_path / "gnss.csv",
        vehicle=tmp_path / "vehicle.json",
    )
    inside = [i for i, t in enumerate(t_cam) if t <= T0 + 0.1]
    assert rep["imported"] == [f"f{i:05d}" for i in inside] and len(inside) == 4
    assert all("outside the reference samples" in r for r in rep["skipped"].values())
    from frames.tables import read_truth

    truth = read_truth(tmp_path / "ds" / "truth.csv")
    dt = truth["t_true_s"] - T0
    assert truth["t_true_s"].tolist() == [t_cam[i] for i in inside]
    np.testing.assert_allclose(truth["ego_x_m"], 10 * dt, atol=1e-6)
    np.testing.assert_allclose(truth["rel_x_m"], (20 - 2.0) - 1.5, atol=1e-6)
    np.testing.assert_allclose(truth["lamp_left_y_m"] - truth["lamp_right_y_m"], 1.0, atol=1e-9)
    info = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert "gnss.csv" in info["clocks"]["reference"]


def test_mutated_dng_files_are_skipped_with_a_reason_never_a_traceback(tmp_path):
    """Truncations and flipped bytes of a valid DNG: each is a frame or a BadFrame."""
    from frames.sources.base import BadFrame, SourceFrame
    from frames.sources.folder import open_folder

    rng = np.random.default_rng(9)
    good = tmp_path / "good.dng"
    write_dng(good, rng.integers(0, 4096, (H, W)).astype(np.uint16), "RGGB", 0, 4095)
    data = good.read_bytes()
    (tmp_path / "m").mkdir()
    for k in range(24):
        b = bytearray(data)
        if k < 8:
            b = b[: int(len(b) * k / 8)]
        else:
            for at in rng.integers(0, 400, 3):  # the header and IFD
                b[at] ^= int(rng.integers(1, 256))
        (tmp_path / "m" / f"x{k:02d}.dng").write_bytes(bytes(b))
    got = list(open_folder(tmp_path / "m").frames())
    assert len(got) == 24 and all(isinstance(g, (SourceFrame, BadFrame)) for g in got)
    bad = [g for g in got if isinstance(g, BadFrame)]
    assert len(bad) >= 8 and all("x" in g.frame_id and g.reason for g in bad)
    assert all(g.pixels.ndim == 2 for g in got if isinstance(g, SourceFrame))
