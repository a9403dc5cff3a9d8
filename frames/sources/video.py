"""A video file as a Source (frames/sources/base.py): MP4, MKV, MOV, AVI through PyAV (FFmpeg).

  open_video("drive.mp4", video_start_s=1735100000.0) -> VideoSource

Times. A container stores each frame's presentation time stamp (PTS) in units of the stream's
time base; a frame's time is t_s = PTS x time_base, on CLOCK_PTS (s after PTS 0, tied to no
other clock), or PTS x time_base + video_start_s on CLOCK_PTS_STARTED when `--video-start T`
says which camera-clock time PTS 0 is. Nothing else is guessed: no start time from file
metadata (a phone's creation_time is rounded to 1 s and often the file's close time).
MKV (Matroska) stores times in 1 ms ticks: 36 fps comes back as 27 / 28 ms steps; that is
reported, never smoothed away. The rate is measured from the PTS (CFR or VFR, largest gap).

Pixels come out as decoded, converted only from the codec's YUV to RGB (FFmpeg swscale, the
stream's tagged matrix) or kept grey: 8-bit streams as uint8, 9-16-bit streams as uint16 (a 10-bit
value v arrives as swscale's 16-bit expansion, about v x 64). The response of an 8-bit consumer
video is declared "srgb" (phones and dashcams encode with a BT.709 / sRGB-like curve; camera.json's
pixel_response overrides it), HDR transfers (PQ, HLG) "unknown"; no tone mapping.

A file written by `v2v export --to video` has a sidecar OUT.json (video_export.py): frame ids,
exact times, the response, the radiance per code. An x264-made stream names its codec setting.

Damage: a file FFmpeg cannot open raises DatasetError; a packet that does not decode, or a frame
the decoder flags corrupt, is a BadFrame; a file cut short yields every frame before the cut,
then one BadFrame saying how many frames the container promised.
"""

from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path
from types import SimpleNamespace
from typing import Iterator

import numpy as np

from .. import av_fork  # noqa: F401 (forked workers must not reuse PyAV's converter)
from ..errors import DatasetError
from .base import (
    CLOCK_PTS,
    KIND_IMAGE,
    KIND_OTHER,
    LAYOUT_GREY,
    LAYOUT_RGB,
    BadFrame,
    Signal,
    SourceFrame,
    StreamInfo,
)
from .video_export import read_sidecar, sidecar_path, sidecar_times
from .x264_settings import codec_info

__all__ = ["open_video", "VideoSource", "VIDEO_SUFFIXES"]

VIDEO_SUFFIXES = (".mp4", ".mkv", ".mov", ".avi", ".m4v", ".webm")
CLOCK_PTS_STARTED = "video PTS + --video-start"  # PTS x time base + the camera time of PTS 0
CLOCK_SIDECAR = "exported dataset clock (v2v export sidecar)"  # the dataset's own t_frame_s
_HDR_TRANSFERS = ("smpte2084", "arib-std-b67")  # PQ and HLG: not an sRGB-like curve
_COARSE_TICK_S = 0.5e-3  # a time base this coarse (MKV: 1 ms) quantises frame times visibly
# A stream whose codec FFmpeg does not know (a damaged header): what streams() shows for it.
_NO_CODEC = SimpleNamespace(name="unknown codec", pix_fmt=None, width=0, height=0, color_trc=None)
_MAX_DECODE_ERRORS = 50  # consecutive undecodable packets before the rest is given up


def open_video(path, video_start_s: float | None = None) -> "VideoSource":
    """Open a video file (DatasetError naming the file if FFmpeg cannot read it or it has no
    video stream). video_start_s: camera-clock time (s) of PTS 0, the `--video-start` option."""
    if video_start_s is not None and not math.isfinite(video_start_s):
        raise DatasetError(f"--video-start {video_start_s!r}: expected a finite time in s")
    return VideoSource(Path(path), video_start_s)


