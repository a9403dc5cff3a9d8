"""Frame files: the half conversion, the v2 header (row starts, radiance unit), v1 frames,
byte-identical renders with the writer thread, and an ordinary EXR tool reading the file."""

from __future__ import annotations

import dataclasses
import shutil
import subprocess

import numpy as np
import pytest

from frames.errors import DatasetError
from frames.exr import HALF_MIN_NORMAL, read_frame, read_header, to_half, write_frame
from frames.header import RADIANCE_UNIT, FrameMeta


def _values() -> np.ndarray:
    """Every kind of float32 a frame can hold: subnormal-half range, both sides of the smallest
    normal, rounding ties, the overflow edge (65504 is the largest half, 65520 rounds to inf)."""
    rng = np.random.default_rng(3)
    special = np.array(
        [
            0.0,
            -0.0,
            1.0,
            -1.0,
            HALF_MIN_NORMAL,
            -HALF_MIN_NORMAL,
            np.nextafter(np.float32(HALF_MIN_NORMAL), 0),
            2.0**-24,
            3e-8,
            65504.0,
            65519.99,
            65520.0,
            1e6,
            -1e6,
            np.inf,
            -np.inf,
            1.0 + 2.0**-11,
        ],
        np.float32,
    )
    return np.concatenate(
        [
            special,
            rng.lognormal(-9, 4, 20000).astype(np.float32),
            -rng.lognormal(-9, 4, 2000).astype(np.float32),
            rng.uniform(0, 10, 2000).astype(np.float32),
        ]
    )


def test_to_half_is_ieee_rounding_with_subnormals_flushed():
    x = _values()
    got = to_half(x)
    with np.errstate(over="ignore"):
        want = x.astype(np.float16)  # numpy's IEEE round-to-nearest-even
    want[np.abs(x) < HALF_MIN_NORMAL] = 0.0
    np.testing.assert_array_equal(got.view(np.uint16), want.view(np.uint16))
    assert got.view(np.uint16)[1] == 0  # -0.0 below the normal range: +0


def test_dr_jit_half_conversion_is_bit_identical_to_numpy():
    from render.renderer import half_pixels

    x = np.concatenate([_values(), [np.nan]]).astype(np.float32).reshape(-1, 1)
    got, want = half_pixels(x), to_half(x)
    assert got.shape == x.shape and got.dtype == np.float16
    assert np.isnan(got[-1, 0])
    np.testing.assert_array_equal(got[:-1].view(np.uint16), want[:-1].view(np.uint16))


def _meta(h=24, w=32, **kw) -> FrameMeta:
    base = dict(
        frame_id="t000_f00000",
        t_frame_s=0.25,
        width_px=w,
        height_px=h,
        fx_px=40.0,
        fy_px=40.0,
        cx_px=w / 2,
        cy_px=h / 2,
        shutter_mode="rolling",
        readout_s=0.01,
        line_time_s=0.01 / h,
        line_time_convention="T/H",
        readout_direction="top_to_bottom",
        timestamp_ref="first_row_start",
        exposure_s=0.001,
        focal_mm=35.0,
        sensor_width_mm=36.0,
        sensor_height_mm=24.0,
    )
    return FrameMeta(**{**base, **kw})


def test_v2_header_carries_row_starts_and_radiance_unit(tmp_path):
    meta = _meta()
    rgb = np.random.default_rng(0).uniform(0, 2, (24, 32, 3)).astype(np.float32)
    starts = np.arange(24) * 0.01 / 24 + 1e-4
    p = tmp_path / "f.exr"
    write_frame(p, meta, rgb, pixel_type="half", rendered_row_start_s=starts)
    fr = read_frame(p)
    assert fr.meta.radiance_unit == RADIANCE_UNIT == "W m^-2 sr^-1"
    assert read_header(p) == meta
    np.testing.assert_allclose(fr.rendered_row_start_s, starts, rtol=1e-7)  # float32 vector
    np.testing.assert_array_equal(fr.rgb, rgb.astype(np.float16).astype(np.float32))
    assert "row_start_s" not in fr.layers
    with pytest.raises(ValueError, match=r"rendered_row_start_s shape \(23,\), expected \(24,\)"):
        write_frame(tmp_path / "g.exr", meta, rgb, rendered_row_start_s=starts[:-1])
    if shutil.which("exrheader"):  # Debian's openexr: an ordinary EXR tool
        out = subprocess.run(
            ["exrheader", str(p)], capture_output=True, text=True, check=True
        ).stdout
        assert "rendered_row_start_s (type floatvector)" in out
        assert 'radiance_unit (type string): "W m^-2 sr^-1"' in out


