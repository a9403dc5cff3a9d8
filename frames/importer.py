"""``v2v import`` / ``v2v import-frames``: bring a real recording into the dataset layout.

import_recording streams a Source (frames/sources: a folder of images or raw frames, a ROS bag,
a video file) frame by frame into frames/<id>.exr with the header every stage reads
(docs/dataset-layout.md), logs.csv (the vehicle's signals at each frame's time,
frames/resample.py), truth.csv when a reference is given, dataset.json (with each stream's
clock, the timestamp reference and the resampling stated) and checksums.sha256, so that
`v2v verify`, `evaluate` and `diagnose` work on it. The camera: frames/camera_desc.py. The
command line: frames/import_cli.py (`v2v import`) and frames/import_frames.py
(`v2v import-frames`).

Pixels as recorded: stored value = (value - black_level_dn) x radiance_per_dn, nothing else; a
mosaic or a grey frame stays one plane (the file's one channel Y, read back in R, G and B alike;
a mosaic's pattern in the header's cfa_pattern), encoded values stay encoded (the header's
pixel_response says how). Half floats where they hold the values exactly; PIZ compression
(a video's frames: PXR24 at zlib level 1, frames/import_writer.py).

One bad frame (unreadable, wrong size, no log row, no log coverage, a stamp going backwards, no
reference) is reported and skipped; the rest are imported. Exit status: 0 all imported, 1 some
skipped, 2 nothing imported or bad arguments.
"""

from __future__ import annotations

import json
import math
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from . import dataset as layout
from .atomic import write_text_atomic
from .camera_desc import (
    check_camera,
    declared_sensor,
    frame_meta,
    read_camera_json,
    undeclared_codec_note,
)
from .checksums import write_checksums
from .errors import DatasetError
from .gnss_fix import source_reference
from .import_pixels import stored_values
from .import_writer import WRITES_IN_FLIGHT, compressions, level_note, settle, write_one
from .odometry_ref import odometry_reference
from .progress import Progress
from .reference import read_geometry, read_gnss, truth_rows
from .resample import (
    DEFAULT_MAX_GAP_S,
    SIGNAL_COLUMNS,
    coverage,
    signal_clocks,
    signal_plan,
    signals_at,
)
from .sources import choose_streams, open_source
from .sources.base import LAYOUT_GREY, LAYOUT_RGB, BadFrame
from .tables import read_truth, write_logs, write_truth

__all__ = ["import_frames", "import_recording"]
TIMESTAMP_REF_DEFAULT = "first_row_start"
_LEGACY_CLOCK = "logs.csv t_frame_s (camera clock)"
LINEAR = ("linear", "unknown")  # responses whose top code is not the white level


def _read_lamps(lamps) -> dict:
    info = dict(layout.DEFAULT_LAMPS)
    if lamps:
        try:
            info.update(json.loads(Path(lamps).read_text()))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DatasetError(f"{lamps}: not readable JSON ({e})") from None
    return info


