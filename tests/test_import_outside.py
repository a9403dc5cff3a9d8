"""Recordings made outside the project, imported with one `v2v import` each, diagnose as the
same frames imported from a folder (issue 24's "done when").

One small render (the walk-through's scene, a 5 ms clock offset hidden) is written here the way a
test car's tools would write it, without the project's exporter: 16-bit grey PNGs with a sidecar
of stamps and a 50 Hz logs.csv on the vehicle clock (0.3 s from the camera's); a ROS 2 MCAP bag
and a ROS 1 bag written with rosbags' own writers (mono16 sensor_msgs/Image, CameraInfo in each
spelling, geometry_msgs/TwistStamped speed at 50 Hz and sensor_msgs/Imu at 100 Hz on their own
sample instants); an 8-bit H.264 MP4 written with PyAV (sRGB curve with headroom, as a dashcam
encodes, not the brightest pixel at 255) with the 50 Hz logs.csv, and the same codes stored
losslessly; an MCAP whose stamps mark mid-exposure; and an MCAP with both vehicles'
sensor_msgs/NavSatFix as its reference (frames/gnss_fix.py) beside a gnss.csv of the same
samples. Frame stamps are absolute (Unix-like) times; tracks lie 1 s apart.

Expected values come from the closed forms written here: the sRGB curve of IEC 61966-2-1, the
mid-exposure instant (H - 1) x line_time / 2 + exposure / 2 after the first row's start, the
reference moved along the vehicles' constant speeds by that instant.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from _datasets import render_small, v2v

pytestmark = pytest.mark.slow

T0 = 1_735_100_000.25  # camera-clock (Unix) time of the first track's start, s
TRACK_GAP_S = 1.0  # track k starts k s after track 0
LOGS_OFFSET_S = 0.3  # camera time = vehicle-clock t_s + 0.3 s
DN_PER_RADIANCE = 40000.0  # 16-bit DN per W m^-2 sr^-1 (the brightest lamp pixel: 40000 DN)
VIDEO_WHITE = 1.6  # the video's full code in radiance: headroom above the brightest pixel (1.0)
SETS = (
    "sweep.ego_speeds_mps=[10,30]",
    "sweep.target_speeds_mps=[0]",
    "sweep.gaps_m=[8]",
    "sweep.lateral_offsets_m=[0,1.0]",
    "sweep.n_frames=4",
    "camera.mount_height_m=1.2",
)
HIDDEN = {"name": "clock_offset", "params": {"offset_s": 0.005}}
CANDIDATES = ("clock_offset", "readout_time", "speedometer", "camera_attitude")
# The lossy 8-bit video's cost, measured by this test (docs/recordings.md states it).
VIDEO_POS_TOL_M = 0.02


# --- the recording, as plain arrays -------------------------------------------------------------
def read_csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def write_csv(path: Path, rows: list[dict]) -> Path:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: repr(v) if isinstance(v, float) else v for k, v in r.items()})
    return path


def recording(render: Path) -> dict:
    """The render as a recording: frames f000000.. in time order, absolute stamps, the linear
    red channel (W m^-2 sr^-1), per-frame speed, truth rows renamed and moved in time."""
    from frames.exr import read_frame

    logs = {r["frame_id"]: r for r in read_csv(render / "logs.csv")}
    truth = {r["frame_id"]: r for r in read_csv(render / "truth.csv")}
    order = sorted(logs, key=lambda f: (int(logs[f]["track"]), int(logs[f]["frame_index"])))
    rec = {"id": [], "t": [], "red": [], "speed": [], "att": [], "truth": []}
    for i, fid in enumerate(order):
        shift = T0 + TRACK_GAP_S * int(logs[fid]["track"])
        fr = read_frame(render / "frames" / f"{fid}.exr")
        new = f"f{i:06d}"
        rec["id"].append(new)
        rec["t"].append(shift + float(logs[fid]["t_frame_s"]))
        rec["red"].append(np.asarray(fr.rgb[..., 0], dtype=np.float64))  # (H, W)
        rec["speed"].append(float(logs[fid]["speedometer_mps"]))
        rec["att"].append([float(logs[fid][f"imu_{a}_deg"]) for a in ("yaw", "pitch", "roll")])
        row = {k: (v if k in ("frame_id", "track", "frame_index") else float(v))
               for k, v in truth[fid].items()}  # fmt: skip
        row.update(frame_id=new, t_true_s=shift + row["t_true_s"])
        rec["truth"].append(row)
    rec["meta"] = fr.meta
    rec["t"] = np.array(rec["t"])
    return rec


def nearest_frame(rec: dict, t_camera: np.ndarray) -> np.ndarray:
    """Index of the frame nearest each camera-clock time (a log sample takes that frame's
    values: constant over each track, so interpolation at a frame gives its logged value)."""
    return np.abs(rec["t"][None, :] - np.asarray(t_camera)[:, None]).argmin(1)


def sample_times(rec: dict, rate_hz: float, phase_s: float) -> np.ndarray:
    """A signal's sample instants (camera clock) covering the recording, at its own rate."""
    n = int((rec["t"][-1] - rec["t"][0] + 1.0) * rate_hz)
    return rec["t"][0] - 0.5 + phase_s + np.arange(n) / rate_hz