def test_pixel_format_fields_round_trip_and_stay_out_of_default_headers(tmp_path):
    """A mosaic's pattern, the declared response and the stamps' clock survive a write and a
    read; a frame at the defaults carries none of them (frames written before keep their bytes);
    a value outside the vocabulary is refused naming the attribute."""
    rgb = np.ones((24, 32, 3), np.float32)
    plain, marked = tmp_path / "plain.exr", tmp_path / "marked.exr"
    write_frame(plain, _meta(), rgb)
    assert not {"cfa_pattern", "pixel_response", "time_clock"} & set(read_raw_header(plain))
    meta = dataclasses.replace(
        _meta(), cfa_pattern="GRBG", pixel_response="gamma:2.2", time_clock="bag receive time"
    )
    write_frame(marked, meta, rgb)
    assert read_header(marked) == meta
    for field, bad in (("cfa_pattern", "RGBG"), ("pixel_response", "gamma:-1")):
        p = tmp_path / f"bad_{field}.exr"
        write_frame(p, dataclasses.replace(_meta(), **{field: bad}), rgb)
        with pytest.raises(DatasetError, match=rf"bad_{field}.exr: header attribute '{field}'"):
            read_header(p)


def read_raw_header(path) -> dict:
    import OpenEXR

    with OpenEXR.File(str(path), header_only=True) as f:
        return dict(f.header())


def _write_raw(path, header: dict, channels: dict) -> None:
    import OpenEXR

    with OpenEXR.File(
        {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, **header}, channels
    ) as f:
        f.write(str(path))


def _v1_header(meta: FrameMeta) -> dict:
    """A v2v-frame/1 header as that version wrote it (no radiance_unit attribute)."""
    h = {"v2v_schema": "v2v-frame/1"}
    for f in dataclasses.fields(meta):
        v = getattr(meta, f.name)
        if f.name not in ("width_px", "height_px", "radiance_unit"):
            h[f.name] = np.array([v], np.float64) if isinstance(v, float) else v
    return h


def test_v1_frames_still_read_and_unknown_schemas_are_refused(tmp_path):
    meta = _meta()
    rgb = np.random.default_rng(1).uniform(0, 2, (24, 32, 3)).astype(np.float32)
    starts = (np.arange(24) * 0.01 / 24).astype(np.float32)
    p = tmp_path / "v1.exr"
    _write_raw(
        p,
        _v1_header(meta),
        {
            "RGB": rgb,
            "row_start_s": np.repeat(starts[:, None], 32, 1),
            "lamp_mask": np.zeros((24, 32), np.float16),
        },
    )
    fr = read_frame(p)
    assert fr.meta == meta and fr.meta.radiance_unit == "W m^-2 sr^-1"
    np.testing.assert_array_equal(fr.rendered_row_start_s, starts)
    np.testing.assert_array_equal(fr.rgb, rgb)
    q = tmp_path / "v9.exr"
    _write_raw(q, {**_v1_header(meta), "v2v_schema": "v2v-frame/9"}, {"RGB": rgb})
    for reader in (read_frame, read_header):
        with pytest.raises(
            DatasetError,
            match=rf"{q}: frame schema 'v2v-frame/9': this version "
            r"reads v2v-frame/1, v2v-frame/2",
        ):
            reader(q)


def test_same_seed_same_bytes_with_the_writer_thread(tmp_path):
    from render.dataset import render_dataset
    from scenes.config import apply_overrides, load_config
    from scenes.presets import preset

    cfg = load_config(
        apply_overrides(
            preset("small"),
            [
                "sweep.ego_speeds_mps=[30]",
                "sweep.target_speeds_mps=[0]",
                "sweep.n_frames=3",
                "shutter.readout_s=0.016",
            ],
        )
    )
    for d in ("a", "b"):
        render_dataset(cfg, tmp_path / d, quiet=True)
    names = sorted(p.name for p in (tmp_path / "a" / "frames").iterdir())
    assert len(names) == 3
    for n in names + ["../checksums.sha256"]:
        assert (tmp_path / "a" / "frames" / n).read_bytes() == (
            tmp_path / "b" / "frames" / n
        ).read_bytes()


def _fields(det) -> list:
    """Everything a Detection says, as comparable values (arrays as lists)."""
    out = [
        det.status,
        det.reason,
        det.usable,
        det.background,
        det.noise,
        det.threshold,
        det.n_nonfinite,
        det.n_saturated,
    ]
    for b in det.blobs:
        out += [
            b.u,
            b.v,
            b.flux,
            b.area_px,
            b.peak,
            tuple(int(x) for x in b.bbox),
            b.rows.tolist(),
            b.row_u.tolist(),
            b.row_w.tolist(),
            b.row_var_u.tolist(),
            b.var_u,
            b.var_v,
            b.spread_v,
            b.n_saturated,
            b.n_nonfinite,
        ]
    return out