class VideoSource:
    """A video file; reads lazily (streams() demuxes without decoding, frames() decodes one
    frame at a time). Extra attributes: notes (what was assumed), sidecar (dict or None: the
    export sidecar; video_export.from_codes(pixels, sidecar) gives the linear radiance back)."""

    kind = "video"

    def __init__(self, path: Path, video_start_s: float | None = None):
        self.path = path
        self.video_start_s = video_start_s
        self._streams: list[StreamInfo] | None = None
        with self._open() as c:
            if not c.streams.video:
                kinds = ", ".join(s.type for s in c.streams) or "none"
                raise DatasetError(f"{path}: no video stream (streams: {kinds}){self._hint()}")
            self._n_video = len(c.streams.video)
        self.sidecar, self.notes = read_sidecar(path), []
        if self.sidecar is not None and self.sidecar.get("video_bytes") != path.stat().st_size:
            self.notes.append(f"{sidecar_path(path)} describes another file (size): ignored")
            self.sidecar = None
        self._table = sidecar_times(self.sidecar) if self.sidecar is not None else {}
        self.notes.append(self._time_note())

    def _open(self):
        import av

        try:
            return av.open(str(self.path), metadata_errors="replace")
        except (av.error.FFmpegError, OSError, UnicodeDecodeError) as e:
            raise DatasetError(
                f"{self.path}: not a readable video file ({_one_line(e)}){self._hint()}"
            ) from None

    def _hint(self) -> str:
        cut = "; an MP4/MOV cut before its index (the 'moov' box, written on closing) is unreadable"
        mov = self.path.suffix.lower() in (".mp4", ".mov", ".m4v") and self.path.is_file()
        return cut + ": truncated?" if mov else ""

    def _time_note(self) -> str:
        if self.sidecar is not None and self.video_start_s is None:
            return f"frame ids and times from the export sidecar {sidecar_path(self.path)}"
        if self.video_start_s is None:
            return (
                f"{self.path.name}: frame times are the container's PTS, s relative to PTS 0 "
                "(tied to no other clock; give --video-start T, the camera time of PTS 0)"
            )
        return f"{self.path.name}: frame times = PTS + --video-start {self.video_start_s!r} s"

    def _stream_index(self, stream: str | None) -> int:
        if stream is None:
            return 0
        name = str(stream)
        if name.startswith("video:") and name[6:].isdigit() and int(name[6:]) < self._n_video:
            return int(name[6:])
        names = ", ".join(f"video:{i}" for i in range(self._n_video))
        raise DatasetError(f"{self.path}: no video stream {stream!r} (has {names})")

    def streams(self) -> list[StreamInfo]:
        """Every stream: video streams with codec, pixel format, counts, rate and gaps measured
        from the packets' PTS (demuxed, not decoded); audio, subtitle and data streams as
        KIND_OTHER."""
        if self._streams is None:
            self._promised: dict[int, int] = {}  # video stream -> frames its index lists
            self._streams = self._scan()
        return list(self._streams)

    def _scan(self) -> list[StreamInfo]:
        import av

        with self._open() as c:
            pts = {s.index: [] for s in c.streams}
            errors = ""
            try:
                for pkt in c.demux():
                    if pkt.size and pkt.pts is not None:
                        pts[pkt.stream.index].append(pkt.pts)
            except (av.error.FFmpegError, OSError) as e:  # damaged or truncated: what came so far
                errors = f"demuxing stopped early: {_one_line(e)}"
            out, v = [], 0
            for s in c.streams:
                if s.type == "video":
                    out.append(self._video_info(c, s, v, np.sort(np.array(pts[s.index])), errors))
                    v += 1
                else:
                    out.append(_other_info(s, pts[s.index]))
        return out

    def _video_info(self, c, s, v: int, pts: np.ndarray, error: str) -> StreamInfo:
        tb = s.time_base or Fraction(1, 1)
        t = self._times(pts, tb)
        cc = s.codec_context or _NO_CODEC
        self._promised[v] = max(int(s.frames or 0), int(pts.size))
        notes = list(timing_notes(np.diff(pts.astype(np.float64)) * float(tb), float(tb)))
        if c.format.name.startswith("matroska") and float(tb) >= _COARSE_TICK_S:
            notes.append("MKV stores times in 1 ms ticks: frame times are quantised to 1 ms")
        if pts.size and pts[0] != 0:
            notes.append(f"first frame at PTS {pts[0]} ({float(pts[0] * tb):.6g} s), not 0")
        if s.frames and s.frames != pts.size:
            notes.append(f"container index lists {s.frames} frames, {pts.size} packets found")
        if error:
            notes.append(error)
        return StreamInfo(
            name=f"video:{v}",
            kind=KIND_IMAGE,
            type=cc.name,
            count=int(pts.size),
            t_first_s=float(t[0]) if t.size else math.nan,
            t_last_s=float(t[-1]) if t.size else math.nan,
            clock=self._clock(),
            encoding=cc.pix_fmt or "",
            max_gap_s=float(np.diff(t).max()) if t.size > 1 else math.nan,
            notes=(
                f"{cc.width} x {cc.height} px, time base {tb} s",
                f"response {self._response(cc.pix_fmt, cc.color_trc)}",
                *notes,
            ),
        )

    def _clock(self) -> str:
        if self.video_start_s is not None:
            return CLOCK_PTS_STARTED
        return CLOCK_SIDECAR if self.sidecar is not None else CLOCK_PTS

    def _times(self, pts: np.ndarray, tb: Fraction) -> np.ndarray:
        """(N,) s on self._clock(): exact sidecar times where the PTS is listed there."""
        t = pts.astype(np.float64) * float(tb)
        if self.video_start_s is not None:
            return t + self.video_start_s
        if self.sidecar is not None:
            return np.array([self._table.get(int(p), (None, x))[1] for p, x in zip(pts, t)])
        return t

    def _response(self, pix_fmt: str | None, color_trc) -> str:
        if self.sidecar is not None:
            return str(self.sidecar.get("pixel_response", "unknown"))
        if str(color_trc or "").lower().replace("_", "-") in _HDR_TRANSFERS:
            return "unknown"
        return "srgb" if _bits_of(pix_fmt) <= 8 else "unknown"

    def camera_info(self, stream: str | None = None) -> dict:
        """Width and height; fx, fy, cx, cy from a sidecar (else camera.json); x264's codec."""
        i = self._stream_index(stream)
        with self._open() as c:
            cc = c.streams.video[i].codec_context or _NO_CODEC
            info = {"width_px": int(cc.width), "height_px": int(cc.height)}
            info.update(codec_info(c, self.path, i))  # (camera.json overrides)
        cam = (self.sidecar or {}).get("camera", {})
        info.update({k: cam[k] for k in ("fx_px", "fy_px", "cx_px", "cy_px") if k in cam})
        return info

    def signal(self, stream: str) -> Signal:
        raise DatasetError(
            f"{self.path}: a video file has no signal streams ({stream!r}); give the vehicle "
            "logs as a CSV with a t_s column (--logs)"
        )

    def frames(self, stream: str | None = None) -> Iterator[SourceFrame | BadFrame]:
        """Decoded frames in presentation order (the decoder undoes B-frame reordering), one at
        a time; a damaged packet is a BadFrame, a truncated file ends with one BadFrame."""
        import av

        i = self._stream_index(stream)
        self.streams()
        promised = self._promised[i]
        with self._open() as c:
            vs = c.streams.video[i]
            if vs.codec_context is None:
                yield BadFrame("f000000+", str(self.path), "no decoder for this video's codec")
                return
            vs.thread_type = "AUTO"  # frame threads: decoding is the import's bottleneck
            tb = vs.time_base or Fraction(1, 1)
            end_s = _end_of_stream_s(c, vs)
            state = _DecodeState(self, tb)
            packets = c.demux(vs)
            while state.errors_in_row < _MAX_DECODE_ERRORS:
                try:
                    pkt = next(packets)
                except StopIteration:
                    break
                except (av.error.FFmpegError, OSError) as e:
                    yield state.bad(f"container unreadable after this point: {_one_line(e)}")
                    break
                try:
                    decoded = pkt.decode()
                except (av.error.FFmpegError, ValueError) as e:
                    what = f"packet at PTS {pkt.pts}" if pkt.size else "the decoder's last frames"
                    yield state.bad(f"{what} do(es) not decode: {_one_line(e)}")
                    continue
                for f in decoded:
                    yield state.frame(f)
            rate = vs.guessed_rate or vs.average_rate
            yield from state.ending(promised, end_s, 1 / float(rate) if rate else math.nan)


