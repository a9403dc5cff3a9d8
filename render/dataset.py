"""Render a whole dataset into the layout of docs/dataset-layout.md, resumably.

Order of work: validate the config (and every frame's geometry) before anything is written;
write dataset.json, logs.csv, truth.csv, truth.json (deterministic, atomic); then render each
frame that is not already complete, writing it atomically and recording its checksum. A rerun
on the same folder with the same config completes the dataset; one with another config stops
with an error rather than mixing two datasets. The frames themselves are made by
render.dataset_renderer (here) or render.distributed (on a Dask cluster).
"""

from __future__ import annotations

import errno
import json
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from frames import dataset as layout
from frames.atomic import write_text_atomic
from frames.checksums import append_checksum, read_checksums, sha256_file, write_checksums
from frames.errors import DatasetError
from frames.exr import read_header
from frames.progress import Progress as BarProgress
from frames.tables import write_logs, write_truth
from scenes.config import DatasetConfig
from scenes.track import FrameRef, check_geometry, frame_schedule

from . import records
from .dataset_renderer import DatasetRenderer, load_effects, render_frames
from .distributed import render_on_cluster


@dataclass
class RenderReport:
    out: Path
    rendered: list = field(default_factory=list)  # frame ids rendered now
    skipped: list = field(default_factory=list)  # already complete
    failed: dict = field(default_factory=dict)  # frame id -> reason
    seconds: float = 0.0


class Progress(BarProgress):
    """Frames done, rate and time left on stderr (frames.progress) and in the log."""

    def __init__(self, total: int, quiet: bool, log):
        super().__init__("render", total, quiet=quiet)
        self.log = log

    def step(self, frame_id: str, seconds: float, failed: bool = False) -> None:
        super().step(failed)
        if not failed:
            rate, left = self.rate_and_left()
            self.log(
                f"frame {frame_id} rendered in {seconds:.2f} s ({self.done}/{self.total}, "
                f"{rate:.2f} frames/s, {left:.0f} s left)"
            )


def prepare(cfg: DatasetConfig, out: Path) -> tuple[list[FrameRef], list]:
    """Validate, check out/ is this config's dataset (or new), write the deterministic files."""
    check_geometry(cfg)
    effects = load_effects(cfg)
    frames = frame_schedule(cfg)
    out = Path(out)
    info_path = out / layout.DATASET_JSON
    sha = records.config_sha256(cfg)
    if info_path.exists():
        try:
            old = json.loads(info_path.read_text()).get("config_sha256")
        except (OSError, json.JSONDecodeError) as e:
            raise DatasetError(
                f"{info_path}: unreadable ({e}); move it away or choose another --out"
            ) from None
        if old != sha:
            raise DatasetError(
                f"{out}: holds a dataset made with another config (config_sha256 "
                f"{str(old)[:12]}, this one {sha[:12]}); choose another --out or "
                "delete that folder"
            )
    elif out.exists() and any(not _is_leftover(p) for p in out.iterdir()):
        raise DatasetError(
            f"{out}: exists, is not empty and holds no dataset.json; choose another --out"
        )
    (out / layout.FRAMES_DIR).mkdir(parents=True, exist_ok=True)
    info = {
        "schema": layout.DATASET_SCHEMA,
        "name": cfg.name,
        "lamps": records.declared_lamps(cfg),
        # Render-side effects stay out of dataset.json (they are the truth, in truth.json),
        # so that data made with a hidden effect does not announce it.
        "config": {k: v for k, v in cfg.to_dict().items() if k != "effects"},
        "config_sha256": sha,
        "frame_ids": [f.frame_id for f in frames],
        "software": records.software_versions(),
    }
    write_text_atomic(info_path, json.dumps(info, indent=1, sort_keys=True) + "\n")
    logs = [records.log_row(cfg, f, effects) for f in frames]
    write_logs(out / layout.LOGS_CSV, logs)
    write_truth(out / layout.TRUTH_CSV, [records.truth_row(cfg, f, effects) for f in frames])
    write_text_atomic(
        out / layout.TRUTH_JSON,
        json.dumps(records.truth_json(cfg, effects), indent=1, sort_keys=True) + "\n",
    )
    return frames, effects


def _is_leftover(p: Path) -> bool:
    """What a run killed before dataset.json existed leaves: temporary files, an empty frames/."""
    if p.name.startswith(".tmp-"):
        return True
    return (
        p.name == layout.FRAMES_DIR
        and p.is_dir()
        and all(q.name.startswith(".tmp-") for q in p.iterdir())
    )


def remove_leftovers(out: Path) -> int:
    """Delete the ``.tmp-*`` files that killed writes left in out/ and out/frames; return how many.

    Only call this with no other render writing into out (concurrent runs are not supported).
    """
    n = 0
    for d in (Path(out), Path(out) / layout.FRAMES_DIR):
        if d.is_dir():
            for p in d.glob(".tmp-*"):
                try:
                    p.unlink()
                    n += 1
                except FileNotFoundError:
                    pass
    return n


# Errors of the file system that no other frame can avoid: stop the run instead of failing
# every remaining frame one by one.
FATAL_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS}


