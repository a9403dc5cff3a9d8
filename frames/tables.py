"""CSV tables of the layout: the estimating vehicle's sensor logs, and the ground truth.

Both are keyed by ``frame_id``. Logs hold only what the estimating vehicle measures; truth
holds what an estimator must never need. Columns and units are listed in LOG_COLUMNS and
TRUTH_COLUMNS (and docs/dataset-layout.md).
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

import numpy as np

from .atomic import atomic_path, write_text_atomic
from .errors import DatasetError

# name -> (type, unit / meaning). Order is the file's column order.
LOG_COLUMNS = {
    "frame_id": (str, "frame file stem"),
    "t_frame_s": (float, "frame timestamp, camera clock, s"),
    "speedometer_mps": (float, "ego speed read by the speedometer at t_frame_s, m/s"),
    "imu_yaw_deg": (float, "camera attitude from the IMU, scenes.coordinates convention"),
    "imu_pitch_deg": (float, "positive = optical axis up"),
    "imu_roll_deg": (float, ""),
}
LOG_OPTIONAL = {"track": int, "frame_index": int}

TRUTH_COLUMNS = {
    "frame_id": (str, ""),
    "track": (int, ""),
    "frame_index": (int, ""),
    "t_true_s": (float, "true time of the instant the frame timestamp names, s"),
    "ego_x_m": (float, "ego reference point, world frame"),
    "ego_y_m": (float, ""),
    "ego_speed_mps": (float, "true ego speed"),
    "target_x_m": (float, "target rear-face centre on the road, world frame"),
    "target_y_m": (float, ""),
    "target_speed_mps": (float, ""),
    "cam_x_m": (float, "camera optical centre, world frame"),
    "cam_y_m": (float, ""),
    "cam_z_m": (float, ""),
    "lamp_left_x_m": (float, "left (+y) lamp centre, world frame"),
    "lamp_left_y_m": (float, ""),
    "lamp_left_z_m": (float, ""),
    "lamp_right_x_m": (float, ""),
    "lamp_right_y_m": (float, ""),
    "lamp_right_z_m": (float, ""),
    "rel_x_m": (float, "lamps' midpoint minus camera centre, world axes: longitudinal"),
    "rel_y_m": (float, "lateral (positive = target to the left)"),
    "rel_z_m": (float, "vertical"),
}


def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    return str(v)


def write_table(path: Path, columns: list[str], rows: list[dict]) -> None:
    """Write rows (dicts keyed by column) as CSV, atomically; floats round-trip exactly."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_fmt(r[c]) for c in columns])
    write_text_atomic(Path(path), buf.getvalue())


def read_table(path: Path, columns: dict, optional: dict | None = None) -> dict[str, np.ndarray]:
    """Read a CSV keyed by frame_id into column arrays; DatasetError names file, row and column.

    Rejects missing columns, unparsable or non-finite numbers and duplicated frame ids.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: cannot be read as text ({e})") from None
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise DatasetError(
            f"{path}: empty file; expected a header row {','.join(columns)}"
        ) from None
    except csv.Error as e:
        raise DatasetError(f"{path}: not valid CSV ({e})") from None
    header = [h.strip() for h in header]
    missing = [c for c in columns if c not in header]
    if missing:
        raise DatasetError(
            f"{path}: missing column(s) {', '.join(missing)}; the header is {','.join(header)}"
        )
    types = {c: t for c, (t, _) in columns.items()}
    types.update({c: t for c, t in (optional or {}).items() if c in header})
    idx = {c: header.index(c) for c in types}
    data = {c: [] for c in types}
    seen = {}
    try:
        for lineno, row in enumerate(reader, start=2):
            if not row or all(not x.strip() for x in row):
                continue
            if len(row) != len(header):
                raise DatasetError(f"{path}:{lineno}: {len(row)} fields, expected {len(header)}")
            for c, t in types.items():
                raw = row[idx[c]].strip()
                try:
                    v = t(raw) if t is not float else float(raw)
                except ValueError:
                    raise DatasetError(
                        f"{path}:{lineno}: column {c} = {raw!r}: expected "
                        f"{'a number' if t is float else 'an integer' if t is int else 'text'}"
                    ) from None
                if t is float and not math.isfinite(v):
                    raise DatasetError(
                        f"{path}:{lineno}: column {c} = {raw!r}: expected a finite number"
                    )
                data[c].append(v)
            fid = row[idx["frame_id"]].strip()
            if fid in seen:
                raise DatasetError(f"{path}:{lineno}: frame_id {fid!r} duplicates line {seen[fid]}")
            seen[fid] = lineno
    except csv.Error as e:
        raise DatasetError(f"{path}: not valid CSV ({e})") from None
    return {c: np.array(v, dtype=object if types[c] is str else types[c]) for c, v in data.items()}


def write_logs(path: Path, rows: list[dict]) -> None:
    cols = list(LOG_COLUMNS) + [c for c in LOG_OPTIONAL if rows and c in rows[0]]
    write_table(path, cols, rows)


def read_logs(path: Path) -> dict[str, np.ndarray]:
    return read_table(path, LOG_COLUMNS, LOG_OPTIONAL)


def write_truth(path: Path, rows: list[dict]) -> None:
    write_table(path, list(TRUTH_COLUMNS), rows)


def read_truth(path: Path) -> dict[str, np.ndarray]:
    return read_table(path, TRUTH_COLUMNS)


def write_parquet(out: Path, tables: dict) -> list[str]:
    """Write each DataFrame as OUT/<name>.parquet (atomically); returns the file names."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    names = []
    for name, df in tables.items():
        with atomic_path(Path(out) / f"{name}.parquet") as tmp:
            pq.write_table(pa.Table.from_pandas(df, preserve_index=False), str(tmp))
        names.append(f"{name}.parquet")
    return names
