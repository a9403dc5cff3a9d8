"""`v2v export --to video`: a rendered dataset written as one video file plus a JSON sidecar.

  export_video("runs/small", "small.mkv")                        # lossless, 16-bit linear
  export_video("runs/small", "small.mp4", codec="h264", crf=18)  # 8-bit sRGB, lossy

Codecs (encoders the PyAV wheel's FFmpeg has; CODECS below):
  ffv1     lossless, MKV, RGB 16 bit (gbrp16le) or 8 bit (bits=8: bgr0)          (default)
  h264rgb  lossless, MP4, RGB 8 bit (libx264rgb, qp 0)
  h264     lossy, MP4, 8 bit YUV 4:2:0 (libx264, crf 18; pix_fmt="yuv444p" keeps the chroma,
           as a dashcam does not)
Pixels: code = round(code_max x E(clip(L / white, 0, 1))) per channel, L the frame's linear
radiance (W m^-2 sr^-1), white the radiance given full code (white_radiance=, default the largest
pixel value of all frames: a first pass over them), code_max = 2^bits - 1, E the identity
(response "linear", the default for the lossless codecs) or the sRGB encoding of IEC 61966-2-1
(response "srgb", the default for h264: 8 linear bits would put the whole night background at
0). No tone mapping, no clipping below white.
Times: PTS = round((t_frame_s + offset - t0) / time_base), t0 the first frame's time; MKV's
time base is 1 ms, MP4's 1/90000 s. A render's tracks each start at t = 0, so track k + 1 is
shifted to start track_gap_s after track k's last frame (a gap: variable frame rate); fps=N
writes PTS = index / N instead (constant rate). The exact times are in the sidecar either way.
Sidecar OUT.json (schema v2v-video/1): codec, response, bits, white radiance, radiance per code
value, the camera (camera.json fields from the first frame's header, radiance_per_dn included),
time base, t0 and per frame frame_id, t_frame_s, track, pts. frames/sources/video.py reads it
back, so an import recovers the frame ids, the times and (code x radiance_per_dn, after sRGB
decoding where stated) the linear radiance.
Both files are written atomically (frames.atomic); an unreadable frame is skipped and listed.
"""

from __future__ import annotations

import json
import math
from fractions import Fraction
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, write_text_atomic
from ..dataset import open_dataset
from ..errors import DatasetError
from ..exr import read_frame, read_header

SIDECAR_SCHEMA = "v2v-video/1"
# codec -> (encoder, container format, default pix_fmt per bits, lossless, default response)
CODECS = {
    "ffv1": ("ffv1", "matroska", {16: "gbrp16le", 8: "bgr0"}, True, "linear"),
    "h264rgb": ("libx264rgb", "mp4", {8: "rgb24"}, True, "linear"),
    "h264": ("libx264", "mp4", {8: "yuv420p"}, False, "srgb"),
}
TIME_BASES = {"matroska": Fraction(1, 1000), "mp4": Fraction(1, 90000)}
_CAMERA_FIELDS = (
    "width_px", "height_px", "fx_px", "fy_px", "cx_px", "cy_px", "shutter_mode", "readout_s",
    "exposure_s", "readout_direction", "timestamp_ref", "line_time_convention",
)  # fmt: skip


def sidecar_path(video: Path) -> Path:
    """Where the sidecar of video OUT lives: OUT + ".json"."""
    return Path(str(video) + ".json")


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 encoding of linear x in [0, 1]."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(np.maximum(x, 0), 1 / 2.4) - 0.055)


def srgb_decode(v: np.ndarray) -> np.ndarray:
    """Inverse of srgb_encode: encoded v in [0, 1] -> linear."""
    v = np.asarray(v, dtype=np.float64)
    return np.where(v <= 0.04045, v / 12.92, np.power((v + 0.055) / 1.055, 2.4))


def to_codes(rgb: np.ndarray, white: float, bits: int, response: str) -> np.ndarray:
    """(H, W, 3) linear radiance -> (H, W, 3) uint8 / uint16 codes (module docstring)."""
    x = np.clip(np.nan_to_num(np.asarray(rgb, dtype=np.float64) / white), 0.0, 1.0)
    code_max = 2**bits - 1
    v = np.rint((srgb_encode(x) if response == "srgb" else x) * code_max)
    return v.astype(np.uint16 if bits > 8 else np.uint8)


def from_codes(codes: np.ndarray, sidecar: dict) -> np.ndarray:
    """Decoded codes of an exported video -> linear radiance (float64), via its sidecar."""
    code_max = 2 ** int(sidecar["bits"]) - 1
    v = np.asarray(codes, dtype=np.float64) / code_max
    lin = srgb_decode(v) if sidecar["pixel_response"] == "srgb" else v
    return lin * float(sidecar["white_radiance"])