def frame_is_complete(out: Path, frame_id: str, sums: dict) -> bool:
    """A frame counts as done if its file exists and matches its checksum, or (killed between
    rename and checksum) it has no checksum yet but its header reads back with its id."""
    p = layout.frame_path(out, frame_id)
    if not p.exists():
        return False
    if frame_id in sums:
        return sha256_file(p) == sums[frame_id]
    try:
        return read_header(p).frame_id == frame_id
    except DatasetError:
        return False


def render_dataset(
    cfg: DatasetConfig,
    out: Path,
    *,
    quiet: bool = False,
    scheduler: str | None = None,
    log=None,
    notes=(),
) -> RenderReport:
    """Render (or complete) the dataset of cfg into out. Returns what was done.

    A frame that fails is reported (RenderReport.failed) and the others go on. A full or
    read-only disk stops the run with a DatasetError naming the folder (finished frames and
    their checksums are kept). KeyboardInterrupt is logged and re-raised; a rerun resumes.
    scheduler: address of a Dask scheduler (render.distributed), or None to render here.
    notes: warnings the caller already showed (e.g. the config's), written to render.log too.
    """
    out = Path(out)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        frames, effects = prepare(cfg, out)
    logfile = open(out / "render.log", "a")

    def say(msg: str) -> None:
        logfile.write(f"{time.strftime('%Y-%m-%dT%H:%M:%S')} {msg}\n")
        logfile.flush()
        if log:
            log(msg)

    for n in notes:
        say(f"WARNING: {n}")
    for w in caught:
        say(f"WARNING: {w.message}")
        print(f"WARNING: {w.message}", file=sys.stderr)
    report = RenderReport(out=out)
    try:
        _render_todo(cfg, out, frames, effects, report, quiet, scheduler, say, t0)
    except KeyboardInterrupt:
        say(
            f"INTERRUPTED after {len(report.rendered)} frame(s) rendered now; every finished "
            "frame is kept, rerun the same command to complete the dataset"
        )
        raise
    except BaseException as e:
        say(f"STOPPED: {type(e).__name__}: {e}")
        raise
    finally:
        logfile.close()
    return report


def _render_todo(cfg, out, frames, effects, report, quiet, scheduler, say, t0) -> None:
    n_tmp = remove_leftovers(out)
    if n_tmp:
        say(f"removed {n_tmp} temporary file(s) left by an interrupted run")
    known = {f.frame_id for f in frames}
    sums = read_checksums(out)
    stray = sorted(set(sums) - known)
    if stray:  # e.g. a hand-edited file; never carry them into the rewritten checksums
        say(
            f"WARNING: {layout.CHECKSUMS} lists {len(stray)} frame(s) not in this dataset, "
            f"dropped: {', '.join(stray[:5])}"
        )
        for fid in stray:
            del sums[fid]
    todo = []
    for f in frames:
        if frame_is_complete(out, f.frame_id, sums):
            report.skipped.append(f.frame_id)
            if f.frame_id not in sums:
                sums[f.frame_id] = sha256_file(layout.frame_path(out, f.frame_id))
        else:
            if f.frame_id in sums:  # present but damaged (checksum mismatch): render it again
                say(f"frame {f.frame_id}: file does not match its checksum, rendering it again")
                del sums[f.frame_id]
            todo.append(f)
    write_checksums(out, sums)
    say(
        f"dataset {cfg.name}: {len(frames)} frames, {len(report.skipped)} already complete, "
        f"{len(todo)} to render" + (f" on the Dask cluster at {scheduler}" if scheduler else "")
    )
    progress = Progress(len(todo), quiet, say)
    if scheduler:
        results = render_on_cluster(cfg, out, todo, scheduler)
    else:
        renderer = DatasetRenderer(cfg, effects)
        w, h = renderer.window
        say(
            f"lamp windows {w} x {h} px at {cfg.render.spp} spp, one around each lamp; "
            f"{cfg.render.spp_background} spp elsewhere"
        )
        results = render_frames(renderer, out, todo)
    try:
        for fid, outcome in results:
            if isinstance(outcome, Exception):
                if isinstance(outcome, OSError) and outcome.errno in FATAL_ERRNOS:
                    raise DatasetError(
                        f"{out}: cannot write frame {fid}: {outcome.strerror or outcome}; "
                        f"{len(report.rendered)} frame(s) finished now are kept and nothing "
                        "written before is damaged; free space and rerun to resume"
                    ) from outcome
                report.failed[fid] = f"{type(outcome).__name__}: {outcome}"
                say(f"frame {fid} FAILED: {report.failed[fid]}")
                progress.step(fid, 0.0, failed=True)
                continue
            sha, seconds, _ = outcome
            append_checksum(out, fid, sha)
            sums[fid] = sha
            report.rendered.append(fid)
            progress.step(fid, seconds)
    finally:
        close = getattr(results, "close", None)
        if close:  # stop a cluster run's generator: it cancels the frames still queued
            close()
        progress.finish()
        try:
            write_checksums(out, sums)
        except OSError as e:  # disk full: the appended file is still valid, keep it
            say(
                f"WARNING: could not rewrite {layout.CHECKSUMS} sorted ({e}); the appended "
                "one is kept and is complete"
            )
    report.seconds = time.perf_counter() - t0
    say(
        f"done: {len(report.rendered)} rendered, {len(report.skipped)} already complete, "
        f"{len(report.failed)} failed, {report.seconds:.1f} s"
    )
