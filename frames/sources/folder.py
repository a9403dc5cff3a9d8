"""A folder of images or raw frames as a Source (frames/sources/base.py).

Files, one frame each, the file stem its frame id, in name order:
  .png .tif .tiff   8 or 16 bit, grey or colour (OpenCV; BGR on disk -> RGB), or one plane of a
                    colour mosaic when a pattern is declared (cfa_pattern: camera.json or
                    --cfa-pattern), kept as recorded
  .exr              float R, G, B or Y without this project's header
  .dng              a raw mosaic (rawpy): raw_image_visible as recorded, its pattern from the
                    file's colour indices (raw_colors_visible, color_desc), its black and white
                    levels from the file (camera.json overrides them)
Pixels are never demosaiced, scaled or tone mapped here. The folder's contract (as for
`v2v import-frames` before it): PNG/TIFF/EXR values are linear in light unless camera.json
declares pixel_response; DNG raw values are linear.

Per-frame metadata, optional: a sidecar beside the images (frame_metadata.csv or
frame_metadata.json in the folder, or any file given as frame_metadata=):
  frame_metadata.csv   header row: frame_id and any of t_s, exposure_s, gain
  frame_metadata.json  {"<frame_id>": {"t_s": ..., "exposure_s": ..., "gain": ...}, ...}
t_s: the frame's stamp, s, on the camera's clock (CLOCK_FILE; which instant it marks:
camera.json timestamp_ref); exposure_s: the frame's exposure, s; gain: analog gain (x, 1 =
the gain at which camera.json's gain_e_per_dn holds). A frame missing from the sidecar has none.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import DatasetError
from .base import (
    CLOCK_FILE,
    KIND_IMAGE,
    KIND_OTHER,
    LAYOUT_GREY,
    LAYOUT_RGB,
    BadFrame,
    Signal,
    SourceFrame,
    StreamInfo,
)

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".exr", ".dng")
SIDECAR_NAMES = ("frame_metadata.csv", "frame_metadata.json")
SIDECAR_FIELDS = ("t_s", "exposure_s", "gain")
BAYER_PATTERNS = ("RGGB", "BGGR", "GRBG", "GBRG")


def is_image_folder(path: Path) -> bool:
    """A folder holding at least one file this reader takes."""
    path = Path(path)
    return path.is_dir() and any(p.suffix.lower() in IMAGE_SUFFIXES for p in path.iterdir())


def read_sidecar(path: Path) -> dict[str, dict[str, float]]:
    """frame_id -> {t_s, exposure_s, gain} (only those given); DatasetError names the line."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: cannot be read as text ({e})") from None
    if path.suffix.lower() == ".json":
        try:
            raw = json.loads(text)
        except json.JSONDecodeError as e:
            raise DatasetError(f"{path}: not valid JSON ({e})") from None
        if not isinstance(raw, dict) or not all(isinstance(v, dict) for v in raw.values()):
            raise DatasetError(f"{path}: expected {{frame_id: {{t_s, exposure_s, gain}}, ...}}")
        rows = [(f"{path}: frame {k!r}", {"frame_id": k, **v}) for k, v in raw.items()]
    else:
        try:
            table = list(csv.DictReader(io.StringIO(text)))
        except csv.Error as e:
            raise DatasetError(f"{path}: not valid CSV ({e})") from None
        rows = [(f"{path}:{i}", r) for i, r in enumerate(table, start=2)]
    out = {}
    for where, row in rows:
        unknown = sorted(set(row) - {"frame_id", *SIDECAR_FIELDS})
        if unknown or "frame_id" not in row:
            raise DatasetError(
                f"{where}: fields {', '.join(map(str, row))}; expected frame_id and any of "
                f"{', '.join(SIDECAR_FIELDS)}"
            )
        values = {}
        for k in SIDECAR_FIELDS:
            if row.get(k) in (None, ""):
                continue
            try:
                v = float(row[k])
            except (TypeError, ValueError):
                v = math.nan
            if not math.isfinite(v) or (k != "t_s" and v <= 0):
                raise DatasetError(
                    f"{where}: {k} = {row[k]!r}: expected a finite number"
                    + ("" if k == "t_s" else " > 0")
                )
            values[k] = v
        out[str(row["frame_id"]).strip()] = values
    return out


