"""Check that a dataset folder is complete and self-consistent (verify_dataset): the checks and
the report they fill; the command over them, ``v2v verify``, is frames.verify_cli.

What is checked (docs/dataset-layout.md):

- every frame that dataset.json lists exists, and no other frame file does;
- every frame reads back as OpenEXR (not truncated, not a PNG/TIFF), its header ``frame_id``
  matches its file name, its resolution matches dataset.json's camera, it has R, G, B channels
  (rendered datasets; a real camera's file may carry Y alone) and no NaN/inf pixel;
- every frame matches its line in checksums.sha256, and that file lists no unknown frame;
- logs.csv and truth.csv read back, have exactly one row per frame and no row for an unknown
  frame, and the logs' ``t_frame_s`` equals the header's.

Leftover ``.tmp-*`` files (a write that was killed) are reported as warnings: they are harmless,
no reader looks at them, and the next ``render-dataset`` run removes them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import dataset as layout
from .checksums import sha256_file
from .errors import DatasetError
from .exr import read_frame, read_header
from .tables import read_logs, read_truth

# Relative tolerance for the logs' t_frame_s against the header's: both are written from the
# same double (repr in CSV, double attribute in EXR), so anything but rounding noise is an error.
T_FRAME_RTOL = 1e-12
T_FRAME_ATOL_S = 1e-12


@dataclass(frozen=True)
class Problem:
    """One thing wrong with a dataset: the file it is in and what is wrong."""

    path: Path
    message: str
    severity: str = "error"  # "error" (verify fails) or "warning" (reported, harmless)
    frame_id: str | None = None

    def __str__(self) -> str:
        tag = "" if self.severity == "error" else "warning: "
        sep = "" if self.message.startswith(":") else ": "  # "file:LINE: ..." stays as is
        return f"{tag}{self.path}{sep}{self.message}"


@dataclass
class VerifyReport:
    root: Path
    expected_frames: list = field(default_factory=list)  # frame ids the dataset should hold
    frames_ok: list = field(default_factory=list)  # frames with no problem at all
    problems: list = field(default_factory=list)  # Problem, errors and warnings

    @property
    def errors(self) -> list:
        return [p for p in self.problems if p.severity == "error"]

    @property
    def warnings(self) -> list:
        return [p for p in self.problems if p.severity == "warning"]

    @property
    def ok(self) -> bool:
        return not self.errors

    def summary(self) -> str:
        n_err = len(self.errors)
        head = (
            f"{self.root}: {len(self.frames_ok)} frames OK, {n_err} problem"
            f"{'' if n_err == 1 else 's'}"
        )
        if self.warnings:
            head += f", {len(self.warnings)} warning{'' if len(self.warnings) == 1 else 's'}"
        lines = [head + (":" if self.problems else "")]
        lines += [f"  {p}" for p in self.errors] + [f"  {p}" for p in self.warnings]
        return "\n".join(lines)


class NotADataset(Exception):
    """The folder is missing or has neither dataset.json nor frames/."""


def _read_checksum_file(path: Path, add) -> dict:
    """frame_id -> sha256; every malformed or conflicting line is reported, none silently dropped."""
    sums: dict = {}
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        add(path, f"cannot be read as text ({e})")
        return sums
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split()
        ok = (
            len(parts) == 2
            and len(parts[0]) == 64
            and all(c in "0123456789abcdef" for c in parts[0])
            and parts[1].startswith(f"{layout.FRAMES_DIR}/")
            and parts[1].endswith(".exr")
            and "/" not in parts[1][len(layout.FRAMES_DIR) + 1 :]
        )
        if not ok:
            add(
                path,
                f"line {lineno}: malformed, expected '<64 hex digits>  {layout.FRAMES_DIR}/<id>.exr', "
                f"got {line[:100]!r}",
            )
            continue
        fid = Path(parts[1]).stem
        if fid in sums and sums[fid] != parts[0]:
            add(path, f"line {lineno}: second, different checksum for frame {fid}", frame_id=fid)
        sums[fid] = parts[0]
    if text and not text.endswith("\n"):
        add(path, "last line is not terminated (a write was cut short)")
    return sums


def _check_table(path: Path, reader, expected: list, what: str, add) -> dict | None:
    """Read logs.csv or truth.csv and compare its frame ids with the expected ones."""
    if not path.exists():
        add(path, f"missing: expected the {what} of {len(expected)} frame(s)")
        return None
    try:
        table = reader(path)
    except DatasetError as e:
        add(path, _without_path(str(e), path))
        return None
    ids = [str(x) for x in table["frame_id"]]
    exp = set(expected)
    missing = [f for f in expected if f not in set(ids)]
    extra = [f for f in ids if f not in exp]
    if missing:
        add(path, f"no row for {len(missing)} frame(s): {_few(missing)}")
    if extra:
        add(path, f"{len(extra)} row(s) for frame(s) not in the dataset: {_few(extra)}")
    return table


def _without_path(msg: str, path: Path) -> str:
    """A reader's message minus its leading file name (Problem prints the path itself)."""
    msg = msg.removeprefix(str(path))
    return msg.removeprefix(": ") if msg.startswith(": ") else msg


