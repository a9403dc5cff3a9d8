"""``v2v import-frames``: bring a real camera's recording into the dataset layout.

  v2v import-frames --images DIR --camera camera.json --logs logs.csv --out DATASET
      [--truth truth.csv | --gnss gnss.csv --vehicle vehicle.json] [--lamps lamps.json] [--quiet]

A camera gives images and knows its optics and shutter; the vehicle gives logs. This writes
frames/<id>.exr with the header every stage reads (docs/dataset-layout.md), logs.csv,
truth.csv when a reference is given (e.g. RTK GNSS samples, one row per frame), dataset.json
and checksums.sha256, so that `v2v verify`, `v2v evaluate` and `v2v diagnose` work on it.

Images: PNG or TIFF, 8 or 16 bit, grey or colour (OpenCV), or an EXR without this project's
header (R, G, B or Y). The file stem is the frame id and must have a row in the logs. Pixel
values must be linear in the light (raw or linear TIFF; a gamma-encoded JPEG or phone PNG is
not): radiance units = (value - black_level_dn) * radiance_per_dn.

camera.json (units as in the frame header):
  width_px, height_px, fx_px, fy_px, cx_px, cy_px   required
  shutter_mode ("rolling" | "global"), readout_s, exposure_s   required
  readout_direction (top_to_bottom), timestamp_ref (first_row_start),
  line_time_convention ("T/H"), black_level_dn (0), radiance_per_dn (1),
  focal_mm, sensor_width_mm, sensor_height_mm   optional
  full_well_e (e-), adc_bits, gain_e_per_dn (e-/DN), white_level_dn (DN at which the ADC or
  the well clips; default 2^adc_bits - 1 when adc_bits is given)   optional: the sensor
  (frames.sensor), written to every header; diagnose's noise model takes them as given and
  lamps reaching the white level are flagged saturated
lamps.json: {"separation_m", "diameter_m", "height_m"} (default: the paper's lamps).
gnss.csv + vehicle.json: a reference as vehicles record it (GNSS/INS time, position, speed,
heading per vehicle, and where camera and lamps sit on them), turned into truth.csv's rows
(frames/reference.py documents both). Without any reference `v2v diagnose` fits the target's
motion itself and says which effects that leaves unobservable (docs/diagnose.md).

One bad image (unreadable, wrong size, no log row) is reported and skipped; the rest are
imported. Exit status: 0 all imported, 1 some skipped, 2 nothing imported or bad arguments.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from scenes.config import LINE_TIME_CONVENTIONS, READOUT_DIRECTIONS, SHUTTER_MODES, TIMESTAMP_REFS
from scenes.shutter import line_time_from

from . import dataset as layout
from .atomic import write_text_atomic
from .checksums import sha256_file, write_checksums
from .errors import DatasetError
from .exr import write_frame
from .header import FrameMeta
from .reference import read_geometry, read_gnss, truth_rows
from .sensor import adc_levels, check_declared
from .tables import TRUTH_COLUMNS, read_logs, read_truth, write_logs, write_truth
from frames.progress import Progress

IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".exr")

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
}
_CHOICES = {
    "shutter_mode": SHUTTER_MODES,
    "readout_direction": READOUT_DIRECTIONS,
    "timestamp_ref": TIMESTAMP_REFS,
    "line_time_convention": LINE_TIME_CONVENTIONS,
}


def load_camera(path: Path) -> dict:
    """camera.json, checked field by field (DatasetError naming the file and the field)."""
    try:
        raw = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path}: not a readable JSON camera description ({e})") from None
    if not isinstance(raw, dict):
        raise DatasetError(f"{path}: expected a JSON object with {', '.join(_REQUIRED)}")
    unknown = sorted(set(raw) - set(_REQUIRED) - set(_OPTIONAL))
    if unknown:
        raise DatasetError(
            f"{path}: unknown field(s) {', '.join(unknown)}; expected some of: "
            f"{', '.join(list(_REQUIRED) + list(_OPTIONAL))}"
        )
    cam = {}
    for name, (tp, default) in {
        **{k: (t, None) for k, t in _REQUIRED.items()},
        **_OPTIONAL,
    }.items():
        if name not in raw:
            if default is None:
                raise DatasetError(f"{path}: missing field {name!r} ({tp.__name__})")
            cam[name] = default
            continue
        v = raw[name]
        if tp is str:
            if v not in _CHOICES[name]:
                raise DatasetError(
                    f"{path}: {name} = {v!r}: expected one of {', '.join(_CHOICES[name])}"
                )
        elif (
            isinstance(v, bool)
            or not isinstance(v, (int, float))
            or not math.isfinite(v)
            or (tp is int and v != int(v))
        ):
            raise DatasetError(f"{path}: {name} = {v!r}: expected a finite {tp.__name__}")
        cam[name] = tp(v)
    for name in ("width_px", "height_px", "fx_px", "fy_px", "radiance_per_dn"):
        if cam[name] <= 0:
            raise DatasetError(f"{path}: {name} = {cam[name]!r}: expected > 0")
    if cam["exposure_s"] <= 0 or cam["readout_s"] < 0:
        raise DatasetError(
            f"{path}: exposure_s must be > 0 and readout_s >= 0 "
            f"(got {cam['exposure_s']!r}, {cam['readout_s']!r})"
        )
    check_declared(cam, str(path), white_key="white_level_dn")
    if cam["adc_bits"] and not math.isfinite(cam["white_level_dn"]):
        cam["white_level_dn"] = adc_levels(cam["adc_bits"])
    return cam


def declared_sensor(cam: dict) -> dict:
    """The header's sensor attributes (frames.sensor) from camera.json: the white level in
    stored units, (white DN - black DN) x radiance per DN."""
    white = (cam["white_level_dn"] - cam["black_level_dn"]) * cam["radiance_per_dn"]
    return {
        "full_well_e": cam["full_well_e"],
        "adc_bits": cam["adc_bits"],
        "gain_e_per_dn": cam["gain_e_per_dn"],
        "black_level_dn": cam["black_level_dn"],
        "white_level": white,
    }


def line_time(cam: dict) -> float:
    """Declared time between row starts, s (scenes.shutter conventions)."""
    return line_time_from(
        cam["readout_s"], cam["height_px"], cam["line_time_convention"], cam["shutter_mode"]
    )


def read_image(path: Path) -> np.ndarray:
    """(H, W, 3) float64 pixel values (DN) of a PNG/TIFF/EXR; RGB order; grey repeated."""
    path = Path(path)
    if path.suffix.lower() == ".exr":
        import OpenEXR

        try:
            with OpenEXR.File(str(path)) as f:
                ch = f.channels()
                if "RGB" in ch:
                    img = np.asarray(ch["RGB"].pixels, dtype=np.float64)
                elif all(c in ch for c in "RGB"):
                    img = np.stack([np.asarray(ch[c].pixels, dtype=np.float64) for c in "RGB"], -1)
                elif "Y" in ch:
                    img = np.asarray(ch["Y"].pixels, dtype=np.float64)
                else:
                    raise DatasetError(f"{path}: no R, G, B or Y channel (has {', '.join(ch)})")
        except DatasetError:
            raise
        except Exception as e:  # OpenEXR raises plain exceptions for corrupt files
            raise DatasetError(f"{path}: not a readable OpenEXR file ({e})") from None
    else:
        import cv2

        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED | cv2.IMREAD_ANYDEPTH)
        if img is None:
            raise DatasetError(f"{path}: not a readable PNG/TIFF image")
        img = img.astype(np.float64)
        if img.ndim == 3:
            img = img[..., 2::-1] if img.shape[2] >= 3 else img[..., :1]  # BGR(A) -> RGB
    if img.ndim == 2:
        img = img[..., None]
    if img.shape[2] == 1:
        img = np.repeat(img, 3, axis=2)
    if not np.isfinite(img).all():
        raise DatasetError(f"{path}: NaN or infinite pixel values")
    return img


def to_radiance(dn: np.ndarray, cam: dict) -> np.ndarray:
    """Linear radiance units from pixel values: (DN - black level) * radiance per DN."""
    return ((dn - cam["black_level_dn"]) * cam["radiance_per_dn"]).astype(np.float32)


def frame_meta(cam: dict, frame_id: str, t_frame_s: float, track: int, index: int) -> FrameMeta:
    return FrameMeta(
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


def _rows(table: dict, keep: list[str]) -> list[dict]:
    """Rows of a column table for the given frame ids, in that order."""
    index = {str(f): i for i, f in enumerate(table["frame_id"])}
    return [
        {
            c: (v[index[f]].item() if hasattr(v[index[f]], "item") else v[index[f]])
            for c, v in table.items()
        }
        for f in keep
    ]


def import_frames(
    images: Path,
    camera: Path,
    logs: Path,
    out: Path,
    truth: Path | None = None,
    lamps: Path | None = None,
    quiet: bool = False,
    gnss: Path | None = None,
    vehicle: Path | None = None,
) -> dict:
    """Import a recording; returns {"imported": [ids], "skipped": {id: reason}}. Raises
    DatasetError for what stops the run (camera, logs, truth or lamps unreadable, no image)."""
    images, out = Path(images), Path(out)
    cam = load_camera(camera)
    log_table = read_logs(Path(logs))
    truth_table = read_truth(Path(truth)) if truth else None
    lamp_info = dict(layout.DEFAULT_LAMPS)
    if lamps:
        try:
            lamp_info.update(json.loads(Path(lamps).read_text()))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise DatasetError(f"{lamps}: not readable JSON ({e})") from None
    ref_skipped = {}
    if gnss is not None or vehicle is not None:
        if truth or gnss is None or vehicle is None:
            raise DatasetError("a GNSS reference needs both --gnss and --vehicle, and no --truth")
        rows, ref_skipped = truth_rows(
            read_gnss(Path(gnss)), read_geometry(Path(vehicle)), lamp_info, log_table
        )
        truth, truth_table = (
            Path(gnss),
            {
                c: np.array([r[c] for r in rows], dtype=object if c == "frame_id" else None)
                for c in TRUTH_COLUMNS
            },
        )
    if not images.is_dir():
        raise DatasetError(f"{images}: not a folder of images")
    files = sorted(p for p in images.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise DatasetError(f"{images}: no {'/'.join(IMAGE_SUFFIXES)} image")
    (out / layout.FRAMES_DIR).mkdir(parents=True, exist_ok=True)
    log_ids = {str(f): i for i, f in enumerate(log_table["frame_id"])}
    truth_ids = set(map(str, truth_table["frame_id"])) if truth_table is not None else set()
    done, skipped, sums = [], {}, {}
    bar = Progress("import", len(files), quiet=quiet, unit="images")
    for p in files:
        fid = p.stem
        if fid not in log_ids:
            skipped[fid] = f"{p}: no row in {logs} (frame_id {fid!r})"
            continue
        if truth_table is not None and fid not in truth_ids:
            skipped[fid] = f"{p}: {ref_skipped.get(fid) or f'no row in {truth}'} (frame_id {fid!r})"
            continue
        try:
            dn = read_image(p)
        except DatasetError as e:
            skipped[fid] = str(e)
            continue
        if dn.shape[:2] != (cam["height_px"], cam["width_px"]):
            skipped[fid] = (
                f"{p}: {dn.shape[1]} x {dn.shape[0]} px, expected "
                f"{cam['width_px']} x {cam['height_px']} ({camera})"
            )
            continue
        i = log_ids[fid]
        track = int(log_table["track"][i]) if "track" in log_table else -1
        index = int(log_table["frame_index"][i]) if "frame_index" in log_table else -1
        meta = frame_meta(cam, fid, log_table["t_frame_s"][i], track, index)
        dest = layout.frame_path(out, fid)
        write_frame(dest, meta, to_radiance(dn, cam))
        sums[fid] = sha256_file(dest)
        done.append(fid)
        bar.step()
    bar.finish()
    if not done:
        raise DatasetError(
            f"{images}: no image imported ({len(skipped)} skipped: "
            f"{next(iter(skipped.values()), '')})"
        )
    write_logs(out / layout.LOGS_CSV, _rows(log_table, done))
    if truth_table is not None:
        write_truth(out / layout.TRUTH_CSV, _rows(truth_table, done))
    write_checksums(out, sums)
    info = {
        "schema": layout.DATASET_SCHEMA,
        "name": out.name,
        "lamps": lamp_info,
        "frame_ids": done,
        "source": {"images": str(images), "camera": cam},
    }
    write_text_atomic(
        out / "dataset.json", json.dumps(info, indent=1, sort_keys=True, default=str) + "\n"
    )
    report = {"imported": done, "skipped": skipped}
    write_text_atomic(
        out / "import.log",
        "".join(
            [f"imported {len(done)} frames from {images}, skipped {len(skipped)}\n"]
            + [f"skipped {k}: {v}\n" for k, v in skipped.items()]
        ),
    )
    return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="v2v import-frames",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--images", required=True, help="folder of PNG/TIFF/EXR images, stem = frame id"
    )
    ap.add_argument("--camera", required=True, help="camera.json (intrinsics, shutter, DN scale)")
    ap.add_argument("--logs", required=True, help="logs.csv of the estimating vehicle")
    ap.add_argument("--out", required=True, help="dataset folder to write")
    ap.add_argument("--truth", default=None, help="truth.csv: a reference, one row per frame")
    ap.add_argument(
        "--gnss", default=None, help="gnss.csv: per-vehicle GNSS/INS samples (frames/reference.py)"
    )
    ap.add_argument(
        "--vehicle", default=None, help="vehicle.json: camera and lamp positions on the vehicles"
    )
    ap.add_argument("--lamps", default=None, help="lamps.json (default: the paper's lamps)")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    try:
        rep = import_frames(
            a.images, a.camera, a.logs, a.out, a.truth, a.lamps, a.quiet, a.gnss, a.vehicle
        )
    except DatasetError as e:
        print(f"v2v import-frames: {e}", file=sys.stderr)
        return 2
    for reason in rep["skipped"].values():
        print(f"skipped: {reason}", file=sys.stderr)
    print(
        f"{a.out}: imported {len(rep['imported'])} frames, skipped {len(rep['skipped'])}"
        f"; log: {Path(a.out) / 'import.log'}"
    )
    return 1 if rep["skipped"] else 0
