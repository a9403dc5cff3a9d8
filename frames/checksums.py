"""checksums.sha256: the sha256 of every finished frame, in ``sha256sum -c`` format."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

from . import dataset as layout
from .atomic import write_text_atomic


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file, streamed through one small reused buffer (hashlib.file_digest):
    frames can be large, and the import's writer threads checksum two at once (a fresh 1 MiB
    bytes object per read made its peak memory depend on their timing)."""
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def read_checksums(root: Path) -> dict[str, str]:
    """frame_id -> sha256 from checksums.sha256, ignoring malformed (e.g. half-written) lines."""
    p = Path(root) / layout.CHECKSUMS
    out = {}
    if p.exists():
        for line in p.read_text(errors="replace").splitlines():
            parts = line.split()
            # A line cut short by a kill must not yield a wrong id: require the full "<id>.exr".
            if (
                len(parts) == 2
                and len(parts[0]) == 64
                and parts[1].startswith(f"{layout.FRAMES_DIR}/")
                and parts[1].endswith(".exr")
            ):
                out[Path(parts[1]).stem] = parts[0]
    return out


def write_checksums(root: Path, sums: dict[str, str]) -> None:
    text = "".join(f"{s}  {layout.FRAMES_DIR}/{fid}.exr\n" for fid, s in sorted(sums.items()))
    write_text_atomic(Path(root) / layout.CHECKSUMS, text)


def append_checksum(root: Path, frame_id: str, sha: str) -> None:
    """Add one frame's line durably (fsync) as soon as the frame is finished."""
    p = Path(root) / layout.CHECKSUMS
    # After a kill mid-append the last line may lack its newline: start a fresh line then.
    lead = ""
    if p.exists() and p.stat().st_size:
        with open(p, "rb") as f:
            f.seek(-1, os.SEEK_END)
            lead = "" if f.read(1) == b"\n" else "\n"
    with open(p, "a") as f:
        f.write(f"{lead}{sha}  {layout.FRAMES_DIR}/{frame_id}.exr\n")
        f.flush()
        os.fsync(f.fileno())
