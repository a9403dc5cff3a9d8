"""Bad input everywhere: a clear error naming the file and the problem, the right exit status,
and nothing already written damaged."""

from __future__ import annotations

import dataclasses
import errno
import os
import subprocess
import uuid
from pathlib import Path

import cv2
import numpy as np
import pytest

from _datasets import copy_dataset, final_frames, frame_bytes, reference, render_args, v2v
from frames.dataset import open_dataset
from frames.errors import DatasetError
from frames.exr import read_frame, read_header, write_frame
from frames.tables import read_logs, read_truth, write_logs
from frames.verify import verify_dataset


@pytest.fixture
def ds(tmp_path):
    return copy_dataset(reference(), tmp_path / "ds")


def _messages(root) -> str:
    return "\n".join(str(p) for p in verify_dataset(root).errors)


def _rewrite_frame(path: Path, meta_changes=None, rgb_fn=None, size=None):
    fr = read_frame(path)
    meta = dataclasses.replace(fr.meta, **(meta_changes or {}))
    rgb, layers = fr.rgb, fr.layers
    if size:
        h, w = size
        meta = dataclasses.replace(meta, width_px=w, height_px=h)
        rgb = np.ascontiguousarray(rgb[:h, :w])
        layers = {k: np.ascontiguousarray(v[:h, :w]) for k, v in layers.items()}
    if rgb_fn:
        rgb = rgb_fn(rgb.copy())
    write_frame(path, meta, rgb, layers)


# --- frames ------------------------------------------------------------------------------------


def test_truncated_exr(ds):
    p = final_frames(ds)[0]
    data = p.read_bytes()
    p.write_bytes(data[: len(data) - 500])  # the last pixel blocks cut off
    with pytest.raises(
        DatasetError, match=rf"{p}: the header reads but the pixel data is truncated"
    ):
        read_frame(p)
    p.write_bytes(p.read_bytes()[:40])
    with pytest.raises(DatasetError, match=rf"{p}: not a readable OpenEXR file"):
        read_header(p)


@pytest.mark.parametrize("ext,kind", [(".png", "a PNG"), (".tiff", "a TIFF")])
def test_png_or_tiff_where_an_exr_was_expected(ds, ext, kind):
    p = final_frames(ds)[0]
    ok, buf = cv2.imencode(ext, np.zeros((240, 360, 3), np.uint8))
    assert ok
    p.write_bytes(buf.tobytes())
    for reader in (read_frame, read_header):
        with pytest.raises(
            DatasetError, match=rf"{p}: {kind} file where an OpenEXR frame was expected"
        ):
            reader(p)
    assert f"{p}: {kind} file where an OpenEXR frame was expected" in _messages(ds)


def test_wrong_resolution_and_wrong_frame_id(ds):
    a, b = final_frames(ds)[:2]
    _rewrite_frame(a, size=(120, 180))
    _rewrite_frame(b, meta_changes={"frame_id": "t007_f00007"})
    msgs = _messages(ds)
    assert f"{a}: resolution 180 x 120, expected 360 x 240" in msgs
    assert f"{b}: header frame_id 't007_f00007' does not match the file name '{b.stem}'" in msgs
    assert f"{a}: sha256" in msgs and f"{b}: sha256" in msgs  # both changed after rendering


def test_missing_channels(ds):
    import OpenEXR

    p = final_frames(ds)[0]
    fr = read_frame(p)
    with OpenEXR.File(str(p), header_only=True) as f:
        header = {k: v for k, v in f.header().items() if k not in ("channels",)}
    tmp = p.with_name("only_mask.exr")
    with OpenEXR.File(header, {"lamp_mask": fr.layers["lamp_mask"]}) as f:
        f.write(str(tmp))
    os.replace(tmp, p)
    with pytest.raises(DatasetError, match=rf"{p}: no R, G, B \(or Y\) channels; found lamp_mask"):
        read_frame(p)
    assert f"{p}: no R, G, B (or Y) channels; found lamp_mask" in _messages(ds)


