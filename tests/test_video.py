"""Video files as a Source (frames/sources/video.py) and the video export (video_export.py).

The videos read here are written directly with PyAV in the test (not through the exporter), and
the expected frame times and pixels are closed forms of what was written: PTS x time base,
MKV's 1 ms rounding, a marker square at a known column in each frame.
"""

from __future__ import annotations

import json
import os
import shutil
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from frames.errors import DatasetError
from frames.sources.base import CLOCK_PTS, BadFrame, SourceFrame
from frames.sources.video import CLOCK_PTS_STARTED, open_video

av = pytest.importorskip("av")

W, H = 64, 48
FUZZ = settings(
    max_examples=int(os.environ.get("V2V_FUZZ_EXAMPLES", 25)),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


def marker_image(i: int, rng=None) -> np.ndarray:
    """(H, W, 3) uint8: dark grey, a white 6 x 6 square whose left edge is at column 4 i (mod)."""
    img = np.full((H, W, 3), 40, np.uint8)
    if rng is not None:  # texture, so that the encoded frames are not tiny
        img += rng.integers(0, 60, (H, W, 3), dtype=np.uint8)
    x = (4 * i) % (W - 6)
    img[20:26, x : x + 6] = 255
    return img


def marker_column(rgb: np.ndarray) -> int:
    """Left edge of the marker square in a decoded frame (columns whose rows 21-24 are bright)."""
    return int(np.nonzero(rgb[21:25, :, 1].mean(axis=0) > 200)[0][0])


def write_video(path, times_s, *, codec="libx264", pix_fmt="yuv420p", tb=Fraction(1, 90000),
                options=None, container_options=None, images=None, rate=36):  # fmt: skip
    """Write frames with PTS = round(t / tb) (rgb24 or grey input as the images say)."""
    images = images if images is not None else [marker_image(i) for i in range(len(times_s))]
    with av.open(str(path), "w", options=container_options or {}) as c:
        s = c.add_stream(codec, rate=rate, options=options or {})
        s.width, s.height, s.pix_fmt = W, H, pix_fmt
        s.time_base = s.codec_context.time_base = tb
        for t, img in zip(times_s, images):
            fmt = "rgb24" if img.ndim == 3 else ("gray16le" if img.dtype == np.uint16 else "gray")
            f = av.VideoFrame.from_ndarray(img, format=fmt)
            f.pts, f.time_base = round(t / tb), tb
            for p in s.encode(f):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return Path(path)


def read_all(path, **kw):
    src = open_video(path, **kw)
    items = list(src.frames())
    good = [f for f in items if isinstance(f, SourceFrame)]
    return src, good, [f for f in items if isinstance(f, BadFrame)]


def test_constant_rate_mp4_with_b_frames_in_presentation_order(tmp_path):
    n = 12
    path = write_video(tmp_path / "cfr.mp4", [i / 36 for i in range(n)], options={"bf": "3"})
    src, good, bad = read_all(path)
    assert not bad and len(good) == n
    # B-frames are stored out of order; the frames must come out in presentation order.
    assert [marker_column(f.pixels) for f in good] == [(4 * i) % (W - 6) for i in range(n)]
    # PTS = round(i / 36 x 90000) = 2500 i ticks of 1/90000 s: exactly i / 36 s.
    assert [f.t_s for f in good] == pytest.approx([i / 36 for i in range(n)], abs=1e-12)
    assert {f.clock for f in good} == {CLOCK_PTS}
    assert {(f.layout, f.pixels.dtype.name, f.response) for f in good} == {("rgb", "uint8", "srgb")}
    assert any("relative to PTS 0" in note for note in src.notes)
    (info,) = src.streams()
    assert (info.type, info.encoding, info.count, info.clock) == ("h264", "yuv420p", n, CLOCK_PTS)
    assert info.rate_hz == pytest.approx(36, rel=1e-9)
    assert info.max_gap_s == pytest.approx(1 / 36)
    assert any(note.startswith("constant frame rate 36 fps") for note in info.notes)
    info = src.camera_info()  # (x264's default crf 23, written into the stream)
    assert (info["width_px"], info["height_px"], info["codec"]) == (W, H, "h264:23")
    with pytest.raises(DatasetError, match="no signal streams"):
        src.signal("speed")
    # --video-start: the camera-clock time of PTS 0, on its own named clock.
    _, started, _ = read_all(path, video_start_s=1000.0)
    assert [f.t_s for f in started] == pytest.approx([1000 + i / 36 for i in range(n)])
    assert {f.clock for f in started} == {CLOCK_PTS_STARTED}


def test_vfr_mkv_reports_its_1ms_rounding(tmp_path):
    times = [0.0, 1 / 30, 2 / 30, 0.1, 0.25, 0.25 + 1 / 30]  # a 150 ms gap: variable rate
    path = write_video(tmp_path / "vfr.mkv", times)
    src, good, bad = read_all(path)
    assert not bad
    # Matroska keeps 1 ms ticks: each time comes back rounded to the ms, no finer.
    assert [f.t_s for f in good] == pytest.approx(
        [round(t * 1000) / 1000 for t in times], abs=1e-12
    )
    assert [marker_column(f.pixels) for f in good] == [4 * i for i in range(len(times))]
    (info,) = src.streams()
    assert any("1 ms" in note for note in info.notes), info.notes
    assert any(note.startswith("variable frame rate") for note in info.notes), info.notes
    assert info.max_gap_s == pytest.approx(0.15, abs=1e-12)


def test_grey_ramp_decodes_to_its_values(tmp_path):
    ramp8 = np.tile(np.linspace(16, 235, W).round().astype(np.uint8), (H, 1))  # limited range
    path = write_video(tmp_path / "ramp.mp4", [0, 1 / 36], pix_fmt="gray", images=[ramp8] * 2,
                       options={"crf": "4"})  # fmt: skip
    _, good, bad = read_all(path)
    assert not bad and len(good) == 2
    f = good[0]
    # FFmpeg's H.264 decoder gives a monochrome stream as 4:2:0 with neutral chroma: RGB, R = G = B.
    assert (f.layout, f.pixels.shape, f.pixels.dtype.name) == ("rgb", (H, W, 3), "uint8")
    assert f.response == "srgb"  # 8-bit consumer video: declared sRGB-like
    # The stored luma is video range (Y 16..235 is black..white), RGB full range.
    expected = (ramp8.astype(float) - 16) * 255 / 219
    assert np.abs(f.pixels - expected[..., None]).max() <= 2.5  # H.264 at crf 4, rounding
    # 16-bit grey (FFV1, lossless) stays 16-bit and exact; its response is not guessed.
    ramp16 = np.tile(np.linspace(0, 65535, W).round().astype(np.uint16), (H, 1))
    path = write_video(tmp_path / "ramp16.mkv", [0], codec="ffv1", pix_fmt="gray16le",
                       images=[ramp16])  # fmt: skip
    _, (g,), _ = read_all(path)
    assert (g.layout, g.pixels.dtype.name, g.response) == ("grey", "uint16", "unknown")
    np.testing.assert_array_equal(g.pixels, ramp16)


def test_10_bit_video_comes_in_as_16_bit(tmp_path):
    path = write_video(tmp_path / "deep.mkv", [0, 1 / 36], pix_fmt="yuv420p10le")
    _, good, bad = read_all(path)
    assert not bad and len(good) == 2
    f = good[0]
    assert (f.layout, f.pixels.dtype.name, f.response) == ("rgb", "uint16", "unknown")
    # 8-bit 40 -> 10-bit video range -> RGB 16 bit: about 40 x 257 (swscale's expansion).
    assert np.median(f.pixels) == pytest.approx(40 * 257, rel=0.02)


def _textured(n):
    rng = np.random.default_rng(7)
    return [marker_image(i, rng) for i in range(n)]


@pytest.mark.parametrize("name,opts", [("cut.mkv", {}), ("cut.mp4", {"movflags": "faststart"})])
def test_truncated_file_keeps_the_good_frames(tmp_path, name, opts):
    n = 30
    full = write_video(tmp_path / f"full-{name}", [i / 36 for i in range(n)], images=_textured(n),
                       container_options=opts, options={"bf": "0"})  # fmt: skip
    data = full.read_bytes()
    cut = tmp_path / name
    cut.write_bytes(data[: len(data) * 6 // 10])
    _, good, bad = read_all(cut)
    assert 0 < len(good) < n
    # Every frame that did decode is the one written at that time, in order.
    for f in good:
        i = round(f.t_s * 36)
        assert marker_column(f.pixels) == (4 * i) % (W - 6)
    assert bad and "truncated" in bad[-1].reason, [b.reason for b in bad]


def test_mp4_cut_before_its_index_is_one_clear_error(tmp_path):
    full = write_video(tmp_path / "full.mp4", [i / 36 for i in range(10)])
    cut = tmp_path / "cut.mp4"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])  # the moov box is at the end
    with pytest.raises(DatasetError, match="cut.mp4.*truncated"):
        open_video(cut)
    with pytest.raises(DatasetError, match="not a readable video"):
        open_video(tmp_path / "missing.mkv")


def _mutate(data: bytes, draw) -> bytes:
    b = bytearray(data)
    for _ in range(draw(st.integers(1, 8))):
        kind = draw(st.sampled_from(["flip", "set", "cut", "insert"]))
        i = draw(st.integers(0, len(b) - 1))
        if kind == "flip":
            b[i] ^= 1 << draw(st.integers(0, 7))
        elif kind == "set":
            b[i] = draw(st.integers(0, 255))
        elif kind == "cut":
            del b[max(i, 1) :]
        else:
            b[i:i] = draw(st.binary(min_size=1, max_size=16))
    return bytes(b)


@pytest.fixture(scope="module")
def small_videos(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzzsrc")
    return {
        ext: write_video(d / f"v.{ext}", [i / 36 for i in range(6)]).read_bytes()
        for ext in ("mkv", "mp4")
    }


@FUZZ
@given(data=st.data())
def test_mutated_videos_never_raise_anything_else(tmp_path, small_videos, data):
    ext = data.draw(st.sampled_from(sorted(small_videos)))
    path = tmp_path / f"fuzz.{ext}"
    path.write_bytes(_mutate(small_videos[ext], data.draw))
    try:
        src = open_video(path)
    except DatasetError as e:
        assert "fuzz" in str(e)  # names the file
        return
    src.streams()
    try:
        src.camera_info()  # (x264's settings read from a damaged start: none, no traceback)
    except DatasetError as e:
        assert "fuzz" in str(e)
    for item in src.frames():
        assert isinstance(item, (SourceFrame, BadFrame))
        if isinstance(item, SourceFrame):
            assert item.pixels.shape[:2] and np.isfinite(item.t_s)


# --- Round trips: a tiny render -> export_video -> open_video (slow: renders the dataset) ---


@pytest.fixture(scope="module")
def rendered():
    from _datasets import reference

    return reference()  # the small preset, 2 tracks x 4 frames, 360 x 240, times restart at 0


def _originals(root):
    from frames.dataset import open_dataset
    from frames.exr import read_frame

    ds = open_dataset(root)
    return {fid: read_frame(p) for fid, p in ds.frame_paths.items()}


@pytest.mark.slow
@pytest.mark.parametrize("codec,bits", [("ffv1", 16), ("h264rgb", 8)])
def test_lossless_export_round_trip(tmp_path, rendered, codec, bits):
    from frames.camera_desc import load_camera
    from frames.sources.video_export import export_video, from_codes

    out = tmp_path / ("v.mkv" if codec == "ffv1" else "v.mp4")
    summary = export_video(rendered, out, codec)
    orig = _originals(rendered)
    assert summary["written"] == len(orig) and not summary["skipped"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([out.name, out.name + ".json"])
    src, good, bad = read_all(out)
    assert not bad and [f.frame_id for f in good] == list(orig)  # ids back from the sidecar
    white = summary["white_radiance"]
    # The largest radiance of all frames is full code (the default white).
    assert white == max(float(f.rgb.max()) for f in orig.values())
    for f in good:
        o = orig[f.frame_id]
        assert f.t_s == o.meta.t_frame_s  # exact: the sidecar's times
        assert f.pixels.dtype == (np.uint16 if bits == 16 else np.uint8)
        # Linear codes: the only loss is rounding to the code step white / (2^bits - 1).
        err = np.abs(from_codes(f.pixels, src.sidecar) - o.rgb).max()
        assert err <= 0.5 * white / (2**bits - 1) * (1 + 1e-9)
    # The sidecar's camera is a valid camera.json (frames.importer reads it).
    cam_json = tmp_path / "camera.json"
    cam_json.write_text(json.dumps(src.sidecar["camera"]))
    cam = load_camera(cam_json)
    assert cam["radiance_per_dn"] == pytest.approx(white / (2**bits - 1))
    assert src.camera_info()["fx_px"] == next(iter(orig.values())).meta.fx_px


@pytest.mark.slow
def test_video_without_sidecar_reads_on_its_pts(tmp_path, rendered):
    from frames.sources.video_export import export_video

    out = tmp_path / "v.mkv"
    export_video(rendered, out, "ffv1", track_gap_s=0.5)
    bare = tmp_path / "bare" / "v.mkv"
    bare.parent.mkdir()
    shutil.copy(out, bare)
    src, good, bad = read_all(bare)
    orig = _originals(rendered)
    # Track 1 restarts at t = 0: it is placed 0.5 s after track 0's last frame; MKV: 1 ms ticks.
    t0 = [o.meta.t_frame_s for o in orig.values() if o.meta.track == 0]
    t1 = [o.meta.t_frame_s for o in orig.values() if o.meta.track == 1]
    expected = t0 + [t0[-1] + 0.5 + t for t in t1]
    assert [f.t_s for f in good] == pytest.approx(
        [round(t * 1e3) / 1e3 for t in expected], abs=1e-12
    )
    assert [f.frame_id for f in good] == [f"f{i:06d}" for i in range(len(orig))]
    assert {f.response for f in good} == {"unknown"}  # 16-bit without a sidecar: not guessed
    (info,) = src.streams()
    assert info.max_gap_s == pytest.approx(0.5, abs=1e-3)
    assert any("variable frame rate" in n for n in info.notes)
    # A sidecar beside a different file (another encode of the same frames) is not trusted.
    export_video(rendered, tmp_path / "other.mkv", "ffv1", bits=8)
    shutil.copy(tmp_path / "other.mkv.json", bare.parent / "v.mkv.json")
    stale = open_video(bare)
    assert stale.sidecar is None and any("describes another file" in n for n in stale.notes)


@pytest.mark.slow
def test_lossy_h264_centroid_cost(tmp_path, rendered):
    """8-bit sRGB H.264 (crf 18, 4:2:0): the lamp centroids move by a measured fraction of a
    pixel (docs/recordings-video.md states it)."""
    from estimate.detect import detect_lamps
    from frames.sources.video_export import export_video, from_codes

    out = tmp_path / "v.mp4"
    summary = export_video(rendered, out, "h264")
    assert (summary["response"], summary["bits"]) == ("srgb", 8)
    src, good, bad = read_all(out)
    orig = _originals(rendered)
    assert not bad and len(good) == len(orig)
    shifts = []
    for f in good:
        a = detect_lamps(orig[f.frame_id].signal)
        b = detect_lamps(from_codes(f.pixels, src.sidecar)[..., 0])
        assert a.usable and b.usable, (a.reason, b.reason)
        for la, lb in ((a.left, b.left), (a.right, b.right)):
            shifts.append(float(np.hypot(la.u - lb.u, la.v - lb.v)))
    print(f"lossy H.264 centroid shift: mean {np.mean(shifts):.3f} px, max {np.max(shifts):.3f} px")
    assert np.max(shifts) < 0.25  # measured 0.048 mean, 0.076 max at 360 x 240


@pytest.mark.slow
def test_export_bad_options_leave_nothing(tmp_path, rendered):
    from frames.sources.video_export import export_video

    out = tmp_path / "v.mp4"
    with pytest.raises(DatasetError, match="--codec 'vp9'"):
        export_video(rendered, out, "vp9")
    with pytest.raises(DatasetError, match="--bits 16"):
        export_video(rendered, out, "h264", bits=16)
    with pytest.raises(DatasetError, match="could not write"):
        export_video(rendered, out, "h264", pix_fmt="no-such-format")
    assert list(tmp_path.iterdir()) == []  # no video, no sidecar, no temporary file


@pytest.mark.slow
def test_export_skips_and_lists_an_unreadable_frame(tmp_path, rendered):
    from _datasets import copy_dataset, final_frames
    from frames.sources.video_export import export_video

    ds = copy_dataset(rendered, tmp_path / "ds")
    victim = final_frames(ds)[2]
    victim.write_bytes(victim.read_bytes()[:-4000])  # cut inside its pixel data
    out = tmp_path / "v.mkv"
    summary = export_video(ds, out, "ffv1", bits=8)
    assert [fid for fid, _ in summary["skipped"]] == [victim.stem]
    side = json.loads((tmp_path / "v.mkv.json").read_text())
    assert [r["frame_id"] for r in side["skipped"]] == [victim.stem]
    src, good, bad = read_all(out)
    assert len(good) == len(final_frames(ds)) - 1 and victim.stem not in {f.frame_id for f in good}
    # A damaged sidecar is one clear error naming it (not silently ignored).
    (tmp_path / "v.mkv.json").write_text('{"schema": "v2v-video/1", "frames": 3}')
    with pytest.raises(DatasetError, match=r"v\.mkv\.json: expected a v2v-video/1 sidecar"):
        open_video(out)


@pytest.mark.parametrize(
    "codec, pix_fmt, options, declared",
    [
        ("libx264", "yuv420p", {"crf": "18"}, "h264:18"),  # a video: I, P and B frames
        ("libx264", "yuv420p", {"crf": "23", "g": "1"}, "h264i:23"),  # every frame intra
        ("libx264", "yuv420p", {"crf": "20.5"}, "h264:20.5"),
        ("libx264rgb", "rgb24", {"qp": "0"}, None),  # lossless: no codec noise to declare
        ("libx264", "yuv420p", {"qp": "20"}, None),  # constant QP: not the CRF model's setting
        ("ffv1", "yuv420p", {}, None),  # another encoder: says nothing
    ],
)
def test_an_x264_stream_names_its_codec_setting(tmp_path, codec, pix_fmt, options, declared):
    # x264 writes its options into the stream it encodes; the source declares the codec from
    # them (camera.json overrides), and nothing where they say none.
    name = "v.mkv" if codec == "ffv1" else "v.mp4"
    path = write_video(tmp_path / name, [i / 36 for i in range(4)], codec=codec,
                       pix_fmt=pix_fmt, options=options)  # fmt: skip
    info = open_video(path).camera_info()
    assert info.get("codec") == declared, info
    if declared:
        assert "x264 settings" in info["source"] and str(path) in info["source"]