def import_recording(
    source_path,
    out,
    *,
    camera=None,
    logs=None,
    logs_offset_s: float = 0.0,
    stream_offsets_s: dict | None = None,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
    truth=None,
    gnss=None,
    vehicle=None,
    lamps=None,
    camera_fields: dict | None = None,
    topics: dict | None = None,
    attitude_deg=None,
    source_options: dict | None = None,
    quiet: bool = False,
) -> dict:
    """Import a recording; returns {"imported": [ids], "skipped": {id: reason}, "notes": [...]}.
    camera_fields: command-line camera fields (camera_desc.FIELDS names) over camera.json;
    topics: role -> stream name (sources.ROLES; "gnss_pair": the ego's and the target's
    NavSatFix, frames/gnss_fix.py; "odometry_pair": their nav_msgs/Odometry, odometry_ref.py);
    stream_offsets_s: role ("speed", "attitude") -> s added to that source stream's stamps
    (`--speed-offset`, `--imu-offset`); source_options: open_source's. Raises
    DatasetError for what stops the run (camera, logs, truth or lamps unreadable, no frame)."""
    out = Path(out)
    if not max_gap_s >= 0:
        raise DatasetError(f"--max-gap {max_gap_s!r}: expected a time >= 0 s")
    cam_json = read_camera_json(camera) if camera else None
    cli = {k: v for k, v in (camera_fields or {}).items() if v is not None}
    options = dict(source_options or {})
    declared_cfa = cli.get("cfa_pattern") or (cam_json or {}).get("cfa_pattern")
    source = open_source(source_path, **options, **_folder_cfa(source_path, declared_cfa))
    streams = source.streams()
    roles, notes = choose_streams(streams, topics)
    if not roles["images"]:
        raise DatasetError(f"{source_path}: no image stream (streams: {_names(streams)})")
    # Without a CameraInfo stream the image stream says what it knows (a video: its size, a
    # sidecar's intrinsics, the codec setting x264 wrote into it; Source.camera_info).
    info = source.camera_info(roles["camera_info"] or roles["images"])
    layers = [(info.get("source", "the source's CameraInfo"), info)] if info else []
    layers += [(str(camera), cam_json)] if camera else []
    layers += [("the command line", cli)] if cli else []
    cam = check_camera(layers or [("camera.json (none given)", {})], size_known=True)
    origin = cam.pop("_origin")
    declared = frozenset(origin)
    ts_ref_from = origin.get("timestamp_ref", "default")
    notes.append(f"timestamps mark {cam['timestamp_ref']} ({ts_ref_from})")
    if cam["codec"]:
        notes.append(f"codec {cam['codec']} ({origin['codec']})")
    lamp_info = _read_lamps(lamps)
    plan, log_table = signal_plan(
        source, roles, logs, logs_offset_s, attitude_deg, stream_offsets_s
    )
    for p in {id(p): p for p in plan.values() if hasattr(p, "notes")}.values():
        notes.extend(p.notes)
    reference = (
        _reference(truth, gnss, vehicle)
        or (not truth and odometry_reference(source, streams, roles, topics, vehicle, notes))
        or source_reference(source, streams, roles, topics, vehicle, truth, notes)
    )
    image_stream = next(s for s in streams if s.name == roles["images"])
    (out / layout.FRAMES_DIR).mkdir(parents=True, exist_ok=True)
    log_ids = {str(f): i for i, f in enumerate(log_table["frame_id"])} if log_table else {}
    state = {"done": [], "skipped": {}, "sums": {}, "log_rows": [], "truth_rows": []}
    state.update(last_t=-math.inf, clock=None, seen=set(), pending=deque())
    state["compression"] = compressions(source.kind)
    codec_note = undeclared_codec_note(image_stream.type, image_stream.encoding, cam["codec"])
    notes.extend(filter(None, [level_note(source.kind), codec_note]))
    bar = Progress("import", image_stream.count, quiet=quiet, unit="frames")
    # Frames n - 1 and n are written and checksummed on writer threads while frame n + 1 is
    # read (OpenEXR compresses outside the GIL): WRITES_IN_FLIGHT + 1 frames' pixels at most.
    with ThreadPoolExecutor(WRITES_IN_FLIGHT, thread_name_prefix="frame-writer") as writer:
        state["writer"] = writer
        args = (cam, declared, out, (log_table, log_ids, logs), plan, max_gap_s, reference)
        _import_all(source.frames(roles["images"]), state, bar, args + (lamp_info,))
        settle(state, keep=0)
    bar.finish()
    done, skipped = state["done"], state["skipped"]
    if not done:
        raise DatasetError(
            f"{source_path}: no frame imported ({len(skipped)} skipped: "
            f"{next(iter(skipped.values()), '')})"
        )
    write_logs(out / layout.LOGS_CSV, state["log_rows"])
    if reference:
        write_truth(out / layout.TRUTH_CSV, state["truth_rows"])
    write_checksums(out, state["sums"])
    frame_clock = _LEGACY_CLOCK if log_table is not None else state["clock"]
    clocks = signal_clocks(frame_clock, plan, logs, logs_offset_s)
    if log_table is not None:
        clocks.update({c: "logs.csv (one row per frame)" for c in SIGNAL_COLUMNS})
    if reference:
        clocks["reference"] = reference["clock"]
    dataset_info = {
        "schema": layout.DATASET_SCHEMA,
        "name": out.name,
        "lamps": lamp_info,
        "frame_ids": done,
        "clocks": clocks,
        "timestamp_ref": {"value": cam["timestamp_ref"], "from": ts_ref_from},
        "resampling": {
            "method": "linear interpolation between the bracketing samples (numpy.interp)",
            "max_gap_s": max_gap_s,
            "logs_offset_s": logs_offset_s,
            "stream_offsets_s": {r: v for r, v in (stream_offsets_s or {}).items() if v},
            "signals": {
                p.name: coverage(p)
                for p in {id(p): p for p in plan.values() if hasattr(p, "t_s")}.values()
            },
        },
        "source": {
            "kind": source.kind,
            "path": str(source_path),
            "images": str(source_path),
            "streams": roles,
            "camera": cam,
            "camera_from": origin,
            "camera_info": info,
        },
        "import": {"imported": len(done), "skipped": len(skipped), "notes": notes},
    }
    write_text_atomic(
        out / "dataset.json", json.dumps(dataset_info, indent=1, sort_keys=True, default=str) + "\n"
    )
    write_text_atomic(
        out / "import.log",
        "".join(
            [f"imported {len(done)} frames from {source_path}, skipped {len(skipped)}\n"]
            + [f"note: {n}\n" for n in notes]
            + [f"skipped {k}: {v}\n" for k, v in skipped.items()]
        ),
    )
    return {"imported": done, "skipped": skipped, "notes": notes}