def logs_50hz(rec: dict, path: Path) -> Path:
    """logs.csv at 50 Hz on the vehicle clock (t_s = camera time - LOGS_OFFSET_S)."""
    tc = sample_times(rec, 50.0, 0.0073)
    k = nearest_frame(rec, tc)
    rows = [
        {
            "t_s": float(t - LOGS_OFFSET_S),
            "speedometer_mps": rec["speed"][j],
            "imu_yaw_deg": rec["att"][j][0],
            "imu_pitch_deg": rec["att"][j][1],
            "imu_roll_deg": rec["att"][j][2],
            "can_id": 0x1F0,
        }
        for t, j in zip(tc, k)
    ]
    return write_csv(path, rows)


def dn16(red: np.ndarray) -> np.ndarray:
    return np.clip(np.round(red * DN_PER_RADIANCE), 0, 65535).astype(np.uint16)


def camera_json(rec: dict, path: Path, intrinsics: bool, **extra) -> Path:
    m = rec["meta"]
    cam = {
        "shutter_mode": m.shutter_mode,
        "readout_s": m.readout_s,
        "exposure_s": m.exposure_s,
        "readout_direction": m.readout_direction,
        "radiance_per_dn": 1.0 / DN_PER_RADIANCE,
        **extra,
    }
    if intrinsics:
        cam.update({k: getattr(m, k) for k in ("width_px", "height_px", "fx_px", "fy_px")})
        cam.update(cx_px=m.cx_px, cy_px=m.cy_px)
    path.write_text(json.dumps(cam))
    return path


def folder(rec: dict, root: Path) -> Path:
    import cv2

    d = root / "folder"
    d.mkdir()
    for fid, red in zip(rec["id"], rec["red"]):
        assert cv2.imwrite(str(d / f"{fid}.png"), dn16(red))
    write_csv(d / "frame_metadata.csv", [{"frame_id": f, "t_s": float(t)}
                                         for f, t in zip(rec["id"], rec["t"])])  # fmt: skip
    return d


