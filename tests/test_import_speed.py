"""Import speed without losing a bit: one-plane frames as a single Y channel, half floats only
where they hold the values exactly, the signal statistics from the codes equal to those of the
stored values, and a truncated MCAP bag read front to back (real OpenEXR, rosbags, mcap)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from frames.exr import read_frame, read_signal, read_signal_rows, write_frame
from frames.import_pixels import stored_values
from frames.signal_stats import signal_stats
from test_frame_io import _meta  # a complete header of any size

H, W = 40, 56
REPO = Path(__file__).resolve().parents[1]


def _channels(path: Path) -> dict:
    with OpenEXR.File(str(path)) as f:
        return {k: np.array(c.pixels) for k, c in f.channels().items()}, f.header()["compression"]


@pytest.mark.parametrize("pixel_type", ["float", "half"])
def test_one_plane_is_one_y_channel_that_every_reader_gives_back(tmp_path, pixel_type):
    plane = np.random.default_rng(1).integers(0, 255, (H, W)).astype(np.float32)
    plane[7, 9] = 4000.0  # a lamp, so the row-limited read has somewhere to look
    p = tmp_path / "y.exr"
    write_frame(p, _meta(H, W), plane, pixel_type=pixel_type, compression="piz")
    chans, compression = _channels(p)
    assert list(chans) == ["Y"] and compression == OpenEXR.PIZ_COMPRESSION
    assert chans["Y"].dtype == (np.float16 if pixel_type == "half" else np.float32)
    np.testing.assert_array_equal(chans["Y"], plane)  # integers below 2048: exact in half
    f = read_frame(p)
    assert f.rgb.shape == (H, W, 3) and f.rgb.dtype == np.float32
    for c in range(3):
        np.testing.assert_array_equal(f.rgb[..., c], plane)
    np.testing.assert_array_equal(read_signal(p)[1], plane)
    _, sig, stats = read_signal_rows(p, lambda s, m: (5, 10))
    assert stats is not None and stats.row_max[7] == 4000.0
    np.testing.assert_array_equal(sig[5:10], plane[5:10])
    with pytest.raises(ValueError, match="compression 'lzma'"):
        write_frame(tmp_path / "z.exr", _meta(H, W), plane, compression="lzma")


def _exact_in_half(v: np.ndarray) -> bool:
    """Independent of the code: every value survives float16 and none is a flushed subnormal."""
    v = v.astype(np.float32)
    with np.errstate(over="ignore"):
        back = v.astype(np.float16).astype(np.float32)
    normal = (v == 0) | (np.abs(v) >= 2.0**-14)
    return bool(np.array_equal(back, v) and normal.all())


@pytest.mark.parametrize(
    "dtype, black, per_dn, shape",
    [
        (np.uint8, 0.0, 1.0, (H, W)),  # 8-bit codes: exact in half
        (np.uint8, 16.0, 0.5, (H, W)),  # a black level, a power-of-two scale: still exact
        (np.uint8, 3.5, 0.013, (H, W)),  # an arbitrary scale: not exact, float32
        (np.uint8, 0.0, 1.0, (H, W, 3)),  # colour video
        (np.uint16, 10.0, 0.25, (H, W)),  # 12-bit codes x 0.25: 12 significant bits, float32
        (np.uint16, 0.0, 1.0e-6, (H, W)),  # below half's normal range: float32
        (np.uint16, 0.0, 1.0, (6, 5)),  # fewer pixels than a subsample step
    ],
)
def test_stored_values_are_the_closed_form_and_half_only_where_exact(dtype, black, per_dn, shape):
    rng = np.random.default_rng(3)
    top = 255 if dtype == np.uint8 else 4095
    dn = rng.integers(0, top + 1, shape).astype(dtype)
    want = ((dn.astype(np.float64) - black) * per_dn).astype(np.float32)
    stored, stats = stored_values(dn, black, per_dn)
    np.testing.assert_array_equal(stored.astype(np.float32), want)
    assert stored.shape == shape
    assert stored.dtype == (np.float16 if _exact_in_half(want) else np.float32)
    ref = signal_stats(stored if stored.ndim == 2 else stored[..., 0])
    assert (stats.background, stats.noise, stats.step) == (ref.background, ref.noise, ref.step)
    np.testing.assert_array_equal(stats.row_max, ref.row_max)
    np.testing.assert_array_equal(stats.row_nonfinite, ref.row_nonfinite)


def test_float_input_keeps_float32_and_lets_the_writer_compute_the_statistics():
    x = np.linspace(-1.0, 3.0, H * W, dtype=np.float32).reshape(H, W)
    stored, stats = stored_values(x, 0.5, 2.0)
    assert stored.dtype == np.float32 and stats is None
    np.testing.assert_array_equal(stored, ((x.astype(np.float64) - 0.5) * 2.0).astype(np.float32))


# --- A ROS 2 MCAP bag cut short (a recorder killed mid-write): every whole chunk is kept --------


def _mcap_bag(root: Path, n: int = 20) -> tuple[Path, np.ndarray]:
    """n mono16 300 x 400 images at 36 fps written with rosbags' MCAP writer, whose chunks close
    past 1 MiB (about every 5 frames here)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    Image, Header, Time = (
        store.types[t]
        for t in ("sensor_msgs/msg/Image", "std_msgs/msg/Header", "builtin_interfaces/msg/Time")
    )
    px = np.arange(300 * 400, dtype=np.uint16).reshape(300, 400)
    path = root / "rec"
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/cam/image_raw", Image.__msgtype__, typestore=store)
        for i in range(n):
            t_ns = 1_700_000_000_000_000_000 + round(i / 36 * 1e9)
            stamp = Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9)
            data = np.frombuffer((px + i).astype("<u2").tobytes(), np.uint8)
            msg = Image(Header(stamp, "cam"), 300, 400, "mono16", 0, 800, data)
            w.write(conn, t_ns, store.serialize_cdr(msg, conn.msgtype))
    return path, px