def _names(streams) -> str:
    return ", ".join(f"{s.name} ({s.kind})" for s in streams) or "none"


def _folder_cfa(source_path, declared_cfa) -> dict:
    """The declared mosaic for a folder source (its one-plane files are read as that pattern)."""
    from .sources import source_kind

    return {"cfa_pattern": declared_cfa} if source_kind(Path(source_path)) == "folder" else {}


def _reference(truth, gnss, vehicle) -> dict | None:
    """The reference: {"truth": table} or {"gnss", "geometry"}, with its clock; None."""
    if gnss is not None or (vehicle is not None and truth):  # (--vehicle alone: gnss_fix.py)
        if truth or vehicle is None:
            raise DatasetError("a GNSS reference needs both --gnss and --vehicle, and no --truth")
        return {
            "gnss": read_gnss(Path(gnss)),
            "geometry": read_geometry(Path(vehicle)),
            "path": str(gnss),
            "clock": f"reference clock ({gnss} t_s)",
        }
    if truth:
        table = read_truth(Path(truth))
        ids = {str(f): i for i, f in enumerate(table["frame_id"])}
        return {"truth": table, "ids": ids, "path": str(truth), "clock": f"{truth} t_true_s"}
    return None


def _row_of(table: dict, i: int) -> dict:
    return {c: (v[i].item() if hasattr(v[i], "item") else v[i]) for c, v in table.items()}


def _import_all(frames, state, bar, args) -> None:
    """Every frame of the stream through _import_one (args: its arguments after the frame);
    a bad frame, a duplicate id or a refused one is recorded in state["skipped"]."""
    for item in frames:
        fid = item.frame_id
        if isinstance(item, BadFrame):
            said = item.reason.startswith(item.origin)  # (a reader's message may name it)
            state["skipped"][fid] = item.reason if said else f"{item.origin}: {item.reason}"
        elif fid in state["seen"] or fid in state["skipped"]:
            state["skipped"][f"{fid} ({item.origin})"] = (
                f"{item.origin}: duplicate frame id {fid!r}"
            )
        else:
            why = _import_one(item, *args, state)
            if why:
                state["skipped"][fid] = why
        bar.step(failed=fid in state["skipped"])


