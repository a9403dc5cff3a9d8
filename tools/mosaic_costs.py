"""What a colour mosaic costs in position error, declared and hidden, against the same frames
rendered on a grey sensor (docs/diagnosis-results.md, "What real cameras do to the pixels").

    .venv/bin/python tools/mosaic_costs.py [--root DIR] [--frames 4] [--no-diagnose]
        [--offset-only]

Renders (Mitsuba, in this process; skipped where DIR/NAME already holds a render) the small
preset's pixel-chain tracks (tests/test_pixel_chain.py's BASE, --frames frames per track) with
sensor noise on: clean, an RGGB mosaic declared in the header (color_filter_array, gains R 1,
G 0.1, B 0.03), the same mosaic hidden (imported as grey) and declared with the lamps at twice
the well (saturation, drained: R clipped, fitted on G and B; and bloomed along the columns).
Prints for each `v2v evaluate`'s compensated and continuous-time position RMS over usable
frames as a multiple of the clean one, and each one's mean error over its bound
(crb_frame_pos_m, crb_ct_pos_m); then diagnose's position RMS (diagnose.ladder) with the
mosaic declared (unclipped, drained, bloomed), hidden and ignored, and hidden with
color_filter_array fitted (diagnose.fit.fit_effect), on the frames usable read as grey and on
every frame read as the fit says (diagnose.data.load(..., pixels=...)). Last, a clock offset
of 5 ms hidden in the clipped declared mosaic and in a clean twin: diagnose's ranking's
verdict (the effects attributed, the fitted offset) and its position RMS before and after, the
clipped frames kept (saturated_fitted: the per-site fit, the clipped sites censored) against
dropped (as diagnose did before; --offset-only: this part alone).
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np

BASE = [
    "sweep.ego_speeds_mps=[10,30]",
    "sweep.target_speeds_mps=[0]",
    "sweep.gaps_m=[8,14]",
    "sweep.lateral_offsets_m=[0,1.0]",
    "camera.mount_height_m=1.2",
]
NOISE = {"name": "sensor_noise", "params": {}}
RENDERS = {
    "clean": [NOISE],
    "bayer_declared": [{"name": "color_filter_array", "params": {}}, NOISE],
    "bayer": [{"name": "color_filter_array", "params": {"declared": 0}}, NOISE],
    # the declared mosaic with the lamps at twice the well (R clipped; G at 0.2 of it is not)
    "bayer_clipped": [
        {"name": "color_filter_array", "params": {}},
        NOISE,
        {"name": "saturation", "params": {"well_level": 0.5, "bloom": 0}},
    ],
    # the same with the charge above the well bloomed along the column (row_share 0.1)
    "bayer_bloomed": [
        {"name": "color_filter_array", "params": {}},
        NOISE,
        {"name": "saturation", "params": {"well_level": 0.5, "bloom": 1}},
    ],
}
# A clock offset hidden in the declared clipped mosaic and in a clean twin: what diagnose's
# ranking finds with the clipped frames kept (saturated_fitted) against dropped.
OFFSET = {"name": "clock_offset", "params": {"offset_s": 0.005}}
OFFSET_RENDERS = {
    "clean_offset": [NOISE, OFFSET],
    "bayer_clipped_offset": RENDERS["bayer_clipped"] + [OFFSET],
}


def render(out: Path, sets, effects) -> Path:
    from render.dataset import render_dataset
    from scenes.config import apply_overrides, load_config
    from scenes.presets import preset

    if (out / "dataset.json").exists():
        return out
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cfg = load_config(
            apply_overrides(preset("small"), list(sets) + [f"effects={json.dumps(effects)}"])
        )
    if render_dataset(cfg, out, quiet=True).failed:
        raise SystemExit(f"{out}: frames failed to render")
    return out


def evaluate_errors(root: Path) -> dict:
    """RMS of the compensated and continuous-time position errors (m) over usable frames, each
    one's mean error / bound, and the usable count."""
    from estimate.evaluate import estimate_dataset
    from estimate.scoring import score_records
    from frames.dataset import open_dataset

    ds = open_dataset(root)
    records, _ = estimate_dataset(ds)
    score_records(records, ds)
    use = [r for r in records if r["usable"]]
    out = {
        "usable": f"{len(use)}/{len(records)}",
        "statuses": sorted({r["status"] for r in records}),
    }
    for key, crb in (("comp", "crb_frame_pos_m"), ("ct", "crb_ct_pos_m")):
        e = np.array([r[f"err_{key}_m"] for r in use], dtype=float)
        b = np.array([r[crb] for r in use], dtype=float)
        ok = np.isfinite(e)
        out[key] = float(np.sqrt(np.mean(e[ok] ** 2)))
        both = ok & np.isfinite(b) & (b > 0)
        out[f"{key}_over_bound"] = float(np.sqrt(np.mean((e[both] / b[both]) ** 2)))
        out[f"{key}_bound"] = float(np.sqrt(np.mean(b[both] ** 2)))
    return out


def diagnose_rms(root: Path, fit_cfa: bool = False, readmit: bool = False) -> tuple:
    """diagnose's position RMS (m) and its frame count: with color_filter_array fitted if
    fit_cfa, and with readmit every frame measured as that fit reads the pixels (the frames
    usable only under it in: diagnose.data.load's pixels)."""
    from diagnose.data import load
    from diagnose.fit import fit_effect, full_effect
    from diagnose.frame_model import frame_model
    from diagnose.ladder import ladder
    from diagnose.problem import Problem

    prob = Problem(load(root))
    effects = [full_effect(fit_effect(prob, "color_filter_array"))] if fit_cfa else []
    if readmit:
        pixels = frame_model(prob.obs, effects).pixels
        prob, effects = Problem(load(root, pixels=pixels)), []
    return ladder(prob, [], effects)[-1]["pos_rms_m"], prob.obs.n


