"""``v2v bench``: render timing (rolling vs global shutter, cold and warm), the write path
(a dataset frame end to end over the render alone), estimation on one frame, evaluate's rate
and diagnose's wall times on the 54-frame default dataset, and the paper sweep's scale here and
on a 2-worker Dask cluster (extrapolated from a few frames); all at 3600 x 2400; `v2v import`
frames/s per source kind at 1200 x 800 beside the sensor's 36 fps (bench/importing.py); and
diagnose's seconds and peak memory against frames (replicated observations at 360 x 240,
bench.diagnose_scale); written to bench/out/bench.json. Ratios are taken within one run, as
machines are noisy."""

from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
from pathlib import Path

from frames.atomic import write_text_atomic


PARTS = ("render", "write", "evaluate", "diagnose", "scale", "import", "diagnose_scale")
# The top-level keys of bench.json each part writes.
PART_KEYS = {
    "render": ("render", "estimate"),
    "write": ("write", "end_to_end_over_render"),
    "evaluate": ("evaluate",),
    "diagnose": ("diagnose",),
    "scale": ("scale",),
    "import": ("import",),
    "diagnose_scale": ("diagnose_scale",),
}
# Frames the diagnose_scale part diagnoses (replicated observations at 360 x 240).
DIAGNOSE_SCALE_FRAMES = (96, 480)
# Frames of the paper sweep the scale part renders (here and on a 2-worker Dask cluster).
SCALE_FRAMES = 6


def run_bench(parts=PARTS) -> dict:
    # Each part's module (the renderer, the estimators, diagnose) only when that part runs, so
    # that `v2v bench --help` is instant.
    out = {"machine": {"cpus": os.cpu_count()}}
    if "render" in parts:
        from .rendering import run_render_bench

        out.update(run_render_bench())
    if "write" in parts:
        from .pipeline import bench_write_path

        out["write"] = bench_write_path()
        out["end_to_end_over_render"] = out["write"]["end_to_end_over_render"]
    if "evaluate" in parts:
        from .pipeline import bench_evaluate

        out["evaluate"] = bench_evaluate()
    if "diagnose" in parts:
        from .pipeline import bench_diagnose

        out["diagnose"] = bench_diagnose()
    if "scale" in parts:
        # The paper sweep (5 292 frames) takes hours: its wall time is extrapolated from
        # SCALE_FRAMES frames spread over it, and says so.
        from .scale import scale

        out["scale"] = scale("paper-sweep", SCALE_FRAMES)
    if "import" in parts:
        from .importing import bench_import

        out["import"] = bench_import()
    if "diagnose_scale" in parts:
        # diagnose against frames (replicated observations, bench.diagnose_scale): 96 and 480
        # frames here (~2 min), so that `make bench` stays minutes long; the 96 / 960 /
        # 9 600 with the Dask comparison at 960 is `python -m bench.diagnose_scale` (~1.5 h).
        from .diagnose_scale import diagnose_scale

        out["diagnose_scale"] = diagnose_scale(frames=DIAGNOSE_SCALE_FRAMES, dask_frames=96)
    return out


