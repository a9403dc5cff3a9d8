"""A frame's header: FrameMeta, what an estimator needs to know about a frame, and its EXR
header attributes (the frame's schema, units, camera, shutter and declared sensor;
docs/dataset-layout.md, 'Frame header'). frames.exr reads and writes them with the pixels.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass

import numpy as np

from scenes.config import LINE_TIME_CONVENTIONS, READOUT_DIRECTIONS, SHUTTER_MODES, TIMESTAMP_REFS
from scenes.shutter import row_start_at

from .errors import DatasetError
from .sensor import HEADER_FIELDS, Sensor, check_declared, undeclared

# The rendered rows' exposure starts (s from the frame timestamp, one per row), a float-vector
# header attribute of v2v-frame/2 (frames.exr writes and reads it).
ROW_STARTS_ATTR = "rendered_row_start_s"

SCHEMA = "v2v-frame/2"
READABLE_SCHEMAS = ("v2v-frame/1", SCHEMA)
RADIANCE_UNIT = "W m^-2 sr^-1"

# How the stored pixels relate to the light (docs/dataset-layout.md, 'Pixels as recorded').
# A colour mosaic stays a mosaic: one plane (Y) whose pixel (row i, column j) is the site of
# colour CFA_PATTERNS[p][2 * (i % 2) + (j % 2)]. "none": every pixel sees the same grey light.
CFA_PATTERNS = ("none", "RGGB", "BGGR", "GRBG", "GBRG")
# The transfer from light to stored value: "linear" (value = (light in stored units)),
# "srgb" (IEC 61966-2-1 encoding of value / white level), "gamma:G" (value = light^(1/G),
# G > 0, a number), "unknown" (monotone, not declared). Encoded values are kept as recorded.
PIXEL_RESPONSES = ("linear", "srgb", "gamma:G", "unknown")
# Written only when they differ from these (frames before 2026-12-25 lack them; same bytes).
PIXEL_FORMAT_DEFAULTS = {
    "cfa_pattern": "none",
    "pixel_response": "linear",
    "time_clock": "",
    "codec": "",
}
# The lossy codec the frames went through (header attribute "codec": EXR has its own
# "compression") (8 bits, white_level the value stored as 255):
# "jpeg:Q" (quality 1-100), "h264:CRF" (constant rate factor 0-51: a video file's H.264, I, P
# and B frames) or "h264i:CRF" (every frame an intra frame, coded alone: the compression
# effect's render face); "": none (or lossless).
CODECS = {"jpeg": (1.0, 100.0), "h264": (0.0, 51.0), "h264i": (0.0, 51.0)}


def codec_setting(value: str) -> tuple[str, float] | None:
    """(codec, quality) of a header's codec ("jpeg:75" -> ("jpeg", 75.0)), None for ""
    (not compressed); ValueError for another form."""
    if value == "":
        return None
    codec, _, q = value.partition(":")
    try:
        quality = float(q)
    except ValueError:
        quality = math.nan
    lo, hi = CODECS.get(codec, (math.nan, math.nan))
    if not lo <= quality <= hi:
        raise ValueError(
            f"codec {value!r}: expected '' or jpeg:Q (Q 1-100) or h264:CRF / h264i:CRF (0-51)"
        )
    return codec, quality


def pixel_response_ok(value: str) -> bool:
    """One of PIXEL_RESPONSES, "gamma:G" with G a finite positive number."""
    if value in ("linear", "srgb", "unknown"):
        return True
    if not value.startswith("gamma:"):
        return False
    try:
        g = float(value[len("gamma:") :])
    except ValueError:
        return False
    return math.isfinite(g) and g > 0


@dataclass(frozen=True)
class FrameMeta:
    """What an estimator needs to know about a frame, all from its header."""

    frame_id: str
    t_frame_s: float  # frame timestamp on the camera clock, s
    width_px: int
    height_px: int
    fx_px: float  # focal length / pixel pitch
    fy_px: float
    cx_px: float  # principal point, image coords (origin: top-left pixel corner)
    cy_px: float
    shutter_mode: str  # "rolling" | "global"
    readout_s: float  # declared first-row-start to last-row-start span
    line_time_s: float  # declared time between consecutive rows' starts
    line_time_convention: str  # "T/H" | "T/(H-1)"
    readout_direction: str  # "top_to_bottom" | "bottom_to_top"
    timestamp_ref: str  # which instant t_frame_s names (scenes.shutter)
    exposure_s: float
    band_rows: int = 1
    track: int = -1  # -1: unknown (e.g. a real camera's frame)
    frame_index: int = -1
    focal_mm: float = math.nan
    sensor_width_mm: float = math.nan
    sensor_height_mm: float = math.nan
    seed: int = -1
    spp: int = -1
    spp_background: int = -1
    provenance: str = "{}"  # JSON: config hash, software versions, render time
    radiance_unit: str = RADIANCE_UNIT  # unit of the R, G, B (Y) pixel values
    # The declared sensor (frames.sensor: e-, bit, e-/DN, DN, stored units; nan / 0: undeclared).
    full_well_e: float = math.nan
    adc_bits: int = 0
    gain_e_per_dn: float = math.nan
    black_level_dn: float = 0.0
    white_level: float = math.nan
    # Pixels as recorded (PIXEL_FORMAT_DEFAULTS; frames.importer carries them from the source).
    cfa_pattern: str = "none"  # CFA_PATTERNS
    pixel_response: str = "linear"  # PIXEL_RESPONSES
    time_clock: str = ""  # which clock t_frame_s is on, e.g. "camera header stamp"; "": unnamed
    codec: str = ""  # the lossy codec the pixels went through (CODECS), "": none

    def sensor(self):
        """The declared sensor (frames.sensor.Sensor; its .declared is False if none is)."""
        return Sensor(**{k: getattr(self, k) for k in HEADER_FIELDS})

    def row_start_s(self) -> np.ndarray:
        """Declared exposure start of each image row relative to t_frame_s, (H,) seconds."""
        lt = self.line_time_s if self.shutter_mode == "rolling" else 0.0
        return row_start_at(
            np.arange(self.height_px),
            self.height_px,
            lt,
            self.exposure_s,
            self.readout_direction == "top_to_bottom",
            self.timestamp_ref,
        )


_CHOICES = {
    "shutter_mode": SHUTTER_MODES,
    "line_time_convention": LINE_TIME_CONVENTIONS,
    "readout_direction": READOUT_DIRECTIONS,
    "timestamp_ref": TIMESTAMP_REFS,
}
_FROM_WINDOW = ("width_px", "height_px")


def _header_value(v):
    """numpy-friendly header value: floats as 1-element float64 arrays keep double precision."""
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return np.array([v], dtype=np.float64)
    return v


def header_attributes(meta: FrameMeta) -> dict:
    """The EXR header attributes of a frame's FrameMeta: the schema and every declared field
    (the size is the EXR data window's; undeclared sensor fields are left out)."""
    header = {"v2v_schema": SCHEMA}
    for f in dataclasses.fields(meta):
        value = getattr(meta, f.name)
        if f.name in _FROM_WINDOW or undeclared(f.name, value):
            continue
        if PIXEL_FORMAT_DEFAULTS.get(f.name, object()) == value:
            continue
        header[f.name] = _header_value(value)
    return header


def _show(value) -> str:
    """repr for an error message; a corrupt attribute's repr can itself fail (bad UTF-8)."""
    try:
        text = repr(value)
    except Exception:
        return f"<unprintable {type(value).__name__}>"
    return text if len(text) <= 200 else text[:200] + "..."


def _coerce(name: str, tp, value, path):
    if isinstance(value, np.ndarray):
        if value.size != 1:
            raise DatasetError(
                f"{path}: header attribute {name!r} = {_show(value)}: expected one value"
            )
        value = value.reshape(-1)[0].item()
    try:
        if tp in (int, "int"):
            if isinstance(value, float) and value != int(value):
                raise ValueError
            return int(value)
        if tp in (float, "float"):
            out = float(value)
            return out
        if tp in (str, "str"):
            if not isinstance(value, str):
                raise ValueError
            return value
    except (TypeError, ValueError):
        pass
    raise DatasetError(f"{path}: header attribute {name!r} = {_show(value)}: expected {tp}")


def _check_row_starts(header: dict, path) -> None:
    """The row starts attribute, where present, is numbers (a damaged attribute type reads back
    as OpenEXR's opaque bytes): every reader of the frame refuses it alike."""
    if ROW_STARTS_ATTR not in header:
        return
    try:
        np.asarray(header[ROW_STARTS_ATTR], dtype=np.float64)
    except (TypeError, ValueError):
        raise DatasetError(
            f"{path}: header attribute {ROW_STARTS_ATTR!r} is a "
            f"{type(header[ROW_STARTS_ATTR]).__name__}: expected a float vector of row starts, s"
        ) from None


def meta_from_header(header: dict, path) -> FrameMeta:
    """FrameMeta from an EXR header dict; DatasetError names the file and the attribute."""
    try:
        (x0, y0), (x1, y1) = header["dataWindow"]
    except (KeyError, TypeError, ValueError):
        raise DatasetError(f"{path}: no readable dataWindow in the EXR header") from None
    schema = header.get("v2v_schema")
    if schema is not None and schema not in READABLE_SCHEMAS:
        raise DatasetError(
            f"{path}: frame schema {_show(schema)}: this version reads "
            f"{', '.join(READABLE_SCHEMAS)} (a newer v2v wrote it? upgrade)"
        )
    kwargs = {"width_px": int(x1) - int(x0) + 1, "height_px": int(y1) - int(y0) + 1}
    _check_row_starts(header, path)
    missing = []
    for f in dataclasses.fields(FrameMeta):
        if f.name in _FROM_WINDOW:
            continue
        if f.name not in header:
            if f.default is dataclasses.MISSING:
                missing.append(f.name)
            continue
        v = _coerce(f.name, f.type, header[f.name], path)
        if not undeclared(f.name, v):  # (a sensor attribute at "not declared": default)
            kwargs[f.name] = v
    if missing:
        raise DatasetError(
            f"{path}: EXR header lacks required attribute(s) {', '.join(missing)} "
            "(see docs/dataset-layout.md, 'Frame header')"
        )
    for name, choices in _CHOICES.items():
        if kwargs[name] not in choices:
            raise DatasetError(
                f"{path}: header attribute {name!r} = {kwargs[name]!r}: expected one "
                f"of {', '.join(choices)}"
            )
    if kwargs.get("cfa_pattern", "none") not in CFA_PATTERNS:
        raise DatasetError(
            f"{path}: header attribute 'cfa_pattern' = {_show(kwargs['cfa_pattern'])}: expected "
            f"one of {', '.join(CFA_PATTERNS)}"
        )
    if not pixel_response_ok(kwargs.get("pixel_response", "linear")):
        raise DatasetError(
            f"{path}: header attribute 'pixel_response' = {_show(kwargs['pixel_response'])}: "
            f"expected one of {', '.join(PIXEL_RESPONSES)} (G a positive number)"
        )
    try:
        codec_setting(kwargs.get("codec", ""))
    except ValueError as e:
        raise DatasetError(f"{path}: header attribute {e}") from None
    for name in (
        "t_frame_s",
        "fx_px",
        "fy_px",
        "cx_px",
        "cy_px",
        "readout_s",
        "line_time_s",
        "exposure_s",
    ):
        v = kwargs[name]
        if (
            not math.isfinite(v)
            or (name in ("fx_px", "fy_px") and v <= 0)
            or (name in ("readout_s", "line_time_s", "exposure_s") and v < 0)
        ):
            raise DatasetError(
                f"{path}: header attribute {name!r} = {v!r}: expected a finite "
                f"{'positive ' if name.startswith('f') else ''}number"
                f"{' >= 0' if name in ('readout_s', 'line_time_s', 'exposure_s') else ''}"
            )
    check_declared(kwargs, f"{path}: header attribute")
    return FrameMeta(**kwargs)


def provenance_json(**kw) -> str:
    return json.dumps(kw, sort_keys=True, default=str)
