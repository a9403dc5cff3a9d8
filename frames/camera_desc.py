"""What the importer knows of the camera: camera.json, the source's own intrinsics (a bag's
CameraInfo) and the command line, merged and checked (frames/importer.py uses it).

camera.json (units as in the frame header, docs/dataset-layout.md):
  width_px, height_px            optional: else the source's CameraInfo, else the first frame
  fx_px, fy_px, cx_px, cy_px     required unless the source's CameraInfo has them
  shutter_mode ("rolling" | "global"), readout_s, exposure_s   required (or --shutter,
                                 --readout-s, --exposure-s); a frame's own exposure (a sidecar,
                                 a bag) overrides exposure_s for that frame
  readout_direction (top_to_bottom), timestamp_ref (first_row_start: scenes.shutter, or
  --timestamp-ref), line_time_convention ("T/H"), black_level_dn (0), radiance_per_dn (1),
  focal_mm, sensor_width_mm, sensor_height_mm   optional
  full_well_e (e-), adc_bits, gain_e_per_dn (e-/DN at gain 1), white_level_dn (DN at which the
  ADC or the well clips; default 2^adc_bits - 1 when adc_bits is given)   optional: the sensor
  (frames.sensor), written to every header
  cfa_pattern ("none" | RGGB | BGGR | GRBG | GBRG: a one-plane mosaic), pixel_response
  ("linear" | "srgb" | "gamma:G" | "unknown")   optional: how the stored values relate to the
  light (frames.header); default: what the source says (a folder: linear, grey)
  codec ("" | "jpeg:Q" | "h264:CRF" | "h264i:CRF")   optional: the lossy codec the pixels went through
  (frames.header.CODECS; its noise enters the centroid sigmas and the bound)
Precedence, lowest first: the source's CameraInfo, camera.json, the command line.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from scenes.config import LINE_TIME_CONVENTIONS, READOUT_DIRECTIONS, SHUTTER_MODES, TIMESTAMP_REFS
from scenes.shutter import line_time_from

from .errors import DatasetError
from .header import CFA_PATTERNS, PIXEL_RESPONSES, FrameMeta, codec_setting, pixel_response_ok
from .sensor import adc_levels, check_declared

_REQUIRED = {
    "width_px": int,
    "height_px": int,
    "fx_px": float,
    "fy_px": float,
    "cx_px": float,
    "cy_px": float,
    "shutter_mode": str,
    "readout_s": float,
    "exposure_s": float,
}
_OPTIONAL = {
    "readout_direction": (str, "top_to_bottom"),
    "timestamp_ref": (str, "first_row_start"),
    "line_time_convention": (str, "T/H"),
    "black_level_dn": (float, 0.0),
    "radiance_per_dn": (float, 1.0),
    "focal_mm": (float, math.nan),
    "sensor_width_mm": (float, math.nan),
    "sensor_height_mm": (float, math.nan),
    "full_well_e": (float, math.nan),
    "adc_bits": (int, 0),
    "gain_e_per_dn": (float, math.nan),
    "white_level_dn": (float, math.nan),
    "cfa_pattern": (str, ""),  # "": as the source says
    "pixel_response": (str, ""),
    "codec": (str, ""),
}
_CHOICES = {
    "shutter_mode": SHUTTER_MODES,
    "readout_direction": READOUT_DIRECTIONS,
    "timestamp_ref": TIMESTAMP_REFS,
    "line_time_convention": LINE_TIME_CONVENTIONS,
    "cfa_pattern": CFA_PATTERNS,
}
FIELDS = (*_REQUIRED, *_OPTIONAL)
# Where a missing required field can come from (the one error lists them all).
_WHERE = {
    "fx_px": "camera.json or the source's CameraInfo",
    "shutter_mode": "camera.json or --shutter",
    "readout_s": "camera.json or --readout-s",
    "exposure_s": "camera.json or --exposure-s",
}
_SIZE = ("width_px", "height_px")


def read_camera_json(path: Path) -> dict:
    """camera.json's fields as written; DatasetError for unreadable JSON or an unknown field."""
    try:
        raw = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: not a readable JSON camera description ({e})") from None
    if not isinstance(raw, dict):
        raise DatasetError(f"{path}: expected a JSON object with {', '.join(_REQUIRED)}")
    unknown = sorted(set(raw) - set(FIELDS))
    if unknown:
        raise DatasetError(
            f"{path}: unknown field(s) {', '.join(unknown)}; expected some of: {', '.join(FIELDS)}"
        )
    return raw


def _value(name: str, tp, v, where: str):
    if tp is str and name == "codec":
        try:
            codec_setting(v if isinstance(v, str) else None)
        except (ValueError, AttributeError):
            raise DatasetError(
                f"{where}: codec = {v!r}: expected '', jpeg:Q (Q 1-100), h264:CRF or h264i:CRF (0-51)"
            ) from None
        return v
    if tp is str:
        ok = pixel_response_ok(v) if name == "pixel_response" else v in _CHOICES[name]
        if not isinstance(v, str) or not ok:
            choices = PIXEL_RESPONSES if name == "pixel_response" else _CHOICES[name]
            raise DatasetError(f"{where}: {name} = {v!r}: expected one of {', '.join(choices)}")
        return v
    if (
        isinstance(v, bool)
        or not isinstance(v, (int, float))
        or not math.isfinite(v)
        or (tp is int and v != int(v))
    ):
        raise DatasetError(f"{where}: {name} = {v!r}: expected a finite {tp.__name__}")
    return tp(v)


