"""``v2v export``: a dataset (frames/<id>.exr, logs.csv, truth.csv) as a ROS bag or a video.

  v2v export DATASET --to bag|mcap|ros1|video OUT [--encoding 32FC1|mono16] [--dn-per-unit K]
      [--start-s T] [--track-gap-s G] [--quiet]

--to bag: a ROS 2 bag folder (sqlite3); mcap: a ROS 2 bag folder with one .mcap file (or, for an
OUT ending in .mcap, that file alone); ros1: a ROS 1 .bag; video: frames.sources.video_export.
export_video. Written with rosbags' writers under a temporary name and renamed when complete;
an existing OUT is refused.

Topics (one message of each per frame, all stamped with the frame's bag time):
  /camera/image        sensor_msgs/Image, the detection channel (frames.exr Frame.signal: R,
                       or Y), frame_id "camera". 32FC1 (default): the stored linear radiance
                       (W m^-2 sr^-1) exactly. mono16: DN = round(value x K), clipped to
                       0..65535 (counted), K = --dn-per-unit or the largest power of two that
                       keeps the brightest pixel of the dataset below 65535; value = DN / K.
  /camera/camera_info  sensor_msgs/CameraInfo: K with ROS's pixel-centre origin (cx - 0.5,
                       cy - 0.5 of this project's corner origin), plumb_bob, D = 0.
  /vehicle/twist       geometry_msgs/TwistStamped: linear.x = logs.csv speedometer_mps (m/s).
  /imu/data            sensor_msgs/Imu: orientation from imu_yaw/pitch/roll_deg
                       (frames.sources.rosbag_msgs.attitude_quaternion; IMU axes = vehicle axes,
                       camera at zero mount attitude); angular velocity and acceleration not
                       given (their covariance[0] = -1, as sensor_msgs/Imu says).
  /v2v/reference       nav_msgs/Odometry, where truth.csv has the frame: pose.position =
                       truth rel_x_m, rel_y_m, rel_z_m (the lamps' midpoint minus the camera
                       centre, world axes: x along the road, y left, z up; frame_id
                       "camera_centre_world_axes", child "target_lamps_midpoint"),
                       twist.linear.x = target_speed_mps.
  /v2v/dataset         std_msgs/String, once: JSON with the camera description (camera.json
                       fields, radiance_per_dn = 1 / K), the encoding, and each frame's
                       frame_id, track, frame_index, t_frame_s and bag time.
Beside OUT: OUT.camera.json (the same camera description), OUT.lamps.json (dataset.json's
lamps) and OUT.truth.csv (truth.csv on the bag's clock: t_true_s + the frame's track offset),
for `v2v import OUT --camera OUT.camera.json --lamps OUT.lamps.json --truth OUT.truth.csv`.

Time: bag time = START + track offset + t_frame_s (s; receive time = header stamp). Tracks of a
rendered dataset each start at t = 0; track k is placed --track-gap-s after track k-1's last
frame. Exit status: 0 written, 1 written with frames skipped (no log row, unreadable),
2 nothing written or bad arguments.

Every kind returns one summary shape (SUMMARY_KEYS): path, kind, written (frames), skipped
[(frame_id, reason)], format (one line on the pixels) and notes; then the kind's own keys.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

from .atomic import write_text_atomic
from .dataset import open_dataset
from .errors import DatasetError
from .progress import Progress
from .tables import write_truth
from .sources.rosbag import LISTING_TOPIC, REFERENCE_TOPIC
from .sources.rosbag_msgs import MessageBuilder

BAG_KINDS = ("bag", "mcap", "ros1")
ENCODINGS = ("32FC1", "mono16")
CAMERA_FIELDS = (
    "width_px", "height_px", "fx_px", "fy_px", "cx_px", "cy_px", "shutter_mode", "readout_s",
    "exposure_s", "readout_direction", "timestamp_ref", "line_time_convention",
)  # fmt: skip
OPTICS_FIELDS = ("focal_mm", "sensor_width_mm", "sensor_height_mm")
TOPICS = {
    "image": "/camera/image",
    "camera_info": "/camera/camera_info",
    "speed": "/vehicle/twist",
    "imu": "/imu/data",
    "reference": REFERENCE_TOPIC,
    "dataset": LISTING_TOPIC,
}


def bag_times(tracks: np.ndarray, t_frame_s: np.ndarray, start_s: float, gap_s: float):
    """Each frame's bag time (s), (N,): track by track in order of first appearance, each
    shifted to begin gap_s after the previous track's last frame; the first at start_s + its
    own t_frame_s."""
    out = np.empty(len(t_frame_s))
    offset, previous_end = start_s, None
    for track in dict.fromkeys(tracks.tolist()):
        sel = tracks == track
        if previous_end is not None:
            offset = previous_end + gap_s - t_frame_s[sel].min()
        out[sel] = offset + t_frame_s[sel]
        previous_end = out[sel].max()
    return out


def mono16_scale(peak: float) -> float:
    """The largest power of two K with peak x K <= 65535 (exact in binary: value = DN / K)."""
    if not (math.isfinite(peak) and peak > 0):
        return 1.0
    return 2.0 ** math.floor(math.log2(65535.0 / peak))


def to_mono16(signal: np.ndarray, dn_per_unit: float) -> tuple[np.ndarray, int]:
    """(DN (H, W) uint16, number of pixels clipped to 0 or 65535 or not finite)."""
    dn = np.rint(np.asarray(signal, dtype=np.float64) * dn_per_unit)
    bad = ~np.isfinite(dn) | (dn < 0) | (dn > 65535)
    return np.clip(np.nan_to_num(dn, nan=0.0), 0, 65535).astype(np.uint16), int(bad.sum())


def camera_description(meta, radiance_per_dn: float) -> dict:
    """camera.json (frames.importer.load_camera's fields) of a frame header."""
    cam = {k: getattr(meta, k) for k in CAMERA_FIELDS}
    cam.update({k: getattr(meta, k) for k in OPTICS_FIELDS if math.isfinite(getattr(meta, k))})
    return {**cam, "radiance_per_dn": radiance_per_dn, "black_level_dn": 0.0}


def _open_writer(kind: str, path: Path):
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin, Writer as Writer2

    if kind == "ros1":
        return Writer1(path)
    plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
    return Writer2(path, version=9, storage_plugin=plugin)


def _rows_by_id(table: dict | None) -> dict[str, dict]:
    """frame_id -> the row as a dict (one pass: Dataset.log_row searches per call)."""
    if table is None:
        return {}
    names = list(table)
    return {
        str(values[0]): dict(zip(names, (v.item() if hasattr(v, "item") else v for v in values)))
        for values in zip(*(table[n] for n in names))
    }


def _frame_order(frame_paths: dict, rows: dict) -> list[str]:
    """The frames with a log row, in bag order (track by track as they first appear in the
    log, then by t_frame_s)."""
    first = {}
    for r in rows.values():
        first.setdefault(r.get("track", 0), len(first))
    ids = [f for f in rows if f in frame_paths]
    return sorted(ids, key=lambda f: (first[rows[f].get("track", 0)], rows[f]["t_frame_s"]))


def _peak(frame_paths, ids) -> float:
    """The brightest finite signal value over these frames (unreadable ones skipped here and
    reported by the export loop)."""
    from .exr import read_signal

    peak = 0.0
    for fid in ids:
        try:
            sig = read_signal(frame_paths[fid])[1]
        except DatasetError:
            continue
        finite = sig[np.isfinite(sig)]
        peak = max(peak, float(finite.max()) if finite.size else 0.0)
    return peak


def _put_frame(put, msgs: MessageBuilder, t_ns: int, meta, pixels, encoding, log: dict, truth):
    """One frame's messages: image, camera info, speed, IMU, and the reference if known."""
    put("image", t_ns, msgs.image(t_ns, pixels, encoding))
    put("camera_info", t_ns, msgs.camera_info(t_ns, meta))
    put("speed", t_ns, msgs.speed(t_ns, log["speedometer_mps"]))
    att = (log["imu_yaw_deg"], log["imu_pitch_deg"], log["imu_roll_deg"])
    put("imu", t_ns, msgs.imu(t_ns, *att))
    if truth is not None:
        rel = (truth["rel_x_m"], truth["rel_y_m"], truth["rel_z_m"])
        put("reference", t_ns, msgs.reference(t_ns, rel, truth["target_speed_mps"]))


def _write_sidecars(out: Path, camera: dict, lamps: dict, truth: dict, listing: list) -> None:
    """OUT.camera.json, OUT.lamps.json and (with a truth) OUT.truth.csv, its t_true_s moved by
    each frame's track offset onto the bag's clock (t_true_s + bag_t_s - t_frame_s), so that
    `v2v import OUT --camera ... --lamps ... --truth ...` gets the dataset's reference back."""

    def side(suffix: str) -> Path:
        return out.with_name(out.name + suffix)

    write_text_atomic(side(".camera.json"), json.dumps(camera, indent=1) + "\n")
    write_text_atomic(side(".lamps.json"), json.dumps(lamps, indent=1) + "\n")
    rows = [
        {**truth[fid], "t_true_s": truth[fid]["t_true_s"] + bag_t - t_frame}
        for fid, _track, _index, t_frame, bag_t in listing
        if fid in truth
    ]
    if rows:
        write_truth(side(".truth.csv"), rows)


# What export_bag and export_video both return, whatever the kind: path (what was written), kind
# (--to), written (frames written), skipped [(frame_id, reason)], format (the pixels: encoding and
# scale, or codec and response), notes [what to know before using it]; then the kind's own keys.
SUMMARY_KEYS = ("path", "kind", "written", "skipped", "format", "notes")


def export_bag(dataset: Path, kind: str, out: Path, *, encoding="32FC1", dn_per_unit=None,
               start_s=0.0, track_gap_s=1.0, quiet=False) -> dict:  # fmt: skip
    """Write the dataset as a bag of `kind` (BAG_KINDS) at out; returns its summary
    (SUMMARY_KEYS, then clipped_px, dn_per_unit and the camera description). DatasetError for
    a bad dataset or an out that exists; an unreadable frame is skipped and listed; nothing is
    left at out unless the whole bag was written."""
    from .exr import read_signal

    if kind not in BAG_KINDS or encoding not in ENCODINGS:
        raise ValueError(
            f"kind {kind!r} / encoding {encoding!r}: expected {BAG_KINDS} / {ENCODINGS}"
        )
    out = Path(out)
    if out.exists():
        raise DatasetError(f"{out}: exists already; the export writes a new bag (remove it first)")
    if (kind == "ros1") != (out.suffix == ".bag"):
        raise DatasetError(f"{out}: a ROS 1 bag is a .bag file, and only a ROS 1 bag is (--to)")
    ds = open_dataset(Path(dataset))
    rows, truth = _rows_by_id(ds.logs), _rows_by_id(ds.truth)
    order = _frame_order(ds.frame_paths, rows)
    if not order:
        raise DatasetError(f"{dataset}: no frame has a row in logs.csv: nothing to export")
    tracks = np.array([rows[f].get("track", 0) for f in order])
    times = bag_times(tracks, np.array([rows[f]["t_frame_s"] for f in order]), start_s, track_gap_s)
    if times.min() < 0:
        raise DatasetError(f"{dataset}: bag times start at {times.min()!r} s: give --start-s >= 0")
    if encoding == "mono16" and dn_per_unit is None:
        dn_per_unit = mono16_scale(_peak(ds.frame_paths, order))
    scale = 1.0 if encoding == "32FC1" else float(dn_per_unit)
    skipped = [(f, "no row in logs.csv") for f in sorted(set(ds.frame_paths) - set(order))]
    msgs = MessageBuilder(ros1=kind == "ros1")
    staging = Path(tempfile.mkdtemp(prefix=f".tmp-{out.name}.", dir=out.parent))
    bag_path = staging / (out.stem if kind == "mcap" and out.suffix == ".mcap" else out.name)
    progress = Progress(f"export {kind}", len(order), quiet=quiet)
    listing, camera, clipped_px = [], None, 0
    try:
        with _open_writer(kind, bag_path) as writer:
            conns = {}

            def put(topic_key, t_ns, msg):
                if topic_key not in conns:
                    conns[topic_key] = writer.add_connection(
                        TOPICS[topic_key], msg.__msgtype__, typestore=msgs.ts
                    )
                writer.write(conns[topic_key], t_ns, msgs.serialize(msg, msg.__msgtype__))

            for fid, t_s in zip(order, times):
                t_ns = round(t_s * 1e9)
                try:
                    meta, pixels = read_signal(ds.frame_paths[fid])
                except DatasetError as e:
                    skipped.append((fid, str(e)))
                    progress.step(failed=True)
                    continue
                if encoding == "mono16":
                    pixels, clipped = to_mono16(pixels, scale)
                    clipped_px += clipped
                camera = camera or camera_description(meta, 1.0 / scale)
                log = rows[fid]
                _put_frame(put, msgs, t_ns, meta, pixels, encoding, log, truth.get(fid))
                listing.append([fid, int(log.get("track", -1)), int(log.get("frame_index", -1)),
                                float(log["t_frame_s"]), t_ns * 1e-9])  # fmt: skip
                progress.step()
            if not listing:
                raise DatasetError(f"{dataset}: no frame could be read: nothing exported")
            about = {"camera": camera, "encoding": encoding, "dn_per_unit": scale,
                     "source": str(Path(dataset).resolve()), "topics": TOPICS,
                     "frames_columns": ["frame_id", "track", "frame_index", "t_frame_s", "bag_t_s"],
                     "frames": listing}  # fmt: skip
            put("dataset", round(times[0] * 1e9), msgs.text(json.dumps(about)))
        final = next(bag_path.glob("*.mcap")) if bag_path.name != out.name else bag_path
        _write_sidecars(out, camera, ds.lamps, truth, listing)
        os.rename(final, out)  # last: a bag at OUT is a complete one
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        progress.finish()
    notes = [f"{clipped_px} pixel(s) clipped to mono16's 0..65535"] if clipped_px else []
    return {"path": out, "kind": kind, "written": len(listing), "skipped": skipped,
            "format": f"{encoding}, {scale!r} DN per unit", "notes": notes,
            "clipped_px": clipped_px, "dn_per_unit": scale, "camera": camera}  # fmt: skip


def export_video(dataset: Path, out: Path, **options) -> dict:
    """--to video: frames.sources.video_export.export_video (PyAV, imported when asked for)."""
    from .sources.video_export import export_video as write_video

    return write_video(Path(dataset), Path(out), **options)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="v2v export", description=__doc__.split("\n\n")[0])
    p.add_argument("dataset", type=Path, help="a dataset folder (frames/, logs.csv[, truth.csv])")
    p.add_argument("--to", required=True, choices=BAG_KINDS + ("video",))
    p.add_argument("out", type=Path, help="the bag (folder, .mcap or .bag) or video to write")
    p.add_argument(
        "--encoding", choices=ENCODINGS, default="32FC1",
        help="image encoding (32FC1: radiance exactly; mono16: DN = value x K)",
    )  # fmt: skip
    p.add_argument(
        "--dn-per-unit", type=float, default=None, help="mono16's K (default: see above)"
    )
    p.add_argument("--start-s", type=float, default=0.0, help="bag time of t_frame_s = 0, s")
    p.add_argument("--track-gap-s", type=float, default=1.0, help="time between tracks, s")
    p.add_argument(
        "--codec", default="ffv1", choices=("ffv1", "h264rgb", "h264"),
        help="--to video: ffv1 (lossless 16-bit MKV), h264rgb (lossless 8-bit MP4), h264 (lossy)",
    )  # fmt: skip
    p.add_argument("--crf", type=int, default=None, help="--to video, h264: quality (18)")
    p.add_argument(
        "--response", default=None, choices=("linear", "srgb"),
        help="--to video: the codes' transfer (default: the codec's, docs/recordings.md)",
    )  # fmt: skip
    p.add_argument("--quiet", action="store_true")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    if args.dn_per_unit is not None and not (
        math.isfinite(args.dn_per_unit) and args.dn_per_unit > 0
    ):
        print(f"v2v export: --dn-per-unit {args.dn_per_unit!r}: expected > 0", file=sys.stderr)
        return 2
    try:
        if args.to == "video":
            summary = export_video(
                args.dataset, args.out, codec=args.codec, crf=args.crf,
                response=args.response, track_gap_s=args.track_gap_s,
            )  # fmt: skip
        else:
            summary = export_bag(args.dataset, args.to, args.out, encoding=args.encoding,
                                 dn_per_unit=args.dn_per_unit, start_s=args.start_s,
                                 track_gap_s=args.track_gap_s, quiet=args.quiet)  # fmt: skip
    except DatasetError as e:
        print(f"v2v export: {e}", file=sys.stderr)
        return 2
    skipped = summary["skipped"]
    for fid, reason in skipped:
        print(f"v2v export: skipped {fid}: {reason}", file=sys.stderr)
    for note in summary["notes"]:
        print(f"v2v export: {note}", file=sys.stderr)
    if not args.quiet:
        print(
            f"{args.out}: {summary['written']} frames ({summary['kind']}, {summary['format']}); "
            f"{len(skipped)} skipped"
        )
    return 1 if skipped else 0
