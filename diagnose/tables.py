"""diagnose's result as tidy tables: one row per observation, one column per variable, units in
the column names (pandas DataFrames for the Python API, Parquet files in diagnose's --out folder).

  residuals.parquet  one row per model x frame x lamp: centroid residual (measured - model) and
                     the frame's conditions (speeds, distance, lateral offset, row, column, time)
  diagnose_frames.parquet  one row per model x frame: position error of the model's estimate
                     ("model": the model's name, then, where effects were added, the final
                     model's label, e.g. "paper + clock_offset", on the same frames with the
                     same conditions: the model's own, as the ladder's strata)
  ranking.parquet    one row per candidate effect x fitted parameter
  ladder.parquet     one row per ladder step; ladder_strata.parquet: step x stratum

Positions are relative to the camera, world axes (x longitudinal, y lateral, z up), metres;
pixel coordinates have the origin at the top-left pixel corner (frames.exr).
"""

from __future__ import annotations

import math
from pathlib import Path

from frames.tables import write_parquet
from scenes.track import LAMP_SIDES as LAMPS


def diagnosis_tables(result: dict) -> dict:
    """diagnose's result (the content of diagnosis.json) -> {name: DataFrame}."""
    import pandas as pd

    residuals, frames = [], []
    conditions = {}  # frame_id -> the frame's conditions under the model (its base rows)
    for f in result["frames"]:
        conditions[f["frame_id"]] = {
            k: v for k, v in f.items() if k not in ("frame_id", "residual_px", "pos_err_m")
        }
    final = result.get("frames_final") or {"frames": []}
    for model, rows in ((result["model"], result["frames"]), (final.get("model"), final["frames"])):
        for f in rows:
            ctx = conditions[f["frame_id"]]
            for side, (du, dv) in zip(LAMPS, f["residual_px"]):
                residuals.append(
                    {
                        "frame_id": f["frame_id"],
                        "model": model,
                        "lamp": side,
                        "residual_u_px": du,
                        "residual_v_px": dv,
                        **ctx,
                    }
                )
            ex, ey, ez = f["pos_err_m"]
            frames.append(
                {
                    "frame_id": f["frame_id"],
                    "model": model,
                    **ctx,
                    "pos_err_x_m": ex,
                    "pos_err_y_m": ey,
                    "pos_err_z_m": ez,
                    "pos_err_m": math.sqrt(ex * ex + ey * ey + ez * ez),
                }
            )
    chosen = {r["effect"] for r in result.get("chosen", [])}
    ranking = []
    for rank, r in enumerate(result["ranking"], 1):
        for p, value in (r["values"] or {"": math.nan}).items():
            ranking.append(
                {
                    "rank": rank,
                    "effect": r["effect"],
                    "chosen": r["effect"] in chosen,
                    "chi2_reduction": r["reduction"],
                    "delta_bic": r["delta_bic"],
                    "p_calibrated": r["p_calibrated"],
                    "p_is_lower_bound": bool(r.get("p_calibrated_is_lower_bound", False)),
                    "parameter": p,
                    "value": value,
                    "sigma": r["errors"].get(p, math.nan),
                    "flags": "; ".join(r["flags"]),
                }
            )
    ladder, strata = [], []
    for i, s in enumerate(result["ladder"]):
        ladder.append(
            {
                "step_index": i,
                "step": s["step"],
                "effects": ", ".join(e["name"] for e in s["effects"]) if s["effects"] else "",
                "pos_rms_m": s["pos_rms_m"],
                "centroid_rms_px": s["centroid_rms_px"],
                "chi2_dof": s["chi2_dof"],
            }
        )
        for key, v in s["strata_pos_rms_m"].items():
            cond, _, val = key.partition("=")
            strata.append(
                {
                    "step_index": i,
                    "step": s["step"],
                    "condition": cond,
                    "value": float(val),
                    "pos_rms_m": v,
                }
            )
    cols = [
        "rank",
        "effect",
        "chosen",
        "chi2_reduction",
        "delta_bic",
        "p_calibrated",
        "p_is_lower_bound",
        "parameter",
        "value",
        "sigma",
        "flags",
    ]
    return {
        "residuals": pd.DataFrame(residuals),
        "diagnose_frames": pd.DataFrame(frames),
        "ranking": pd.DataFrame(ranking, columns=cols),
        "ladder": pd.DataFrame(ladder),
        "ladder_strata": pd.DataFrame(strata),
    }


def write_diagnosis_tables(out: Path, result: dict) -> list[str]:
    return write_parquet(out, diagnosis_tables(result))
