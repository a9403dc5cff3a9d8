"""The continuous-time fit over a dataset's tracks: refused (counted, reported, no numbers) for a
track with too few usable frames or an implausible answer; and evaluate's columns in one list."""

import math

import numpy as np
import pytest

from estimate.measure import CSV_COLUMNS
from estimate.tables import FRAME_COLUMNS, evaluation_tables
from estimate.track_fits import implausible_range


def test_a_range_far_from_the_frames_own_or_not_finite_is_no_measurement():
    frames = np.array([[8.0, 0.6, 0.1], [7.5, 0.6, 0.1]])  # ranges ~8.02 and ~7.52 m
    assert implausible_range(frames + 0.01, frames) is None
    # 2 x the largest frame range (sqrt(64.37) = 8.023 m) is the limit: 16.05 m in, 16.1 out.
    assert implausible_range([[16.04, 0, 0], [8, 0, 0]], frames) is None
    why = implausible_range([[50e3, 0, 0], [8, 0, 0]], frames)
    assert why is not None and "5e+04 m" in why
    assert implausible_range([[3.7, 0, 0], [8, 0, 0]], frames) is not None  # < 7.52 / 2
    assert implausible_range([[math.nan, 0, 0], [8, 0, 0]], frames) == "range not finite"


def test_every_record_column_lands_in_exactly_one_tidy_table():
    """Each CSV column's (distinct) value turns up in frames, lamps or estimates, and frames'
    columns keep frames.csv's order: nothing dropped, no list to keep in step by hand."""
    rec = {c: float(i) + 0.5 for i, c in enumerate(CSV_COLUMNS)}
    rec.update(frame_id="f0", usable=True, rows_left="1000-1001", rows_right="2000-2001")
    t = evaluation_tables([rec])
    assert list(t["frames"].columns) == list(FRAME_COLUMNS)
    assert FRAME_COLUMNS == tuple(c for c in CSV_COLUMNS if c in FRAME_COLUMNS)
    seen = []
    for name, df in t.items():
        for col in df.columns:
            if col not in ("frame_id", "lamp", "method") or name == "frames":
                seen += df[col].tolist()
    for c in CSV_COLUMNS:
        if c.startswith("rows_"):
            first, last = (float(x) for x in rec[c].split("-"))
            assert first in seen and last in seen, c
        else:
            assert rec[c] in seen, c
    lamp_cols = [c for c in CSV_COLUMNS if c.endswith(("_left_px", "_right_px"))]
    assert not set(lamp_cols) & set(FRAME_COLUMNS)


@pytest.mark.slow
def test_a_track_left_with_one_usable_frame_gets_no_continuous_estimate(tmp_path):
    """Small-preset Mitsuba frames, two tracks of three; two of track 0's frames truncated
    (unreadable). Track 0's one usable frame keeps its per-frame estimates but its continuous
    fit is refused (once it came out at 50 km); track 1's fit stands, within 1 cm of truth."""
    from estimate.evaluate import evaluate
    from render.dataset import render_dataset
    from scenes.config import apply_overrides, load_config
    from scenes.presets import preset

    ds = tmp_path / "small"
    sets = ["sweep.ego_speeds_mps=[0, 15]", "sweep.n_frames=3"]
    render_dataset(load_config(apply_overrides(preset("small"), sets)), ds, quiet=True)
    for fid in ("t000_f00001", "t000_f00002"):
        p = ds / "frames" / f"{fid}.exr"
        p.write_bytes(p.read_bytes()[:200])
    summary, out = evaluate(ds, tmp_path / "res", plots=False)
    assert summary["status_counts"] == {"ok": 4, "unreadable": 2}
    fits = summary["continuous_fits"]
    assert fits["n_tracks"] == 2 and fits["fitted"] == 1
    assert fits["refused"] == {"too_few_frames": 1}
    (refused,) = fits["refused_tracks"]
    assert refused["track"] == 0 and refused["n_frames"] == 1
    assert any("refused for 1 of 2 tracks" in n for n in summary["notes"])
    import csv

    with open(out / "frames.csv") as f:
        rows = {r["frame_id"]: r for r in csv.DictReader(f)}
    lone = rows["t000_f00000"]
    assert lone["usable"] == "True" and abs(float(lone["err_comp_m"])) < 0.01
    assert all(lone[c] in ("", "nan") for c in ("ct_x_m", "v_rel_ct_mps", "crb_ct_pos_m"))
    for k in range(3):
        assert float(rows[f"t001_f{k:05d}"]["err_ct_m"]) < 0.01
    # Per track noise only from the fitted track; the 0-2.5 m/s bin has no continuous figure.
    assert [t["track"] for t in summary["measured_centroid_noise"]["per_track"]] == [1]
    assert summary["methods"]["continuous"]["0-2.5"]["count"] == 0