def _import_one(frame, cam, declared, out, logs_in, plan, max_gap_s, ref, lamps, state):
    """Write one frame and its rows into state; returns "" or the reason it is skipped.
    logs_in: (per-frame log table or None, its frame_id -> row index, its path)."""
    log_table, log_ids, logs = logs_in
    fid, where = frame.frame_id, frame.origin or frame.frame_id
    if log_table is not None:
        if fid not in log_ids:
            return f"{where}: no row in {logs} (frame_id {fid!r})"
        log_row = _row_of(log_table, log_ids[fid])
        t = float(log_row["t_frame_s"])
    else:
        t = frame.t_s
        if not math.isfinite(t):
            return (
                f"{where}: no time stamp (give the frames' t_s in a sidecar, or a logs.csv "
                "with frame_id and t_frame_s)"
            )
        if t <= state["last_t"]:
            return (
                f"{where}: stamp {t:.6f} s is not after the previous frame's "
                f"{state['last_t']:.6f} s (goes backwards)"
            )
        signals, why = signals_at(plan, t, max_gap_s)
        if signals is None:
            return f"{where}: {why}"
        log_row = {"frame_id": fid, "t_frame_s": t, **signals}
        if frame.track >= 0:  # a bag written by `v2v export` names each frame's track
            log_row.update(track=frame.track, frame_index=frame.frame_index)
    truth_row = None
    if ref and "truth" in ref:
        if fid not in ref["ids"]:
            return f"{where}: no row in {ref['path']} (frame_id {fid!r})"
        truth_row = _row_of(ref["truth"], ref["ids"][fid])
    elif ref:
        one = {k: np.array([v]) for k, v in log_row.items()}
        rows, why = truth_rows(ref["gnss"], ref["geometry"], lamps, one)
        if not rows:
            return f"{where}: {why.get(fid, 'no reference')} (frame_id {fid!r})"
        truth_row = rows[0]
    h, w = frame.pixels.shape[:2]
    if cam["width_px"] is None:  # the size from the first frame, when nothing declared it
        cam["width_px"], cam["height_px"] = w, h
    if (h, w) != (cam["height_px"], cam["width_px"]):
        return f"{where}: {w} x {h} px, expected {cam['width_px']} x {cam['height_px']}"
    meta, black = _header(frame, cam, declared, fid, t, log_row, log_table is not None)
    if isinstance(meta, str):
        return f"{where}: {meta}"
    dest = layout.frame_path(out, fid)
    stored, stats = stored_values(frame.pixels, black, cam["radiance_per_dn"])
    compression = state["compression"][stored.dtype != np.float16]
    job = state["writer"].submit(write_one, dest, meta, stored, stats, compression)
    state["pending"].append((fid, job, log_row, truth_row))
    settle(state, keep=WRITES_IN_FLIGHT - 1)
    state["seen"].add(fid)
    state["last_t"], state["clock"] = t, state["clock"] or frame.clock
    return ""


def _header(frame, cam, declared, fid, t, log_row, legacy_time):
    """(FrameMeta, black level DN) of a frame as recorded, or (reason, None). declared: the
    camera fields someone gave (a raw file's own levels count where they are not)."""
    pattern = cam["cfa_pattern"] or (
        frame.layout if frame.layout not in (LAYOUT_GREY, LAYOUT_RGB) else "none"
    )
    if pattern != "none" and frame.pixels.ndim != 2:
        n = frame.pixels.shape[2]
        return f"{n} colour channels where a {pattern} mosaic was declared", None
    response = cam["pixel_response"] or frame.response
    black, white = cam["black_level_dn"], cam["white_level_dn"]
    if "black_level_dn" not in declared and math.isfinite(frame.black_level_dn):
        black = frame.black_level_dn
    if "white_level_dn" not in declared and "adc_bits" not in declared:
        if math.isfinite(frame.white_level_dn):
            white = frame.white_level_dn
        elif frame.pixels.dtype.kind == "u" and (cam["codec"] or response not in LINEAR):
            white = float(np.iinfo(frame.pixels.dtype).max)  # an encoded value's or codec's top
    extra = {}
    exposure = frame.exposure_s if math.isfinite(frame.exposure_s) else cam["exposure_s"]
    sensor = declared_sensor(cam, black, white)
    if math.isfinite(frame.gain):
        # e-/DN at the frame's analog gain: camera.json's (gain 1) divided by it
        sensor["gain_e_per_dn"] = cam["gain_e_per_dn"] / frame.gain
        extra["gain"] = frame.gain
    provenance = {"imported": True, **extra}
    if frame.origin and not legacy_time:
        provenance["origin"] = frame.origin
    meta = frame_meta(
        cam,
        fid,
        t,
        int(log_row.get("track", -1)),
        int(log_row.get("frame_index", -1)),
        exposure_s=exposure,
        cfa_pattern=pattern,
        pixel_response=response,
        codec=cam["codec"],
        time_clock="" if legacy_time else frame.clock,
        provenance=json.dumps(provenance),
        **sensor,
    )
    return meta, black


def import_frames(
    images,
    camera,
    logs,
    out,
    truth=None,
    lamps=None,
    quiet: bool = False,
    gnss=None,
    vehicle=None,
) -> dict:
    """`v2v import-frames`: a folder of images with camera.json and logs (import_recording)."""
    return import_recording(
        images,
        out,
        camera=camera,
        logs=logs,
        truth=truth,
        lamps=lamps,
        quiet=quiet,
        gnss=gnss,
        vehicle=vehicle,
    )
