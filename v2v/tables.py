"""Tidy tables: one row per observation, one column per variable, units in the column names.

``evaluate`` and ``diagnose`` keep their CSV and JSON; these are the same results long-form, as
pandas DataFrames (the Python API returns them) and as Parquet files beside the CSVs:

evaluate (results/<dataset>/):
  frames.parquet     one row per frame: status, timing, speeds, truth
  lamps.parquet      one row per frame x lamp (left, right): centroid, rows, capture time
  estimates.parquet  one row per frame x method (uncompensated, compensated, continuous):
                     estimate, error against truth, Cramér-Rao bound
diagnose (its --out folder):
  residuals.parquet  one row per frame x lamp: centroid residual (measured - model) and the
                     frame's conditions (speeds, distance, lateral offset, row, column, time)
  diagnose_frames.parquet  one row per frame: position error of the model's estimate
  ranking.parquet    one row per candidate effect x fitted parameter
  ladder.parquet     one row per ladder step; ladder_strata.parquet: step x stratum

Positions are the lamps' midpoint relative to the camera, world axes (x longitudinal, y
lateral, z up), metres (estimate.evaluate); pixel coordinates are image coordinates with the
origin at the top-left pixel corner (frames.exr).
"""
from __future__ import annotations

import math
from pathlib import Path

from scenes.track import LAMP_SIDES as LAMPS
METHOD_KEYS = {"uncompensated": "unc", "compensated": "comp", "continuous": "ct"}
# Frame-level columns of evaluate's records kept in frames.parquet (units in the names).
FRAME_COLUMNS = ("frame_id", "track", "frame_index", "t_frame_s", "status", "usable", "reason",
                 "n_blobs", "background", "noise", "threshold", "lamp_centres", "n_saturated",
                 "speedometer_mps",
                 "v_target_est_mps", "v_rel_est_mps", "v_rel_ct_mps", "v_target_source",
                 "true_x_m", "true_y_m", "true_z_m", "true_v_rel_mps")


def _rows_span(text) -> tuple[float, float]:
    """'12-18' (evaluate's rows_left) -> (12, 18); '' -> (nan, nan)."""
    if not isinstance(text, str) or "-" not in text:
        return math.nan, math.nan
    a, _, b = text.partition("-")
    return float(a), float(b)


def evaluation_tables(records: list[dict]) -> dict:
    """evaluate's per-frame records (estimate.evaluate.CSV_COLUMNS) -> {name: DataFrame}."""
    import pandas as pd
    frames = pd.DataFrame([{c: r[c] for c in FRAME_COLUMNS} for r in records],
                          columns=list(FRAME_COLUMNS))
    lamps, estimates = [], []
    for r in records:
        for side in LAMPS:
            first, last = _rows_span(r[f"rows_{side}"])
            lamps.append({"frame_id": r["frame_id"], "lamp": side, "u_px": r[f"u_{side}_px"],
                          "v_px": r[f"v_{side}_px"], "row_first": first, "row_last": last,
                          "t_capture_minus_t_frame_s": r[f"t_cap_{side}_s"]})
        for method, k in METHOD_KEYS.items():
            bound = "crb_ct" if k == "ct" else "crb_frame"
            estimates.append({"frame_id": r["frame_id"], "method": method,
                              "x_m": r[f"{k}_x_m"], "y_m": r[f"{k}_y_m"], "z_m": r[f"{k}_z_m"],
                              "err_x_m": r[f"err_{k}_x_m"], "err_y_m": r[f"err_{k}_y_m"],
                              "err_z_m": r[f"err_{k}_z_m"], "err_m": r[f"err_{k}_m"],
                              "crb_x_m": r[f"{bound}_x_m"], "crb_y_m": r[f"{bound}_y_m"],
                              "crb_pos_m": r[f"{bound}_pos_m"]})
    return {"frames": frames.astype({"usable": bool}), "lamps": pd.DataFrame(lamps),
            "estimates": pd.DataFrame(estimates)}


def diagnosis_tables(result: dict) -> dict:
    """diagnose's result (the content of diagnosis.json) -> {name: DataFrame}."""
    import pandas as pd
    residuals, frames = [], []
    for f in result["frames"]:
        ctx = {k: v for k, v in f.items() if k not in ("frame_id", "residual_px", "pos_err_m")}
        for side, (du, dv) in zip(LAMPS, f["residual_px"]):
            residuals.append({"frame_id": f["frame_id"], "lamp": side, "residual_u_px": du,
                              "residual_v_px": dv, **ctx})
        ex, ey, ez = f["pos_err_m"]
        frames.append({"frame_id": f["frame_id"], **ctx, "pos_err_x_m": ex, "pos_err_y_m": ey,
                       "pos_err_z_m": ez, "pos_err_m": math.sqrt(ex * ex + ey * ey + ez * ez)})
    chosen = {r["effect"] for r in result.get("chosen", [])}
    ranking = []
    for rank, r in enumerate(result["ranking"], 1):
        for p, value in (r["values"] or {"": math.nan}).items():
            ranking.append({"rank": rank, "effect": r["effect"], "chosen": r["effect"] in chosen,
                            "chi2_reduction": r["reduction"], "delta_bic": r["delta_bic"],
                            "p_calibrated": r["p_calibrated"],
                            "p_is_lower_bound": bool(r.get("p_calibrated_is_lower_bound", False)),
                            "parameter": p, "value": value,
                            "sigma": r["errors"].get(p, math.nan),
                            "flags": "; ".join(r["flags"])})
    ladder, strata = [], []
    for i, s in enumerate(result["ladder"]):
        ladder.append({"step_index": i, "step": s["step"],
                       "effects": ", ".join(e["name"] for e in s["effects"]) if s["effects"] else "",
                       "pos_rms_m": s["pos_rms_m"], "centroid_rms_px": s["centroid_rms_px"],
                       "chi2_dof": s["chi2_dof"]})
        for key, v in s["strata_pos_rms_m"].items():
            cond, _, val = key.partition("=")
            strata.append({"step_index": i, "step": s["step"], "condition": cond,
                           "value": float(val), "pos_rms_m": v})
    cols = ["rank", "effect", "chosen", "chi2_reduction", "delta_bic", "p_calibrated",
            "p_is_lower_bound", "parameter", "value", "sigma", "flags"]
    return {"residuals": pd.DataFrame(residuals), "diagnose_frames": pd.DataFrame(frames),
            "ranking": pd.DataFrame(ranking, columns=cols), "ladder": pd.DataFrame(ladder),
            "ladder_strata": pd.DataFrame(strata)}


def write_parquet(out: Path, tables: dict) -> list[str]:
    """Write each DataFrame as OUT/<name>.parquet (atomically); returns the file names."""
    import pyarrow as pa
    import pyarrow.parquet as pq
    from frames.atomic import atomic_path
    names = []
    for name, df in tables.items():
        with atomic_path(Path(out) / f"{name}.parquet") as tmp:
            pq.write_table(pa.Table.from_pandas(df, preserve_index=False), str(tmp))
        names.append(f"{name}.parquet")
    return names


def write_evaluation_tables(out: Path, records: list[dict]) -> list[str]:
    return write_parquet(out, evaluation_tables(records))


def write_diagnosis_tables(out: Path, result: dict) -> list[str]:
    return write_parquet(out, diagnosis_tables(result))