def _cut(path: Path, fraction: float) -> Path:
    f = next(path.glob("*.mcap"))
    f.write_bytes(f.read_bytes()[: int(f.stat().st_size * fraction)])
    return f


def test_a_truncated_mcap_bag_keeps_every_whole_chunk_and_says_where_it_stops(tmp_path):
    from frames.errors import DatasetError
    from frames.sources.base import BadFrame, SourceFrame
    from frames.sources.rosbag import open_bag

    path, px = _mcap_bag(tmp_path)
    size = next(path.glob("*.mcap")).stat().st_size
    cut_file = _cut(path, 0.7)
    bag = open_bag(path)
    out = list(bag.frames())
    good = [x for x in out if isinstance(x, SourceFrame)]
    # 70 % of the file holds 14 frames; whole 1 MiB chunks of ~5 frames: 10 of them.
    assert 5 <= len(good) < 0.7 * 20
    for k, x in enumerate(good):
        assert x.frame_id == f"f{k:06d}"
        np.testing.assert_array_equal(x.pixels, px + k)
    (bad,) = [x for x in out if isinstance(x, BadFrame)]
    assert f"after {len(good)} message(s)" in bad.reason
    assert f"{cut_file}: complete records end at byte" in bad.reason
    assert f"of {int(size * 0.7)}" in bad.reason
    assert any("no MCAP footer" in n for n in bag.notes)
    (info,) = [s for s in bag.streams() if s.name == "/cam/image_raw"]
    assert info.count == len(good)
    # Cut before the first channel: nothing to read, the one-line error names the repair.
    _cut(path, 0.001)
    with pytest.raises(DatasetError, match=f"{path}.*mcap recover"):
        open_bag(path)


@pytest.mark.slow
def test_import_of_a_truncated_mcap_bag_keeps_its_frames_in_one_clear_line(tmp_path):
    path, _ = _mcap_bag(tmp_path)
    _cut(path, 0.7)
    cam = {"fx_px": 500.0, "fy_px": 500.0, "cx_px": 200.0, "cy_px": 150.0}
    cam.update(shutter_mode="rolling", readout_s=0.02, exposure_s=0.002)
    (tmp_path / "camera.json").write_text(json.dumps(cam))
    t0 = 1_700_000_000.0 - 0.02  # speed at 50 Hz around the frames' header stamps
    rows = [f"{t0 + j / 50!r},15.0" for j in range(40)]
    (tmp_path / "speed.csv").write_text("t_s,speedometer_mps\n" + "\n".join(rows) + "\n")
    p = subprocess.run(
        [sys.executable, "-m", "v2vcli", "import", str(path), "--out", str(tmp_path / "ds")]
        + ["--camera", str(tmp_path / "camera.json"), "--logs", str(tmp_path / "speed.csv")]
        + ["--attitude", "0,0,0", "--quiet"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert p.returncode == 1, p.stderr  # some skipped: the end of the bag
    assert "Traceback" not in p.stderr + p.stdout
    said = [ln for ln in (p.stdout + p.stderr).splitlines() if "complete records end" in ln]
    assert len(said) == 1, p.stdout + p.stderr
    info = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert info["import"]["imported"] >= 5
    chans, _ = _channels(tmp_path / "ds" / "frames" / "f000000.exr")
    assert list(chans) == ["Y"]


@pytest.mark.slow
def test_the_import_bench_measures_every_source_kind():
    """`v2v bench --only import` at a tiny size: every kind imports every frame, none skipped."""
    from bench.importing import KINDS, bench_import, summary_lines

    res = bench_import(3, 64, 48)
    assert set(res["kinds"]) == set(KINDS)
    for kind, r in res["kinds"].items():
        assert "skipped" not in r, (kind, r)
        assert r["frames"] == 3 and r["skipped_frames"] == 0, (kind, r)
        assert r["frames_per_s"] > 0 and r["cpu_ms_per_frame"] > 0
    assert len(summary_lines(res)) == len(KINDS)
