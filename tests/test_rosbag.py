"""ROS bags in (frames/sources/rosbag.py) and out (frames/export.py).

Bags are written here directly with rosbags' writers (ROS 2 sqlite3, ROS 2 MCAP, ROS 1), not
through the exporter; expected values are closed forms written in the test: the Bayer sites of
a lit red channel, the BGR -> RGB order, K's pixel-centre convention, the attitude of a
quaternion q_z(yaw) q_y(pitch) q_x(roll) built here by quaternion products.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from frames.errors import DatasetError
from test_fuzz_readers import _mutate  # the mutations the other readers are fuzzed with
from frames.sources.base import CLOCK_HEADER, CLOCK_RECEIVE, BadFrame, SourceFrame
from frames.sources.rosbag import open_bag

KINDS = ("ros2", "mcap", "ros1")
H, W = 6, 8  # tiny frames


def typestore(kind: str):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)


def write_bag(path: Path, kind: str, messages) -> Path:
    """messages: (topic, receive_ns, message) in any order, written in receive order."""
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin, Writer as Writer2

    ts = typestore(kind)
    if kind == "ros1":
        path = path.with_suffix(".bag")
        writer, serialize = Writer1(path), ts.serialize_ros1
    else:
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer, serialize = Writer2(path, version=9, storage_plugin=plugin), ts.serialize_cdr
    conns = {}
    with writer:
        for topic, t_ns, msg in sorted(messages, key=lambda m: m[1]):
            msgtype = msg.__msgtype__
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
            writer.write(conns[topic], t_ns, serialize(msg, msgtype))
    return path


class Msgs:
    """Message constructors of one typestore (ROS 1's Header has a seq, its CameraInfo K, D)."""

    def __init__(self, kind: str):
        self.kind, self.ts = kind, typestore(kind)
        self.T = lambda name: self.ts.types[name]

    def header(self, t_s: float, frame: str = "camera"):
        sec = math.floor(t_s)
        stamp = self.T("builtin_interfaces/msg/Time")(sec=sec, nanosec=round((t_s - sec) * 1e9))
        extra = {"seq": 0} if self.kind == "ros1" else {}
        return self.T("std_msgs/msg/Header")(stamp=stamp, frame_id=frame, **extra)

    def image(self, t_s, pixels: np.ndarray, encoding: str, step=None, bigendian=0, data=None):
        h, w = pixels.shape[:2]
        raw = np.ascontiguousarray(pixels).view(np.uint8).reshape(h, -1)
        step = raw.shape[1] if step is None else step
        padded = np.zeros((h, step), np.uint8)
        padded[:, : raw.shape[1]] = raw
        return self.T("sensor_msgs/msg/Image")(
            header=self.header(t_s), height=h, width=w, encoding=encoding,
            is_bigendian=bigendian, step=step, data=padded.ravel() if data is None else data,
        )  # fmt: skip

    def compressed(self, t_s, fmt: str, data: bytes):
        return self.T("sensor_msgs/msg/CompressedImage")(
            header=self.header(t_s), format=fmt, data=np.frombuffer(data, np.uint8)
        )

    def camera_info(self, t_s, K, D, model="plumb_bob"):
        R = np.eye(3).ravel()
        P = np.zeros(12)
        f = ("D", "K", "R", "P") if self.kind == "ros1" else ("d", "k", "r", "p")
        roi = self.T("sensor_msgs/msg/RegionOfInterest")(
            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
        )
        arrays = dict(zip(f, (np.asarray(D, float), np.asarray(K, float), R, P)))
        return self.T("sensor_msgs/msg/CameraInfo")(
            header=self.header(t_s), height=H, width=W, distortion_model=model,
            binning_x=0, binning_y=0, roi=roi, **arrays,
        )  # fmt: skip

    def vec(self, x=0.0, y=0.0, z=0.0):
        return self.T("geometry_msgs/msg/Vector3")(x=x, y=y, z=z)

    def quat(self, x, y, z, w):
        return self.T("geometry_msgs/msg/Quaternion")(x=x, y=y, z=z, w=w)

    def odometry(self, t_s, vx, vy=0.0):
        twist = self.T("geometry_msgs/msg/Twist")(linear=self.vec(vx, vy), angular=self.vec())
        pose = self.T("geometry_msgs/msg/Pose")(
            position=self.T("geometry_msgs/msg/Point")(x=0.0, y=0.0, z=0.0),
            orientation=self.quat(0.0, 0.0, 0.0, 1.0),
        )
        return self.T("nav_msgs/msg/Odometry")(
            header=self.header(t_s, "odom"), child_frame_id="base_link",
            pose=self.T("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=np.zeros(36)),
            twist=self.T("geometry_msgs/msg/TwistWithCovariance")(
                twist=twist, covariance=np.zeros(36)),
        )  # fmt: skip

    def imu(self, t_s, q):
        z9 = np.zeros(9)
        return self.T("sensor_msgs/msg/Imu")(
            header=self.header(t_s, "imu"), orientation=self.quat(*q), orientation_covariance=z9,
            angular_velocity=self.vec(), angular_velocity_covariance=z9,
            linear_acceleration=self.vec(), linear_acceleration_covariance=z9,
        )  # fmt: skip

    def navsat(self, t_s, lat, lon, alt, status=0):
        st_ = self.T("sensor_msgs/msg/NavSatStatus")(status=status, service=1)
        return self.T("sensor_msgs/msg/NavSatFix")(
            header=self.header(t_s, "gps"), status=st_, latitude=lat, longitude=lon,
            altitude=alt, position_covariance=np.zeros(9), position_covariance_type=0,
        )  # fmt: skip


def ns(t_s: float) -> int:
    return round(t_s * 1e9)


# --- closed forms written here (independent of frames.sources.rosbag_msgs) ---------------------
def qmul(a, b):
    """Hamilton product of quaternions (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def axis_quat(axis: int, deg: float):
    q = [0.0, 0.0, 0.0, math.cos(math.radians(deg) / 2)]
    q[axis] = math.sin(math.radians(deg) / 2)
    return tuple(q)


def rich_bag(tmp_path: Path, kind: str) -> Path:
    """One bag of everything: images of five encodings, CameraInfo, 50 Hz odometry, IMU, GNSS."""
    m = Msgs(kind)
    ramp16 = (np.arange(H * W, dtype=np.uint16).reshape(H, W) * 1000 + 7).astype(np.uint16)
    mosaic = np.full((H, W), 10, np.uint8)
    mosaic[0::2, 0::2] = 250  # RGGB: the R sites are (even row, even column)
    bgr = np.zeros((H, W, 3), np.uint8)
    bgr[..., 0], bgr[..., 1], bgr[..., 2] = 30, 60, 200  # stored B, G, R
    import cv2

    ok, png = cv2.imencode(".png", bgr)  # OpenCV writes its BGR input as an RGB PNG
    assert ok
    frames = [
        m.image(10.0, ramp16, "mono16"),
        m.image(10.1, mosaic, "bayer_rggb8"),
        m.image(10.2, bgr, "bgr8"),
        m.image(10.3, mosaic, "yuv422"),  # not read: a BadFrame naming it
        m.image(10.4, ramp16.byteswap(), "mono16", bigendian=1, step=W * 2 + 6),
    ]
    msgs = [("/cam/image", ns(10.0 + 0.1 * i + 0.004), f) for i, f in enumerate(frames)]
    png_msg = m.compressed(10.3, "bgr8; png compressed bgr8", png.tobytes())
    msgs.append(("/cam/image/compressed", ns(10.3), png_msg))
    K = [400.0, 0, 3.5, 0, 410.0, 2.5, 0, 0, 1]
    msgs.append(
        ("/cam/camera_info", ns(10.0),
         m.camera_info(10.0, K, [-0.1, 0.01, 1e-3, -2e-3, 0.02]))
    )  # fmt: skip
    # Odometry at 50 Hz on its own stamps (its clock 3.25 s behind the camera's), received late.
    for i in range(30):
        t = 6.75 + i / 50
        msgs.append(("/odom", ns(t + 3.25 + 0.002), m.odometry(t, 10 + i, 1.0)))
    q = qmul(qmul(axis_quat(2, 30.0), axis_quat(1, 10.0)), axis_quat(0, -5.0))
    for i in range(5):
        msgs.append(("/imu", ns(10.0 + i / 100), m.imu(10.0 + i / 100, q)))
    no_orientation = m.imu(10.05, q)
    no_orientation.orientation_covariance[0] = -1.0  # sensor_msgs/Imu: "no estimate"
    msgs.append(("/imu", ns(10.05), no_orientation))
    for i, t in enumerate((10.0, 10.1, 10.05, 10.2)):  # the third goes backwards
        msgs.append(
            ("/gps/fix", ns(10.0 + i / 10), m.navsat(t, 48.1 + i, 11.5, 520.0))
        )  # fmt: skip
    return write_bag(tmp_path / f"rich-{kind}", kind, msgs)


@pytest.fixture(scope="module", params=KINDS)
def rich(request, tmp_path_factory):
    return request.param, rich_bag(tmp_path_factory.mktemp(request.param), request.param)


def test_the_bag_kind_and_its_streams(rich):
    kind, path = rich
    bag = open_bag(path)
    assert bag.kind == kind
    info = {s.name: s for s in bag.streams()}
    assert {n: s.kind for n, s in info.items()} == {
        "/cam/image": "image",
        "/cam/image/compressed": "image",
        "/cam/camera_info": "camera_info",
        "/odom": "speed",
        "/imu": "imu",
        "/gps/fix": "gnss",
    }
    cam = info["/cam/image"]
    assert (cam.count, cam.encoding, cam.clock) == (5, "mono16", CLOCK_HEADER)
    assert cam.t_first_s == pytest.approx(10.0) and cam.t_last_s == pytest.approx(10.4)
    assert cam.latency_s == pytest.approx(-0.004, abs=1e-6)  # header stamp minus receive time
    odom = info["/odom"]
    assert odom.count == 30 and odom.rate_hz == pytest.approx(50.0, rel=1e-6)
    assert odom.max_gap_s == pytest.approx(0.02, abs=1e-6)
    assert odom.latency_s == pytest.approx(-3.252, abs=1e-6) and odom.latency_jitter_s < 1e-6
    assert any("does not increase" in n for n in info["/gps/fix"].notes)


def test_pixels_come_out_as_recorded(rich):
    kind, path = rich
    bag = open_bag(path)
    with pytest.raises(DatasetError, match="2 image topics .*choose one"):
        list(bag.frames())
    out = list(bag.frames("/cam/image"))
    good = {f.frame_id: f for f in out if isinstance(f, SourceFrame)}
    bad = [f for f in out if isinstance(f, BadFrame)]
    ramp16 = (np.arange(H * W, dtype=np.uint16).reshape(H, W) * 1000 + 7).astype(np.uint16)
    f0 = good["f000000"]
    assert f0.layout == "grey" and f0.pixels.dtype == np.uint16
    np.testing.assert_array_equal(f0.pixels, ramp16)
    assert (f0.t_s, f0.clock) == (pytest.approx(10.0), CLOCK_HEADER)
    assert f0.receive_t_s == pytest.approx(10.004)
    f0.pixels[0, 0] = 1  # a fresh writable copy, not the bag's read-only buffer
    # The mosaic stays a mosaic, its pattern the encoding's: light on the R sites of RGGB.
    mos = good["f000001"]
    assert mos.layout == "RGGB" and mos.pixels.shape == (H, W)
    assert (mos.pixels[0::2, 0::2] == 250).all() and (mos.pixels[1::2, :] == 10).all()
    png = next(bag.frames("/cam/image/compressed"))
    for rgb in (good["f000002"], png):  # bgr8 and a png of it: R, G, B order
        assert rgb.layout == "rgb" and rgb.pixels.shape == (H, W, 3)
        assert tuple(rgb.pixels[2, 3]) == (200, 60, 30)
    assert [b.frame_id for b in bad] == ["f000003"] and "yuv422" in bad[0].reason
    # big-endian, rows padded to a longer step
    np.testing.assert_array_equal(good["f000004"].pixels, ramp16)


def test_camera_info_in_both_spellings(rich):
    kind, path = rich
    cam = open_bag(path).camera_info()
    # ROS's K: pixel centres at integers; here the origin is the top-left pixel's corner (+0.5).
    assert (cam["fx_px"], cam["fy_px"], cam["cx_px"], cam["cy_px"]) == (400.0, 410.0, 4.0, 3.0)
    assert (cam["width_px"], cam["height_px"]) == (W, H)
    assert cam["distortion_model"] == "plumb_bob"
    assert (cam["k1"], cam["k2"], cam["p1"], cam["p2"], cam["k3"]) == (
        -0.1,
        0.01,
        1e-3,
        -2e-3,
        0.02,
    )
    assert ("ROS 1 K, D" if kind == "ros1" else "ROS 2 k, d") in cam["source"]


def test_signals_at_their_own_rates(rich):
    kind, path = rich
    bag = open_bag(path)
    odom = bag.signal("/odom")
    np.testing.assert_allclose(odom.t_s, 6.75 + np.arange(30) / 50, atol=1e-9)
    assert odom.clock == CLOCK_HEADER
    np.testing.assert_allclose(odom.columns["speedometer_mps"], 10 + np.arange(30))
    np.testing.assert_allclose(odom.columns["speed_norm_mps"], np.hypot(10 + np.arange(30), 1.0))
    np.testing.assert_allclose(odom.columns["receive_t_s"] - odom.t_s, 3.252, atol=1e-6)
    # q = q_z(30) q_y(10) q_x(-5), ROS axes (x forward, y left, z up): yaw 30, the nose 10 deg
    # down (pitch -10 here: positive = optical axis up), roll -5.
    imu = bag.signal("/imu")
    for col, want in (("imu_yaw_deg", 30.0), ("imu_pitch_deg", -10.0), ("imu_roll_deg", -5.0)):
        np.testing.assert_allclose(imu.columns[col], want, atol=1e-9)
    assert imu.t_s.size == 5 and any("1 message(s) carry no value" in n for n in imu.notes)
    gnss = bag.signal("/gps/fix")
    np.testing.assert_allclose(gnss.t_s, [10.0, 10.1, 10.2])  # the backward sample dropped
    np.testing.assert_allclose(gnss.columns["lat_deg"], [48.1, 49.1, 51.1])
    assert any("went backwards dropped" in n for n in gnss.notes)


def test_a_can_speed_float_topic_on_receive_time(tmp_path):
    m = Msgs("ros2")
    f64 = m.T("std_msgs/msg/Float64")
    msgs = [("/vehicle/can_speed", ns(1 + i / 100), f64(data=2.0 * i)) for i in range(5)]
    msgs.append(("/chatter", ns(1), f64(data=1.0)))  # no "speed": other
    bag = open_bag(write_bag(tmp_path / "can", "ros2", msgs))
    kinds = {s.name: s.kind for s in bag.streams()}
    assert kinds == {"/vehicle/can_speed": "speed", "/chatter": "other"}
    sig = bag.signal("/vehicle/can_speed")
    assert sig.clock == CLOCK_RECEIVE
    np.testing.assert_allclose(sig.columns["speedometer_mps"], 2.0 * np.arange(5))


def test_unstamped_messages_and_an_uncalibrated_camera(tmp_path, kind="ros1"):
    m = Msgs(kind)
    twist = m.T("geometry_msgs/msg/TwistStamped")
    msgs = [
        (
            "/twist",
            ns(5 + i / 20),
            twist(header=m.header(0.0), twist=m.odometry(0, 3.0).twist.twist),
        )
        for i in range(4)
    ]  # a driver that leaves header stamps at 0
    msgs.append(("/cam/image", ns(5), m.image(0.0, np.zeros((H, W), np.uint8), "mono8")))
    msgs.append(("/cam/camera_info", ns(5), m.camera_info(0.0, np.zeros(9), [], model="")))
    bag = open_bag(write_bag(tmp_path / "unstamped", kind, msgs))
    info = {s.name: s for s in bag.streams()}
    assert info["/twist"].clock == CLOCK_RECEIVE and info["/twist"].rate_hz == pytest.approx(20)
    sig = bag.signal("/twist")
    assert sig.clock == CLOCK_RECEIVE and any("every header stamp is 0" in n for n in sig.notes)
    np.testing.assert_allclose(sig.t_s, 5 + np.arange(4) / 20)
    (frame,) = bag.frames()
    assert (frame.t_s, frame.clock) == (pytest.approx(5.0), CLOCK_RECEIVE)
    cam = bag.camera_info()  # K = 0: the size only, so that camera.json gives the rest
    assert "fx_px" not in cam and cam["width_px"] == W and "not calibrated" in cam["notes"][0]


def test_no_image_topic_is_one_clear_error(tmp_path):
    m = Msgs("mcap")
    path = write_bag(tmp_path / "noimg", "mcap", [("/imu", 1, m.imu(0, (0, 0, 0, 1)))])
    with pytest.raises(DatasetError, match=r"0 image topics.*/imu \(sensor_msgs/msg/Imu\)"):
        list(open_bag(path).frames())
    with pytest.raises(DatasetError, match="no topic '/cam'"):
        list(open_bag(path).frames("/cam"))
    with pytest.raises(DatasetError, match="not a ROS bag"):
        open_bag(tmp_path / "noimg" / "metadata.yaml")


# --- damaged bags: the good messages, one clear line, no traceback ------------------------------
def image_bag(tmp_path: Path, kind: str, n: int = 12) -> Path:
    m = Msgs(kind)
    px = np.arange(64 * 48, dtype=np.uint16).reshape(48, 64)
    msgs = [("/cam/image", ns(1 + i / 36), m.image(1 + i / 36, px + i, "mono16")) for i in range(n)]
    return write_bag(tmp_path / f"img-{kind}", kind, msgs)


def storage_file(path: Path) -> Path:
    return (
        path if path.is_file() else next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))
    )


def cut(path: Path, fraction: float) -> Path:
    f = storage_file(path)
    f.write_bytes(f.read_bytes()[: int(f.stat().st_size * fraction)])
    return path


def test_a_truncated_sqlite_bag_keeps_the_good_frames_and_says_where_it_ends(tmp_path):
    out = list(open_bag(cut(image_bag(tmp_path, "ros2"), 0.99)).frames())
    good = [x for x in out if isinstance(x, SourceFrame)]
    assert 0 < len(good) < 12
    for x in good:
        want = np.arange(64 * 48).reshape(48, 64) + int(x.frame_id[1:])
        np.testing.assert_array_equal(x.pixels, want)
    (bad,) = [x for x in out if isinstance(x, BadFrame)]
    assert f"ends early or is damaged after {len(good)} message(s)" in bad.reason


@pytest.mark.parametrize("kind, repair", [("ros1", "rosbag reindex"), ("mcap", "mcap recover")])
def test_a_bag_cut_before_its_index_is_one_line_naming_the_repair(tmp_path, kind, repair):
    path = cut(image_bag(tmp_path, kind), 0.6)
    with pytest.raises(DatasetError, match=f"{path}.*{repair}"):
        open_bag(path)


FUZZ = settings(
    max_examples=int(os.environ.get("V2V_FUZZ_EXAMPLES", 25)),
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@pytest.fixture(scope="module")
def fuzz_bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    return {k: image_bag(root, k, n=4) for k in KINDS}


@pytest.mark.slow
@pytest.mark.parametrize("kind", KINDS)
@FUZZ
@given(data=st.data())
def test_mutated_bags_raise_dataset_error_or_read(fuzz_bags, kind, data, tmp_path_factory):
    src = fuzz_bags[kind]
    dst = tmp_path_factory.mktemp("m") / src.name
    shutil.copytree(src, dst) if src.is_dir() else shutil.copy(src, dst)
    f = storage_file(dst)
    f.write_bytes(_mutate(f.read_bytes(), data.draw))
    try:
        bag = open_bag(dst)
        bag.streams()
        for x in bag.frames():
            assert isinstance(x, (SourceFrame, BadFrame))
        bag.camera_info()
    except DatasetError as e:
        assert str(dst) in str(e)


# --- the other way: a dataset exported, read back through open_bag ------------------------------
def tiny_dataset(root: Path) -> Path:
    """Two tracks of three 12 x 16 frames written with frames.exr (no render), logs with a known
    attitude and speed, truth with known relative positions."""
    from frames.exr import write_frame
    from frames.header import FrameMeta
    from frames.tables import TRUTH_COLUMNS, write_logs, write_truth

    logs, truth = [], []
    rng = np.random.default_rng(7)
    for track in (0, 1):
        for i in range(3):
            fid, t = f"t{track:03d}_f{i:05d}", i / 36
            meta = FrameMeta(
                frame_id=fid, t_frame_s=t, width_px=16, height_px=12, fx_px=20.0, fy_px=21.0,
                cx_px=8.0, cy_px=6.0, shutter_mode="rolling", readout_s=0.01,
                line_time_s=0.01 / 12, line_time_convention="T/H",
                readout_direction="top_to_bottom", timestamp_ref="first_row_start",
                exposure_s=0.001, track=track, frame_index=i,
            )  # fmt: skip
            rgb = rng.uniform(0, 3.0, (12, 16, 3)).astype(np.float32)
            write_frame(root / "frames" / f"{fid}.exr", meta, rgb)
            att = {"imu_yaw_deg": 2.0 + i, "imu_pitch_deg": -1.5, "imu_roll_deg": 0.5 * track}
            logs.append({"frame_id": fid, "t_frame_s": t, "speedometer_mps": 20.0 + i,
                         **att, "track": track, "frame_index": i})  # fmt: skip
            row = dict.fromkeys(TRUTH_COLUMNS, 0.0)
            row.update(frame_id=fid, track=track, frame_index=i, t_true_s=t)
            row.update(rel_x_m=30.0 - i, rel_y_m=0.25 * track, rel_z_m=-0.1, target_speed_mps=18.0)
            truth.append(row)
    write_logs(root / "logs.csv", logs)
    write_truth(root / "truth.csv", truth)
    return root


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_dataset(tmp_path_factory.mktemp("tiny"))


def dataset_listing(path: Path) -> dict:
    """The exporter's /v2v/dataset JSON, read here with rosbags directly."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        conns = [c for c in r.connections if c.topic == "/v2v/dataset"]
        (_, _, raw), *_ = r.messages(connections=conns)
        return json.loads(r.deserialize(raw, conns[0].msgtype).data)


EXPORTS = [("bag", "out-bag", "ros2"), ("mcap", "out.mcap", "mcap"), ("ros1", "out.bag", "ros1")]


@pytest.mark.parametrize("to, name, kind", EXPORTS)
def test_an_exported_dataset_reads_back_the_same(tiny, tmp_path, to, name, kind):
    from frames.dataset import open_dataset
    from frames.exr import read_signal
    from frames.export import main
    from frames.camera_desc import load_camera
    from frames.tables import read_truth

    out = tmp_path / name
    assert main([str(tiny), "--to", to, str(out), "--start-s", "100", "--quiet"]) == 0
    bag = open_bag(out)
    assert bag.kind == kind
    ds = open_dataset(tiny)
    # Bag times: 100 s + t_frame_s; track 1 begins 1 s (--track-gap-s) after track 0's last frame.
    want_t = {f"t000_f{i:05d}": 100 + i / 36 for i in range(3)}
    want_t.update({f"t001_f{i:05d}": 100 + 2 / 36 + 1.0 + i / 36 for i in range(3)})
    listing = dataset_listing(out)
    ids = [row[0] for row in listing["frames"]]
    assert ids == sorted(want_t)
    frames = list(bag.frames())
    assert all(isinstance(f, SourceFrame) for f in frames) and len(frames) == 6
    assert [f.frame_id for f in frames] == ids  # the dataset's ids, from the listing
    assert [(f.track, f.frame_index) for f in frames] == [(k, i) for k in (0, 1) for i in range(3)]
    for fid, f in zip(ids, frames):
        assert f.t_s == pytest.approx(want_t[fid], abs=1e-9) and f.clock == CLOCK_HEADER
        np.testing.assert_array_equal(f.pixels, read_signal(ds.frame_paths[fid])[1])  # exact
        assert f.response == "linear"
    cam = bag.camera_info()
    assert [cam[k] for k in ("fx_px", "fy_px", "cx_px", "cy_px", "width_px")] == [20, 21, 8, 6, 16]
    cam_json = load_camera(out.with_name(out.name + ".camera.json"))  # import's own check
    truth = read_truth(out.with_name(out.name + ".truth.csv"))  # on the bag's clock
    assert list(truth["frame_id"]) == ids
    np.testing.assert_allclose(truth["t_true_s"], [want_t[f] for f in ids], atol=1e-9)
    np.testing.assert_array_equal(truth["rel_x_m"], ds.truth["rel_x_m"])
    lamps = json.loads(out.with_name(out.name + ".lamps.json").read_text())
    assert lamps == ds.lamps
    assert cam_json["radiance_per_dn"] == 1.0 and cam_json["readout_s"] == 0.01
    streams = {s.name: s.kind for s in bag.streams()}
    assert [n for n, k in streams.items() if k == "speed"] == ["/vehicle/twist"]
    speed, imu = bag.signal("/vehicle/twist"), bag.signal("/imu/data")
    np.testing.assert_allclose(speed.t_s, [want_t[f] for f in ids], atol=1e-9)
    np.testing.assert_allclose(speed.columns["speedometer_mps"], [20, 21, 22] * 2)
    np.testing.assert_allclose(imu.columns["imu_yaw_deg"], [2, 3, 4] * 2, atol=1e-9)
    np.testing.assert_allclose(imu.columns["imu_pitch_deg"], -1.5, atol=1e-9)
    np.testing.assert_allclose(imu.columns["imu_roll_deg"], [0] * 3 + [0.5] * 3, atol=1e-9)
    ref = bag.signal("/v2v/reference")
    np.testing.assert_allclose(ref.columns["rel_x_m"], [30, 29, 28] * 2)
    np.testing.assert_allclose(ref.columns["rel_y_m"], [0] * 3 + [0.25] * 3)
    np.testing.assert_allclose(ref.columns["target_speed_mps"], 18.0)


def test_mono16_export_declares_its_scale(tiny, tmp_path):
    from frames.dataset import open_dataset
    from frames.exr import read_signal
    from frames.export import export_bag

    out = tmp_path / "m16"
    summary = export_bag(tiny, "bag", out, encoding="mono16", quiet=True)
    ds = open_dataset(tiny)
    values = {f: read_signal(p)[1] for f, p in ds.frame_paths.items()}
    peak = max(float(v.max()) for v in values.values())
    K = summary["dn_per_unit"]  # a power of two: the largest with peak x K <= 65535
    assert math.log2(K) == int(math.log2(K)) and 32767 < peak * K <= 65535
    assert summary["camera"]["radiance_per_dn"] == 1.0 / K and summary["clipped_px"] == 0
    ids = [row[0] for row in dataset_listing(out)["frames"]]
    for fid, f in zip(ids, open_bag(out).frames()):
        assert f.pixels.dtype == np.uint16
        np.testing.assert_allclose(f.pixels / K, values[fid], atol=0.5 / K, rtol=0)


def test_export_refuses_an_existing_out_and_writes_video_through_the_same_command(
    tiny, tmp_path, capsys
):
    from frames.export import main
    from frames.sources.video import open_video

    (tmp_path / "taken").mkdir()
    assert main([str(tiny), "--to", "bag", str(tmp_path / "taken"), "--quiet"]) == 2
    assert "exists already" in capsys.readouterr().err
    assert not list(tmp_path.glob(".tmp-*"))
    video = tmp_path / "v.mkv"
    assert main([str(tiny), "--to", "video", str(video), "--codec", "ffv1"]) == 0
    assert "ffv1" in capsys.readouterr().out
    n = len(list((tiny / "frames").glob("*.exr")))
    assert sum(1 for _ in open_video(video).frames()) == n


@pytest.mark.slow
def test_a_rendered_dataset_round_trips_through_every_bag_kind(tmp_path):
    from _datasets import reference
    from frames.dataset import open_dataset
    from frames.exr import read_signal
    from frames.export import export_bag

    ds_root = reference()
    ds = open_dataset(ds_root)
    for to, name, kind in EXPORTS:
        out = tmp_path / name
        summary = export_bag(ds_root, to, out, quiet=True)
        assert summary["written"] == len(ds.frame_paths) and not summary["skipped"]
        ids = [row[0] for row in dataset_listing(out)["frames"]]
        bag = open_bag(out)
        for fid, f in zip(ids, bag.frames(), strict=True):
            meta, signal = read_signal(ds.frame_paths[fid])
            np.testing.assert_array_equal(f.pixels, signal)
        rel = bag.signal("/v2v/reference").columns["rel_x_m"]
        np.testing.assert_array_equal(rel, [ds.truth_row(f)["rel_x_m"] for f in ids])
        assert bag.camera_info()["cx_px"] == meta.cx_px


@pytest.mark.parametrize("pattern", ["rggb", "bggr", "grbg", "gbrg"])
@pytest.mark.parametrize("bits", [8, 16])
def test_every_bayer_order_keeps_its_pattern_and_values(pattern, bits):
    from frames.sources.rosbag_msgs import decode_image

    # The site colours of the pattern, written here: row 0 = letters 0 1, row 1 = letters 2 3.
    sites = np.array(list(pattern.upper())).reshape(2, 2)
    red = np.tile(sites == "R", (H // 2, W // 2))
    dtype = np.uint8 if bits == 8 else np.uint16
    mosaic = np.where(red, 200 if bits == 8 else 60000, 5).astype(dtype)
    big = bits == 16  # 16-bit as a big-endian camera sends it
    data = (mosaic.astype(">u2") if big else mosaic).tobytes()
    pixels, layout = decode_image(f"bayer_{pattern}{bits}", H, W, W * bits // 8, int(big), data)
    assert layout == pattern.upper() and pixels.dtype == dtype
    np.testing.assert_array_equal(pixels, mosaic)


def test_mono8_rgb8_and_jpeg():
    import cv2

    from frames.sources.rosbag_msgs import decode_compressed, decode_image

    grey = np.arange(H * W, dtype=np.uint8).reshape(H, W)
    px, layout = decode_image("mono8", H, W, W, 0, grey.tobytes())
    assert layout == "grey" and (px == grey).all()
    rgb = np.dstack([grey, grey // 2, 255 - grey])
    px, layout = decode_image("rgb8", H, W, W * 3, 0, rgb.tobytes())
    assert layout == "rgb" and (px == rgb).all()
    flat = np.zeros((16, 16, 3), np.uint8)
    flat[...] = (40, 90, 220)  # B, G, R for OpenCV
    ok, jpg = cv2.imencode(".jpg", flat, [cv2.IMWRITE_JPEG_QUALITY, 100])
    px, layout = decode_compressed("jpeg", jpg.tobytes())
    assert layout == "rgb" and np.abs(px[8, 8].astype(int) - (220, 90, 40)).max() <= 3