@pytest.mark.parametrize("pixel_type", ["half", "float"])
def test_read_signal_detects_what_a_full_read_detects(tmp_path, pixel_type):
    """evaluate reads only the detection channel: the same pixels and the same detection as
    read_frame's, on frames with lamps, a third light, NaN/inf pixels and a faint background."""
    from estimate.detect import detect_lamps
    from frames.exr import read_signal

    rng = np.random.default_rng(5)
    h, w = 60, 90
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    rgb = rng.exponential(3e-5, (h, w, 3)).astype(np.float32)  # much of it below 2^-14
    for cx in (30.3, 61.8):
        rgb[..., 0] += 4.0 * np.exp(-((xx - cx) ** 2 + (yy - 30.6) ** 2) / 8.0)
    third = rgb.copy()
    third[..., 0] += 2.0 * np.exp(-((xx - 45.0) ** 2 + (yy - 8.0) ** 2) / 4.0)
    bad = rgb.copy()
    bad[3, 5, 0], bad[50, 80, 0], bad[30, 30, 0] = np.nan, np.inf, np.nan
    mono = rgb.copy()
    for name, img in (("lamps", rgb), ("third", third), ("bad", bad)):
        p = tmp_path / f"{name}.exr"
        write_frame(
            p, _meta(h, w), img, {"lamp_mask": np.zeros((h, w), np.float16)}, pixel_type=pixel_type
        )
        meta, sig = read_signal(p)
        full = read_frame(p)
        assert meta == full.meta and sig.dtype == np.float32 and sig.flags["C_CONTIGUOUS"]
        np.testing.assert_array_equal(sig, full.signal)
        assert _fields(detect_lamps(sig, lamp_size_ratio=0.1)) == _fields(
            detect_lamps(full.signal, lamp_size_ratio=0.1)
        ), name
    _write_raw(
        tmp_path / "y.exr",
        {k: v for k, v in _v1_header(_meta(h, w)).items()},
        {"Y": mono[..., 0].astype(np.float16)},
    )
    np.testing.assert_array_equal(
        read_signal(tmp_path / "y.exr")[1], read_frame(tmp_path / "y.exr").signal
    )


def _fit_fields(det) -> list:
    return [
        None if b.fit is None else (b.fit.u, b.fit.v, b.fit.var_u, b.fit.var_v)
        for b in (det.left, det.right)
        if b is not None
    ]


def _row_read_cases(h=240, w=360):
    """Frames with two small lamps (lamp fits on) and what a real frame can also hold: a third
    light on other rows, NaN / +inf / -inf pixels far from the lamps, clipped lamps."""
    rng = np.random.default_rng(11)
    yy, xx = np.mgrid[0:h, 0:w] + 0.5
    base = rng.normal(0.02, 0.004, (h, w, 3)).astype(np.float32)
    for cx in (150.3, 201.8):
        base[..., 0] += 3.0 * np.exp(-((xx - cx) ** 2 + (yy - 120.6) ** 2) / 6.0)
    third = base.copy()
    third[..., 0] += 2.0 * np.exp(-((xx - 40.0) ** 2 + (yy - 20.0) ** 2) / 4.0)
    bad = base.copy()
    bad[3, 5, 0], bad[200, 80, 0], bad[230, 30, 0] = np.nan, np.inf, -np.inf
    clipped = base.copy()
    clipped[..., 0] = np.minimum(clipped[..., 0], 2.0)
    dark = rng.normal(0.02, 0.004, (h, w, 3)).astype(np.float32)
    return {"lamps": base, "third": third, "bad": bad, "clipped": clipped, "dark": dark}


@pytest.mark.parametrize("saturation_level", [None, 1.999])
def test_reading_the_lamp_rows_only_detects_what_a_full_read_detects(tmp_path, saturation_level):
    """write_frame stores the signal's whole-frame statistics; read_signal_rows then decodes
    only the rows rows_to_read names, and detect_lamps given the statistics says exactly what
    it says on the whole frame (moments, lamp fits, statuses, counts), in far fewer rows."""
    from estimate.detect import detect_lamps, rows_to_read
    from frames.exr import read_signal, read_signal_rows
    from frames.signal_stats import signal_stats

    for name, img in _row_read_cases().items():
        p = tmp_path / f"{name}.exr"
        write_frame(p, _meta(*img.shape[:2]), img, pixel_type="half")
        _, full = read_signal(p)
        meta, rows, stats = read_signal_rows(
            p, lambda st, meta: rows_to_read(st, saturation_level=saturation_level)
        )
        assert stats is not None
        # The stored statistics are those of the values as stored (half), recomputed here.
        again = signal_stats(full)
        assert (stats.background, stats.noise) == (again.background, again.noise)
        np.testing.assert_array_equal(stats.row_max, again.row_max)
        np.testing.assert_array_equal(stats.row_nonfinite, again.row_nonfinite)
        y0, y1 = rows_to_read(stats, saturation_level=saturation_level)
        np.testing.assert_array_equal(rows[y0:y1], full[y0:y1])
        assert not rows[:y0].any() and not rows[y1:].any()  # the rest was not decoded
        kw = dict(lamp_size_ratio=0.1, fit_max_radius_px=6.5, saturation_level=saturation_level)
        a, b = detect_lamps(full, **kw), detect_lamps(rows, stats=stats, **kw)
        assert _fields(a) == _fields(b) and _fit_fields(a) == _fit_fields(b), name
        if name == "lamps" and saturation_level is None:
            assert a.status == "ok" and all(f is not None for f in _fit_fields(a))
            assert y1 - y0 <= 40  # of 240 rows
        if name == "dark":
            assert (y0, y1) == (0, 0) and a.status == "no_lamps"
        if name == "clipped" and saturation_level is not None:
            assert a.n_saturated > 0 and a.status.startswith("saturated")


