"""One frame = one EXR file: linear radiance plus self-describing header attributes.

Channels: R, G, B (linear radiance in the header's ``radiance_unit``, W m^-2 sr^-1, averaged
over the row's exposure) or a single Y for a monochrome camera; optional ``lamp_mask`` (half,
fraction of a pixel's samples that hit a lamp). Header attributes: see FrameMeta and
docs/dataset-layout.md; rendered frames also carry ``rendered_row_start_s`` (float vector, one
value per image row: the exposure start the renderer used, relative to the frame timestamp).

The header itself (FrameMeta, its attributes and their checks) is frames.header; this module
reads and writes the files: pixels, layers and header together.

Schema ``v2v-frame/2``. Frames of ``v2v-frame/1`` (the rendered row starts as a per-pixel float
channel ``row_start_s``) still read: the channel's first column becomes rendered_row_start_s.
"""

from __future__ import annotations

import contextlib
import errno
import os
import sys
import tempfile
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import signal_stats
from .atomic import atomic_path
from .errors import DatasetError
from .exr_settings import use_all_cores as _use_all_cores
from .exr_settings import zip_level as _zip_level
from .header import ROW_STARTS_ATTR, FrameMeta, header_attributes, meta_from_header

# The half float's smallest normal, 2^-14: the half conversion stores smaller magnitudes as 0.
HALF_MIN_NORMAL = 2.0**-14
_ROW_STARTS = ROW_STARTS_ATTR  # header attribute (v2v-frame/2)
_ROW_STARTS_V1 = "row_start_s"  # per-pixel channel (v2v-frame/1)
# Lossless OpenEXR compressions write_frame takes ("none": OpenEXR's NO_COMPRESSION; "pxr24" is
# lossless on half channels only, so it is refused for float ones).
COMPRESSIONS = ("zip", "zips", "piz", "rle", "pxr24", "none")


@dataclass
class Frame:
    meta: FrameMeta
    rgb: np.ndarray  # (H, W, 3) float32; for a Y-only file Y is repeated
    layers: dict = field(default_factory=dict)  # name -> (H, W) array
    path: Path | None = None
    # Exposure start of each row as rendered, relative to t_frame_s, (H,) s; None if not stored.
    rendered_row_start_s: np.ndarray | None = None

    @property
    def signal(self) -> np.ndarray:
        """The channel lamps are detected in: R (tail lamps are red), (H, W) float32."""
        return self.rgb[..., 0]


def to_half(x: np.ndarray) -> np.ndarray:
    """float16 pixels: round to nearest even, magnitudes below HALF_MIN_NORMAL stored as +0.

    numpy converts subnormal halves about 3x slower than normal ones, and a frame's faint road
    glow is mostly subnormal; render.halfconv does the same conversion on the Dr.Jit side
    (bit-identical, tested). float16 input is returned as is.
    """
    x = np.asarray(x)
    if x.dtype == np.float16:
        return x
    x = np.asarray(x, dtype=np.float32)
    with np.errstate(over="ignore"):  # above 65504: inf, as the format says
        return np.where(np.abs(x) < HALF_MIN_NORMAL, np.float32(0.0), x).astype(np.float16)


