"""A reference from both cars' nav_msgs/Odometry in one shared world frame (frames/odometry_ref.py).

The bag is written here with rosbags' MCAP writer: mono8 frames at 10 Hz, the ego's odometry at
50 Hz and the target's at 20 Hz, both in frame "map", whose x axis is ROAD_DEG off the road.
The cars drive along the road at constant speeds (closed forms below, in the road's level frame:
x along it from the ego's first position, y to its left). Expected: truth.csv equal to that of
a gnss.csv written here from the same closed forms (frames/reference.py's own path), and its
relative position the closed form's.
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from frames.errors import DatasetError
from frames.importer import import_recording
from test_rosbag import Msgs, ns, write_bag

T0 = 1_735_100_000.0  # camera-clock (Unix) time of the first frame, s
TS = T0 - 0.5  # both odometries' first sample
N_FRAMES, FRAME_DT_S = 6, 0.1
ROAD_DEG = 30.0  # the road's direction, from map's x toward its y
MAP_ORIGIN = (5.0, -3.0)  # the ego's first position in map, m
EGO_MPS, TARGET_MPS, GAP_M, LEFT_M = 10.0, 8.0, 20.0, 1.5
VEHICLE = {"camera": {"forward_m": 1.0, "left_m": 0.0, "height_m": 1.2},
           "lamps": {"forward_m": -0.5, "left_m": 0.0}}  # fmt: skip
H, W = 6, 8


def level(veh: str, t: float) -> tuple[float, float]:
    """(x, y) m of a car in the road's level frame at time t."""
    if veh == "ego":
        return EGO_MPS * (t - TS), 0.0
    return GAP_M + TARGET_MPS * (t - TS), LEFT_M


def to_map(x: float, y: float) -> tuple[float, float]:
    a = math.radians(ROAD_DEG)
    return (MAP_ORIGIN[0] + math.cos(a) * x - math.sin(a) * y,
            MAP_ORIGIN[1] + math.sin(a) * x + math.cos(a) * y)  # fmt: skip


def odometry(m: Msgs, t: float, veh: str, frame: str):
    x, y = to_map(*level(veh, t))
    speed = EGO_MPS if veh == "ego" else TARGET_MPS
    half = math.radians(ROAD_DEG) / 2  # facing along the road: a yaw of ROAD_DEG
    pose = m.T("geometry_msgs/msg/Pose")(
        position=m.T("geometry_msgs/msg/Point")(x=x, y=y, z=0.0),
        orientation=m.quat(0.0, 0.0, math.sin(half), math.cos(half)),
    )
    twist = m.T("geometry_msgs/msg/Twist")(linear=m.vec(speed), angular=m.vec())
    return m.T("nav_msgs/msg/Odometry")(
        header=m.header(t, frame), child_frame_id=f"{veh}/base_link",
        pose=m.T("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=np.zeros(36)),
        twist=m.T("geometry_msgs/msg/TwistWithCovariance")(twist=twist, covariance=np.zeros(36)),
    )  # fmt: skip


def make_bag(root, target_frame: str = "map"):
    m = Msgs("mcap")
    msgs = []
    for i in range(N_FRAMES):
        t = T0 + i * FRAME_DT_S
        msgs.append(("/cam/image", ns(t), m.image(t, np.full((H, W), 50, np.uint8), "mono8")))
    for veh, rate, frame in (("ego", 50, "map"), ("target", 20, target_frame)):
        for j in range(int(1.7 * rate)):
            t = TS + j / rate
            msgs.append((f"/{veh}/odom", ns(t), odometry(m, t, veh, frame)))
    (root / "camera.json").write_text(
        json.dumps(
            {"width_px": W, "height_px": H, "fx_px": 100.0, "fy_px": 100.0, "cx_px": W / 2,
             "cy_px": H / 2, "shutter_mode": "global", "readout_s": 0.0, "exposure_s": 0.002}
        )
    )  # fmt: skip
    (root / "vehicle.json").write_text(json.dumps(VEHICLE))
    return write_bag(root / f"drive-{target_frame.replace('/', '_')}.mcap", "mcap", msgs)


def _truth(out) -> list[dict]:
    with open(out / "truth.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_two_odometries_in_one_frame_give_the_gnss_csv_reference(tmp_path):
    bag = make_bag(tmp_path)
    gnss = tmp_path / "gnss.csv"
    rows = ["vehicle,t_s,x_m,y_m,speed_mps,heading_deg"]
    for veh, rate, v in (("ego", 50, EGO_MPS), ("target", 20, TARGET_MPS)):
        for j in range(int(1.7 * rate)):
            t = TS + j / rate
            rows.append(f"{veh},{t!r},{level(veh, t)[0]!r},{level(veh, t)[1]!r},{v!r},0.0")
    gnss.write_text("\n".join(rows) + "\n")
    common = dict(camera=tmp_path / "camera.json", vehicle=tmp_path / "vehicle.json",
                  attitude_deg=(0.0, 0.0, 0.0), quiet=True)  # fmt: skip
    from frames.inspect_cli import inspect_source

    said = inspect_source(bag)["takes"]["reference"]
    assert said.startswith("/ego/odom (ego) + /target/odom (target)")
    rep = import_recording(bag, tmp_path / "odo", **common)
    assert not rep["skipped"] and any("both in frame 'map'" in n for n in rep["notes"])
    import_recording(bag, tmp_path / "gnss", gnss=gnss, **common)
    odo, ref = _truth(tmp_path / "odo"), _truth(tmp_path / "gnss")
    assert len(odo) == len(ref) == N_FRAMES
    for a, b in zip(odo, ref):
        for col in b:
            if col.endswith(("_m", "_mps")):
                assert float(a[col]) == pytest.approx(float(b[col]), abs=1e-6), col
        t = float(a["t_true_s"])
        (xe, _), (xt, yt) = level("ego", t), level("target", t)
        cam, lamps = VEHICLE["camera"]["forward_m"], VEHICLE["lamps"]["forward_m"]
        assert float(a["rel_x_m"]) == pytest.approx(xt + lamps - xe - cam, abs=1e-6)
        assert float(a["rel_y_m"]) == pytest.approx(yt, abs=1e-6)


def test_odometries_in_each_cars_own_frame_are_refused_with_the_reason(tmp_path):
    bag = make_bag(tmp_path, target_frame="target/odom")
    with pytest.raises(DatasetError, match="no relative position"):
        import_recording(
            bag, tmp_path / "ds", camera=tmp_path / "camera.json",
            vehicle=tmp_path / "vehicle.json", attitude_deg=(0.0, 0.0, 0.0), quiet=True,
        )  # fmt: skip
    assert not (tmp_path / "ds" / "dataset.json").exists()
