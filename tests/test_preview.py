"""``v2v show``: a frame's preview marks the lamps where the renderer put them, keeps their hue,
annotates row timing from the header; a contact sheet survives a bad frame and counts it."""

from __future__ import annotations

import math

import cv2
import numpy as np

from _datasets import copy_dataset, final_frames, reference, v2v
from frames.exr import read_frame
from estimate.detect import detect_lamps
from frames.display import tone_map
from v2v.preview import HEADER_H, LAMP_BGR, lamp_marks


def _mask_lamps(frame):
    """The renderer's own lamp coverage (lamp_mask layer): per lamp, the coverage-weighted
    centroid (u, v) in pixel-centre coordinates and the rows it covers."""
    m = frame.layers["lamp_mask"].astype(np.float64)
    n, lab = cv2.connectedComponents((m > 0).astype(np.uint8))
    out = []
    for k in range(1, n):
        ys, xs = np.nonzero(lab == k)
        w = m[ys, xs]
        out.append(((xs * w).sum() / w.sum() + 0.5, (ys * w).sum() / w.sum() + 0.5, np.unique(ys)))
    return sorted(out, key=lambda t: t[0])


def test_tone_map_is_the_stated_log_map_and_keeps_hue():
    white = 2.0
    x = np.array([[[white, white / 1000, 0.0], [white / 50, white / 50, white / 50]]])
    y = tone_map(x, white)
    assert y[0, 0, 0] == 255 and y[0, 0, 2] == 0
    assert y[0, 0, 1] == round(255 * math.log(2) / math.log(1001))
    assert len(set(y[0, 1])) == 1  # grey stays grey
    nan = tone_map(np.full((1, 1, 3), np.nan), 1.0)
    assert tuple(nan[0, 0]) == (255, 0, 255)


def test_show_frame_marks_lamps_at_the_renderers_mask_and_annotates_row_timing(tmp_path):
    path = final_frames(reference())[-1]
    r = v2v("show", str(path), "--out", str(tmp_path / "f.png"), check=True)
    assert "2 lamp(s) marked" in r.stdout and "detection ok" in r.stdout
    img = cv2.imread(str(tmp_path / "f.png"))
    frame = read_frame(path)
    scale = math.ceil(720 / frame.meta.width_px)  # small frames are enlarged to >= 720
    assert img.shape[1] == frame.meta.width_px * scale + 230
    truth = _mask_lamps(frame)
    assert len(truth) == 2
    for u, v, _ in truth:
        x, y = u * scale, HEADER_H + v * scale
        win = img[int(y) - 2 : int(y) + 3, int(x) - 2 : int(x) + 3].reshape(-1, 3)
        assert any(tuple(p) == LAMP_BGR for p in win), (u, v)
    # The lamps' interior keeps its red hue: R at the white point, G and B well below (not white).
    m = frame.layers["lamp_mask"] >= 1
    ys, xs = np.nonzero(m)
    px = img[HEADER_H + ys * scale + scale // 2, xs * scale + scale // 2]
    px = px[~(px == LAMP_BGR).all(axis=1)]
    assert px.size and (px[:, 2] == 255).mean() > 0.9 and px[:, :2].max() < 200
    # Row timing: the mean exposure start of each lamp's rows, from the row timing rule
    # (rows read top to bottom, start = row * readout / H after the first row's start).
    meta = frame.meta
    assert meta.readout_direction == "top_to_bottom" and meta.timestamp_ref == "first_row_start"
    marks, _ = lamp_marks(frame, detect_lamps)
    for mk, (_, _, rows) in zip(sorted(marks, key=lambda k: k.u_px), truth):
        expect = rows.mean() * meta.readout_s / meta.height_px
        assert abs(mk.t_rows_s - expect) < 1.5 * meta.line_time_s


def test_contact_sheet_shows_every_frame_and_counts_a_bad_one(tmp_path):
    ds = copy_dataset(reference(), tmp_path / "ds")
    frames = final_frames(ds)
    frames[2].write_bytes(frames[2].read_bytes()[:3000])
    r = v2v("show", "--dataset", str(ds), "--out", str(tmp_path / "sheet.png"), "--columns", "4")
    assert r.returncode == 1, r.stderr
    assert f"{len(frames)} frames, 1 unreadable" in r.stdout and frames[2].stem in r.stderr
    sheet = cv2.imread(str(tmp_path / "sheet.png"))
    assert sheet.shape[1] == 4 * 300 and sheet.shape[0] > 2 * 200
    # One tile per readable frame carries lamp circles; the bad frame's tile has none.
    tiles = [
        sheet[18 + (k // 4) * 218 : (k // 4) * 218 + 218, (k % 4) * 300 : (k % 4 + 1) * 300]
        for k in range(len(frames))
    ]
    has_marks = [bool((t == LAMP_BGR).all(axis=2).any()) for t in tiles]
    assert has_marks == [k != 2 for k in range(len(frames))]


def test_show_needs_exactly_one_input(tmp_path):
    assert v2v("show").returncode == 2
    r = v2v("show", str(tmp_path / "missing.exr"))
    assert r.returncode == 2 and "missing.exr" in r.stderr
