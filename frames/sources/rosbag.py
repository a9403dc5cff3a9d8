"""ROS bags as a Source (frames/sources/base.py): ROS 1 ``.bag``, ROS 2 sqlite3 (a folder with
metadata.yaml, or a bare ``.db3``) and MCAP (a folder, or a bare ``.mcap``), read with
``rosbags`` (rosbags.highlevel.AnyReader; no ROS install, no container parsed here).

Topics by message type (streams()): sensor_msgs Image / CompressedImage -> image, CameraInfo ->
camera_info, nav_msgs/Odometry and geometry_msgs/TwistStamped -> speed (also a std_msgs Float32
/ Float64 topic whose name contains "speed": a CAN speed, taken as m/s), sensor_msgs/Imu -> imu,
sensor_msgs/NavSatFix -> gnss; anything else -> other.

Clocks: a message with a std_msgs/Header is timed by its header stamp (CLOCK_HEADER, the
driver's clock); the bag's receive time (CLOCK_RECEIVE, the recorder's) rides beside it
(SourceFrame.receive_t_s, the signal column ``receive_t_s``). A message without a header (a
Float speed) is timed by its receive time. Frames are named f000000, f000001, ... by their index
on the topic; a bag written by `v2v export` gives them their dataset ids, tracks and frame
indices (its /v2v/dataset listing). Pixel decoding, intrinsics, attitude and their
conventions: frames/sources/rosbag_msgs.py.

Bad input: a bag that does not open is a DatasetError naming the file; a message that does not
deserialise or decode is a BadFrame (images) or a dropped, counted sample (signals); a bag that
ends early (truncated, corrupt chunk) gives every message before the damage and one line saying
where reading stopped (a sqlite3 bag whose database still opens). A ROS 1 bag cut before its
index cannot be opened by rosbags at all: that is one DatasetError naming the file and the tool
that repairs it (`rosbag reindex`). An MCAP file cut before its footer is read front to back with
the ``mcap`` library (frames/sources/mcap_stream.py): every message of a complete chunk is kept,
and the one line saying where reading stopped names the byte.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import DatasetError
from . import rosbag_msgs as rm
from .base import (
    CLOCK_HEADER,
    CLOCK_RECEIVE,
    KIND_CAMERA_INFO,
    KIND_GNSS,
    KIND_IMAGE,
    KIND_IMU,
    KIND_OTHER,
    KIND_SPEED,
    BadFrame,
    Signal,
    SourceFrame,
    StreamInfo,
)

_KIND_OF_TYPE = {
    "sensor_msgs/Image": KIND_IMAGE,
    "sensor_msgs/CompressedImage": KIND_IMAGE,
    "sensor_msgs/CameraInfo": KIND_CAMERA_INFO,
    "nav_msgs/Odometry": KIND_SPEED,
    "geometry_msgs/TwistStamped": KIND_SPEED,
    "sensor_msgs/Imu": KIND_IMU,
    "sensor_msgs/NavSatFix": KIND_GNSS,
}
MAD_TO_SIGMA = 1.4826
# rosbags needs a ROS 1 bag's index and an MCAP file's footer, both written last: a recording
# cut short loses them, and these tools (not this reader) rebuild them.
_REPAIR = {
    "ros1": " (a ROS 1 bag cut short loses its index: `rosbag reindex` repairs it)",
    # (only where reading it front to back finds no topic either: mcap_stream.py)
    "mcap": " (an MCAP file cut short loses its footer: `mcap recover` repairs it)",
}


# `v2v export`'s reference: an Odometry of the target relative to the camera, not ego speed.
REFERENCE_TOPIC = "/v2v/reference"
# ... and its listing (std_msgs/String JSON): a bag it wrote gives its frames their dataset ids.
LISTING_TOPIC = "/v2v/dataset"


def stream_kind(topic: str, msgtype: str) -> str:
    """What a topic carries (base.KINDS), from its message type (and a Float's name)."""
    t = rm.short_type(msgtype)
    if t in rm.FLOAT_TYPES and "speed" in topic.lower():
        return KIND_SPEED
    if topic == REFERENCE_TOPIC:
        return KIND_OTHER
    return _KIND_OF_TYPE.get(t, KIND_OTHER)


def bag_kind(path: Path) -> str:
    """ "ros1", "ros2" (sqlite3) or "mcap" from the path; DatasetError for anything else."""
    if path.suffix == ".bag":
        return "ros1"
    if path.suffix == ".mcap":
        return "mcap"
    if path.suffix == ".db3":
        return "ros2"
    if path.is_dir():
        if any(path.glob("*.mcap")):
            return "mcap"
        if any(path.glob("*.db3")):
            return "ros2"
    raise DatasetError(
        f"{path}: not a ROS bag (expected a ROS 1 .bag, a ROS 2 bag folder with metadata.yaml "
        "and .db3 or .mcap files, or a bare .db3 / .mcap file)"
    )


def open_bag(path) -> "RosBag":
    """The bag at path as a Source; DatasetError naming the file if it does not open."""
    bag = RosBag(Path(path))
    with bag._reader():  # fail here, not at the first use
        pass
    return bag


class RosBag:
    """A ROS 1 / ROS 2 / MCAP bag (the Source protocol). Every call opens the bag afresh and
    streams its messages (constant memory); ``notes`` collects what went wrong while reading."""

    def __init__(self, path: Path):
        self.path = Path(path)
        if not self.path.exists():
            raise DatasetError(f"{self.path}: no such file or folder")
        self.kind = bag_kind(self.path)
        self.notes: list[str] = []

    # -- reading -----------------------------------------------------------------------------
    def _reader(self):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        path = self.path
        if path.is_dir() and not (path / "metadata.yaml").exists():
            files = sorted(path.glob("*.mcap")) + sorted(path.glob("*.db3"))
            if len(files) != 1:
                raise DatasetError(
                    f"{path}: no metadata.yaml and {len(files)} .db3 / .mcap files (expected one)"
                )
            self.notes.append(f"{path}: no metadata.yaml; reading {files[0].name} alone")
            path = files[0]
        try:
            reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            reader.open()
        except Exception as e:  # rosbags, sqlite3, yaml, struct: all mean "not a readable bag"
            stream = self._mcap_stream(path) if self.kind == "mcap" else None
            if stream is not None:
                return _Opened(stream)
            hint = _REPAIR.get(self.kind, "") * any(k in str(e).lower() for k in ("index", "magic"))
            raise DatasetError(
                f"{self.path}: not a readable {self.kind} bag ({type(e).__name__}: {e}){hint}"
            ) from None
        return _Opened(reader)

    def _mcap_stream(self, path: Path):
        """An MCAP file rosbags cannot open (cut before its footer) read front to back, or None
        where that finds no topic either (frames/sources/mcap_stream.py)."""
        from .mcap_stream import open_footerless

        stream = open_footerless(path)
        if stream is not None and stream.note not in self.notes:
            self.notes.append(stream.note)
        return stream

    def _messages(self, reader, topics: list[str]):
        """(connection, receive time ns, message or the exception, index on its topic) for the
        topics' messages in bag order; a failure of the bag itself (not of one message) ends the
        iteration with one note saying where."""
        conns = [c for c in reader.connections if c.topic in topics]
        counts = dict.fromkeys(topics, 0)
        it = reader.messages(connections=conns)
        while True:
            try:
                conn, t_ns, raw = next(it)
            except StopIteration:
                return
            except Exception as e:
                done = sum(counts.values())
                self.notes.append(
                    f"{self.path}: the bag ends early or is damaged after {done} message(s) of "
                    f"{', '.join(topics)} ({type(e).__name__}: {e}); the messages before are kept"
                )
                return
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as e:
                msg = e
            yield conn, t_ns, msg, counts[conn.topic]
            counts[conn.topic] += 1

    def _topic(self, reader, kinds: tuple[str, ...], stream: str | None, what: str) -> str:
        """The topic to read: `stream` (checked), else the only topic of these kinds."""
        found = {c.topic: c.msgtype for c in reader.connections}
        if stream is not None:
            if stream not in found:
                raise DatasetError(
                    f"{self.path}: no topic {stream!r}; topics: "
                    + (", ".join(sorted(found)) or "none")
                )
            return stream
        hits = sorted(t for t, m in found.items() if stream_kind(t, m) in kinds)
        if len(hits) != 1:
            raise DatasetError(
                f"{self.path}: {len(hits)} {what} topics"
                + (f" ({', '.join(hits)}): choose one" if hits else "")
                + f"; topics: {', '.join(f'{t} ({m})' for t, m in sorted(found.items())) or 'none'}"
            )
        return hits[0]

    # -- the Source protocol -----------------------------------------------------------------
    def streams(self) -> list[StreamInfo]:
        """Every topic: type, kind, count, span, largest gap, first encoding, latency."""
        with self._reader() as reader:
            topics = sorted({c.topic for c in reader.connections})
            types = {c.topic: c.msgtype for c in reader.connections}
            recv = {t: [] for t in topics}
            stamp = {t: [] for t in topics}
            encoding = dict.fromkeys(topics, "")
            bad = dict.fromkeys(topics, 0)
            start = len(self.notes)
            for conn, t_ns, msg, i in self._messages(reader, topics):
                if isinstance(msg, Exception):
                    bad[conn.topic] += 1
                    continue
                recv[conn.topic].append(t_ns * 1e-9)
                header = getattr(msg, "header", None)
                stamp[conn.topic].append(rm.stamp_s(header) if header is not None else math.nan)
                if i == 0:
                    encoding[conn.topic] = str(
                        getattr(msg, "encoding", "") or getattr(msg, "format", "")
                    )
            damage = tuple(self.notes[start:])
        infos = [
            _stream_info(t, types[t], np.array(recv[t]), np.array(stamp[t]), encoding[t], bad[t])
            if recv[t]
            else StreamInfo(t, stream_kind(t, types[t]), types[t], 0, math.nan, math.nan, "")
            for t in topics
        ]
        if damage:  # the bag itself, as one more line of the listing
            infos.append(
                StreamInfo(
                    self.path.name, KIND_OTHER, "bag", 0, math.nan, math.nan, "", notes=damage
                )
            )
        return infos

    def camera_info(self, stream: str | None = None) -> dict:
        """The first CameraInfo message of `stream` (or of the only CameraInfo topic) as
        camera.json intrinsics (rosbag_msgs.camera_info_fields) plus "source"; {} if the bag
        has no CameraInfo topic or `stream` is an image topic (its messages carry only what
        each frame does)."""
        with self._reader() as reader:
            kinds = {c.topic: stream_kind(c.topic, c.msgtype) for c in reader.connections}
            if stream is None and KIND_CAMERA_INFO not in kinds.values():
                return {}
            if kinds.get(stream) == KIND_IMAGE:
                return {}
            topic = self._topic(reader, (KIND_CAMERA_INFO,), stream, "CameraInfo")
            for _conn, _t, msg, i in self._messages(reader, [topic]):
                if isinstance(msg, Exception):
                    continue
                info = rm.camera_info_fields(msg)
                spelling = "ROS 2 k, d" if hasattr(msg, "k") else "ROS 1 K, D"
                return {**info, "source": f"{self.path}: topic {topic} #{i} ({spelling})"}
        return {}

    def frames(self, stream: str | None = None) -> Iterator[SourceFrame | BadFrame]:
        """The image topic's frames in bag order; a frame that does not decode is a BadFrame
        naming the encoding; a bag that ends early ends with a BadFrame saying where."""
        with self._reader() as reader:
            topic = self._topic(reader, (KIND_IMAGE,), stream, "image")
            listed = self._exported_listing(reader, topic)
            start = len(self.notes)
            for conn, t_ns, msg, i in self._messages(reader, [topic]):
                fid, track, index = listed[i] if i < len(listed) else (f"f{i:06d}", -1, -1)
                frame = _frame(msg, conn.msgtype, topic, fid, i, t_ns * 1e-9)
                if isinstance(frame, SourceFrame):
                    frame.track, frame.frame_index = track, index
                yield frame
            for note in self.notes[start:]:
                yield BadFrame(frame_id="(end of bag)", origin=f"{self.path}: {topic}", reason=note)

    def _exported_listing(self, reader, topic: str) -> list[tuple[str, int, int]]:
        """(frame_id, track, frame_index) as `v2v export` listed them for this image topic, in
        message order; [] for any other bag (frames are then f000000, f000001, ...)."""
        if not any(c.topic == LISTING_TOPIC for c in reader.connections):
            return []
        for _conn, _t, msg, _i in self._messages(reader, [LISTING_TOPIC]):
            try:
                about = json.loads(msg.data)
                if about["topics"]["image"] != topic:
                    return []
                return [(str(r[0]), int(r[1]), int(r[2])) for r in about["frames"]]
            except Exception as e:  # not the exporter's JSON after all: index names
                self.notes.append(f"{self.path}: {LISTING_TOPIC} is not v2v export's listing ({e})")
                return []
        return []

    def signal(self, stream: str) -> Signal:
        """One speed / imu / gnss topic (or `v2v export`'s reference) as arrays on its header
        clock (receive time for a Float speed), receive times as the column ``receive_t_s``.
        Samples whose time does not increase, messages that do not deserialise and NavSatFix
        samples without a fix are dropped and counted in ``notes``."""
        with self._reader() as reader:
            topic = self._topic(reader, (KIND_SPEED, KIND_IMU, KIND_GNSS), stream, "signal")
            msgtype = next(c.msgtype for c in reader.connections if c.topic == topic)
            kind = "reference" if topic == REFERENCE_TOPIC else stream_kind(topic, msgtype)
            if kind not in (KIND_SPEED, KIND_IMU, KIND_GNSS, "reference"):
                raise DatasetError(
                    f"{self.path}: topic {topic} is a {msgtype}: not a speed, imu or gnss signal"
                )
            start = len(self.notes)
            rows, skipped, frames = [], {"undecodable": 0, "no fix": 0}, {}
            for _conn, t_ns, msg, _i in self._messages(reader, [topic]):
                row = None if isinstance(msg, Exception) else rm.signal_row(msg, msgtype, kind)
                if row is None:
                    skipped["undecodable" if isinstance(msg, Exception) else "no fix"] += 1
                    continue
                header = getattr(msg, "header", None)
                rows.append(
                    (rm.stamp_s(header) if header is not None else t_ns * 1e-9, t_ns * 1e-9, row)
                )
                frames.setdefault(str(getattr(header, "frame_id", "")), None)
            notes = self.notes[start:]
        sig = rm.make_signal(topic, msgtype, rows, skipped, notes)
        return dataclasses.replace(sig, frame_ids=tuple(f for f in frames if f))


class _Opened:
    """Closes the AnyReader opened in RosBag._reader."""

    def __init__(self, reader):
        self.reader = reader

    def __enter__(self):
        return self.reader

    def __exit__(self, *exc):
        try:
            self.reader.close()
        except Exception:  # closing a damaged bag may fail too; the reading said what was wrong
            pass


def _stream_info(topic, msgtype, recv, stamp, encoding, n_bad) -> StreamInfo:
    has_header = bool(np.all(np.isfinite(stamp))) and bool(stamp.any())
    t, clock = (stamp, CLOCK_HEADER) if has_header else (recv, CLOCK_RECEIVE)
    notes = [f"{topic}: every header stamp is 0: timed by receive time"] * bool(np.all(stamp == 0))
    notes += rm.order_notes(topic, t, clock)
    if has_header:
        notes += rm.order_notes(topic, recv, CLOCK_RECEIVE)
    if n_bad:
        notes.append(f"{topic}: {n_bad} message(s) do not deserialise")
    lat = stamp - recv if has_header else np.array([])
    med = float(np.median(lat)) if lat.size else math.nan
    return StreamInfo(
        name=topic,
        kind=stream_kind(topic, msgtype),
        type=msgtype,
        count=int(t.size),
        t_first_s=float(t[0]),
        t_last_s=float(t[-1]),
        clock=clock,
        encoding=encoding,
        max_gap_s=float(np.max(np.diff(t))) if t.size > 1 else math.nan,
        latency_s=med,
        latency_jitter_s=MAD_TO_SIGMA * float(np.median(np.abs(lat - med)))
        if lat.size
        else math.nan,
        notes=tuple(notes),
    )


def _frame(msg, msgtype: str, topic: str, frame_id: str, i: int, receive_s: float):
    origin = f"topic {topic} #{i}"
    if isinstance(msg, Exception):
        return BadFrame(frame_id, origin, f"message does not deserialise ({msg})")
    try:
        if rm.short_type(msgtype) == "sensor_msgs/CompressedImage":
            pixels, layout = rm.decode_compressed(str(msg.format), msg.data)
            encoding = str(msg.format)
        else:
            encoding = str(msg.encoding)
            pixels, layout = rm.decode_image(
                encoding, msg.height, msg.width, msg.step, msg.is_bigendian, msg.data
            )
    except rm.BadImage as e:
        return BadFrame(frame_id, origin, str(e))
    stamp = rm.stamp_s(msg.header)  # 0: the driver did not stamp it (then its receive time)
    return SourceFrame(
        frame_id=frame_id,
        t_s=stamp if stamp else receive_s,
        clock=CLOCK_HEADER if stamp else CLOCK_RECEIVE,
        pixels=pixels,
        layout=layout,
        # A ROS image declares no transfer function; float images are linear by convention.
        response="linear" if encoding in rm.FLOAT_ENCODINGS else "unknown",
        origin=origin,
        receive_t_s=receive_s,
    )
