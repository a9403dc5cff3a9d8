"""What `v2v import` and `v2v inspect` read from a recording, whatever its container.

A Source is one recording: a folder of images (or raw frames), a ROS 1 / ROS 2 bag (sqlite3 or
MCAP), or a video file. It lists its streams (topics, video streams, files), yields the image
stream's frames one at a time (constant memory: an hour at 36 fps is ~130 k frames) and returns
each signal stream as arrays at the stream's own rate. The importer (frames/importer.py) does the
rest: choosing streams, resampling signals onto frame times (frames/resample.py), writing the
dataset. Readers use the libraries made for the format (rosbags, PyAV, rawpy, OpenCV) and parse
no container by hand.

Times are seconds on a named clock (Clock below), never converted silently: a bag's header stamps
are the camera driver's clock, its receive times the recorder's; a video's PTS are relative to
the first frame, and only `--video-start` ties them to a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Protocol

import numpy as np

# The clocks a time can be on (strings written into the dataset: frames.header time_clock).
CLOCK_HEADER = "header stamp"  # the driver's stamp in the message header (camera/sensor clock)
CLOCK_RECEIVE = "bag receive time"  # when the recorder wrote the message (recorder's clock)
CLOCK_PTS = "video PTS"  # presentation time from the container, s after the stream start
CLOCK_FILE = "file metadata"  # a per-frame timestamp from the image file or its sidecar
CLOCK_VEHICLE = "vehicle clock"  # a logs CSV's t_s column
CLOCKS = (CLOCK_HEADER, CLOCK_RECEIVE, CLOCK_PTS, CLOCK_FILE, CLOCK_VEHICLE)

# What a stream carries, for choosing and resampling.
KIND_IMAGE = "image"  # frames (sensor_msgs/Image, CompressedImage, video, image files)
KIND_CAMERA_INFO = "camera_info"  # intrinsics (sensor_msgs/CameraInfo)
KIND_SPEED = "speed"  # ego speed (nav_msgs/Odometry, geometry_msgs/TwistStamped, CAN speed)
KIND_IMU = "imu"  # attitude (sensor_msgs/Imu)
KIND_GNSS = "gnss"  # reference position (sensor_msgs/NavSatFix)
KIND_OTHER = "other"
KINDS = (KIND_IMAGE, KIND_CAMERA_INFO, KIND_SPEED, KIND_IMU, KIND_GNSS, KIND_OTHER)

# How the pixels of a frame are laid out (frames.header CFA_PATTERNS for mosaics).
LAYOUT_GREY = "grey"
LAYOUT_RGB = "rgb"  # (H, W, 3), R, G, B order (a BGR source is reordered on reading)
# A mosaic's layout is its pattern: "RGGB", "BGGR", "GRBG" or "GBRG" (one plane, as recorded).


@dataclass(frozen=True)
class StreamInfo:
    """One topic / stream / file series of a recording, as `v2v inspect` lists it."""

    name: str  # topic name, "video:0", or "images" for a folder
    kind: str  # KINDS
    type: str  # message type ("sensor_msgs/msg/Image"), codec ("h264"), or file type
    count: int
    t_first_s: float  # on `clock`
    t_last_s: float
    clock: str  # CLOCKS
    encoding: str = ""  # image encoding ("bayer_rggb8", "mono16", "jpeg", "yuv420p"), "" if none
    max_gap_s: float = math.nan  # the largest time between consecutive messages
    # Header stamp minus receive time where a stream has both (s): latency and its jitter.
    latency_s: float = math.nan  # median
    latency_jitter_s: float = math.nan  # 1.4826 x MAD
    notes: tuple[str, ...] = ()  # anything odd: "stamps go backwards at message 17", ...

    @property
    def rate_hz(self) -> float:
        span = self.t_last_s - self.t_first_s
        return (self.count - 1) / span if self.count > 1 and span > 0 else math.nan


@dataclass
class SourceFrame:
    """One image as recorded: pixels untouched (no demosaic, no tone curve, no scaling)."""

    frame_id: str  # stable and unique within the source (file stem, "f000123")
    t_s: float  # the frame's stamp on `clock` (which instant it marks: camera.json timestamp_ref)
    clock: str  # CLOCKS
    pixels: np.ndarray  # (H, W) or (H, W, 3), dtype as recorded (uint8, uint16, float32)
    layout: str  # LAYOUT_GREY, LAYOUT_RGB, or a mosaic pattern ("RGGB", ...)
    response: str = "unknown"  # frames.header PIXEL_RESPONSES as far as the source says
    exposure_s: float = math.nan  # per-frame metadata where the source has it
    gain: float = math.nan  # analog gain (x) where the source has it
    origin: str = ""  # where it came from, for messages: "topic /cam/image #17", a file path
    receive_t_s: float = math.nan  # the recorder's receive time where there is one
    # The recording segment and the frame's index in it where the source says (a bag written
    # by `v2v export` lists each frame's track and frame_index); -1: unknown.
    track: int = -1
    frame_index: int = -1
    # The raw file's own levels where it states them (a DNG's BlackLevel / WhiteLevel, DN);
    # camera.json's black_level_dn / white_level_dn override them.
    black_level_dn: float = math.nan
    white_level_dn: float = math.nan


@dataclass
class BadFrame:
    """A frame the reader could not decode: reported and skipped, never silently dropped."""

    frame_id: str
    origin: str
    reason: str  # one line naming what was wrong


@dataclass
class Signal:
    """One signal stream at its own rate: times on `clock` and named columns (logs.csv units:
    speedometer_mps (m/s), imu_yaw_deg / imu_pitch_deg / imu_roll_deg (deg,
    scenes.coordinates), gnss lat_deg / lon_deg / alt_m)."""

    name: str
    t_s: np.ndarray  # (N,) increasing (a reader reports and drops samples that go backwards)
    clock: str
    columns: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (N,)
    notes: tuple[str, ...] = ()
    # the header.frame_id values of a bag topic's messages, in order of first appearance
    frame_ids: tuple[str, ...] = ()


class Source(Protocol):
    """A recording. Readers: frames/sources/folder.py, rosbag.py, video.py."""

    path: Path
    kind: str  # "folder", "ros2", "ros1", "mcap", "video"

    def streams(self) -> list[StreamInfo]:
        """Every stream with its counts and times (no pixels decoded)."""
        ...

    def camera_info(self, stream: str | None = None) -> dict:
        """Intrinsics the recording carries (camera.json field names: width_px, height_px, fx_px,
        fy_px, cx_px, cy_px, and "distortion_model" / "distortion" as recorded); {} if none.
        `stream` is a CameraInfo stream, or the image stream where the recording has none: then
        what the image stream itself declares (a video's size, sidecar and codec), often {}."""
        ...

    def frames(self, stream: str | None = None) -> Iterator[SourceFrame | BadFrame]:
        """The image stream's frames in recording order, one at a time."""
        ...

    def signal(self, stream: str) -> Signal:
        """One signal stream (KIND_SPEED, KIND_IMU, KIND_GNSS) as arrays."""
        ...