class _DecodeState:
    """Running ids and counts while frames() decodes (frame ids follow presentation order)."""

    def __init__(self, src: VideoSource, tb: Fraction):
        self.src, self.tb = src, tb
        self.n = 0  # frames (good or bad) so far
        self.n_good = 0
        self.errors_in_row = 0
        self.last_raw_t = -math.inf  # PTS x time base of the last good frame, s
        self.steps: list[float] = []  # PTS steps between good frames, s

    def _next_id(self, pts) -> str:
        self.n += 1
        hit = self.src._table.get(pts) if pts is not None else None
        return hit[0] if hit else f"f{self.n - 1:06d}"

    def bad(self, reason: str, pts=None) -> BadFrame:
        self.errors_in_row += 1
        fid = self._next_id(pts)
        return BadFrame(fid, f"{self.src.path} frame #{self.n - 1}", reason)

    def frame(self, f) -> SourceFrame | BadFrame:
        if f.pts is None:
            return self.bad("decoded frame has no PTS")
        if f.is_corrupt:
            return self.bad(f"decoder flagged the frame at PTS {f.pts} corrupt", f.pts)
        raw_t = float(f.pts * self.tb)
        if raw_t <= self.last_raw_t:
            return self.bad(
                f"PTS {f.pts} does not increase (previous frame at {self.last_raw_t} s)"
            )
        if self.n_good:
            self.steps.append(raw_t - self.last_raw_t)
        self.errors_in_row, self.last_raw_t = 0, raw_t
        t = float(self.src._times(np.array([f.pts]), self.tb)[0])
        self.n_good += 1
        pixels, layout = frame_pixels(f)
        fid = self._next_id(f.pts)
        return SourceFrame(
            frame_id=fid,
            t_s=t,
            clock=self.src._clock(),
            pixels=pixels,
            layout=layout,
            response=self.src._response(f.format.name, f.color_trc),
            origin=f"{self.src.path} frame #{self.n - 1} (PTS {f.pts})",
        )

    def ending(self, promised: int, end_s: float, nominal_step_s: float) -> Iterator[BadFrame]:
        """One BadFrame if fewer frames came out than the container promised: its index (MP4)
        or its stated duration (MKV keeps it in the header) says the file was cut."""
        missing = promised - self.n
        step = float(np.median(self.steps)) if self.steps else nominal_step_s
        last = self.last_raw_t if self.n_good else -step
        if missing <= 0 and math.isfinite(end_s) and math.isfinite(step) and step > 0:
            missing = int((end_s - last) / step + 0.5) - 1
        if missing > 0:
            yield BadFrame(
                f"f{self.n:06d}+",
                str(self.src.path),
                f"{self.n_good} frame(s) decoded ({self.n - self.n_good} bad), then the file "
                "ends early (truncated?): about "
                f"{missing} more frame(s) promised by the container",
            )