def presentation_times(t_s, tracks, track_gap_s: float) -> np.ndarray:
    """(N,) times that increase: each track after the first shifted to start track_gap_s after
    the previous track's last frame when its own times would not (a render's tracks restart at
    t = 0). Raises DatasetError if times go backwards within a track."""
    t = np.asarray(t_s, dtype=np.float64)
    out = t.copy()
    shift = 0.0
    for i in range(1, t.size):
        if tracks[i] != tracks[i - 1] and t[i] + shift <= out[i - 1]:
            shift = out[i - 1] + track_gap_s - t[i]
        elif tracks[i] == tracks[i - 1] and t[i] <= t[i - 1]:
            raise DatasetError(f"frame #{i}: t_frame_s {t[i]!r} does not follow {t[i - 1]!r}")
        out[i] = t[i] + shift
    return out


def export_video(
    dataset,
    out,
    codec: str = "ffv1",
    *,
    crf: int | None = None,
    qp: int | None = None,
    fps: float | None = None,
    bits: int | None = None,
    response: str | None = None,
    white_radiance: float | None = None,
    pix_fmt: str | None = None,
    track: int | None = None,
    track_gap_s: float = 1.0,
) -> dict:
    """Write DATASET's frames (in frame-id order; only `track` if given) to OUT and OUT.json.

    Returns its summary in v2v export's one shape (frames.export.SUMMARY_KEYS: path, kind
    "video", written, skipped [(frame_id, reason)], format, notes), then sidecar, codec,
    response, bits, white_radiance. DatasetError for a bad option or a dataset without frames.
    """
    import av

    if codec not in CODECS:
        raise DatasetError(f"--codec {codec!r}: expected one of {', '.join(CODECS)}")
    encoder, fmt, pix_fmts, lossless, default_response = CODECS[codec]
    bits = bits or max(pix_fmts)
    if bits not in pix_fmts:
        raise DatasetError(f"--bits {bits}: {codec} writes {' or '.join(map(str, pix_fmts))}")
    response = response or default_response
    if response not in ("linear", "srgb"):
        raise DatasetError(f"--response {response!r}: expected linear or srgb")
    ds = open_dataset(Path(dataset))
    metas, skipped = _headers(ds, track)
    if not metas:
        raise DatasetError(f"{ds.root}: no readable frames to export")
    white = white_radiance or _largest_radiance(ds, metas)
    if not (math.isfinite(white) and white > 0):
        raise DatasetError(f"white radiance {white!r}: expected > 0 (is every frame black?)")
    tb = TIME_BASES[fmt]
    m0 = metas[0][1]
    t = presentation_times(
        [m.t_frame_s for _, m in metas], [m.track for _, m in metas], track_gap_s
    )
    step = float(np.median(np.diff(t))) if t.size > 1 else 1 / 36
    rel = np.arange(t.size) / fps if fps else t - t[0]
    pts = np.rint(rel / float(tb)).astype(np.int64)
    if np.any(np.diff(pts) <= 0):
        raise DatasetError(f"two frames closer than the {tb} s time base of {fmt}: use fps=")
    options = _encoder_options(encoder, crf, qp)
    if (s_fmt := pix_fmt or pix_fmts[bits]).startswith("yuv420") and (
        m0.width_px % 2 or m0.height_px % 2
    ):
        raise DatasetError(
            f"{s_fmt} needs an even width and height; the frames are {m0.width_px} x {m0.height_px}"
        )
    out = Path(out)
    side = {
        "schema": SIDECAR_SCHEMA,
        "dataset": str(ds.root),
        "codec": codec,
        "encoder": encoder,
        "pix_fmt": s_fmt,
        "encoder_options": options,
        "lossless": lossless and pix_fmt in (None, pix_fmts[bits]),
        "pixel_response": response,
        "bits": bits,
        "white_radiance": white,
        "radiance_unit": m0.radiance_unit,
        "camera": _camera(m0, white, bits, response, clips=white_radiance is not None),
        "time_clock": m0.time_clock,
        "time_base": str(tb),
        "t0_s": float(t[0]),
        "fps": fps,
    }
    rate = Fraction(fps if fps else 1 / step).limit_denominator(1001)
    with atomic_path(out) as tmp:
        try:
            with av.open(str(tmp), "w", format=fmt) as c:
                s = c.add_stream(encoder, rate=rate, options=options)
                s.width, s.height, s.pix_fmt = m0.width_px, m0.height_px, s_fmt
                s.time_base = s.codec_context.time_base = tb
                side["frames"] = list(_encode(c, s, ds, metas, pts, white, bits, response, skipped))
        except (av.error.FFmpegError, ValueError) as e:
            raise DatasetError(f"{out}: {encoder} ({s_fmt}) could not write it: {e}") from None
        side["skipped"] = [{"frame_id": f, "reason": r} for f, r in skipped]
        side["video_bytes"] = tmp.stat().st_size  # a re-encoded file is not this sidecar's
        write_text_atomic(sidecar_path(out), json.dumps(side, indent=1) + "\n")
    notes = [] if lossless else [f"{codec} is lossy: pixels differ from the frames' (crf/qp)"]
    if response == "srgb":
        notes.append("pixels are sRGB-encoded: decode (from_codes) before treating them as linear")
    return {
        "path": out,
        "kind": "video",
        "written": len(side["frames"]),
        "skipped": skipped,
        "format": f"{codec}, {response}",
        "notes": notes,
        "sidecar": sidecar_path(out),
        "codec": codec,
        "response": response,
        "bits": bits,
        "white_radiance": white,
    }


