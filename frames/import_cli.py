"""``v2v import SOURCE --out DATASET [...]`` and its alias ``v2v import-frames --images DIR``.

  v2v import SOURCE --out DATASET [--camera camera.json] [--logs logs.csv [--logs-offset S]]
      [--speed-offset S] [--imu-offset S] [--max-gap S]
      [--truth truth.csv | [--gnss gnss.csv] --vehicle vehicle.json] [--lamps J]
      [--shutter rolling|global --readout-s S --exposure-s S --readout-direction D]
      [--timestamp-ref REF] [--cfa-pattern P] [--pixel-response R] [--attitude Y,P,R]
      [--frame-metadata F] [--video-start T] [--image-topic T] [--speed-topic T]
      [--imu-topic T] [--gnss-topic T] [--gnss-topics EGO,TARGET]
      [--odometry-topics EGO,TARGET] [--quiet]

A reference: --truth (one row per frame), --gnss + --vehicle (GNSS/INS samples of both
vehicles, frames/reference.py), or --vehicle alone with a bag holding both vehicles'
sensor_msgs/NavSatFix (frames/gnss_fix.py) or both vehicles' nav_msgs/Odometry in one world
frame (frames/odometry_ref.py).

SOURCE: a folder of PNG/TIFF/EXR/DNG images (stem = frame id), a ROS bag (.bag; a ROS 2 folder
with metadata.yaml or a .db3; .mcap) or a video (.mp4/.mkv/.mov/.avi); `v2v inspect SOURCE`
lists its streams and which ones import takes. The camera: camera.json, the source's
CameraInfo and these options (frames/camera_desc.py lists the fields); the vehicle's signals:
--logs, either one row per frame (frame_id, t_frame_s, speedometer_mps, imu_*_deg) or samples
at their own rate with a t_s column on the vehicle clock (resampled onto each frame's time,
frames/resample.py), or the source's speed / IMU streams. docs/recordings.md has an example of
each source kind.

Times: a frame's stamp is on its source's clock (named in dataset.json "clocks" and the frame
header's time_clock); which instant it marks is camera.json timestamp_ref or --timestamp-ref
(default first_row_start, said in the output). --logs-offset S: the logs' t_s + S is camera
clock time; --speed-offset S / --imu-offset S the same for the source's own speed / IMU stream
(its stamps + S are camera-clock times). A frame whose signals are not covered (outside the
log, or a gap > --max-gap) is skipped with the reason, never extrapolated.

One bad frame is reported and skipped; the rest are imported. Exit status: 0 all imported,
1 some skipped, 2 nothing imported or bad arguments.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from scenes.config import READOUT_DIRECTIONS, SHUTTER_MODES, TIMESTAMP_REFS

from .errors import DatasetError
from .header import CFA_PATTERNS
from .resample import DEFAULT_MAX_GAP_S, OFFSET_OPTIONS

MAX_SKIPPED_SHOWN = 20  # skipped frames named on stderr; import.log names all
TOPIC_OPTIONS = {
    "images": "--image-topic",
    "speed": "--speed-topic",
    "attitude": "--imu-topic",
    "reference": "--gnss-topic",
}


def add_topic_options(ap: argparse.ArgumentParser) -> None:
    """--image-topic, --speed-topic, --imu-topic, --gnss-topic (shared with v2v inspect)."""
    for role, flag in TOPIC_OPTIONS.items():
        ap.add_argument(flag, default=None, help=f"the stream to take for {role}")


def topics_of(a) -> dict:
    return {role: getattr(a, flag[2:].replace("-", "_")) for role, flag in TOPIC_OPTIONS.items()}


def _finite(text: str) -> float:
    v = float(text)
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number")
    return v


def _attitude(text: str) -> tuple[float, float, float]:
    try:
        y, p, r = (_finite(x) for x in text.split(","))
    except (ValueError, argparse.ArgumentTypeError):
        raise argparse.ArgumentTypeError(f"{text!r}: expected YAW,PITCH,ROLL in degrees") from None
    return y, p, r


def _topic_pair(text: str) -> tuple[str, str]:
    pair = tuple(x.strip() for x in text.split(","))
    if len(pair) != 2 or not all(pair):
        raise argparse.ArgumentTypeError(f"{text!r}: expected EGO_TOPIC,TARGET_TOPIC")
    return pair


def _parser(prog: str, legacy: bool) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=prog, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    if legacy:
        ap.add_argument("--images", required=True, help="folder of images, stem = frame id")
        ap.add_argument("--camera", required=True, help="camera.json (intrinsics, shutter)")
        ap.add_argument("--logs", required=True, help="logs.csv of the estimating vehicle")
    else:
        ap.add_argument("source", help="folder of images, ROS bag, or video file")
        ap.add_argument("--camera", default=None, help="camera.json (intrinsics, shutter)")
        ap.add_argument("--logs", default=None, help="logs.csv: per frame, or t_s samples")
    ap.add_argument("--out", required=True, help="dataset folder to write")
    ap.add_argument("--truth", default=None, help="truth.csv: a reference, one row per frame")
    ap.add_argument("--gnss", default=None, help="gnss.csv: GNSS/INS samples (frames/reference.py)")
    ap.add_argument("--vehicle", default=None, help="vehicle.json: camera and lamp positions")
    ap.add_argument("--lamps", default=None, help="lamps.json (default: the paper's lamps)")
    ap.add_argument("--quiet", action="store_true")
    if legacy:
        return ap
    g = ap.add_argument_group("time and signals")
    g.add_argument(
        "--logs-offset", type=_finite, default=0.0, help="s added to the logs' t_s (default 0)"
    )
    for role, flag in OFFSET_OPTIONS.items():
        g.add_argument(
            flag,
            type=_finite,
            default=0.0,
            help=f"s added to the source's {'IMU' if role == 'attitude' else role} stream's stamps",
        )
    g.add_argument(
        "--max-gap",
        type=_finite,
        default=DEFAULT_MAX_GAP_S,
        help=f"largest distance from a frame to its signals' samples, s ({DEFAULT_MAX_GAP_S})",
    )
    g.add_argument("--timestamp-ref", choices=TIMESTAMP_REFS, default=None)
    g.add_argument("--video-start", type=_finite, default=None, help="camera time of PTS 0, s")
    g.add_argument("--attitude", type=_attitude, default=None, help="fixed YAW,PITCH,ROLL, deg")
    g.add_argument("--frame-metadata", default=None, help="sidecar CSV/JSON of a folder")
    c = ap.add_argument_group("camera (over camera.json)")
    c.add_argument("--shutter", choices=SHUTTER_MODES, default=None)
    c.add_argument("--readout-s", type=_finite, default=None)
    c.add_argument("--exposure-s", type=_finite, default=None)
    c.add_argument("--readout-direction", choices=READOUT_DIRECTIONS, default=None)
    c.add_argument("--cfa-pattern", choices=CFA_PATTERNS, default=None)
    c.add_argument("--pixel-response", default=None, help="linear | srgb | gamma:G | unknown")
    streams = ap.add_argument_group("streams")
    add_topic_options(streams)
    if not legacy:
        streams.add_argument(
            "--gnss-topics",
            type=_topic_pair,
            default=None,
            metavar="EGO,TARGET",
            help="the ego's and the target's NavSatFix topics: with --vehicle, the reference "
            "from the source (default: the two there are, the target's named 'target')",
        )
        streams.add_argument(
            "--odometry-topics",
            type=_topic_pair,
            default=None,
            metavar="EGO,TARGET",
            help="the ego's and the target's nav_msgs/Odometry topics in one world frame: with "
            "--vehicle, the reference from them (frames/odometry_ref.py)",
        )
    return ap


def _report(prog: str, out, rep: dict) -> int:
    for note in rep.get("notes", ()):
        print(f"note: {note}", file=sys.stderr)
    reasons = list(rep["skipped"].values())
    for reason in reasons[:MAX_SKIPPED_SHOWN]:
        print(f"skipped: {reason}", file=sys.stderr)
    if len(reasons) > MAX_SKIPPED_SHOWN:  # an hour's recording outside its logs: not 100 k lines
        print(
            f"skipped: ... and {len(reasons) - MAX_SKIPPED_SHOWN} more frames "
            f"({Path(out) / 'import.log'} lists every one)",
            file=sys.stderr,
        )
    print(
        f"{out}: imported {len(rep['imported'])} frames, skipped {len(rep['skipped'])}"
        f"; log: {Path(out) / 'import.log'}"
    )
    return 1 if rep["skipped"] else 0


def main(argv=None) -> int:
    """`v2v import SOURCE --out DATASET [...]`."""
    from .importer import import_recording

    a = _parser("v2v import", legacy=False).parse_args(argv)
    fields = {
        "shutter_mode": a.shutter,
        "readout_s": a.readout_s,
        "exposure_s": a.exposure_s,
        "readout_direction": a.readout_direction,
        "timestamp_ref": a.timestamp_ref,
        "cfa_pattern": a.cfa_pattern,
        "pixel_response": a.pixel_response,
    }
    try:
        rep = import_recording(
            a.source,
            a.out,
            camera=a.camera,
            logs=a.logs,
            logs_offset_s=a.logs_offset,
            stream_offsets_s={
                r: getattr(a, f[2:].replace("-", "_")) for r, f in OFFSET_OPTIONS.items()
            },
            max_gap_s=a.max_gap,
            truth=a.truth,
            gnss=a.gnss,
            vehicle=a.vehicle,
            lamps=a.lamps,
            camera_fields=fields,
            topics={**topics_of(a), "gnss_pair": a.gnss_topics, "odometry_pair": a.odometry_topics},
            attitude_deg=a.attitude,
            source_options={"frame_metadata": a.frame_metadata, "video_start_s": a.video_start},
            quiet=a.quiet,
        )
    except DatasetError as e:
        print(f"v2v import: {e}", file=sys.stderr)
        return 2
    return _report("v2v import", a.out, rep)


def main_import_frames(argv=None) -> int:
    """`v2v import-frames --images DIR --camera camera.json --logs logs.csv --out DATASET`."""
    from .importer import import_frames

    a = _parser("v2v import-frames", legacy=True).parse_args(argv)
    try:
        rep = import_frames(
            a.images, a.camera, a.logs, a.out, a.truth, a.lamps, a.quiet, a.gnss, a.vehicle
        )
    except DatasetError as e:
        print(f"v2v import-frames: {e}", file=sys.stderr)
        return 2
    return _report("v2v import-frames", a.out, rep)