def diagnose_verdict(root: Path, keep_saturated: bool = True) -> dict:
    """What `v2v diagnose --model paper` decides on the dataset (diagnose.subsample's ranking,
    diagnose.verdict; no report): the effects attributed, the fitted clock offset (s), the
    position RMS (m) of the model and after the chosen effects (diagnose.ladder), the frames
    used and those with clipped lamps fitted. keep_saturated False: the saturated_fitted
    frames left out (diagnose before issue 25's clipped-mosaic fit); None where no frame is
    left."""
    from diagnose.data import load
    from diagnose.ladder import ladder
    from diagnose.problem import Problem
    from diagnose.subsample import DEFAULT_SHARE, select_informed
    from diagnose.verdict import verdict

    obs = load(root)
    if not keep_saturated:
        unclipped = list(obs.frame_id[~obs.saturated])
        if not unclipped:
            refused = sum(why.startswith("saturated") for why in obs.dropped.values())
            return {
                "frames": 0,
                "why": f"every frame's lamps clip ({obs.n} fitted, {refused} refused): none left",
            }
        obs = load(root, frames=unclipped)
    prob = Problem(obs)
    sel = select_informed(prob, [], DEFAULT_SHARE, n_null=4)
    v = verdict(prob, sel, prob.evaluate([]), prob.evaluate(sel["final_effects"]))
    offset = [f.values.get("offset_s") for f in sel["chosen"] if f.name == "clock_offset"]
    steps = ladder(prob, [], sel["final_effects"])
    return {
        "frames": obs.n,
        "saturated_fitted": int(obs.saturated.sum()),
        "attributed": v["attributed"],
        "offset_s": offset[0] if offset else None,
        "model_m": steps[0]["pos_rms_m"],
        "after_m": steps[-1]["pos_rms_m"],
    }


def verdict_line(label: str, got: dict, clean_m: float) -> str:
    if not got["frames"]:
        return f"diagnose {label:38s} no diagnosis: {got['why']}"
    off = "no offset" if got["offset_s"] is None else f"offset {got['offset_s'] * 1e3:.3f} ms"
    return (
        f"diagnose {label:38s} {got['frames']} frames ({got['saturated_fitted']} "
        f"saturated_fitted): attributed {got['attributed']}, {off}; position "
        f"{got['model_m'] * 100:.2f} -> {got['after_m'] * 100:.2f} cm "
        f"({got['after_m'] / clean_m:.2f}x clean)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--root", type=Path, default=Path("/tmp/v2v-mosaic-costs"))
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--no-diagnose", action="store_true")
    ap.add_argument(
        "--offset-only",
        action="store_true",
        help="only the hidden clock offset on the clipped mosaic (diagnose kept / dropped)",
    )
    args = ap.parse_args()
    sets = BASE + [f"sweep.n_frames={args.frames}"]
    if not args.offset_only:
        rows(args, sets)
    if args.no_diagnose:
        return
    off = {
        n: render(args.root / f"{n}_{args.frames}", sets, fx) for n, fx in OFFSET_RENDERS.items()
    }
    clean = diagnose_verdict(off["clean_offset"])
    print(verdict_line("clean, clock offset 5 ms hidden", clean, clean["after_m"]))
    for label, keep in (("clipped RGGB, offset hidden, kept", True), ("the same, dropped", False)):
        got = diagnose_verdict(off["bayer_clipped_offset"], keep)
        print(verdict_line(label, got, clean["after_m"]))


def rows(args, sets) -> None:
    """The cost rows: evaluate on every render, diagnose's position RMS on the Bayer ones."""
    roots = {n: render(args.root / f"{n}_{args.frames}", sets, fx) for n, fx in RENDERS.items()}
    ev = {n: evaluate_errors(r) for n, r in roots.items()}
    c = ev["clean"]
    for n, e in ev.items():
        print(
            f"evaluate {n:15s} usable {e['usable']}: compensated {e['comp'] * 100:.2f} cm "
            f"({e['comp'] / c['comp']:.2f}x clean, error/bound {e['comp_over_bound']:.2f}); "
            f"continuous-time {e['ct'] * 100:.2f} cm ({e['ct'] / c['ct']:.2f}x, "
            f"error/bound {e['ct_over_bound']:.2f}); bound {e['comp_bound'] / c['comp_bound']:.2f}x"
            f" / {e['ct_bound'] / c['ct_bound']:.2f}x clean's; {','.join(e['statuses'])}"
        )
    if args.no_diagnose:
        return
    clean, n_clean = diagnose_rms(roots["clean"])
    for label, root, fit, readmit in (
        ("declared", roots["bayer_declared"], False, False),
        ("hidden, ignored", roots["bayer"], False, False),
        ("hidden, color_filter_array fitted", roots["bayer"], True, False),
        ("hidden, fitted, frames read as it says", roots["bayer"], True, True),
        ("declared, 2x the well, drained", roots["bayer_clipped"], False, False),
        ("declared, 2x the well, bloomed", roots["bayer_bloomed"], False, False),
    ):
        rms, n = diagnose_rms(root, fit, readmit)
        print(
            f"diagnose {label:38s} {rms * 100:.2f} cm ({rms / clean:.2f}x clean; {n} frames, "
            f"clean {n_clean})"
        )


if __name__ == "__main__":
    main()