def test_nan_and_inf_pixels_are_reported_per_frame(ds):
    p = final_frames(ds)[3]

    def poison(rgb):
        rgb[10, 10, 0] = np.nan
        rgb[20, 20, 1] = np.inf
        rgb[30, 30, 2] = -np.inf
        return rgb

    _rewrite_frame(p, rgb_fn=poison)
    read_frame(p)  # readable: the reader does not judge pixel values, verify does
    rep = verify_dataset(ds)
    assert f"{p}: channel RGB: 3 non-finite value(s) (1 NaN, 2 inf)" in "\n".join(
        map(str, rep.errors)
    )
    assert p.stem not in rep.frames_ok and len(rep.frames_ok) == 7
    assert v2v("verify", str(ds)).returncode == 1


def test_missing_and_unexpected_frame_files_and_temporaries(ds):
    frames = final_frames(ds)
    frames[0].unlink()
    (ds / "frames" / "t099_f00000.exr").write_bytes(frames[1].read_bytes())
    (ds / "frames" / "notes.txt").write_text("x")
    (ds / "frames" / ".tmp-t000_f00001.exr.abc.exr").write_bytes(b"half")
    rep = verify_dataset(ds)
    msgs = "\n".join(map(str, rep.errors))
    assert f"{frames[0]}: missing: frame {frames[0].stem} is listed in dataset.json" in msgs
    assert "t099_f00000.exr: unexpected frame: t099_f00000 is not in dataset.json" in msgs
    assert "notes.txt: unexpected file in the frames folder" in msgs
    assert any(".tmp-t000_f00001" in str(w) for w in rep.warnings)
    assert not any(".tmp-" in str(e) for e in rep.errors)  # a temporary alone is harmless


# --- logs and truth ----------------------------------------------------------------------------


def test_missing_duplicated_and_foreign_log_rows(ds):
    logs = ds / "logs.csv"
    lines = logs.read_text().splitlines(keepends=True)
    logs.write_text("".join(lines[:2] + lines[3:]))  # frame 2's row missing
    assert f"{logs}: no row for 1 frame(s): {lines[2].split(',')[0]}" in _messages(ds)
    logs.write_text("".join(lines + [lines[4]]))  # one row twice
    with pytest.raises(
        DatasetError, match=rf"{logs}:{len(lines) + 1}: frame_id '.*' duplicates line 5"
    ):
        read_logs(logs)
    assert f"{logs}:{len(lines) + 1}: frame_id" in _messages(ds)
    logs.write_text("".join(lines + ["t042_f00000" + lines[1][lines[1].index(",") :]]))
    assert f"{logs}: 1 row(s) for frame(s) not in the dataset: t042_f00000" in _messages(ds)


def test_log_timestamp_that_disagrees_with_the_header(ds):
    table = read_logs(ds / "logs.csv")
    rows = [{c: table[c][i] for c in table} for i in range(len(table["frame_id"]))]
    rows[1]["t_frame_s"] += 1e-3
    write_logs(ds / "logs.csv", rows)
    assert f"{ds / 'logs.csv'}: frame {rows[1]['frame_id']}: t_frame_s = " in _messages(ds)


def test_truth_file_of_other_frames(ds):
    other = reference(("sweep.n_frames=3",))  # a different dataset's truth
    (ds / "truth.csv").write_bytes((other / "truth.csv").read_bytes())
    read_truth(ds / "truth.csv")  # well-formed on its own
    msgs = _messages(ds)
    assert f"{ds / 'truth.csv'}: no row for 2 frame(s): t000_f00003, t001_f00003" in msgs


def test_unreadable_tables_and_dataset_json(ds):
    (ds / "truth.csv").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(DatasetError, match=rf"{ds / 'truth.csv'}: cannot be read as text"):
        read_truth(ds / "truth.csv")
    (ds / "logs.csv").unlink()
    with pytest.raises(DatasetError, match=rf"{ds / 'logs.csv'}: no such file"):
        open_dataset(ds)
    msgs = _messages(ds)
    assert f"{ds / 'logs.csv'}: missing" in msgs and f"{ds / 'truth.csv'}: cannot be read" in msgs
    (ds / "dataset.json").write_text("{not json")
    with pytest.raises(DatasetError, match=rf"{ds / 'dataset.json'}: not valid JSON"):
        open_dataset(ds)