def test_frames_without_stored_statistics_are_read_whole(tmp_path):
    from estimate.detect import rows_to_read
    from frames.exr import read_signal, read_signal_rows

    img = _row_read_cases()["lamps"]
    p = tmp_path / "v1.exr"
    _write_raw(
        p, _v1_header(_meta(*img.shape[:2])), {"R": img[..., 0], "G": img[..., 1], "B": img[..., 2]}
    )
    _, sig, stats = read_signal_rows(p, lambda st, meta: rows_to_read(st))
    assert stats is None
    np.testing.assert_array_equal(sig, read_signal(p)[1])


def test_report_crops_from_the_lamp_rows_equal_those_of_a_full_read(tmp_path):
    from diagnose.report.crops import _crop_box, crop_rows
    from frames.exr import read_signal, read_signal_rows

    img = _row_read_cases()["lamps"]
    p = tmp_path / "lamps.exr"
    write_frame(p, _meta(*img.shape[:2]), img, pixel_type="half")
    full = read_signal(p)[1]
    for uv in ([[150.3, 120.6], [201.8, 120.6]], [[3.2, 1.1], [40.0, 238.7]]):
        v = np.array(uv)[:, 1]
        rows = read_signal_rows(p, lambda st, meta: crop_rows(v, meta.height_px))[1]
        for u_, v_ in uv:
            b = _crop_box(full, u_, v_)
            assert b == _crop_box(rows, u_, v_)
            np.testing.assert_array_equal(
                full[b[0] : b[1], b[2] : b[3]], rows[b[0] : b[1], b[2] : b[3]]
            )


def _signal_sum(path) -> float:
    from frames.exr import read_signal

    return float(read_signal(path)[1].sum())


def test_forked_workers_read_frames_after_the_parent_has(tmp_path):
    """diagnose's forked workers re-measure frames (a model's pixel format): a fork after the
    parent has read with OpenEXR's thread pool must neither hang (the child inherits a pool
    without its threads) nor crash (resizing that pool in the child joined threads it lacks)."""
    import multiprocessing

    paths, meta = [], dataclasses.replace(_meta(), width_px=360, height_px=240)
    for k in range(3):  # (many 16-row blocks: the reads use the pool's threads)
        p = tmp_path / f"f{k}.exr"
        rgb = np.random.default_rng(k).uniform(0, 2, (240, 360, 3)).astype(np.float32)
        write_frame(p, meta, rgb, pixel_type="half")
        paths.append(p)
    expected = [_signal_sum(p) for p in paths]  # the parent reads first: the pool is running
    with multiprocessing.get_context("fork").Pool(2) as pool:
        got = pool.map_async(_signal_sum, paths).get(timeout=60)
    assert got == expected
    assert _signal_sum(paths[0]) == expected[0]  # and the parent's pool works again after


def _h264_roundtrip_sum(seed: int) -> int:
    from effects.library.compression import encode_decode

    img = (np.random.default_rng(seed).random((96, 128, 3)) * 255).astype(np.uint8)
    return int(encode_decode(img, "h264", 23).astype(np.int64).sum())


def test_forked_workers_encode_video_after_the_parent_has():
    """A declared H.264 codec's noise is measured through PyAV in diagnose's forked workers:
    after the parent has converted pixels with PyAV (written or read a video) a child inherits
    its swscale converter without the converter's slice threads and waited for them forever
    (frames/av_fork.py); the round trip must run in a child as in the parent."""
    import multiprocessing

    expected = [_h264_roundtrip_sum(k) for k in range(2)]  # the parent converts first
    with multiprocessing.get_context("fork").Pool(2) as pool:
        got = pool.map_async(_h264_roundtrip_sum, range(2)).get(timeout=60)
    assert got == expected