def check_camera(layers: list[tuple[str, dict]], size_known: bool = False) -> dict:
    """The camera from (origin, fields) layers, lowest precedence first, checked field by field.
    size_known: width/height may be missing (filled from the first frame later). One
    DatasetError lists every missing required field and where it can come from."""
    merged, origin = {}, {}
    for where, fields in layers:
        for k, v in fields.items():
            if k in FIELDS and v is not None:
                merged[k], origin[k] = v, where
    missing = [n for n in _REQUIRED if n not in merged and not (size_known and n in _SIZE)]
    if missing:
        # (camera.json alone: name the file, as before the other layers existed)
        head = layers[-1][0] if len(layers) == 1 else "the camera"
        raise DatasetError(
            f"{head}: "
            + "; ".join(
                f"missing field {n!r} ({_REQUIRED[n].__name__}"
                + (f": {_WHERE.get(n, 'camera.json or CameraInfo')}" if len(layers) > 1 else "")
                + ")"
                for n in missing
            )
        )
    cam = {}
    for name in FIELDS:
        tp = _REQUIRED.get(name) or _OPTIONAL[name][0]
        if name not in merged:
            cam[name] = _OPTIONAL[name][1] if name in _OPTIONAL else None
            continue
        cam[name] = _value(name, tp, merged[name], origin[name])
    where = layers[-1][0] if len(layers) == 1 else "the camera"
    for name in ("width_px", "height_px", "fx_px", "fy_px", "radiance_per_dn"):
        if cam[name] is not None and cam[name] <= 0:
            raise DatasetError(f"{origin.get(name, where)}: {name} = {cam[name]!r}: expected > 0")
    if cam["exposure_s"] <= 0 or cam["readout_s"] < 0:
        raise DatasetError(
            f"{where}: exposure_s must be > 0 and readout_s >= 0 "
            f"(got {cam['exposure_s']!r}, {cam['readout_s']!r})"
        )
    check_declared(cam, where, white_key="white_level_dn")
    if cam["adc_bits"] and not math.isfinite(cam["white_level_dn"]):
        cam["white_level_dn"] = adc_levels(cam["adc_bits"])
    cam["_origin"] = origin
    return cam


def load_camera(path: Path) -> dict:
    """camera.json alone, checked field by field (DatasetError naming the file and the field)."""
    cam = check_camera([(str(path), read_camera_json(path))])
    cam.pop("_origin")
    return cam


def declared_sensor(cam: dict, black_dn: float | None = None, white_dn: float | None = None):
    """The header's sensor attributes (frames.sensor) from camera.json: the white level in
    stored units, (white DN - black DN) x radiance per DN. black_dn / white_dn: a frame's own
    levels (a DNG's) where camera.json declares none."""
    black = cam["black_level_dn"] if black_dn is None else black_dn
    white_dn = cam["white_level_dn"] if white_dn is None else white_dn
    return {
        "full_well_e": cam["full_well_e"],
        "adc_bits": cam["adc_bits"],
        "gain_e_per_dn": cam["gain_e_per_dn"],
        "black_level_dn": black,
        "white_level": (white_dn - black) * cam["radiance_per_dn"],
    }


# Image stream types / encodings whose coding is lossy (unless the encoder ran lossless, qp 0):
# a video's codec (StreamInfo.type), a bag's CompressedImage format (StreamInfo.encoding).
LOSSY_CODECS = ("h264", "hevc", "mpeg4", "mpeg2video", "vp8", "vp9", "av1", "mjpeg", "jpeg")


def undeclared_codec_note(stream_type: str, encoding: str, codec: str) -> str | None:
    """A note where the images come out of a lossy codec and camera.json declares none: its
    noise is then on no reader's floors (diagnose ranks the right effect but, measured on a
    crf-18 dashcam MP4, attributes nothing); None where declared or not lossy."""
    t, enc = stream_type.lower(), encoding.lower()  # (a bag's "rgb8; jpeg compressed bgr8")
    kind = next((c for c in LOSSY_CODECS if c == t or c in enc), None)
    if codec or kind is None:
        return None
    return (
        f"the images are {kind}-coded (lossy unless encoded losslessly) and no codec is "
        'declared: declare camera.json\'s "codec" ("h264:CRF" for a video, "jpeg:Q"; the '
        "encoder's setting) so that detection, the bound and diagnose take its noise"
    )


def line_time(cam: dict) -> float:
    """Declared time between row starts, s (scenes.shutter conventions)."""
    return line_time_from(
        cam["readout_s"], cam["height_px"], cam["line_time_convention"], cam["shutter_mode"]
    )


def frame_meta(
    cam: dict, frame_id: str, t_frame_s: float, track: int, index: int, **overrides
) -> FrameMeta:
    """The header of an imported frame; overrides: per-frame fields (exposure_s, cfa_pattern,
    pixel_response, time_clock, provenance, sensor levels)."""
    fields = dict(
        frame_id=frame_id,
        t_frame_s=float(t_frame_s),
        width_px=cam["width_px"],
        height_px=cam["height_px"],
        fx_px=cam["fx_px"],
        fy_px=cam["fy_px"],
        cx_px=cam["cx_px"],
        cy_px=cam["cy_px"],
        shutter_mode=cam["shutter_mode"],
        readout_s=cam["readout_s"],
        line_time_s=line_time(cam),
        line_time_convention=cam["line_time_convention"],
        readout_direction=cam["readout_direction"],
        timestamp_ref=cam["timestamp_ref"],
        exposure_s=cam["exposure_s"],
        track=track,
        frame_index=index,
        focal_mm=cam["focal_mm"],
        sensor_width_mm=cam["sensor_width_mm"],
        sensor_height_mm=cam["sensor_height_mm"],
        provenance=json.dumps({"imported": True}),
        **declared_sensor(cam),
    )
    fields.update(overrides)
    return FrameMeta(**fields)
