"""A reference from two NavSatFix streams (frames/gnss_fix.py): fixes made here from road-frame
positions through this test's own ENU -> ECEF -> geodetic inverse (tests/test_import_outside.py),
read back to the positions, speeds and headings they were made from."""

from __future__ import annotations

import numpy as np
import pytest

from frames.errors import DatasetError
from frames.gnss_fix import fix_topics, gnss_from_fixes, source_reference
from frames.sources.base import CLOCK_HEADER, Signal, StreamInfo
from test_import_outside import ROAD_BEARING_DEG, geodetic


def fix_signal(name: str, t, x, y) -> Signal:
    lat, lon, h = geodetic(np.asarray(x, float), np.asarray(y, float))
    cols = {"lat_deg": lat, "lon_deg": lon, "alt_m": h}
    return Signal(name=name, t_s=np.asarray(t, float), clock=CLOCK_HEADER, columns=cols)


def test_fixes_give_back_the_road_frame_speeds_and_headings():
    # ego at 12 m/s along the road from x = 0, then a 2 s dropout, then drifting left at
    # 1 m/s; the target parked 15 m ahead, 1 m to the left.
    t1 = 1.7e9 + np.arange(20) / 10
    t2 = t1[-1] + 2.0 + np.arange(10) / 10
    t = np.concatenate([t1, t2])
    x = np.concatenate([12 * (t1 - t1[0]), 40 + 12 * (t2 - t2[0])])
    y = np.concatenate([np.zeros(20), t2 - t2[0]])
    ego = fix_signal("/ego/fix", t, x, y)
    target = fix_signal("/target/fix", t, np.full(t.size, 15.0), np.ones(t.size))
    tables, notes = gnss_from_fixes(ego, target)
    e, g = tables["ego"], tables["target"]
    # the bearing from the ego's mean velocity over its fixes (30 at 12 m/s along, 10 of them
    # 1 m/s to the left): left of the road, a smaller compass bearing
    mean_v = np.array([12.0 * 30, 1.0 * 10])
    assert any(f"{ROAD_BEARING_DEG - np.degrees(np.arctan2(*mean_v[::-1])):.3f}" in n
               for n in notes), notes  # fmt: skip
    # with the road's bearing given, the positions come back as made, to 1e-6 m
    tables, notes = gnss_from_fixes(ego, target, ROAD_BEARING_DEG)
    e, g = tables["ego"], tables["target"]
    np.testing.assert_allclose(e["x_m"], x, atol=1e-6)
    np.testing.assert_allclose(e["y_m"], y, atol=1e-6)
    np.testing.assert_allclose(e["speed_mps"][:20], 12.0, atol=1e-5)
    np.testing.assert_allclose(e["speed_mps"][20:], np.hypot(12, 1), atol=1e-5)
    np.testing.assert_allclose(e["heading_deg"][20:], np.degrees(np.arctan2(1, 12)), atol=1e-5)
    np.testing.assert_allclose(g["x_m"], 15.0, atol=1e-6)
    assert np.all(g["heading_deg"] == 0) and np.all(g["speed_mps"] < 1e-5)
    assert any("2 run(s)" in n for n in notes) and any("face along the road" in n for n in notes)


def _stream(name, kind="gnss"):
    return StreamInfo(name, kind, "sensor_msgs/msg/NavSatFix", 10, 0.0, 1.0, CLOCK_HEADER)


def test_which_fixes_are_whose_and_what_is_missing():
    streams = [_stream("/ego/fix"), _stream("/v2v/target/fix"), _stream("/cam", "image")]
    assert fix_topics(streams, None) == ("/ego/fix", "/v2v/target/fix")
    assert fix_topics(streams, ("/v2v/target/fix", "/ego/fix")) == ("/v2v/target/fix", "/ego/fix")
    with pytest.raises(DatasetError, match="--gnss-topics EGO,TARGET"):
        fix_topics(streams[:1], None)
    with pytest.raises(DatasetError, match="no NavSatFix topic /nope"):
        fix_topics(streams, ("/ego/fix", "/nope"))
    with pytest.raises(DatasetError, match="no NavSatFix topic; a reference needs --gnss"):
        source_reference(None, [], {"reference": None}, {}, "vehicle.json", None, [])
    notes = []
    assert source_reference(None, streams, {"reference": "/ego/fix"}, {}, None, None, notes) is None
    assert "not used" in notes[0]