def write_frame(
    path: Path,
    meta: FrameMeta,
    rgb: np.ndarray,
    layers: dict | None = None,
    pixel_type: str = "float",
    rendered_row_start_s: np.ndarray | None = None,
    compression: str = "zip",
    stats: "signal_stats.SignalStats | None" = None,
    zip_level: int | None = None,
) -> None:
    """Write a frame atomically (temporary file, fsync, rename).

    rgb: (H, W, 3) radiance, or (H, W) one plane (a grey camera, a mosaic) stored as the single
    channel Y (a third of the file and of the work; every reader gives it back repeated in R,
    G, B). pixel_type "float" (32-bit) or "half" (16-bit: about half the file, relative
    precision 2^-11, far below the Monte Carlo noise of a render; float32 input goes through
    to_half, float16 input is written as given). compression: a lossless OpenEXR scheme,
    COMPRESSIONS ("zip", the default, is what renders use; "piz" is faster and smaller on a
    camera's noisy frames, docs/speed.md; "pxr24" only with pixel_type "half").
    zip_level: zlib level 0-9 of zip, zips and pxr24 (None: OpenEXR's default, 4; the
    importer's video frames: 1, frames.exr_settings), the same pixels either way.
    rendered_row_start_s: (H,) exposure start of each row as rendered, s (header attribute).
    stats: the signal's statistics if the caller has them (the importer's, from the recorded
    codes: frames.import_pixels); None: computed here from the stored values.
    """
    import OpenEXR

    if pixel_type not in ("float", "half"):
        raise ValueError(f"pixel_type {pixel_type!r}: expected 'float' or 'half'")
    if compression not in COMPRESSIONS:
        raise ValueError(f"compression {compression!r}: expected one of {', '.join(COMPRESSIONS)}")
    if compression == "pxr24" and pixel_type != "half":
        raise ValueError("compression 'pxr24' rounds float channels to 24 bits: half only")
    rgb = (
        np.ascontiguousarray(rgb, dtype=np.float32)
        if pixel_type == "float"
        else np.ascontiguousarray(to_half(rgb))
    )
    size = (meta.height_px, meta.width_px)
    if rgb.shape not in (size, size + (3,)):
        raise ValueError(
            f"{path}: rgb shape {rgb.shape} does not match meta {meta.height_px} x {meta.width_px}"
        )
    header = {
        "compression": getattr(OpenEXR, f"{compression.upper()}_COMPRESSION".replace("NONE", "NO")),
        "type": OpenEXR.scanlineimage,
        **header_attributes(meta),
    }
    if rendered_row_start_s is not None:
        starts = np.ascontiguousarray(rendered_row_start_s, dtype=np.float32)
        if starts.shape != (meta.height_px,):
            raise ValueError(
                f"{path}: rendered_row_start_s shape {starts.shape}, expected ({meta.height_px},)"
            )
        header[_ROW_STARTS] = starts  # a float vector attribute
    # The detection channel's whole-frame statistics, of the values as stored: a reader can
    # then decode only the lamps' rows (read_signal_rows).
    if stats is None:
        stats = signal_stats.signal_stats(rgb if rgb.ndim == 2 else rgb[..., 0])
    header.update(signal_stats.to_header(stats))
    channels = {"Y": rgb} if rgb.ndim == 2 else {"RGB": rgb}
    for name, arr in (layers or {}).items():
        channels[name] = np.ascontiguousarray(arr)
    _use_all_cores(OpenEXR)
    with atomic_path(Path(path)) as tmp:
        try:
            with _zip_level(OpenEXR, zip_level), OpenEXR.File(header, channels) as f:
                f.write(str(tmp))
        except RuntimeError as e:
            # OpenEXR reports a full disk as a RuntimeError naming the temporary file; make it
            # the OSError it is so callers can tell "disk full" (stop) from a bad frame.
            if "No space left on device" in str(e):
                raise OSError(
                    errno.ENOSPC, f"no space left on device while writing {path}"
                ) from None
            if "Disk quota exceeded" in str(e):
                raise OSError(errno.EDQUOT, f"disk quota exceeded while writing {path}") from None
            raise


def _copy_header(h) -> dict:
    # OpenEXR empties the File's header dict when the file is closed.
    return {
        k: (
            np.array(v)
            if isinstance(v, np.ndarray)
            else tuple(np.array(x) for x in v)
            if isinstance(v, tuple)
            else v
        )
        for k, v in h.items()
    }


def read_header(path: Path) -> FrameMeta:
    """Only the header (fast). Raises DatasetError for a missing, non-EXR or corrupt file."""
    import OpenEXR

    path = Path(path)
    _check_file(path)
    try:
        with OpenEXR.File(str(path), header_only=True) as f:
            header = _copy_header(f.header())
    except Exception as e:  # OpenEXR raises plain RuntimeError/ValueError for corrupt files
        raise DatasetError(f"{path}: not a readable OpenEXR file ({e})") from None
    return meta_from_header(header, path)


def _check_file(path: Path) -> None:
    if not path.is_file():
        raise DatasetError(f"{path}: no such frame file")
    with open(path, "rb") as f:
        magic = f.read(4)
    if magic != b"\x76\x2f\x31\x01":
        kind = {b"\x89PNG": "a PNG", b"II*\x00": "a TIFF", b"MM\x00*": "a TIFF"}.get(magic[:4])
        kind = kind or ("a JPEG" if magic[:2] == b"\xff\xd8" else None)
        raise DatasetError(
            f"{path}: {kind} file where an OpenEXR frame was expected"
            if kind
            else f"{path}: not an OpenEXR file (no EXR magic number) where an OpenEXR frame was expected"
        )


