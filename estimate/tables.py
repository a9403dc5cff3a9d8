"""evaluate's results as tidy tables: one row per observation, one column per variable, units
in the column names (pandas DataFrames for the Python API, Parquet files beside the CSVs).

results/<dataset>/:
  frames.parquet     one row per frame: status, timing, speeds, truth
  lamps.parquet      one row per frame x lamp (left, right): centroid, rows, capture time
  estimates.parquet  one row per frame x method (uncompensated, compensated, continuous):
                     estimate, error against truth, Cramér-Rao bound

Positions are the lamps' midpoint relative to the camera, world axes (x longitudinal, y
lateral, z up), metres (estimate.evaluate); pixel coordinates are image coordinates with the
origin at the top-left pixel corner (frames.exr).
"""

from __future__ import annotations

import math
from pathlib import Path

from frames.tables import write_parquet
from scenes.track import LAMP_SIDES as LAMPS

from .measure import CSV_COLUMNS

METHOD_KEYS = {"uncompensated": "unc", "compensated": "comp", "continuous": "ct"}
# Per-method columns (estimates, their bounds and errors) go to estimates.parquet, per-lamp ones
# (centroid, rows, capture time of each side) to lamps.parquet.
_ESTIMATE_PREFIXES = tuple(f"{k}_" for k in (*METHOD_KEYS.values(), "crb", "err"))


def is_frame_column(column: str) -> bool:
    """Whether a column of evaluate's records is frame-level (kept in frames.parquet): neither
    one lamp's nor one method's."""
    per_lamp = any(f"_{side}" in column for side in LAMPS)
    return not per_lamp and not column.startswith(_ESTIMATE_PREFIXES)


# Frame-level columns of evaluate's records (units in the names), in frames.csv's order.
FRAME_COLUMNS = tuple(c for c in CSV_COLUMNS if is_frame_column(c))


def _rows_span(text) -> tuple[float, float]:
    """'12-18' (evaluate's rows_left) -> (12, 18); '' -> (nan, nan)."""
    if not isinstance(text, str) or "-" not in text:
        return math.nan, math.nan
    a, _, b = text.partition("-")
    return float(a), float(b)


def evaluation_tables(records: list[dict]) -> dict:
    """evaluate's per-frame records (estimate.measure.CSV_COLUMNS) -> {name: DataFrame}."""
    import pandas as pd

    frames = pd.DataFrame(
        [{c: r[c] for c in FRAME_COLUMNS} for r in records], columns=list(FRAME_COLUMNS)
    )
    lamps, estimates = [], []
    for r in records:
        for side in LAMPS:
            first, last = _rows_span(r[f"rows_{side}"])
            lamps.append(
                {
                    "frame_id": r["frame_id"],
                    "lamp": side,
                    "u_px": r[f"u_{side}_px"],
                    "v_px": r[f"v_{side}_px"],
                    "row_first": first,
                    "row_last": last,
                    "t_capture_minus_t_frame_s": r[f"t_cap_{side}_s"],
                }
            )
        for method, k in METHOD_KEYS.items():
            bound = "crb_ct" if k == "ct" else "crb_frame"
            estimates.append(
                {
                    "frame_id": r["frame_id"],
                    "method": method,
                    "x_m": r[f"{k}_x_m"],
                    "y_m": r[f"{k}_y_m"],
                    "z_m": r[f"{k}_z_m"],
                    "err_x_m": r[f"err_{k}_x_m"],
                    "err_y_m": r[f"err_{k}_y_m"],
                    "err_z_m": r[f"err_{k}_z_m"],
                    "err_m": r[f"err_{k}_m"],
                    "crb_x_m": r[f"{bound}_x_m"],
                    "crb_y_m": r[f"{bound}_y_m"],
                    "crb_pos_m": r[f"{bound}_pos_m"],
                }
            )
    return {
        "frames": frames.astype({"usable": bool}),
        "lamps": pd.DataFrame(lamps),
        "estimates": pd.DataFrame(estimates),
    }


def write_evaluation_tables(out: Path, records: list[dict]) -> list[str]:
    return write_parquet(out, evaluation_tables(records))