def mosaic_pattern(colour_index: np.ndarray, colour_desc: bytes) -> str:
    """The Bayer pattern of a raw file's top-left 2 x 2 sites ("RGGB", ...), from rawpy's colour
    indices and colour names (b"RGBG": both G's are green); "" if it is no Bayer pattern."""
    names = colour_desc.decode("ascii", "replace")
    try:
        pattern = "".join(names[int(i)] for i in np.asarray(colour_index)[:2, :2].reshape(-1))
    except IndexError:
        return ""
    return pattern if pattern in BAYER_PATTERNS else ""


@contextlib.contextmanager
def _stderr_captured():
    """LibRaw writes its own complaint about a damaged file ("Unexpected end of file", "data
    corrupted at N") to file descriptor 2 and may still return pixels: capture it, so that the
    caller turns it into one clear reason instead of importing a damaged frame. Yields a list
    holding the captured text once the block has run."""
    said: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield said
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            said.append(tmp.read().decode("utf-8", "replace").strip())


def read_raw(path: Path) -> tuple[np.ndarray, str, float, float]:
    """A DNG (or other raw) file's visible mosaic as recorded (H, W) uint16, its pattern, black
    and white levels (DN). DatasetError: unreadable, damaged (LibRaw complained), or not a 2 x 2
    Bayer mosaic."""
    import rawpy

    error = None
    with _stderr_captured() as said:
        try:
            with rawpy.imread(str(path)) as raw:
                plane = np.array(raw.raw_image_visible)  # a copy: rawpy frees it on close
                pattern = mosaic_pattern(raw.raw_colors_visible, raw.color_desc)
                blacks = list(raw.black_level_per_channel)
                white = float(raw.white_level)
                desc = raw.color_desc.decode("ascii", "replace")
        except (rawpy.LibRawError, OSError, ValueError) as e:
            error = f"{type(e).__name__}: {e}"
    complaint = said[0].replace(f"{path}: ", "").replace("\n", "; ") if said[0] else ""
    if error or complaint:
        raise DatasetError(
            f"{path}: not a readable raw file ({'; '.join(x for x in (error, complaint) if x)})"
        )
    if not pattern:
        raise DatasetError(
            f"{path}: colour sites {desc!r} in no 2 x 2 Bayer pattern; expected one of "
            f"{', '.join(BAYER_PATTERNS)}"
        )
    # One black level per frame in the header: the sites' levels, which a sensor gives alike.
    return plane, pattern, float(np.mean(blacks)), white


def read_pixels(path: Path) -> np.ndarray:
    """A PNG/TIFF/EXR's values as recorded: (H, W) or (H, W, 3) in R, G, B order, the file's
    dtype (uint8, uint16, float32). DatasetError for an unreadable file or non-finite values."""
    path = Path(path)
    if path.suffix.lower() == ".exr":
        import OpenEXR

        try:
            with OpenEXR.File(str(path)) as f:
                ch = f.channels()
                if "RGB" in ch:
                    img = np.array(ch["RGB"].pixels)
                elif all(c in ch for c in "RGB"):
                    img = np.stack([np.asarray(ch[c].pixels) for c in "RGB"], -1)
                elif "Y" in ch:
                    img = np.array(ch["Y"].pixels)
                else:
                    raise DatasetError(f"{path}: no R, G, B or Y channel (has {', '.join(ch)})")
        except DatasetError:
            raise
        except Exception as e:  # OpenEXR raises plain exceptions for corrupt files
            raise DatasetError(f"{path}: not a readable OpenEXR file ({e})") from None
    else:
        import cv2

        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
        if img is None:
            raise DatasetError(f"{path}: not a readable PNG/TIFF image")
        if img.ndim == 3:
            img = img[..., 2::-1] if img.shape[2] >= 3 else img[..., 0]  # BGR(A) -> RGB
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.dtype.kind == "f" and not np.isfinite(img).all():
        raise DatasetError(f"{path}: NaN or infinite pixel values")
    return img