# --- the render command ------------------------------------------------------------------------


def test_unknown_preset_and_effect_stop_before_writing(tmp_path):
    out = tmp_path / "ds"
    r = v2v("render-dataset", "--preset", "nope", "--out", str(out))
    assert r.returncode == 2 and "unknown preset 'nope'" in r.stderr and "small" in r.stderr
    r = v2v(*render_args(out, ("sweep.n_frames=4", 'effects=[{"name": "nope"}]')))
    assert r.returncode == 2 and "unknown effect 'nope'" in r.stderr
    r = v2v(*render_args(out, ("camera.width_px=-3",)))
    assert r.returncode == 2 and "camera.width_px" in r.stderr and "-3" in r.stderr
    cfg = tmp_path / "cfg.json"
    cfg.write_text("{broken")
    r = v2v("render-dataset", "--config", str(cfg), "--out", str(out))
    assert r.returncode == 2 and str(cfg) in r.stderr
    assert not out.exists(), "a refused config must write nothing"


def test_another_config_on_an_existing_dataset_is_refused_untouched(ds):
    before = {p: p.read_bytes() for p in ds.rglob("*") if p.is_file()}
    r = v2v(*render_args(ds, ("sweep.n_frames=4", "render.seed=5")))
    assert r.returncode == 2 and str(ds) in r.stderr and "another config" in r.stderr
    assert {p: p.read_bytes() for p in ds.rglob("*") if p.is_file()} == before


# --- a full disk (a real, tiny tmpfs) ----------------------------------------------------------


