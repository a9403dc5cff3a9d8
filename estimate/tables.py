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

METHOD_KEYS = {"uncompensated": "unc", "compensated": "comp", "continuous": "ct"}
# Frame-level columns of evaluate's records kept in frames.parquet (units in the names).
FRAME_COLUMNS = (
    "frame_id",
    "track",
    "frame_index",
    "t_frame_s",
    "status",
    "usable",
    "reason",
    "n_blobs",
    "background",
    "noise",
    "threshold",
    "lamp_centres",
    "n_saturated",
    "speedometer_mps",
    "v_target_est_mps",
    "v_rel_est_mps",
    "v_rel_ct_mps",
    "v_target_source",
    "true_x_m",
    "true_y_m",
    "true_z_m",
    "true_v_rel_mps",
)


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