class FolderSource:
    """The images of one folder (module docstring). cfa_pattern: the declared mosaic of its
    one-plane PNG/TIFF files ("none" or None: not a mosaic); frame_metadata: a sidecar file
    (default: frame_metadata.csv / .json in the folder, if there)."""

    kind = "folder"

    def __init__(self, path: Path, cfa_pattern: str | None = None, frame_metadata=None):
        self.path = Path(path)
        if not self.path.is_dir():
            raise DatasetError(f"{self.path}: not a folder of images")
        if cfa_pattern not in (None, "none", *BAYER_PATTERNS):
            raise DatasetError(
                f"cfa_pattern = {cfa_pattern!r}: expected one of none, {', '.join(BAYER_PATTERNS)}"
            )
        self.cfa_pattern = None if cfa_pattern == "none" else cfa_pattern
        self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise DatasetError(f"{self.path}: no {'/'.join(IMAGE_SUFFIXES)} image")
        if frame_metadata is None:
            found = [self.path / n for n in SIDECAR_NAMES if (self.path / n).is_file()]
            frame_metadata = found[0] if found else None
        self.sidecar_path = Path(frame_metadata) if frame_metadata else None
        self.sidecar = read_sidecar(self.sidecar_path) if self.sidecar_path else {}

    def _times(self) -> np.ndarray:
        t = [self.sidecar.get(p.stem, {}).get("t_s", math.nan) for p in self.files]
        return np.asarray(t, dtype=float)

    def streams(self) -> list[StreamInfo]:
        t = self._times()
        timed = t[np.isfinite(t)]
        suffixes = sorted({p.suffix.lower().lstrip(".") for p in self.files})
        notes = []
        if timed.size and np.any(np.diff(timed) <= 0):
            at = int(np.argmax(np.diff(timed) <= 0)) + 1
            notes.append(f"stamps go backwards (or repeat) at frame {at} in name order")
        if timed.size and timed.size < t.size:
            notes.append(f"{t.size - timed.size} frame(s) without t_s in the sidecar")
        out = [
            StreamInfo(
                name="images",
                kind=KIND_IMAGE,
                type="/".join(suffixes) + " files",
                count=len(self.files),
                t_first_s=float(timed[0]) if timed.size else math.nan,
                t_last_s=float(timed[-1]) if timed.size else math.nan,
                clock=CLOCK_FILE if timed.size else "",
                encoding=(f"mosaic {self.cfa_pattern}" if self.cfa_pattern else ""),
                max_gap_s=float(np.max(np.diff(timed))) if timed.size > 1 else math.nan,
                notes=tuple(notes),
            )
        ]
        if self.sidecar_path:
            fields = sorted({k for v in self.sidecar.values() for k in v})
            out.append(
                StreamInfo(
                    name=self.sidecar_path.name,
                    kind=KIND_OTHER,
                    type="frame metadata",
                    count=len(self.sidecar),
                    t_first_s=math.nan,
                    t_last_s=math.nan,
                    clock="",
                    encoding=",".join(fields),
                )
            )
        return out

    def camera_info(self, stream: str | None = None) -> dict:
        return {}  # image files carry no intrinsics: camera.json gives them

    def frames(self, stream: str | None = None) -> Iterator[SourceFrame | BadFrame]:
        for p in self.files:
            try:
                yield self._frame(p)
            except DatasetError as e:
                yield BadFrame(frame_id=p.stem, origin=str(p), reason=str(e))

    def _frame(self, p: Path) -> SourceFrame:
        meta = self.sidecar.get(p.stem, {})
        black = white = math.nan
        if p.suffix.lower() == ".dng":
            pixels, layout, black, white = read_raw(p)
        else:
            pixels = read_pixels(p)
            layout = LAYOUT_GREY if pixels.ndim == 2 else LAYOUT_RGB
            if self.cfa_pattern:
                if pixels.ndim != 2:
                    raise DatasetError(
                        f"{p}: {pixels.shape[2]} colour channels where a {self.cfa_pattern} "
                        "mosaic (one plane) was declared"
                    )
                layout = self.cfa_pattern
        return SourceFrame(
            frame_id=p.stem,
            t_s=meta.get("t_s", math.nan),
            clock=CLOCK_FILE if "t_s" in meta else "",
            pixels=pixels,
            layout=layout,
            response="linear",
            exposure_s=meta.get("exposure_s", math.nan),
            gain=meta.get("gain", math.nan),
            origin=str(p),
            black_level_dn=black,
            white_level_dn=white,
        )

    def signal(self, stream: str) -> Signal:
        raise DatasetError(
            f"{self.path}: a folder of images has no signal stream {stream!r}; give the vehicle "
            "signals as --logs logs.csv"
        )


def open_folder(path, cfa_pattern: str | None = None, frame_metadata=None) -> FolderSource:
    return FolderSource(path, cfa_pattern=cfa_pattern, frame_metadata=frame_metadata)