@pytest.fixture
def tiny_fs(tmp_path):
    """A real 60 KiB file system: the small dataset's 8 frames (5-8 KiB each, 8 KiB in pages)
    and its tables (about 24 KiB in pages) do not fit."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=60k", "tmpfs", str(mnt)],
        capture_output=True,
        text=True,
    )
    if r.returncode != 0:
        pytest.skip(
            f"cannot mount a tmpfs to fill up (needs root / CAP_SYS_ADMIN): {r.stderr.strip()}"
        )
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], check=True)


@pytest.mark.slow
def test_full_disk_stops_the_render_and_damages_nothing(tiny_fs):
    out = tiny_fs / "ds"
    r = v2v(*render_args(out))
    assert r.returncode == 2, r.stdout + r.stderr
    assert "no space left on device" in r.stderr and str(out) in r.stderr and "rerun" in r.stderr
    done = final_frames(out)
    assert 0 < len(done) < 8
    assert not list(out.rglob(".tmp-*")), "a failed write left its temporary file"
    for p in done:
        read_frame(p)  # every visible frame is complete
    written = {p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != "render.log"}
    # A rerun on the still-full disk fails the same way and changes nothing already written.
    r = v2v(*render_args(out))
    assert r.returncode == 2 and "no space left on device" in r.stderr
    assert {
        p: p.read_bytes() for p in out.rglob("*") if p.is_file() and p.name != "render.log"
    } == written
    assert "STOPPED" in (out / "render.log").read_text()
    rep = verify_dataset(out)
    assert not rep.ok and all("missing" in str(e) for e in rep.errors)  # only frames missing
    ref = reference()
    assert all(frame_bytes(out)[p.name] == (ref / "frames" / p.name).read_bytes() for p in done)


def test_full_disk_during_an_atomic_table_write_keeps_the_old_file(tiny_fs):
    logs = tiny_fs / "logs.csv"
    rows = [
        {
            "frame_id": f"t000_f{i:05d}",
            "t_frame_s": i / 36,
            "speedometer_mps": 1.0,
            "imu_yaw_deg": 0.0,
            "imu_pitch_deg": 0.0,
            "imu_roll_deg": 0.0,
        }
        for i in range(10)
    ]
    write_logs(logs, rows)
    old = logs.read_bytes()
    filler = tiny_fs / "filler"
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT)  # fill the file system to the last block
    try:
        while True:
            os.write(fd, b"\0" * 4096)
    except OSError as e:
        assert e.errno == errno.ENOSPC
    finally:
        os.close(fd)
    big = rows * 2000
    for i, r in enumerate(big):
        big[i] = {**r, "frame_id": f"x{i}_{uuid.uuid4().hex}"}
    with pytest.raises(OSError) as ei:
        write_logs(logs, big)
    assert ei.value.errno == errno.ENOSPC
    assert logs.read_bytes() == old
    assert not list(tiny_fs.glob(".tmp-*"))


def test_montecarlo_runs_and_refuses_what_it_cannot_check(ds, tmp_path):
    """v2v montecarlo on the small reference render (3 draws: the numbers come from
    tests/test_montecarlo*.py), then each thing that stops it: a clear line, exit 2, nothing
    written."""
    import json

    out = tmp_path / "mc"
    p = v2v("montecarlo", "--dataset", str(ds), "--draws", "3", "--out", str(out), timeout=300)
    assert p.returncode == 0, p.stderr
    res = json.loads((out / "montecarlo.json").read_text())
    assert res["schema"] == "v2v-montecarlo/1" and res["draws"] == 3 and len(res["tracks"]) == 2
    assert all(t["n_ok"] + t["n_failed"] == 3 for t in res["tracks"])
    assert "continuous" in p.stdout and "compensated" in p.stdout
    # One truncated frame: its track goes on without it, and says so (run and file).
    victim = final_frames(ds)[0]
    victim.write_bytes(victim.read_bytes()[:2000])
    p = v2v("montecarlo", "--dataset", str(ds), "--draws", "3", "--out", str(out), timeout=300)
    assert p.returncode == 0 and "1 frame(s) left out" in p.stdout, p.stderr
    assert f"frame {victim.stem} left out: {victim}" in p.stdout, p.stdout
    res = json.loads((out / "montecarlo.json").read_text())
    left = {f: why for t in res["tracks"] for f, why in t["frames_left_out"].items()}
    # the reason is the reader's own message for that file (which part of a cut file fails to
    # read depends on how long its header is: the frames' provenance grew with the lamp windows)
    from frames.errors import DatasetError
    from frames.exr import read_frame

    with pytest.raises(DatasetError) as why:
        read_frame(victim)
    assert list(left) == [victim.stem] and left[victim.stem] == str(why.value), (
        left,
        str(why.value),
    )
    assert str(why.value).startswith(f"{victim}: ")
    bad = tmp_path / "sensor.json"
    bad.write_text(
        '{"electrons_per_radiance": 10000, "read_noise_e": -1, "full_well_e": 6e4, "adc_bits": 16}'
    )
    for args, says in (
        (["--draws", "1"], "--draws = 1: expected at least 3"),
        (
            ["--sensor", str(bad)],
            f"--sensor: {bad}: read_noise_e = -1: expected a finite number >= 0",
        ),
        (["--sensor", str(tmp_path / "none.json")], "no such file"),
    ):
        p = v2v("montecarlo", "--dataset", str(ds), "--out", str(tmp_path / "x"), *args)
        assert p.returncode == 2 and says in p.stderr, p.stderr
    info = json.loads((ds / "dataset.json").read_text())
    info["config"]["effects"] = [{"name": "sensor_noise", "params": {}}]
    (ds / "dataset.json").write_text(json.dumps(info))
    p = v2v("montecarlo", "--dataset", str(ds), "--out", str(tmp_path / "x"))
    assert p.returncode == 2 and "rendered with sensor_noise" in p.stderr, p.stderr
    (ds / "truth.csv").unlink()
    info["config"]["effects"] = []
    (ds / "dataset.json").write_text(json.dumps(info))
    p = v2v("montecarlo", "--dataset", str(ds), "--out", str(tmp_path / "x"))
    assert p.returncode == 2 and "no truth.csv" in p.stderr, p.stderr
    assert not (tmp_path / "x").exists()