_CAPTURE_LOCK = threading.Lock()


@contextlib.contextmanager
def _exr_chatter_captured():
    """OpenEXR's C++ library prints its own lines for a damaged file before it raises (a
    "Warning: ..." on stdout, "FILE: (EXR_ERR_...) ..." on stderr); capture file descriptors 1
    and 2 so that the caller's one clean message is all the user sees. Yields a list that holds
    the captured lines once the block has run; ``said.replay()`` passes them on unchanged (for
    when they were not about a failure)."""

    class Said(list):
        raw: dict = {}

        def replay(self):
            for fd, data in self.raw.items():
                os.write(fd, data)

    said = Said()
    said.raw = {}
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    # File descriptors are per process: two threads redirecting at once (a Dask worker's
    # threads) would restore each other's temporary files; one capture at a time.
    with _CAPTURE_LOCK, tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        saved = {fd: os.dup(fd) for fd in (1, 2)}
        os.dup2(out.fileno(), 1)
        os.dup2(err.fileno(), 2)
        try:
            yield said
        finally:
            for (fd, copy), tmp in zip(saved.items(), (out, err)):
                os.dup2(copy, fd)
                os.close(copy)
                tmp.seek(0)
                if data := tmp.read():
                    said.raw[fd] = data
                    said += [
                        ln.strip()
                        for ln in data.decode("utf-8", "replace").splitlines()
                        if ln.strip()
                    ]


def _read_pixels(path: Path, separate_channels: bool) -> tuple[dict, dict]:
    """(header, channel name -> array); DatasetError naming the file for anything unreadable."""
    import OpenEXR

    _check_file(path)
    failure = None
    with _exr_chatter_captured() as said:
        try:
            _use_all_cores(OpenEXR)
            with OpenEXR.File(str(path), separate_channels=separate_channels) as f:
                header = _copy_header(f.header())
                chans = {name: np.array(ch.pixels) for name, ch in f.channels().items()}
        except Exception as e:
            # Say whether the header is fine and only the pixels are cut short or damaged.
            try:
                with OpenEXR.File(str(path), header_only=True) as f:
                    f.header()
                failure = ("the header reads but the pixel data is truncated or corrupt", str(e))
            except Exception:
                failure = ("not a readable OpenEXR file", str(e))
    if failure is not None:
        # OpenEXR's own last line ("FILE: (EXR_ERR_...) ...") says more than its exception does.
        detail = said[-1].split(": ", 1)[-1] if said else failure[1]
        raise DatasetError(f"{path}: {failure[0]} ({detail})")
    said.replay()
    return header, chans


def read_signal(path: Path) -> tuple[FrameMeta, np.ndarray]:
    """The header and the channel lamps are detected in (Frame.signal: R, or Y alone) as a
    contiguous (H, W) float32 array, equal to read_frame(path).signal, for about half the
    cost: no (H, W, 3) float copy of R, G, B. DatasetError as read_frame."""
    import cv2

    path = Path(path)
    header, chans = _read_pixels(path, separate_channels=True)
    meta = meta_from_header(header, path)
    name = "R" if all(c in chans for c in "RGB") else "Y" if "Y" in chans else None
    if name is None:
        raise DatasetError(
            f"{path}: no R, G, B (or Y) channels; found {', '.join(sorted(chans)) or 'none'}"
        )
    sig = chans[name]
    if sig.shape != (meta.height_px, meta.width_px):
        raise DatasetError(
            f"{path}: pixel data {sig.shape[1]} x {sig.shape[0]} does not match the "
            f"data window {meta.width_px} x {meta.height_px}"
        )
    if sig.dtype == np.float16:  # exact; OpenCV's conversion is ~5x numpy's
        sig = cv2.add(sig, 0.0, dtype=cv2.CV_32F)
    return meta, np.ascontiguousarray(sig, dtype=np.float32)


