"""The writer behind frames/importer.py: each frame's EXR file (atomic, checksummed) on writer
threads, the compression chosen by source kind, the rows recorded in frame order.

The importer submits write_one for frame n and calls settle, which waits for the oldest writes
until WRITES_IN_FLIGHT - 1 are left: frames are written while the next is read, and the
dataset's lists (frame ids, checksums, log and truth rows) stay in frame order.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .checksums import sha256_file
from .exr import write_frame

__all__ = ["WRITES_IN_FLIGHT", "compressions", "level_note", "settle", "write_one"]

# (frames.exr.COMPRESSIONS, zlib level) by source kind, measured (docs/speed.md): a camera's
# raw frames are noisy (PIZ: faster and smaller than ZIP), a lossy video's are smooth (deflate
# at level 1: PXR24, lossless on half, ~26 ms CPU a 1200 x 800 RGB frame against ZIP level 4's
# ~40, 0.37 MB against 0.32; float32 values, which PXR24 would round, ZIP at level 1).
IMPORT_COMPRESSION = {"video": ("pxr24", 1)}
IMPORT_COMPRESSION_FLOAT = {"video": ("zip", 1)}
IMPORT_COMPRESSION_DEFAULT = ("piz", None)
# Frames being written while the next is read: two writer threads overlap one frame's serial
# parts (OpenEXR's line-block copy, the fsync's wait) with the other's compression.
WRITES_IN_FLIGHT = 2


def compressions(kind: str) -> tuple[tuple, tuple]:
    """((compression, zlib level) for half values, the same for float32 values) of a source
    kind (frames/sources: "folder", "rosbag", "video")."""
    half = IMPORT_COMPRESSION.get(kind, IMPORT_COMPRESSION_DEFAULT)
    return half, IMPORT_COMPRESSION_FLOAT.get(kind, IMPORT_COMPRESSION_DEFAULT)


def level_note(kind: str) -> str | None:
    """A note where this OpenEXR build cannot set the zlib level the kind asks for (its frames
    are then written at the default level: the same pixels, more CPU)."""
    import OpenEXR

    from .exr_settings import zip_level_settable

    if IMPORT_COMPRESSION.get(kind, IMPORT_COMPRESSION_DEFAULT)[1] is None:
        return None
    if zip_level_settable(OpenEXR):
        return None
    return (
        f"OpenEXR {OpenEXR.OPENEXR_VERSION} does not export setDefaultZipCompressionLevel: "
        "frames written at its default zlib level (the same pixels, slower)"
    )


def write_one(dest: Path, meta, stored, stats, compression: tuple) -> str:
    """One frame file, written atomically (half where import_pixels chose it; compression and
    zlib level as IMPORT_COMPRESSION); its sha256."""
    kind = "half" if stored.dtype == np.float16 else "float"
    scheme, level = compression
    write_frame(
        dest, meta, stored, pixel_type=kind, compression=scheme, stats=stats, zip_level=level
    )
    return sha256_file(dest)


def settle(state, keep: int) -> None:
    """The oldest pending writes done until `keep` are left (an OSError, e.g. a full disk,
    stops the run): their checksums and rows recorded in frame order."""
    while len(state["pending"]) > keep:
        fid, job, log_row, truth_row = state["pending"].popleft()
        state["sums"][fid] = job.result()
        state["done"].append(fid)
        state["log_rows"].append(log_row)
        if truth_row is not None:
            state["truth_rows"].append(truth_row)