# --- bags, with rosbags' own writers ------------------------------------------------------------
def bag(rec: dict, path: Path, kind: str, stamp_shift_s: float = 0.0, fixes=None) -> Path:
    """A ROS 2 MCAP (kind "mcap") or ROS 1 (kind "ros1") bag of the recording: mono16 images
    stamped at t + stamp_shift_s with a 2 ms receive latency, CameraInfo with each image, speed
    at 50 Hz and the IMU at 100 Hz on their own instants (header stamps on the camera clock)."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    m = rec["meta"]

    def header(t_s: float, frame: str):
        ns = round(t_s * 1e9)
        stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame, **({"seq": 0} if ros1 else {}))

    def vec(x=0.0, y=0.0, z=0.0):
        return T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    # ROS's K puts pixel centres at integers, this project's at half-integers (+ 0.5).
    K = np.array([m.fx_px, 0, m.cx_px - 0.5, 0, m.fy_px, m.cy_px - 0.5, 0, 0, 1], float)
    names = ("D", "K", "R", "P") if ros1 else ("d", "k", "r", "p")
    arrays = dict(zip(names, (np.zeros(5), K, np.eye(3).ravel(), np.zeros(12))))
    roi = T["sensor_msgs/msg/RegionOfInterest"](
        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
    )
    msgs = []  # (receive time s, topic, message)
    for t, red in zip(rec["t"] + stamp_shift_s, rec["red"]):
        px = dn16(red)
        data = np.frombuffer(px.astype("<u2").tobytes(), np.uint8)
        img = T["sensor_msgs/msg/Image"](
            header=header(t, "camera"), height=px.shape[0], width=px.shape[1], encoding="mono16",
            is_bigendian=0, step=2 * px.shape[1], data=data,
        )  # fmt: skip
        info = T["sensor_msgs/msg/CameraInfo"](
            header=header(t, "camera"), height=m.height_px, width=m.width_px,
            distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi, **arrays,
        )  # fmt: skip
        msgs += [(t + 0.002, "/cam/image_raw", img), (t + 0.002, "/cam/camera_info", info)]
    t_speed = sample_times(rec, 50.0, 0.0131)
    for t, j in zip(t_speed, nearest_frame(rec, t_speed)):
        twist = T["geometry_msgs/msg/Twist"](linear=vec(rec["speed"][j]), angular=vec())
        msgs.append((t + 0.004, "/vehicle/twist",
                     T["geometry_msgs/msg/TwistStamped"](header=header(t, "base_link"),
                                                         twist=twist)))  # fmt: skip
    t_imu = sample_times(rec, 100.0, 0.0029)
    for t, j in zip(t_imu, nearest_frame(rec, t_imu)):
        yaw, pitch, roll = rec["att"][j]
        q = imu_quaternion(yaw, pitch, roll)
        z9 = np.zeros(9)
        imu = T["sensor_msgs/msg/Imu"](
            header=header(t, "imu"), orientation=T["geometry_msgs/msg/Quaternion"](*q),
            orientation_covariance=z9, angular_velocity=vec(), angular_velocity_covariance=z9,
            linear_acceleration=vec(), linear_acceleration_covariance=z9,
        )  # fmt: skip
        msgs.append((t + 0.001, "/imu/data", imu))
    for topic, t_s, lat, lon, alt in fixes or ():
        status = T["sensor_msgs/msg/NavSatStatus"](status=2, service=1)  # 2: RTK fix
        for t, la, lo, al in zip(t_s, lat, lon, alt):
            fix = T["sensor_msgs/msg/NavSatFix"](
                header=header(t, "gps"), status=status, latitude=la, longitude=lo, altitude=al,
                position_covariance=np.zeros(9), position_covariance_type=0,
            )  # fmt: skip
            msgs.append((t + 0.03, topic, fix))
    return write_bag(path, ts, ros1, msgs)


def imu_quaternion(yaw_deg: float, pitch_deg: float, roll_deg: float) -> tuple:
    """sensor_msgs/Imu orientation (x, y, z, w) = q_z(yaw) q_y(-pitch) q_x(roll): ROS pitch is
    positive nose down, logs.csv's positive optical axis up (docs/recordings.md)."""

    def axis(i: int, deg: float):
        q = [0.0, 0.0, 0.0, math.cos(math.radians(deg) / 2)]
        q[i] = math.sin(math.radians(deg) / 2)
        return q

    def mul(a, b):
        ax, ay, az, aw = a
        bx, by, bz, bw = b
        return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)  # fmt: skip

    return mul(mul(axis(2, yaw_deg), axis(1, -pitch_deg)), axis(0, roll_deg))


