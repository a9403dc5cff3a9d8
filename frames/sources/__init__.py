"""Readers of recordings (base.py: the Source protocol) and open_source, which picks one by
what the path is:

  a folder of images / raw frames          folder.py (open_folder)
  a .bag file                               ROS 1       \\
  a folder with metadata.yaml, or a .db3    ROS 2 sqlite3  > rosbag.py (open_bag)
  a .mcap file (or a folder of one)         MCAP        /
  a video file (video.VIDEO_SUFFIXES)      video.py (open_video, video_start_s=)

The bag and video readers (and rosbags, PyAV) are imported only when such a source is opened.
"""

from __future__ import annotations

import importlib
from pathlib import Path

from ..errors import DatasetError
from .base import Source
from .video import VIDEO_SUFFIXES  # (no PyAV at import: it is imported when a video is opened)

BAG_SUFFIXES = (".bag", ".db3", ".mcap")
EXPECTED = (
    "a folder of PNG/TIFF/EXR/DNG images, a ROS bag (.bag, .db3, .mcap, or a ROS 2 bag folder "
    "with metadata.yaml), or a video file (" + ", ".join(VIDEO_SUFFIXES) + ")"
)
# Which open_source options each kind of source takes (the rest are an error for it).
_OPTIONS = {
    "folder": ("cfa_pattern", "frame_metadata"),
    "bag": (),
    "video": ("video_start_s",),
}


def source_kind(path: Path) -> str:
    """ "folder", "bag" or "video"; DatasetError (one line naming what was expected) else."""
    from .folder import is_image_folder

    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file or folder; expected {EXPECTED}")
    suffix = path.suffix.lower()
    if path.is_file() and suffix in BAG_SUFFIXES:
        return "bag"
    if path.is_file() and suffix in VIDEO_SUFFIXES:
        return "video"
    if path.is_dir():
        if (
            (path / "metadata.yaml").is_file()
            or any(path.glob("*.mcap"))
            or any(path.glob("*.db3"))
        ):
            return "bag"
        if is_image_folder(path):
            return "folder"
    raise DatasetError(f"{path}: not a recording this reads; expected {EXPECTED}")


def _reader(module: str, what: str):
    """frames.sources.<module>, or a DatasetError saying that reader is not installed."""
    try:
        return importlib.import_module(f"{__name__}.{module}")
    except ModuleNotFoundError as e:
        if e.name not in (f"{__name__}.{module}",):
            raise DatasetError(
                f"the {what} reader needs {e.name!r}, which is not installed (make setup)"
            ) from None
        raise DatasetError(
            f"the {what} reader (frames/sources/{module}.py) is not installed in this version"
        ) from None


def open_source(path, **options) -> Source:
    """The Source reading `path` (module docstring). options: cfa_pattern, frame_metadata
    (folders), video_start_s (videos); None means not given. DatasetError: an unknown path, a
    reader not installed, an option the kind does not take, or what the reader refuses."""
    path = Path(path)
    kind = source_kind(path)
    given = {k: v for k, v in options.items() if v is not None}
    wrong = sorted(set(given) - set(_OPTIONS[kind]))
    if wrong:
        raise DatasetError(
            f"{path}: {', '.join(wrong)} do(es) not apply to a {kind} source "
            f"(it takes {', '.join(_OPTIONS[kind]) or 'no reader option'})"
        )
    if kind == "folder":
        from .folder import open_folder

        return open_folder(path, **given)
    if kind == "bag":
        return _reader("rosbag", "ROS bag").open_bag(path)
    return _reader("video", "video").open_video(path, **given)


# The roles import fills from a source's streams: role -> (stream kinds, option that chooses).
ROLES = {
    "images": (("image",), "--image-topic"),
    "camera_info": (("camera_info",), "--image-topic's camera_info"),
    "speed": (("speed",), "--speed-topic"),
    "attitude": (("imu",), "--imu-topic"),
    "reference": (("gnss",), "--gnss-topic"),
}


def choose_streams(streams, chosen: dict | None = None) -> tuple[dict, list[str]]:
    """role -> stream name (or None) for ROLES, and notes on how each was chosen. chosen: role ->
    a stream name the user gave (DatasetError if the source has no such stream of that kind).
    Without a choice the only candidate is taken; of several, the one with the most messages,
    and a note says so."""
    chosen = {k: v for k, v in (chosen or {}).items() if v}
    out, notes = {}, []
    for role, (kinds, option) in ROLES.items():
        candidates = [s for s in streams if s.kind in kinds]
        if role in chosen:
            named = [s for s in candidates if s.name == chosen[role]]
            if not named:
                raise DatasetError(
                    f"{option} {chosen[role]}: no such {'/'.join(kinds)} stream; the source has "
                    f"{', '.join(s.name for s in candidates) or 'none'}"
                )
            out[role] = named[0].name
            continue
        if role == "camera_info" and len(candidates) > 1 and out.get("images"):
            # the camera_info beside the chosen image topic (/cam/image_raw -> /cam/camera_info)
            base = out["images"].rsplit("/", 1)[0]
            near = [s for s in candidates if s.name.rsplit("/", 1)[0] == base]
            candidates = near or candidates
        if not candidates:
            out[role] = None
            continue
        best = max(candidates, key=lambda s: s.count)
        out[role] = best.name
        if len(candidates) > 1:
            notes.append(
                f"{role}: {len(candidates)} candidate streams "
                f"({', '.join(s.name for s in candidates)}); took {best.name} (most messages); "
                f"choose with {option}"
            )
    return out, notes
