"""`v2v bench --only import`: `v2v import` frames/s per source kind beside the sensor's 36 fps.

Inputs are made here, not through the project's exporter: 16-bit grey PNGs and 16-bit RGGB
mosaic TIFFs (OpenCV) in a folder with a frame_metadata.csv of stamps; ROS 2 sqlite3, MCAP and
ROS 1 bags of sensor_msgs/Image (bayer_rggb8, the raw 8-bit mosaic an industrial camera's driver
publishes; mcap_jpeg: sensor_msgs/CompressedImage, 8-bit grey JPEG) with a
geometry_msgs/TwistStamped speed topic at 50 Hz (rosbags' writers); an 8-bit H.264 MP4 (PyAV).
Each is imported with import_recording, the same call `v2v import` makes (pixels, header, EXR
write, checksum, logs); the rate is frames over that wall time, input making excluded, and the
CPU time of all threads per frame beside it. The libraries' one-time import (OpenCV, OpenEXR,
PyAV or rosbags: ~0.1 s CPU each, ~10 % of a 24-frame MP4 run's) is done before the clock starts
and reported apart ("libraries_s"), and FRAMES frames are imported a kind: the rate is the
sustained one an hour's recording sees (24 frames, as before, carried the two writer threads'
fill and drain: an MP4 measured 34.9-42.8 frames/s in three 24-frame runs, 43.0-47.5 in 96). A kind whose reader module
(frames/sources/rosbag.py, video.py) is missing is skipped with the reason.
"""

from __future__ import annotations

import importlib
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

SENSOR_FPS = 36.0
T0 = 1.7e9  # camera-clock time of the first frame, s (absolute, as recordings stamp them)
FRAMES = 96  # frames imported a kind: 2.7 s of the sensor, the writers' fill and drain amortised
KINDS = (
    "folder_png16",
    "folder_mosaic_tiff",
    "ros2_sqlite3",
    "mcap",
    "mcap_jpeg",
    "ros1",
    "video_mp4",
)
_READER = {k: "rosbag" for k in ("ros2_sqlite3", "mcap", "mcap_jpeg", "ros1")} | {
    "video_mp4": "video"
}


def _camera(width: int, height: int) -> dict:
    return {
        "width_px": width,
        "height_px": height,
        "fx_px": 1000.0,
        "fy_px": 1000.0,
        "cx_px": width / 2,
        "cy_px": height / 2,
        "shutter_mode": "rolling",
        "readout_s": 0.02,
        "exposure_s": 0.002,
    }


def _image(i: int, width: int, height: int, dtype) -> np.ndarray:
    """A frame as a camera gives it: a dim gradient, two bright disks moving and sensor noise
    (Gaussian, 1 % of full scale, seeded by the frame index), (H, W) of dtype. The noise matters:
    it is what makes a real frame hard to compress (a noiseless gradient flatters the write)."""
    top = np.iinfo(dtype).max
    y, x = np.mgrid[0:height, 0:width]
    img = (x + y + 7 * i) % 256 * (top / 1024) + np.random.default_rng(i).normal(
        0.0, top / 100, (height, width)
    )
    for cx in (width * 0.4 + i, width * 0.6 + i):
        img = np.where((x - cx) ** 2 + (y - height / 2) ** 2 < 36, top, img)
    return np.clip(img, 0, top).astype(dtype)


def _folder(root: Path, n: int, width: int, height: int, mosaic: bool) -> Path:
    import cv2

    d = root / ("tiff" if mosaic else "png")
    d.mkdir()
    rows = ["frame_id,t_s"]
    for i in range(n):
        name = f"f{i:06d}.{'tif' if mosaic else 'png'}"
        cv2.imwrite(str(d / name), _image(i, width, height, np.uint16))
        rows.append(f"f{i:06d},{T0 + i / SENSOR_FPS!r}")
    (d / "frame_metadata.csv").write_text("\n".join(rows) + "\n")
    return d


def _bag(root: Path, kind: str, n: int, width: int, height: int) -> Path:
    """A bag written with rosbags' own writers: bayer_rggb8 images (mcap_jpeg: 8-bit grey JPEG
    CompressedImage, quality 95) at 36 fps, speed at 50 Hz."""
    import cv2

    from rosbags.typesys import Stores, get_typestore

    ros1 = kind == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    Image, Jpeg, Header, Time = (
        store.types[t]
        for t in (
            "sensor_msgs/msg/Image",
            "sensor_msgs/msg/CompressedImage",
            "std_msgs/msg/Header",
            "builtin_interfaces/msg/Time",
        )
    )
    Twist, TwistStamped, Vector3 = (
        store.types[t]
        for t in (
            "geometry_msgs/msg/Twist",
            "geometry_msgs/msg/TwistStamped",
            "geometry_msgs/msg/Vector3",
        )
    )

    def header(t: float, seq: int):
        stamp = Time(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))
        return Header(seq=seq, stamp=stamp, frame_id="cam") if ros1 else Header(stamp, "cam")

    if ros1:
        from rosbags.rosbag1 import Writer

        path, writer = root / "rec.bag", Writer(root / "rec.bag")
        serialize = store.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if kind.startswith("mcap") else StoragePlugin.SQLITE3
        path = root / kind
        writer, serialize = Writer(path, version=8, storage_plugin=plugin), store.serialize_cdr
    samples = []
    for i in range(n):
        samples.append((T0 + i / SENSOR_FPS, "image", i))
    for j in range(int(n / SENSOR_FPS * 50) + 3):
        samples.append((T0 - 0.02 + j / 50, "speed", j))
    with writer:
        jpeg = kind == "mcap_jpeg"
        image_type = (Jpeg if jpeg else Image).__msgtype__
        image_topic = writer.add_connection("/cam/image_raw", image_type, typestore=store)
        speed_topic = writer.add_connection(
            "/vehicle/twist", TwistStamped.__msgtype__, typestore=store
        )
        for t, what, k in sorted(samples):
            if what == "image":
                img = _image(k, width, height, np.uint8)
                if jpeg:
                    ok, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 95])
                    msg = Jpeg(header(t, k), "jpeg", np.frombuffer(enc.tobytes(), np.uint8))
                else:
                    data = np.frombuffer(img.tobytes(), np.uint8)
                    msg = Image(header(t, k), height, width, "bayer_rggb8", 0, width, data)
                conn = image_topic
            else:
                v = Vector3(x=15.0, y=0.0, z=0.0)
                msg = TwistStamped(header(t, k), Twist(linear=v, angular=Vector3(0.0, 0.0, 0.0)))
                conn = speed_topic
            writer.write(conn, int(round(t * 1e9)), serialize(msg, conn.msgtype))
    return path