def _print(res: dict) -> None:
    if "render" in res:
        from .rendering import MODES

        rr = res["render"]
        print("render, 3600 x 2400, paper preset, one frame (s):")
        print(f"  {'':10s} {'cold':>8s} {'warm':>8s} {'next frame':>11s}")
        for m in MODES:
            print(
                f"  {m:10s} {rr[m]['cold_s']:8.2f} {rr[m]['warm_s']:8.2f} "
                f"{rr[m]['in_process_next_frame_s']:11.2f}"
            )
        q = rr["ratio_rolling_over_global"]
        print(
            f"  rolling / global: cold {q['cold']:.2f}x, warm {q['warm']:.2f}x, "
            f"next frame {q['next_frame']:.2f}x  (goal <= 1.2x)"
        )
        q = rr["side_by_side"]
        n_each = len(q["times_s"]["global"])
        print(
            f"  side by side in one process (next frame, alternating, {n_each} each): "
            f"rolling / global {q['ratio_least']:.2f}x least, {q['ratio_median']:.2f}x median"
        )
        q = rr["ratio_naive_over_global"]
        print(
            f"  naive 8-row band loop (spp_background everywhere) / global: cold {q['cold']:.2f}x, "
            f"warm {q['warm']:.2f}x"
        )
        e = res["estimate"]
        print("estimate, one 3600 x 2400 frame:")
        print(
            f"  read EXR {e['read_s']:.3f} s, detect + solve {e['estimate_s']:.3f} s: "
            f"estimate / read {e['ratio_estimate_to_read']:.2f}x (goal <= 1.5x), "
            f"read + estimate / read {e['ratio_total_to_read']:.2f}x"
        )
        print(
            f"  2 workers: {e['fps_workers']:.1f} frames/s read + estimated "
            f"({e['realtime_ratio']:.2f}x the 36 fps sensor); detect + solve alone "
            f"{e['fps_estimate_only_workers']:.1f} frames/s ({e['realtime_ratio_estimate_only']:.2f}x)"
        )
    if "write" in res:
        w = res["write"]
        s = w["one_frame_sequential"]
        print("dataset frame, 3600 x 2400 (render + convert + EXR + checksum, writer thread):")
        print(
            f"  render alone {w['render_alone_median_s']:.2f} s/frame, end to end "
            f"{w['end_to_end_median_s']:.2f} s/frame: end_to_end_over_render "
            f"{w['end_to_end_over_render']:.2f}x (goal <= 1.2x); CPU time "
            f"{w['cpu_end_to_end_over_render']:.2f}x"
        )
        print(
            f"  one frame sequentially: render + convert {s['render_and_convert_s']:.2f} s, "
            f"write + checksum {s['write_and_checksum_s']:.2f} s, {s['file_bytes'] / 1e6:.2f} MB"
        )
    if "evaluate" in res:
        v = res["evaluate"]
        print(
            f"evaluate, {v['frames']} frames of 3600 x 2400: {v['marginal_frames_per_s']:.1f} "
            f"frames/s marginal, decoding included ({v['realtime_ratio']:.2f}x the 36 fps "
            f"sensor, goal >= 1x); {v['evaluate_wall_s']:.1f} s in all"
        )
        if v.get("dataset_render_wall_s"):
            print(
                f"  (rendering that dataset: {v['dataset_render_wall_s']:.1f} s, "
                f"{v['dataset_render_s_per_frame']:.2f} s/frame)"
            )
    if "diagnose" in res:
        g = res["diagnose"]
        print(
            f"diagnose, same dataset: first reading and measuring {g['first_measurement_s']:.1f} s; then "
            f"--add {g['add']} (no ranking) {g['ladder_given_values_s']:.1f} s "
            f"(goal <= {g['goal_ladder_s']:.0f} s); full ranking {g['full_ranking_s']:.1f} s "
            f"(goal <= {g['goal_full_ranking_s']:.0f} s) in {g['workers']} worker processes, "
            f"{g['full_ranking_one_worker_s']:.1f} s in one ({g['ranking_speedup_of_workers']:.2f}x)"
        )
    if "scale" in res:
        from .scale import summary_lines

        print(
            f"scale, the {res['scale']['preset']} preset ({res['scale']['frames_in_preset']} frames), "
            f"wall time extrapolated:"
        )
        print("\n".join(summary_lines(res["scale"])))
    if "import" in res:
        from .importing import summary_lines as import_lines

        print("import (v2v import), frames/s per source kind at 1200 x 800:")
        print("\n".join(import_lines(res["import"])))
    if "diagnose_scale" in res:
        from .diagnose_scale import summary_lines as diagnose_scale_lines

        print("diagnose against frames (replicated observations):")
        print("\n".join(diagnose_scale_lines(res["diagnose_scale"])))


def _commit() -> str | None:
    try:
        r = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            cwd=Path(__file__).resolve().parent,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return r.stdout.strip() or None


def merged(previous: dict | None, res: dict, parts, run: dict) -> dict:
    """bench.json after a run of `parts`: those parts' keys from res, every other part's kept
    from previous (a `--only` run does not erase what it did not measure), and under
    "measured" each part's run (UTC start, commit, the parts run together), so a reader
    compares only figures from one run."""
    out = dict(previous or {})
    for part in parts:
        for k in PART_KEYS[part]:
            out.pop(k, None)
    out.update(res)
    measured = {
        p: r for p, r in (out.get("measured") or {}).items() if p in PART_KEYS and p not in parts
    }
    measured.update({p: {**run, "parts_in_that_run": list(parts)} for p in parts})
    out["measured"] = {p: measured[p] for p in PARTS if p in measured}
    return out


def _previous(path: Path) -> dict | None:
    try:
        prev = json.loads(path.read_text())
    except (OSError, ValueError):
        return None  # none yet, or unreadable: this run's parts only
    return prev if isinstance(prev, dict) else None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="v2v bench", description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=Path("bench/out/bench.json"))
    p.add_argument(
        "--only",
        choices=PARTS,
        action="append",
        help="run only these parts (repeatable; default: all); the other parts' "
        "figures already in --out are kept, marked with their own run",
    )
    args = p.parse_args(argv)
    parts = tuple(p for p in PARTS if p in args.only) if args.only else PARTS
    run = {
        "utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "commit": _commit(),
    }
    res = run_bench(parts)
    write_text_atomic(
        args.out, json.dumps(merged(_previous(args.out), res, parts, run), indent=1) + "\n"
    )
    _print(res)
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