def _end_of_stream_s(c, vs) -> float:
    """Where the video stream should end (s of PTS x time base): its own duration, else the
    container's when it holds nothing else (an audio track may outlast the video); nan."""
    if vs.duration and vs.time_base:
        return float((vs.start_time or 0) * vs.time_base + vs.duration * vs.time_base)
    if c.duration and len(c.streams) == 1:
        return ((c.start_time or 0) + c.duration) / 1e6
    return math.nan


def frame_pixels(f) -> tuple[np.ndarray, str]:
    """(pixels, layout) of a decoded PyAV frame: grey stays grey (uint8 or uint16), colour
    becomes RGB (rgb24 or rgb48le); alpha is dropped."""
    fmt = f.format.name
    deep = _bits_of(fmt) > 8
    if fmt.startswith(("gray", "ya", "mono")):
        return f.to_ndarray(format="gray16le" if deep else "gray"), LAYOUT_GREY
    return f.to_ndarray(format="rgb48le" if deep else "rgb24"), LAYOUT_RGB


def _bits_of(pix_fmt: str | None) -> int:
    """Bits per component of an FFmpeg pixel format name (8 if it cannot be told)."""
    import av

    try:
        comps = av.VideoFormat(pix_fmt).components
    except (ValueError, TypeError, av.error.FFmpegError):
        return 8
    return max((c.bits for c in comps), default=8)


def timing_notes(dt_s: np.ndarray, tick_s: float) -> tuple[str, ...]:
    """What the PTS steps (s) say about the rate: constant within a time-base tick, or variable
    (with the smallest and largest step and the median rate)."""
    if dt_s.size == 0:
        return ("fewer than two frames: no rate",)
    med = float(np.mean(dt_s))
    spread = float(dt_s.max() - dt_s.min())
    if med <= 0:
        return ("PTS steps are not positive: frame times are unusable",)
    if spread <= tick_s * 1.01 + 1e-9:
        within = f" (steps {dt_s.min() * 1e3:.3f}-{dt_s.max() * 1e3:.3f} ms)" if spread else ""
        return (f"constant frame rate {1 / med:.4g} fps{within}",)
    return (
        f"variable frame rate: steps {dt_s.min() * 1e3:.3f} to {dt_s.max() * 1e3:.3f} ms, "
        f"mean {1 / med:.4g} fps",
    )


def _other_info(s, pts: list) -> StreamInfo:
    tb = float(s.time_base or 0)
    t = np.sort(np.array(pts, dtype=np.float64)) * tb
    codec = s.codec_context.name if s.codec_context is not None else ""
    return StreamInfo(
        name=f"{s.type}:{s.index}",
        kind=KIND_OTHER,
        type=codec or s.type,
        count=len(pts),
        t_first_s=float(t[0]) if t.size else math.nan,
        t_last_s=float(t[-1]) if t.size else math.nan,
        clock=CLOCK_PTS,
        max_gap_s=float(np.diff(t).max()) if t.size > 1 else math.nan,
        notes=(f"{s.type} stream, not imported",),
    )


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split()) or type(e).__name__
