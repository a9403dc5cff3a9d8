"""How often led_pwm's search comes out "significant" on structured leftovers no library effect
explains, calibrated on white-noise runs only (before) and also on the recording without its own
fit (after: diagnose.leftover_null); and whether true flicker is still found (issue 27, item 6:
the table in docs/diagnose.md, "The flicker search calibrated on the recording's own leftover").

    .venv/bin/python tools/flicker_false_alarms.py [--cases mosaic,srgb,...] [--out DIR]
        [--null-runs 2] [--json OUT]

Renders (Mitsuba, in this process; the small preset, 360 x 240) tests/test_diagnose_honest.py's
16 frames (8 tracks of 2) with each case's hidden effects, then ranks led_pwm alone on the model
(diagnose.select.rank; "+blur" cases: on top of what the selection chooses among optical_blur
and sensor_noise) and prints its frequency, duty, chi^2 reduction, the leftover null's (in its
own chi^2/dof), and p before / after with significance. Renders are kept in --out (reused).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOISE = {"name": "sensor_noise", "params": {}}


def _vibration(hz: float) -> list:
    return [{"name": "camera_vibration", "params": {"amplitude_deg": 0.05, "freq_hz": hz}}, NOISE]


def _pwm(hz: float, duty: float) -> list:
    return [{"name": "led_pwm", "params": {"freq_hz": hz, "duty": duty, "phase_cycles": 0.3}}]


# name -> (extra config overrides, hidden effects, whether led_pwm is really there)
MOSAIC = [{"name": "color_filter_array", "params": {"declared": 0}}, NOISE]
SRGB = [NOISE, {"name": "pixel_response", "params": {"declared": 0}}]
CASES = {
    "mosaic": ([], MOSAIC, False),
    "mosaic_seed1": (["render.seed=1"], MOSAIC, False),
    "srgb+blur": ([], SRGB, False),
    "srgb_seed1+blur": (["render.seed=1"], SRGB, False),
    "vibration_8hz": ([], _vibration(8.0), False),
    "vibration_22hz": ([], _vibration(22.0), False),
    "vibration_40hz": ([], _vibration(40.0), False),
    "noise_only": ([], [NOISE], False),
    "flicker_400hz": ([], _pwm(400.0, 0.5), True),
}


def measure(prob, along_names, n_null: int) -> dict:
    """led_pwm ranked on prob (beside the effects chosen among along_names): before / after."""
    from diagnose.select import rank, select
    from diagnose.significance import calibrate, significant

    along = select(prob, [], n_null=1, names=along_names)["chosen"] if along_names else []
    fr = rank(prob, [], n_null=n_null, names=["led_pwm"], workers=1, along=along)[0]
    before = copy.copy(fr)
    before.structured_null_dchi2 = []
    calibrate(before, fr.null_dchi2, [])
    return {
        "along": [f.name for f in along],
        "freq_hz": fr.values["freq_hz"],
        "duty": fr.values["duty"],
        "delta_chi2": fr.dchi2,
        "white_null_delta_chi2": fr.null_dchi2,
        "leftover_null_delta_chi2": fr.structured_null_dchi2,
        "p_before": before.p_cal,
        "significant_before": bool(significant(before)),
        "p_after": fr.p_cal,
        "significant_after": bool(significant(fr)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="flicker_false_alarms", description=__doc__)
    ap.add_argument(
        "--cases", default=",".join(CASES), help="comma-separated, of " + ", ".join(CASES)
    )
    ap.add_argument("--out", default="results/flicker_false_alarms", help="renders kept here")
    ap.add_argument("--null-runs", type=int, default=2)
    ap.add_argument("--json", default=None, help="write the rows here too")
    a = ap.parse_args(argv)
    names = [c for c in a.cases.split(",") if c]
    bad = [c for c in names if c not in CASES]
    if bad:
        ap.error(f"--cases: unknown {bad}; expected some of {list(CASES)}")
    sys.path.insert(0, str(ROOT / "tests"))
    from _datasets import render_small
    from diagnose.data import load
    from diagnose.problem import Problem
    from test_diagnose_honest import BASE

    rows = {}
    for name in names:
        sets, hidden, real = CASES[name]
        ds = Path(a.out) / name.split("+")[0]
        if not (ds / "dataset.json").exists():
            render_small(ds, BASE + sets, hidden)
        along = ["optical_blur", "sensor_noise"] if name.endswith("+blur") else []
        rows[name] = {"flicker_hidden": real, **measure(Problem(load(ds)), along, a.null_runs)}
        r = rows[name]
        print(
            f"{name:18s} {r['freq_hz']:8.1f} Hz duty {r['duty']:.2f} dchi2 {r['delta_chi2']:9.1f} "
            f"leftover null {r['leftover_null_delta_chi2']} p {r['p_before']:.2g} -> "
            f"{r['p_after']:.2g} significant {r['significant_before']} -> {r['significant_after']}",
            flush=True,
        )
    false = [r for r in rows.values() if not r["flicker_hidden"]]
    for when in ("before", "after"):
        hits = sum(r[f"significant_{when}"] for r in false)
        print(f"false alarms {when}: {hits} of {len(false)}")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
