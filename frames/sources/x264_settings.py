"""The codec setting an x264-made video declares itself: x264 writes its options into the
stream it encodes (an SEI user-data message in the first frame: "x264 - core 164 - H.264/MPEG-4
AVC codec - ... - options: ... rc=crf ... crf=18.0 ..."), so a file FFmpeg / x264 wrote says
its constant rate factor and whether every frame is intra (keyint=1). A hardware encoder (most
dashcams) writes none: then camera.json's "codec" says it, or nothing does (the import's note).
Read from the stream's first packets; no container parser of our own (PyAV demuxes).
"""

from __future__ import annotations

import re
from pathlib import Path

_SEI = re.compile(rb"x264 - core \d+.*? - options: ([ -~]*)", re.S)
_PACKETS = 4  # x264 writes its SEI with the first frame; a few packets for a reordered start


def x264_options(container, stream_index: int = 0) -> dict[str, str] | None:
    """x264's options as written into video stream `stream_index` of an open PyAV container
    ({"rc": "crf", "crf": "18.0", "keyint": "250", ...}), or None where it carries none."""
    import av

    stream = container.streams.video[stream_index]
    try:
        for i, packet in enumerate(container.demux(stream)):
            found = _SEI.search(bytes(packet))
            if found:
                words = found.group(1).decode("ascii", "replace").split()
                return dict(w.split("=", 1) for w in words if "=" in w)
            if i + 1 >= _PACKETS:
                break
    except av.FFmpegError:  # a damaged start: no settings read (frames() reports the damage)
        return None
    return None


def declared_codec(options: dict[str, str] | None) -> str | None:
    """The header's codec (frames.header.CODECS) for x264 options: "h264:CRF" for a video of
    I, P and B frames at a constant rate factor, "h264i:CRF" where every frame is intra
    (keyint=1); None where the options say no CRF (lossless qp 0, a constant QP or a bit rate,
    which the codec model does not take) or there are none."""
    if not options or options.get("rc") != "crf" or "crf" not in options:
        return None
    try:
        crf = float(options["crf"])
    except ValueError:
        return None
    kind = "h264i" if options.get("keyint") == "1" else "h264"
    return f"{kind}:{crf:g}" if 0 <= crf <= 51 else None


def codec_info(container, path: Path, stream_index: int = 0) -> dict:
    """The camera fields stream `stream_index` of the open container (the file at `path`)
    declares (Source.camera_info): {"codec": "h264:18", "source": where it came from}, or {}
    where x264 wrote no CRF."""
    codec = declared_codec(x264_options(container, stream_index))
    return {"codec": codec, "source": f"{path} (its x264 settings)"} if codec else {}