def _encoder_options(encoder: str, crf: int | None, qp: int | None) -> dict:
    """libx264rgb: qp 0 (lossless) unless qp is given; libx264: crf 18 unless crf or qp is."""
    if encoder == "libx264rgb":
        return {"qp": str(qp if qp is not None else 0)}
    if encoder == "libx264":
        return {"qp": str(qp)} if qp is not None else {"crf": str(crf if crf is not None else 18)}
    return {}


def _encode(c, s, ds, metas, pts, white, bits, response, skipped):
    """Encode and mux each frame; yields the sidecar rows of the frames written."""
    import av

    for (fid, meta), p in zip(metas, pts):
        try:
            rgb = read_frame(ds.frame_paths[fid]).rgb
        except DatasetError as e:
            skipped.append((fid, str(e)))
            continue
        codes = to_codes(rgb, white, bits, response)
        frame = av.VideoFrame.from_ndarray(codes, format="rgb48le" if bits > 8 else "rgb24")
        frame.pts, frame.time_base = int(p), s.time_base
        for pkt in s.encode(frame):
            c.mux(pkt)
        yield {"frame_id": fid, "t_frame_s": meta.t_frame_s, "track": meta.track, "pts": int(p)}
    for pkt in s.encode():
        c.mux(pkt)


def _headers(ds, track) -> tuple[list, list]:
    """[(frame_id, FrameMeta)] of the readable frames (of `track` if given), [(id, reason)]."""
    metas, skipped = [], []
    for fid, path in ds.frame_paths.items():
        try:
            meta = read_header(path)
        except DatasetError as e:
            skipped.append((fid, str(e)))
            continue
        if track is None or meta.track == track:
            metas.append((fid, meta))
    return metas, skipped


def _largest_radiance(ds, metas) -> float:
    """The largest finite pixel value over all frames (the first pass of the default white;
    an unreadable frame is left to the second pass, which lists it)."""
    top = 0.0
    for fid, _ in metas:
        try:
            rgb = read_frame(ds.frame_paths[fid]).rgb
        except DatasetError:
            continue
        finite = rgb[np.isfinite(rgb)]
        top = max(top, float(finite.max())) if finite.size else top
    return top


def _camera(m, white: float, bits: int, response: str, clips: bool) -> dict:
    """camera.json fields (frames/importer.py) from a frame header; radiance_per_dn is white /
    code_max, the radiance of one code step for a linear video (an sRGB one: decode first).
    The full code is declared the white level only where it clips (a white_radiance given):
    with the default white, the largest pixel, full code is reached but nothing is clipped, and
    declaring it would flag the brightest lamp pixels saturated."""
    cam = {k: getattr(m, k) for k in _CAMERA_FIELDS}
    code_max = 2**bits - 1
    cam.update(radiance_per_dn=white / code_max)
    if clips:
        cam.update(white_level_dn=float(code_max))
    return cam


def read_sidecar(video: Path) -> dict | None:
    """The export sidecar of a video (None if there is none); DatasetError if it is unreadable."""
    path = sidecar_path(video)
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: not a readable export sidecar ({e})") from None
    if not _sidecar_ok(data):
        raise DatasetError(
            f"{path}: expected a {SIDECAR_SCHEMA} sidecar (bits, pixel_response, white_radiance, "
            "frames [{frame_id, pts, t_frame_s}]); remove it to read the video on its PTS alone"
        )
    return data


def _sidecar_ok(data) -> bool:
    def number(v) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)

    if not isinstance(data, dict) or data.get("schema") != SIDECAR_SCHEMA:
        return False
    frames = data.get("frames")
    return (
        data.get("bits") in (8, 16)
        and data.get("pixel_response") in ("linear", "srgb")
        and number(data.get("white_radiance"))
        and isinstance(data.get("camera", {}), dict)
        and isinstance(frames, list)
        and all(
            isinstance(r, dict)
            and isinstance(r.get("pts"), int)
            and isinstance(r.get("frame_id"), str)
            and number(r.get("t_frame_s"))
            for r in frames
        )
    )


def sidecar_times(sidecar: dict) -> dict:
    """PTS -> (frame_id, t_frame_s) from a sidecar."""
    return {int(r["pts"]): (str(r["frame_id"]), float(r["t_frame_s"])) for r in sidecar["frames"]}