def read_signal_rows(
    path: Path, rows_for
) -> tuple[FrameMeta, np.ndarray, "signal_stats.SignalStats | None"]:
    """Like read_signal, but where the header carries the signal's statistics (write_frame)
    only the rows [y0, y1) = rows_for(stats, meta) are decoded (the others are 0: a detector given
    the statistics never looks at them, estimate.detect.rows_to_read); a lamp window of a
    3600 x 2400 frame costs a few 16-row blocks instead of 150. Without statistics: the whole
    channel, and stats None. Returns (meta, signal (H, W) float32, stats). DatasetError as
    read_frame."""
    import Imath
    import OpenEXR

    path = Path(path)
    _check_file(path)
    try:
        with OpenEXR.File(str(path), header_only=True) as f:
            header = _copy_header(f.header())
    except Exception as e:
        raise DatasetError(f"{path}: not a readable OpenEXR file ({e})") from None
    meta = meta_from_header(header, path)
    stats = signal_stats.from_header(header, meta.height_px, meta.width_px)
    if stats is None:
        meta, sig = read_signal(path)
        return meta, sig, None
    y0, y1 = rows_for(stats, meta)
    sig = np.zeros((meta.height_px, meta.width_px), dtype=np.float32)
    if y1 > y0:
        failure = None
        with _exr_chatter_captured() as said:
            try:
                _use_all_cores(OpenEXR)
                f = OpenEXR.InputFile(str(path))
                name = "R" if "R" in f.header()["channels"] else "Y"
                top = int(header["dataWindow"][0][1])  # scanlines count from the window
                buf = f.channel(
                    name, Imath.PixelType(Imath.PixelType.FLOAT), top + y0, top + y1 - 1
                )
                f.close()
            except Exception as e:
                failure = str(e)
        if failure is not None:
            detail = said[-1].split(": ", 1)[-1] if said else failure
            raise DatasetError(
                f"{path}: the header reads but the pixel data is truncated or corrupt ({detail})"
            )
        said.replay()
        sig[y0:y1] = np.frombuffer(buf, dtype=np.float32).reshape(y1 - y0, meta.width_px)
    return meta, sig, stats


def read_frame(path: Path) -> Frame:
    """Header and pixels. Raises DatasetError naming the file for anything unreadable."""
    path = Path(path)
    # Grouped channels: R, G, B come back as one (H, W, 3) "RGB" array, no restacking.
    header, chans = _read_pixels(path, separate_channels=False)
    meta = meta_from_header(header, path)
    grouped = next((k for k in ("RGB", "RGBA") if k in chans), None)
    if grouped and chans[grouped].ndim == 3:
        rgb = chans.pop(grouped)[..., :3].astype(np.float32)
    elif all(c in chans for c in "RGB"):
        rgb = np.stack([chans.pop(c).astype(np.float32, copy=False) for c in "RGB"], axis=-1)
    elif "Y" in chans:
        y = chans.pop("Y").astype(np.float32, copy=False)
        rgb = np.repeat(y[..., None], 3, axis=-1)
    else:
        raise DatasetError(
            f"{path}: no R, G, B (or Y) channels; found {', '.join(sorted(chans)) or 'none'}"
        )
    if rgb.shape[:2] != (meta.height_px, meta.width_px):
        raise DatasetError(
            f"{path}: pixel data {rgb.shape[1]} x {rgb.shape[0]} does not match the "
            f"data window {meta.width_px} x {meta.height_px}"
        )
    return Frame(
        meta=meta,
        rgb=rgb,
        layers=chans,
        path=path,
        rendered_row_start_s=_rendered_row_starts(header, chans, meta, path),
    )


def _rendered_row_starts(header: dict, chans: dict, meta: FrameMeta, path) -> np.ndarray | None:
    """(H,) float64 from the v2 header attribute, or the first column of a v1 frame's channel."""
    if _ROW_STARTS in header:
        v = np.asarray(header[_ROW_STARTS], dtype=np.float64).reshape(-1)
    elif _ROW_STARTS_V1 in chans:
        v = np.asarray(chans[_ROW_STARTS_V1], dtype=np.float64)[:, 0]
    else:
        return None
    if v.shape != (meta.height_px,):
        raise DatasetError(f"{path}: {_ROW_STARTS} has {v.size} values for {meta.height_px} rows")
    return v
