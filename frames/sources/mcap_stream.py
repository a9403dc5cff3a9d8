"""An MCAP file cut short (no footer, no summary: a recorder killed mid-write), read as a stream.

rosbags opens an MCAP file from its footer and summary, both written last; the ``mcap`` library's
StreamReader reads the records front to back instead, so every message in a record that is
complete (a whole chunk: its messages are compressed together) comes out, and the reading stops
with McapStreamEnd saying at which byte of how many the file stops. Messages are deserialised
with rosbags (the file's own ros2msg schemas over the ROS 2 Humble types). This object offers
what frames.sources.rosbag reads of rosbags' AnyReader: ``connections`` (with ``topic``,
``msgtype``), ``messages(connections=...)`` yielding (connection, log time ns, raw bytes),
``deserialize(raw, msgtype)`` and ``close()``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


class McapStreamEnd(Exception):
    """The stream stopped before the file's footer (cut short, or damaged there)."""


@dataclass(frozen=True)
class StreamConnection:
    id: int
    topic: str
    msgtype: str


def _records(path: Path, stream_file):
    """The file's records front to back (chunks broken up, their CRCs checked); McapStreamEnd
    where they stop before the footer, naming the byte where the last complete record ends."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader

    size, good_to = path.stat().st_size, 0
    try:
        for rec in StreamReader(stream_file, validate_crcs=True).records:
            good_to = stream_file.tell()  # a chunk's records come out once it is whole
            yield rec
    except (McapError, ValueError, EOFError, OSError) as e:
        why = "cut short" if type(e).__name__ == "EndOfFile" else f"{type(e).__name__}: {e}"
        raise McapStreamEnd(
            f"{path}: complete records end at byte {good_to} of {size}; the {size - good_to} "
            f"byte(s) after are not a complete record ({why})"
        ) from None


class McapStream:
    """A footerless MCAP file opened for reading as a stream (see the module docstring).
    Opening scans the file once for its channels; each messages() call reads it again."""

    def __init__(self, path: Path):
        from mcap.records import Channel, Schema
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        self.path = Path(path)
        self.note = f"{self.path}: no MCAP footer (cut short?): read front to back"
        self.typestore = get_typestore(Stores.ROS2_HUMBLE)
        schemas, channels = {}, {}
        self.end = ""  # where the scan stopped, for the caller's note
        with open(self.path, "rb") as f:
            try:
                for rec in _records(self.path, f):
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec
                    elif isinstance(rec, Channel) and rec.id not in channels:
                        channels[rec.id] = rec
            except McapStreamEnd as e:
                self.end = str(e)
        self.connections = []
        for cid, ch in sorted(channels.items()):
            schema = schemas.get(ch.schema_id)
            if schema is None:
                continue  # a channel without a schema cannot be deserialised
            if schema.encoding == "ros2msg" and schema.name not in self.typestore.fielddefs:
                try:
                    self.typestore.register(
                        get_types_from_msg(schema.data.decode("utf-8"), schema.name)
                    )
                except Exception:  # a definition rosbags cannot parse: its messages will not
                    pass  # deserialise, and each says so (a BadFrame or a counted sample)
            self.connections.append(StreamConnection(cid, ch.topic, schema.name))

    def messages(self, connections):
        """(connection, log time ns, raw bytes) of these connections in file order; ends with
        McapStreamEnd where the file stops."""
        from mcap.records import Message

        wanted = {c.id: c for c in connections}
        with open(self.path, "rb") as f:
            for rec in _records(self.path, f):
                if isinstance(rec, Message) and rec.channel_id in wanted:
                    yield wanted[rec.channel_id], rec.log_time, rec.data

    def deserialize(self, raw: bytes, msgtype: str):
        return self.typestore.deserialize_cdr(raw, msgtype)

    def close(self) -> None:
        pass


def open_footerless(path: Path) -> McapStream | None:
    """The one .mcap file at path (a file, or a bag folder holding one) as a McapStream, or
    None where it is not one file or no topic can be read from it."""
    path = Path(path)
    files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
    if len(files) != 1:
        return None
    try:
        stream = McapStream(files[0])
    except Exception:  # not an MCAP stream either: the caller's error stands
        return None
    return stream if stream.connections else None