def _video(root: Path, n: int, width: int, height: int) -> Path:
    """An 8-bit H.264 MP4 (yuv420p) of n frames at 36 fps, written with PyAV."""
    import av

    path = root / "rec.mp4"
    with av.open(str(path), "w") as out:
        stream = out.add_stream("libx264", rate=int(SENSOR_FPS))
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        for i in range(n):
            grey = _image(i, width, height, np.uint8)
            frame = av.VideoFrame.from_ndarray(np.repeat(grey[..., None], 3, axis=2), "rgb24")
            out.mux(stream.encode(frame))
        out.mux(stream.encode())
    return path


def _speed_log(root: Path, n: int) -> Path:
    path = root / "speed.csv"
    rows = ["t_s,speedometer_mps"] + [
        f"{T0 - 0.02 + j / 50!r},15.0" for j in range(int(n / SENSOR_FPS * 50) + 3)
    ]
    path.write_text("\n".join(rows) + "\n")
    return path


_LIBRARIES = {"video_mp4": ("av",)} | {k: ("rosbags.highlevel", "rosbags.typesys") for k in
                                        ("ros2_sqlite3", "mcap", "mcap_jpeg", "ros1")}  # fmt: skip


def _import_libraries(kind: str) -> float:
    """Import what the kind's import uses (OpenCV, OpenEXR, its reader's library); wall s."""
    t = time.perf_counter()
    for name in ("cv2", "OpenEXR", *_LIBRARIES.get(kind, ())):
        importlib.import_module(name)
    return time.perf_counter() - t


def bench_kind(kind: str, n: int = FRAMES, width: int = 1200, height: int = 800) -> dict:
    """One kind's import rate: {"frames", "wall_s", "frames_per_s", "realtime_ratio",
    "cpu_ms_per_frame"}, or
    {"skipped": why} where its reader or library is missing."""
    from frames.importer import import_recording

    if kind in _READER:
        try:
            importlib.import_module(f"frames.sources.{_READER[kind]}")
        except ModuleNotFoundError as e:
            return {"skipped": f"no reader: {e.name} is not installed"}
    root = Path(tempfile.mkdtemp(prefix=f"v2v-bench-import-{kind}-"))
    try:
        (root / "camera.json").write_text(json.dumps(_camera(width, height)))
        options, extra = {}, {"logs": _speed_log(root, n)}
        if kind.startswith("folder"):
            src = _folder(root, n, width, height, mosaic=kind == "folder_mosaic_tiff")
            extra["camera_fields"] = {"cfa_pattern": "RGGB"} if "mosaic" in kind else None
        elif kind == "video_mp4":
            src, options = _video(root, n, width, height), {"video_start_s": T0}
        else:
            src, extra = _bag(root, kind, n, width, height), {}
        libraries_s = _import_libraries(kind)
        t, cpu = time.perf_counter(), time.process_time()
        rep = import_recording(
            src,
            root / "ds",
            camera=root / "camera.json",
            attitude_deg=(0.0, 0.0, 0.0),
            source_options=options,
            quiet=True,
            **extra,
        )
        wall, cpu = time.perf_counter() - t, time.process_time() - cpu
    finally:
        shutil.rmtree(root, ignore_errors=True)
    done = len(rep["imported"])
    return {
        "frames": done,
        "skipped_frames": len(rep["skipped"]),
        "wall_s": wall,
        "frames_per_s": done / wall,
        "realtime_ratio": done / wall / SENSOR_FPS,
        # CPU time of all the process's threads per frame: what a busy machine cannot hide
        "cpu_ms_per_frame": cpu / max(done, 1) * 1e3,
        "size": f"{width} x {height}",
        "libraries_s": libraries_s,
    }


def bench_import(n: int = FRAMES, width: int = 1200, height: int = 800) -> dict:
    """Every kind's import rate (bench_kind), measured in one run."""
    out = {"sensor_fps": SENSOR_FPS, "kinds": {}}
    for kind in KINDS:
        try:
            out["kinds"][kind] = bench_kind(kind, n, width, height)
        except Exception as e:  # a reader under construction: say so, measure the others
            out["kinds"][kind] = {"skipped": f"{type(e).__name__}: {e}"}
    return out


def summary_lines(res: dict) -> list[str]:
    lines = []
    for kind, r in res["kinds"].items():
        if "skipped" in r:
            lines.append(f"  {kind:20s} skipped ({r['skipped']})")
        else:
            lines.append(
                f"  {kind:20s} {r['frames_per_s']:7.1f} frames/s ({r['realtime_ratio']:.2f}x the "
                f"{res['sensor_fps']:.0f} fps sensor; {r['cpu_ms_per_frame']:.0f} ms CPU a frame; "
                f"{r['frames']} frames of {r['size']})"
            )
    return lines
