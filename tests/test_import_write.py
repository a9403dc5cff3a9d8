"""The import's write path: a video's frames as PXR24 at zlib level 1 (frames.import_writer),
the level set per write and put back (frames.exr_settings), frames written two at a time in
frame order. Real OpenEXR and PyAV; expected pixels are the codes written into the video here.
"""

from __future__ import annotations

import hashlib
import json
import threading
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from frames.exr import read_frame, write_frame
from frames.importer import import_recording
from test_frame_io import _meta  # a complete header of any size

H, W = 32, 48


def _smooth_rgb() -> np.ndarray:
    """(H, W, 3) half: 8-bit codes of a gradient with a little noise (compresses, not to nothing)."""
    y, x = np.mgrid[0:H, 0:W]
    noise = np.random.default_rng(5).integers(0, 3, (H, W, 3))
    return (((x + 2 * y)[..., None] + noise) % 256).astype(np.float16)


def _bytes(path: Path) -> bytes:
    return Path(path).read_bytes()


def _compression(path: Path):
    with OpenEXR.File(str(path), header_only=True) as f:
        return f.header()["compression"]


def test_zip_level_changes_the_bytes_never_the_pixels_and_is_put_back(tmp_path):
    rgb = _smooth_rgb()
    write_frame(tmp_path / "a.exr", _meta(H, W), rgb, pixel_type="half")
    write_frame(tmp_path / "b.exr", _meta(H, W), rgb, pixel_type="half", zip_level=1)
    write_frame(tmp_path / "c.exr", _meta(H, W), rgb, pixel_type="half")
    write_frame(
        tmp_path / "d.exr", _meta(H, W), rgb, pixel_type="half", compression="pxr24", zip_level=1
    )
    assert _bytes(tmp_path / "a.exr") != _bytes(tmp_path / "b.exr")  # another deflate level
    assert _bytes(tmp_path / "a.exr") == _bytes(tmp_path / "c.exr")  # the default put back
    assert _compression(tmp_path / "d.exr") == OpenEXR.PXR24_COMPRESSION
    for name in "abcd":
        np.testing.assert_array_equal(read_frame(tmp_path / f"{name}.exr").rgb, rgb)
    with pytest.raises(ValueError, match="pxr24"):
        write_frame(tmp_path / "e.exr", _meta(H, W), rgb, pixel_type="float", compression="pxr24")
    with pytest.raises(ValueError, match="zip level 12"):
        write_frame(tmp_path / "e.exr", _meta(H, W), rgb, pixel_type="half", zip_level=12)
    assert not (tmp_path / "e.exr").exists()


def _sums_by_level(root: Path) -> dict:
    """zip level (None: the default, 1) -> sha256 of the smooth frame written at it."""
    return {level: _child_writes(str(root / f"ref{level}.exr"), level) for level in (None, 1)}


def test_writers_at_different_levels_at_once_each_get_their_own_bytes(tmp_path):
    rgb, want = _smooth_rgb(), _sums_by_level(tmp_path)
    assert want[None] != want[1]
    errors = []

    def writer(k: int, level):
        try:
            for i in range(6):
                p = tmp_path / f"t{k}-{i}.exr"
                write_frame(p, _meta(H, W), rgb, pixel_type="half", zip_level=level)
                if hashlib.sha256(_bytes(p)).hexdigest() != want[level]:
                    errors.append(f"{p.name} written at level {level} has other bytes")
        except Exception as e:  # a failure in a thread must fail the test
            errors.append(repr(e))

    threads = [threading.Thread(target=writer, args=(k, (None, 1)[k % 2])) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []


def _lossless_video(path: Path, frames: list[np.ndarray]) -> Path:
    """An 8-bit RGB H.264 stream stored losslessly (libx264rgb, qp 0), 36 fps."""
    import av

    with av.open(str(path), "w") as out:
        s = out.add_stream("libx264rgb", rate=36, options={"qp": "0"})
        s.width, s.height, s.pix_fmt = W, H, "rgb24"
        for img in frames:
            out.mux(s.encode(av.VideoFrame.from_ndarray(img, "rgb24")))
        out.mux(s.encode())
    return path


def test_a_video_imports_as_its_codes_in_frame_order_and_the_same_bytes_twice(tmp_path):
    rng = np.random.default_rng(11)
    codes = [rng.integers(0, 256, (H, W, 3)).astype(np.uint8) for _ in range(5)]
    video = _lossless_video(tmp_path / "drive.mp4", codes)
    camera = tmp_path / "camera.json"
    camera.write_text(
        json.dumps(
            {"fx_px": 50.0, "fy_px": 50.0, "cx_px": W / 2, "cy_px": H / 2,
             "shutter_mode": "global", "readout_s": 0.0, "exposure_s": 0.002}
        )
    )  # fmt: skip
    sums = []
    for run in ("a", "b"):
        out = tmp_path / run
        rep = import_recording(
            video, out, camera=camera, attitude_deg=(0, 0, 0), quiet=True,
            source_options={"video_start_s": 100.0},
            logs=_speed_log(tmp_path),
        )  # fmt: skip
        assert rep["imported"] == [f"f{i:06d}" for i in range(5)] and not rep["skipped"]
        with open(out / "logs.csv") as f:
            t = [float(r.split(",")[1]) for r in f.read().splitlines()[1:]]
        np.testing.assert_allclose(t, 100.0 + np.arange(5) / 36, atol=1e-9)  # PTS order
        for i, fid in enumerate(rep["imported"]):
            fr = read_frame(out / "frames" / f"{fid}.exr")
            np.testing.assert_array_equal(fr.rgb, codes[i].astype(np.float32))  # code x 1, + 0
            assert fr.meta.pixel_response == "srgb"
            assert _compression(out / "frames" / f"{fid}.exr") == OpenEXR.PXR24_COMPRESSION
        sums.append((out / "checksums.sha256").read_text())
    assert sums[0] == sums[1]


def _speed_log(root: Path) -> Path:
    p = root / "speed.csv"
    p.write_text("t_s,speedometer_mps\n" + "".join(f"{99 + k / 10!r},5.0\n" for k in range(40)))
    return p


def _child_writes(path: str, level) -> str:
    write_frame(Path(path), _meta(H, W), _smooth_rgb(), pixel_type="half", zip_level=level)
    return hashlib.sha256(_bytes(Path(path))).hexdigest()


def test_a_forked_child_writes_the_bytes_of_the_level_it_asks_for(tmp_path):
    import multiprocessing

    want = _sums_by_level(tmp_path)
    with multiprocessing.get_context("fork").Pool(1) as pool:
        got = {
            lv: pool.apply(_child_writes, (str(tmp_path / f"c{lv}.exr"), lv)) for lv in (1, None)
        }
    assert got == want
