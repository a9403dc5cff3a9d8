"""A bag's own speed and IMU topics stamped on clocks a known amount off the camera's:
`--speed-offset` / `--imu-offset` put them on the camera clock (frames.resample.shifted).

The bag is written here with rosbags' MCAP writer (test_rosbag's helpers): mono8 frames at 10 Hz
stamped on the camera clock; nav_msgs/Odometry at 50 Hz stamped on a clock SPEED_LAG_S behind
the camera's, sensor_msgs/Imu at 100 Hz on a clock IMU_LEAD_S ahead of it. The vehicle's speed
and yaw are linear in camera time (closed forms below), so the linear interpolation onto a
frame's time gives them exactly, and a missing offset shows as slope x offset.
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from frames.errors import DatasetError
from frames.import_cli import main as import_main
from frames.importer import import_recording
from test_rosbag import Msgs, ns, write_bag

T0 = 1_735_100_000.0  # camera-clock (Unix) time of the first frame, s
N_FRAMES, FRAME_DT_S = 6, 0.1
SPEED_LAG_S = 0.35  # the odometry's clock: camera time - 0.35 s (so --speed-offset 0.35)
IMU_LEAD_S = 0.12  # the IMU's clock: camera time + 0.12 s (so --imu-offset -0.12)
H, W = 6, 8


def speed_mps(t_cam: float) -> float:
    return 10.0 + 2.0 * (t_cam - T0)  # accelerating at 2 m/s^2


def yaw_deg(t_cam: float) -> float:
    return 20.0 + 10.0 * (t_cam - T0)  # turning at 10 deg/s


def frame_times() -> list[float]:
    return [T0 + i * FRAME_DT_S for i in range(N_FRAMES)]


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    root = tmp_path_factory.mktemp("offsets")
    m = Msgs("mcap")
    msgs = []
    for i, t in enumerate(frame_times()):
        pixels = np.full((H, W), 40 + i, np.uint8)
        msgs.append(("/cam/image", ns(t + 0.003), m.image(t, pixels, "mono8")))
    # Samples from 0.5 s before the first frame to 0.5 s after the last, in camera time,
    # each stamped on its own clock (received at the camera-clock instant).
    for j in range(int((N_FRAMES * FRAME_DT_S + 1.0) * 50)):
        t_cam = T0 - 0.5 + j / 50
        msgs.append(("/odom", ns(t_cam), m.odometry(t_cam - SPEED_LAG_S, speed_mps(t_cam))))
    for j in range(int((N_FRAMES * FRAME_DT_S + 1.0) * 100)):
        t_cam = T0 - 0.5 + j / 100
        half = math.radians(yaw_deg(t_cam)) / 2  # a pure yaw: q = (0, 0, sin, cos)
        q = (0.0, 0.0, math.sin(half), math.cos(half))
        msgs.append(("/imu", ns(t_cam), m.imu(t_cam + IMU_LEAD_S, q)))
    camera = root / "camera.json"
    camera.write_text(
        json.dumps(
            {"width_px": W, "height_px": H, "fx_px": 100.0, "fy_px": 100.0, "cx_px": W / 2,
             "cy_px": H / 2, "shutter_mode": "rolling", "readout_s": 0.02, "exposure_s": 0.002}
        )
    )  # fmt: skip
    return write_bag(root / "drive.mcap", "mcap", msgs), camera


def _logs(out) -> list[dict]:
    with open(out / "logs.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_offsets_put_the_speed_and_imu_topics_on_the_camera_clock(bag, tmp_path):
    path, camera = bag
    out = tmp_path / "ds"
    argv = [str(path), "--out", str(out), "--camera", str(camera), "--quiet"]
    offsets = ["--speed-offset", str(SPEED_LAG_S), "--imu-offset", str(-IMU_LEAD_S)]
    assert import_main(argv + offsets) == 0
    rows = _logs(out)
    assert len(rows) == N_FRAMES
    for row, t in zip(rows, frame_times()):
        assert float(row["t_frame_s"]) == pytest.approx(t, abs=1e-6)
        assert float(row["speedometer_mps"]) == pytest.approx(speed_mps(t), abs=1e-6)
        assert float(row["imu_yaw_deg"]) == pytest.approx(yaw_deg(t), abs=1e-6)
    info = json.loads((out / "dataset.json").read_text())
    assert "--speed-offset" in info["clocks"]["speedometer_mps"]
    assert "--imu-offset" in info["clocks"]["imu_yaw_deg"]
    assert info["resampling"]["stream_offsets_s"] == {
        "speed": SPEED_LAG_S,
        "attitude": -IMU_LEAD_S,
    }


def test_without_the_offsets_each_signal_is_off_by_its_slope_times_the_offset(bag, tmp_path):
    path, camera = bag
    out = tmp_path / "ds"
    import_recording(path, out, camera=camera, quiet=True)
    for row, t in zip(_logs(out), frame_times()):
        # at camera time t the stamps say t, i.e. samples taken at camera time t + lag
        assert float(row["speedometer_mps"]) == pytest.approx(speed_mps(t + SPEED_LAG_S), abs=1e-6)
        assert float(row["imu_yaw_deg"]) == pytest.approx(yaw_deg(t - IMU_LEAD_S), abs=1e-6)


def test_an_offset_for_a_stream_not_imported_is_one_clear_error(bag, tmp_path):
    path, camera = bag
    logs = tmp_path / "speed.csv"
    logs.write_text(
        "t_s,speedometer_mps\n" + "".join(f"{T0 + k / 10!r},12.0\n" for k in range(-5, 12))
    )
    with pytest.raises(DatasetError, match=r"--speed-offset 0.35: no speed stream is imported"):
        import_recording(
            path, tmp_path / "ds", camera=camera, logs=logs, quiet=True,
            stream_offsets_s={"speed": SPEED_LAG_S},
        )  # fmt: skip
    assert not (tmp_path / "ds" / "dataset.json").exists()