def write_bag(path: Path, ts, ros1: bool, msgs: list) -> Path:
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin, Writer as Writer2

    if ros1:
        writer, serialize = Writer1(path), ts.serialize_ros1
    else:
        writer = Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP)
        serialize = ts.serialize_cdr
    conns = {}
    with writer:
        for t, topic, msg in sorted(msgs, key=lambda m: m[0]):
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msg.__msgtype__, typestore=ts)
            writer.write(conns[topic], round(t * 1e9), serialize(msg, msg.__msgtype__))
    return path


# --- an 8-bit dashcam-like video, with PyAV -----------------------------------------------------
def srgb_encode(x: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1, x in [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def video(rec: dict, render: Path, path: Path, codec="libx264", pix_fmt="yuv420p",
          options=(("crf", "18"),)) -> Path:  # fmt: skip
    """H.264 (libx264, crf 18, yuv420p) MP4 of the rendered colour frames, code = 255 x
    srgb(L / VIDEO_WHITE), PTS = the stamps after the first on a 1/90000 s time base."""
    import av
    from fractions import Fraction
    from frames.exr import read_frame

    files = sorted((render / "frames").glob("*.exr"), key=lambda p: _render_order(render, p))
    with av.open(str(path), "w") as out:
        s = out.add_stream(codec, rate=36, options=dict(options))
        s.width, s.height, s.pix_fmt = rec["meta"].width_px, rec["meta"].height_px, pix_fmt
        s.time_base = Fraction(1, 90000)
        for t, p in zip(rec["t"], files):
            rgb = np.asarray(read_frame(p).rgb, dtype=np.float64)
            code = np.round(255 * srgb_encode(rgb / VIDEO_WHITE)).astype(np.uint8)
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(code), format="rgb24")
            frame.pts, frame.time_base = round((t - rec["t"][0]) * 90000), s.time_base
            for packet in s.encode(frame):
                out.mux(packet)
        for packet in s.encode():
            out.mux(packet)
    return path


def _render_order(render: Path, p: Path):
    row = next(r for r in read_csv(render / "logs.csv") if r["frame_id"] == p.stem)
    return int(row["track"]), int(row["frame_index"])


# --- the stamps that mark mid-exposure ----------------------------------------------------------
def mid_exposure_shift_s(meta) -> float:
    """Mean over rows of mid-exposure minus the first row's start: (H - 1) x line time / 2 +
    exposure / 2, line time = readout / H (the render's T/H convention)."""
    assert meta.line_time_convention == "T/H" and meta.shutter_mode == "rolling"
    return (meta.height_px - 1) * (meta.readout_s / meta.height_px) / 2 + meta.exposure_s / 2


def moved_truth(rows: list[dict], dt: float) -> list[dict]:
    """The reference at dt later: both vehicles drive straight along x at constant speed."""
    out = []
    for r in rows:
        ve, vt = r["ego_speed_mps"], r["target_speed_mps"]
        r = dict(r, t_true_s=r["t_true_s"] + dt)
        for k in ("ego_x_m", "cam_x_m"):
            r[k] += ve * dt
        for k in ("target_x_m", "lamp_left_x_m", "lamp_right_x_m"):
            r[k] += vt * dt
        r["rel_x_m"] += (vt - ve) * dt
        out.append(r)
    return out


# --- a reference from both vehicles' GNSS fixes --------------------------------------------------
DATUM = (48.137, 11.575, 520.0)  # lat, lon (deg), WGS84 height (m) of the ego's first fix
ROAD_BEARING_DEG = 30.0  # the road runs 30 deg east of north
GNSS_HZ = 20.0
A_M, F = 6378137.0, 1 / 298.257223563  # WGS84


def _ecef(lat, lon, h):
    lat, lon = np.radians(lat), np.radians(lon)
    e2 = F * (2 - F)
    n = A_M / np.sqrt(1 - e2 * np.sin(lat) ** 2)
    return np.stack([(n + h) * np.cos(lat) * np.cos(lon), (n + h) * np.cos(lat) * np.sin(lon),
                     (n * (1 - e2) + h) * np.sin(lat)], -1)  # fmt: skip


def geodetic(x_road: np.ndarray, y_road: np.ndarray):
    """(lat, lon, h) of road-frame points (x along the road, y left, on the datum's tangent
    plane): road -> east, north -> ECEF -> geodetic by fixed-point iteration on latitude."""
    b = math.radians(ROAD_BEARING_DEG)
    e = x_road * math.sin(b) - y_road * math.cos(b)
    n = x_road * math.cos(b) + y_road * math.sin(b)
    la0, lo0 = math.radians(DATUM[0]), math.radians(DATUM[1])
    east = np.array([-math.sin(lo0), math.cos(lo0), 0.0])
    north = np.array([-math.sin(la0) * math.cos(lo0), -math.sin(la0) * math.sin(lo0),
                      math.cos(la0)])  # fmt: skip
    X, Y, Z = (_ecef(*DATUM) + e[:, None] * east + n[:, None] * north).T
    e2, p = F * (2 - F), np.hypot(X, Y)
    lat = np.arctan2(Z, p * (1 - e2))
    for _ in range(20):
        N = A_M / np.sqrt(1 - e2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - N
        lat = np.arctan2(Z, p * (1 - e2 * N / (N + h)))
    return np.degrees(lat), np.degrees(np.arctan2(Y, X)), h


def gnss_samples(rec: dict) -> dict:
    """Each vehicle's reference point at GNSS_HZ on the reference (true) clock, from the truth
    rows (constant speeds along x in each track), in the road frame about the ego's first
    sample: {vehicle: (t, x, y, speed)}."""
    by_track = {}
    for r in rec["truth"]:
        by_track.setdefault(int(r["track"]), []).append(r)
    out = {"ego": [], "target": []}
    for rows in by_track.values():
        t = np.arange(rows[0]["t_true_s"] - 0.2, rows[-1]["t_true_s"] + 0.2, 1 / GNSS_HZ) + 0.011
        for veh in out:
            r0, v = rows[0], rows[0][f"{veh}_speed_mps"]
            x = r0[f"{veh}_x_m"] + v * (t - r0["t_true_s"])
            out[veh].append((t, x, np.full_like(t, r0[f"{veh}_y_m"]), np.full_like(t, v)))
    cat = {v: [np.concatenate(c) for c in zip(*parts)] for v, parts in out.items()}
    x0, y0 = cat["ego"][1][0], cat["ego"][2][0]
    return {v: (t, x - x0, y - y0, sp) for v, (t, x, y, sp) in cat.items()}


def gnss_csv(samples: dict, path: Path) -> Path:
    rows = [{"vehicle": v, "t_s": float(t), "x_m": float(x), "y_m": float(y),
             "speed_mps": float(sp), "heading_deg": 0.0}
            for v, cols in samples.items() for t, x, y, sp in zip(*cols)]  # fmt: skip
    return write_csv(path, rows)


def vehicle_json(rec: dict, path: Path) -> Path:
    """The antenna-to-camera and antenna-to-lamps offsets (vehicle frame, heading 0)."""
    r = rec["truth"][0]
    mid = [(r[f"lamp_left_{a}_m"] + r[f"lamp_right_{a}_m"]) / 2 for a in "xy"]
    geo = {"camera": {"forward_m": r["cam_x_m"] - r["ego_x_m"], "left_m": r["cam_y_m"] -
                      r["ego_y_m"], "height_m": r["cam_z_m"]},
           "lamps": {"forward_m": mid[0] - r["target_x_m"], "left_m": mid[1] - r["target_y_m"]}}  # fmt: skip
    path.write_text(json.dumps(geo))
    return path


def fixes(samples: dict) -> list:
    topics = {"ego": "/ego/gps/fix", "target": "/v2v/target/gps/fix"}
    return [(topics[v], t, *geodetic(x, y)) for v, (t, x, y, _) in samples.items()]


# --- fixture: every source made, imported with one command, diagnosed --------------------------
def diagnose(ds: Path, out: Path) -> dict:
    from diagnose.pipeline import run

    return run(ds, "paper", out, n_null=1, images=0, quiet=True, candidates=list(CANDIDATES))


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    root = tmp_path_factory.mktemp("outside")
    render = render_small(root / "render", SETS, [HIDDEN])
    rec = recording(render)
    lamps = root / "lamps.json"
    lamps.write_text(json.dumps(json.loads((render / "dataset.json").read_text())["lamps"]))
    truth = write_csv(root / "truth.csv", rec["truth"])
    logs = logs_50hz(rec, root / "logs.csv")
    shutter = camera_json(rec, root / "shutter.json", intrinsics=False)
    common = ["--lamps", str(lamps), "--quiet"]
    imports = {
        "folder": [
            str(folder(rec, root)),
            "--camera",
            str(camera_json(rec, root / "camera.json", intrinsics=True)),
            "--logs",
            str(logs),
            "--logs-offset",
            str(LOGS_OFFSET_S),
            "--truth",
            str(truth),
        ],  # fmt: skip
        "mcap": [
            str(bag(rec, root / "rec.mcap", "mcap")),
            "--camera",
            str(shutter),
            "--truth",
            str(truth),
        ],  # fmt: skip
        "ros1": [
            str(bag(rec, root / "rec.bag", "ros1")),
            "--camera",
            str(shutter),
            "--truth",
            str(truth),
        ],  # fmt: skip
    }
    dt = mid_exposure_shift_s(rec["meta"])
    mid_truth = write_csv(root / "truth_mid.csv", moved_truth(rec["truth"], dt))
    imports["mid_exposure"] = [
        str(bag(rec, root / "mid.mcap", "mcap", stamp_shift_s=dt)), "--camera", str(shutter),
        "--timestamp-ref", "mean_row_mid", "--truth", str(mid_truth),
    ]  # fmt: skip
    # camera.json "codec": "" says none: as a hardware encoder's file, which names no setting
    video_cam = camera_json(rec, root / "video.json", intrinsics=True,
                            radiance_per_dn=VIDEO_WHITE / 255, codec="")  # fmt: skip
    imports["mp4"] = [
        str(video(rec, render, root / "dash.mp4")), "--camera", str(video_cam), "--logs",
        str(logs), "--logs-offset", str(LOGS_OFFSET_S), "--video-start", repr(float(rec["t"][0])),
        "--truth", str(truth),
    ]  # fmt: skip
    # the same MP4 with its codec declared by the stream itself (x264's settings: crf 18) and
    # no codec in camera.json: the codec's noise modelled
    codec_cam = camera_json(rec, root / "video_codec.json", intrinsics=True,
                            radiance_per_dn=VIDEO_WHITE / 255)  # fmt: skip
    imports["mp4_codec"] = [imports["mp4"][0], "--camera", str(codec_cam), *imports["mp4"][3:]]
    # the same 8 bits and curve, losslessly (libx264rgb, qp 0): what the 8 bits alone cost
    lossless = video(rec, render, root / "dash_rgb.mp4", "libx264rgb", "rgb24", (("qp", "0"),))
    imports["mp4_lossless"] = [str(lossless), *imports["mp4"][1:]]
    samples = gnss_samples(rec)
    vehicle = str(vehicle_json(rec, root / "vehicle.json"))
    imports["folder_gnss"] = [*imports["folder"][:-2], "--gnss",
                              str(gnss_csv(samples, root / "gnss.csv")), "--vehicle", vehicle]  # fmt: skip
    imports["mcap_gnss"] = [str(bag(rec, root / "gnss.mcap", "mcap", fixes=fixes(samples))),
                            "--camera", str(shutter), "--vehicle", vehicle]  # fmt: skip
    out = {"dt": dt, "n": len(rec["id"])}
    for name, args in imports.items():
        ds = root / f"ds_{name}"
        p = v2v("import", args[0], "--out", str(ds), *args[1:], *common)
        out[name] = {"rc": p.returncode, "stderr": p.stderr, "ds": ds}
        if p.returncode == 0:
            out[name]["diag"] = diagnose(ds, root / f"report_{name}")
    return out


def _top(r: dict) -> tuple[str, float, float]:
    top = r["diag"]["ranking"][0]
    return top["effect"], top["values"]["offset_s"], top["errors"]["offset_s"]


def _pos(r: dict) -> list[float]:
    return [s["pos_rms_m"] for s in r["diag"]["ladder"]]


def same_diagnosis(r: dict, f: dict, atol_m: float) -> None:
    """r's verdict is f's (the hidden offset attributed), its value within r's sigma of f's,
    the position errors of the ladder (model, + the offset) equal to atol_m."""
    assert r["diag"]["summary"]["verdict"]["attributed"] == ["clock_offset"]
    effect, offset, sigma = _top(r)
    assert effect == "clock_offset" and abs(offset - _top(f)[1]) <= sigma
    np.testing.assert_allclose(_pos(r), _pos(f), rtol=0, atol=atol_m)


def test_every_source_imports_every_frame_with_one_command(results):
    for name in [k for k, v in results.items() if isinstance(v, dict)]:
        r = results[name]
        assert r["rc"] == 0, (name, r["stderr"])
        info = json.loads((r["ds"] / "dataset.json").read_text())
        assert info["import"] == {**info["import"], "imported": results["n"], "skipped": 0}
    clocks = json.loads((results["mcap"]["ds"] / "dataset.json").read_text())["clocks"]
    assert clocks["frames"] == "header stamp" and "/vehicle/twist" in clocks["speedometer_mps"]
    assert "/imu/data" in clocks["imu_pitch_deg"]


def test_the_folder_import_finds_the_hidden_offset(results):
    r = results["folder"]
    effect, offset, sigma = _top(r)
    assert r["diag"]["summary"]["verdict"]["attributed"] == ["clock_offset"] == [effect]
    assert abs(offset - HIDDEN["params"]["offset_s"]) <= 2 * sigma
    model, fixed = _pos(r)
    assert model > 0.05 and fixed < 0.2 * model


@pytest.mark.parametrize("name", ["mcap", "ros1"])
def test_bags_written_outside_diagnose_as_the_folder(results, name):
    r, f = results[name], results["folder"]
    assert r["diag"]["summary"]["verdict"]["attributed"] == ["clock_offset"]
    effect, offset, sigma = _top(r)
    assert effect == "clock_offset" and offset == pytest.approx(_top(f)[1], abs=1e-9)
    np.testing.assert_allclose(_pos(r), _pos(f), rtol=0, atol=1e-6)


def test_stamps_marking_mid_exposure_diagnose_as_the_folder(results):
    # The stamps are (H - 1) line times / 2 + exposure / 2 later, declared mean_row_mid: the
    # same verdict; the position error equal to float64's resolution of ~1.7e9 s stamps (0.24 us
    # x 30 m/s = 7 um).
    r, f = results["mid_exposure"], results["folder"]
    assert results["dt"] == pytest.approx(239 * 0.1 / 240 / 2 + 0.001 / 2)
    same_diagnosis(r, f, atol_m=2e-5)
    header = next((r["ds"] / "frames").glob("*.exr"))
    from frames.exr import read_frame

    assert read_frame(header).meta.timestamp_ref == "mean_row_mid"


def test_an_8bit_dashcam_video_within_its_stated_cost(results):
    # Measured (docs/recordings.md): the same effect ranked first, its value within two sigma
    # of the folder's (1.4 sigma measured), the paper model's position error within 1 mm; the
    # lossy 8-bit coding leaves residuals (pixel spread, lamp size) no library effect explains,
    # so the model is not declared fixed, and the error with the offset added is ~1.6 cm
    # (folder: ~0.2 cm).
    r, f = results["mp4"], results["folder"]
    verdict = r["diag"]["summary"]["verdict"]
    assert verdict["model_fails"]
    effect, offset, sigma = _top(r)
    assert effect == "clock_offset" and abs(offset - _top(f)[1]) <= 2 * sigma
    model, fixed = _pos(r)
    assert abs(model - _pos(f)[0]) <= 0.001
    assert fixed <= VIDEO_POS_TOL_M + _pos(f)[1]
    header = next((r["ds"] / "frames").glob("*.exr"))
    from frames.exr import read_frame

    assert read_frame(header).meta.pixel_response == "srgb"
    # the import says what to declare
    assert any("h264-coded" in n for n in _import_notes(r)), _import_notes(r)


def _import_notes(r) -> list:
    return json.loads((r["ds"] / "dataset.json").read_text())["import"]["notes"]


def test_an_8bit_dashcam_video_with_its_codec_declared_diagnoses_as_the_folder(results):
    # The codec declared by the stream (x264 wrote "crf=18.0" into it; camera.json names none):
    # one `v2v import` as for the folder. The codec's noise on this red sRGB lamp (its chroma at
    # half resolution, the curve before the codec, P and B frames) in the floors and the pixel
    # spread, so the offset is attributed as from the folder (measured: chi^2/dof after 0.82,
    # offset 4.95 +- 0.05 ms against 4.99 +- 0.01). The stated cost is the codec's centroid
    # noise (0.057 px rms, MP4 against folder, the same frames): 1.56 cm after, folder 0.18.
    r, f = results["mp4_codec"], results["folder"]
    assert not any("h264-coded" in n for n in _import_notes(r))
    assert any("codec h264:18" in n and "x264 settings" in n for n in _import_notes(r))
    verdict = r["diag"]["summary"]["verdict"]
    assert verdict["attributed"] == ["clock_offset"], verdict
    assert verdict["chi2_dof_after"] < 1.5
    effect, offset, sigma = _top(r)
    assert effect == "clock_offset" and abs(offset - _top(f)[1]) <= 2 * sigma
    model, fixed = _pos(r)
    assert abs(model - _pos(f)[0]) <= 0.001
    assert fixed <= VIDEO_POS_TOL_M + _pos(f)[1]


def test_an_8bit_srgb_video_coded_losslessly_diagnoses_as_the_folder(results):
    # 8 bits on the sRGB curve with headroom cost nothing the diagnosis sees: H.264's lossy
    # coding is the video's whole cost (measured; docs/recordings.md).
    r, f = results["mp4_lossless"], results["folder"]
    same_diagnosis(r, f, atol_m=1e-4)


def test_a_reference_from_the_bags_own_gnss_fixes(results):
    # Both vehicles' NavSatFix at 20 Hz on the reference clock, a road 30 deg east of north:
    # `--vehicle vehicle.json` alone gives the reference rows a gnss.csv of the same samples
    # gives (ns-rounded stamps, lat/lon in float64: to 1e-6 m, 1e-6 m/s).
    r, f = results["mcap_gnss"], results["folder_gnss"]
    assert r["rc"] == 0 and f["rc"] == 0, (r["stderr"], f["stderr"])
    notes = json.loads((r["ds"] / "dataset.json").read_text())["import"]["notes"]
    assert any("bearing 30.000 deg" in n for n in notes), notes
    t_bag = read_csv(r["ds"] / "truth.csv")
    t_csv = read_csv(f["ds"] / "truth.csv")
    for a, b in zip(t_bag, t_csv, strict=True):
        for k in ("t_true_s", "rel_x_m", "rel_y_m", "cam_x_m", "lamp_left_y_m", "ego_speed_mps"):
            assert float(a[k]) == pytest.approx(float(b[k]), abs=1e-6), k
    assert f["diag"]["summary"]["verdict"]["attributed"] == ["clock_offset"]


def test_the_bags_gnss_reference_diagnoses_as_the_gnss_csv(results):
    # Equal to float64's resolution of the trajectories diagnose fits through the rows, written
    # from t = 0 (diagnose/sampled_truth.py): x = start + v t at t = 1.7e9 s rounds to ~4 um.
    r, f = results["mcap_gnss"], results["folder_gnss"]
    same_diagnosis(r, f, atol_m=2e-5)