def _few(items, n=5) -> str:
    items = list(items)
    more = f" and {len(items) - n} more" if len(items) > n else ""
    return ", ".join(items[:n]) + more


def verify_dataset(root: Path, *, read_pixels: bool = True) -> VerifyReport:
    """Check a dataset folder and list everything wrong with it (never stops at the first).

    Args:
        root: the dataset folder.
        read_pixels: also decode every frame's pixels (NaN/inf, channels, truncation beyond
            the header); False only reads headers and checksums (fast).
    Returns:
        A VerifyReport; ``report.ok`` is True when there is no error.
    Raises:
        NotADataset: root is not a folder or has neither dataset.json nor frames/.
    """
    root = Path(root)
    if not root.is_dir():
        raise NotADataset(f"{root}: no such folder")
    info_path, fdir = root / layout.DATASET_JSON, root / layout.FRAMES_DIR
    if not info_path.exists() and not fdir.is_dir():
        raise NotADataset(
            f"{root}: not a dataset (neither {layout.DATASET_JSON} nor "
            f"{layout.FRAMES_DIR}/; see docs/dataset-layout.md)"
        )
    report = VerifyReport(root=root)
    bad_frames: set = set()

    def add(path, message, severity="error", frame_id=None):
        report.problems.append(Problem(Path(path), message, severity, frame_id))
        if frame_id is not None and severity == "error":
            bad_frames.add(frame_id)

    # --- dataset.json: which frames there should be, at which resolution -------------------
    info: dict = {}
    if info_path.exists():
        try:
            info = json.loads(info_path.read_text())
            if not isinstance(info, dict):
                raise ValueError("expected a JSON object")
        except (OSError, UnicodeDecodeError, ValueError) as e:
            add(info_path, f"not valid JSON ({e})")
            info = {}
    rendered = "config" in info  # written by render-dataset (not a real camera's)
    expected = info.get("frame_ids")
    if expected is not None and not (
        isinstance(expected, list) and all(isinstance(f, str) for f in expected)
    ):
        add(info_path, f"'frame_ids' must be a list of strings, got {str(expected)[:80]}")
        expected = None
    if expected is not None and len(set(expected)) != len(expected):
        dups = sorted({f for f in expected if expected.count(f) > 1})
        add(info_path, f"'frame_ids' lists {len(dups)} frame id(s) twice: {_few(dups)}")
    width = height = None
    cam = info.get("config", {}).get("camera", {}) if isinstance(info.get("config"), dict) else {}
    if isinstance(cam, dict):
        width, height = cam.get("width_px"), cam.get("height_px")
    config_sha = info.get("config_sha256")

    # --- the frames folder: what is there ----------------------------------------------------
    files: dict = {}
    if not fdir.is_dir():
        add(fdir, "no frames folder")
    else:
        for p in sorted(fdir.iterdir()):
            if p.name.startswith(".tmp-"):
                add(
                    p,
                    "leftover temporary file of an interrupted write (harmless; the next "
                    "render-dataset run removes it)",
                    "warning",
                )
            elif not p.is_file():
                add(p, "unexpected entry in the frames folder (not a file)")
            elif p.suffix != ".exr":
                add(p, "unexpected file in the frames folder (frames are <frame_id>.exr)")
            else:
                files[p.stem] = p
    for p in sorted(root.glob(".tmp-*")):
        add(p, "leftover temporary file of an interrupted write (harmless)", "warning")
    if expected is None:
        # A real camera's dataset: the frames are whatever is there (and the logs must match).
        expected = sorted(files)
        if not info_path.exists():
            add(
                info_path,
                "not found: frames are taken to be the files in frames/ (real data)",
                "warning",
            )
    report.expected_frames = list(expected)
    exp_set = set(expected)
    for fid in expected:
        if fid not in files:
            add(
                layout.frame_path(root, fid),
                f"missing: frame {fid} is listed in {layout.DATASET_JSON} but has no file",
                frame_id=fid,
            )
    for fid, p in files.items():
        if fid not in exp_set:
            add(
                p,
                f"unexpected frame: {fid} is not in {layout.DATASET_JSON}'s frame_ids",
                frame_id=fid,
            )

    # --- checksums ----------------------------------------------------------------------------
    sum_path = root / layout.CHECKSUMS
    sums = None
    if sum_path.exists():
        sums = _read_checksum_file(sum_path, add)
        unknown = sorted(set(sums) - exp_set - set(files))
        if unknown:
            add(
                sum_path,
                f"checksum(s) for {len(unknown)} frame(s) not in the dataset: {_few(unknown)}",
            )
    elif rendered:
        add(sum_path, "missing: a rendered dataset records every frame's sha256 there")

    # --- each frame -----------------------------------------------------------------------------
    headers: dict = {}
    for fid in sorted(files):
        p = files[fid]
        if sums is not None:
            if fid not in sums:
                add(
                    p,
                    f"no checksum in {layout.CHECKSUMS} (the render may have been killed "
                    "right after writing it; rerun render-dataset)",
                    frame_id=fid,
                )
            else:
                try:
                    actual = sha256_file(p)
                except OSError as e:
                    add(p, f"cannot be read ({e})", frame_id=fid)
                    continue
                if actual != sums[fid]:
                    add(
                        p,
                        f"sha256 {actual[:16]}... does not match {layout.CHECKSUMS} "
                        f"({sums[fid][:16]}...): the file changed after it was written",
                        frame_id=fid,
                    )
        try:
            if read_pixels:
                fr = read_frame(p)
                meta = fr.meta
            else:
                meta = read_header(p)
        except DatasetError as e:
            add(p, _without_path(str(e), p), frame_id=fid)
            continue
        headers[fid] = meta
        if meta.frame_id != fid:
            add(
                p,
                f"header frame_id {meta.frame_id!r} does not match the file name {fid!r}",
                frame_id=fid,
            )
        if (
            width is not None
            and height is not None
            and (meta.width_px, meta.height_px) != (width, height)
        ):
            add(
                p,
                f"resolution {meta.width_px} x {meta.height_px}, expected {width} x {height} "
                f"(dataset.json config.camera)",
                frame_id=fid,
            )
        if config_sha:
            try:
                prov = json.loads(meta.provenance)
            except ValueError:
                prov = {}
            got = prov.get("config_sha256") if isinstance(prov, dict) else None
            if got is not None and got != config_sha:
                add(
                    p,
                    f"rendered with config {str(got)[:12]}, dataset.json says {config_sha[:12]} "
                    "(a frame from another dataset)",
                    frame_id=fid,
                )
        if read_pixels:
            chans = _channel_names(p)
            if rendered and not {"R", "G", "B"} <= chans:
                add(
                    p,
                    f"missing channel(s) {', '.join(sorted({'R', 'G', 'B'} - chans))}; "
                    f"found {', '.join(sorted(chans)) or 'none'}",
                    frame_id=fid,
                )
            for name, arr in [("RGB", fr.rgb)] + sorted(fr.layers.items()):
                a = np.asarray(arr)
                if a.dtype.kind == "f":
                    n_bad = int(a.size - np.count_nonzero(np.isfinite(a)))
                    if n_bad:
                        n_nan = int(np.count_nonzero(np.isnan(a)))
                        add(
                            p,
                            f"channel {name}: {n_bad} non-finite value(s) ({n_nan} NaN, "
                            f"{n_bad - n_nan} inf)",
                            frame_id=fid,
                        )

    # --- logs and truth ------------------------------------------------------------------------
    logs = _check_table(root / layout.LOGS_CSV, read_logs, expected, "sensor logs", add)
    if (root / layout.TRUTH_CSV).exists() or rendered:
        _check_table(root / layout.TRUTH_CSV, read_truth, expected, "ground truth", add)
    if logs is not None:
        for fid, t_log in zip(logs["frame_id"], logs["t_frame_s"]):
            meta = headers.get(str(fid))
            if meta is not None and abs(
                meta.t_frame_s - float(t_log)
            ) > T_FRAME_ATOL_S + T_FRAME_RTOL * abs(meta.t_frame_s):
                add(
                    root / layout.LOGS_CSV,
                    f"frame {fid}: t_frame_s = {float(t_log)!r} but the "
                    f"frame header says {meta.t_frame_s!r}",
                    frame_id=str(fid),
                )
    report.frames_ok = [
        f for f in sorted(files) if f in exp_set and f not in bad_frames and f in headers
    ]
    return report


def _channel_names(path: Path) -> set:
    import OpenEXR

    try:
        with OpenEXR.File(str(path), header_only=True) as f:
            return {c.name for c in f.header().get("channels", [])}
    except Exception:  # already read once successfully; a failure here is reported by the caller
        return set()
