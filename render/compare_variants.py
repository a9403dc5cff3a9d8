"""``v2v compare-variants``: render the same frames with two Mitsuba variants and compare.

  v2v compare-variants [--variants cuda,llvm] [--preset paper] [--frames 4] [--out DIR]
      [--tolerance-px 0.01] [--set KEY=VALUE ...] [--reference OLD/compare_variants.json]

Each variant renders in its own process (Mitsuba holds one variant's plugins per process) the
first frames of the sweep's fastest closing track, from the same config and seeds. Compared:
both lamps' centroids (intensity-weighted over each lamp's pixels, numpy only), in pixels; and
the seconds per frame after the first (kernels compiled). Writes OUT/compare_variants.json.
Needs only mitsuba, drjit and numpy (no OpenCV, no OpenEXR): on a GPU machine that is all that
has to travel. --reference takes the results of an earlier run (same preset, overrides and
frame count) as the first variants: a GPU machine without LLVM compares its CUDA frames with
LLVM frames rendered here (docs/gpu.md). Exit status: 0 centroids agree within the tolerance, 1 they do not, 2 a
variant could not run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from frames.atomic import write_text_atomic
from scenes.config import ConfigError, apply_overrides, load_config
from scenes.presets import preset
from scenes.track import frame_schedule

from .dataset_renderer import DatasetRenderer


def lamp_centroids(signal: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """[[u, v], [u, v]] px (image origin at the top-left pixel corner) of the left and right
    lamps: R-weighted centroids of the pixels any lamp sample hit, split at the mean column."""
    vv, uu = np.nonzero(mask > 0)
    if uu.size == 0:
        return np.full((2, 2), np.nan)
    split = uu.mean()
    out = []
    for side in (uu < split, uu >= split):
        w = signal[vv[side], uu[side]].astype(np.float64)
        out.append([(w * (uu[side] + 0.5)).sum() / w.sum(), (w * (vv[side] + 0.5)).sum() / w.sum()])
    return np.asarray(out)


def _frames(cfg, n):
    """The first n frames of the track with the largest closing speed."""
    tracks = cfg.expanded_tracks()
    rel = [t.ego.speed_mps - t.target.speed_mps for t in tracks]
    best = int(np.argmax(rel))
    return [f for f in frame_schedule(cfg) if f.track == best][:n]


def worker(variant: str, cfg_dict: dict, n: int) -> dict:
    """Render n frames with one variant (this process); centroids and timings."""
    cfg = load_config({**cfg_dict, "render": {**cfg_dict["render"], "variant": variant}})
    r = DatasetRenderer(cfg, [])
    out = {"variant": None, "frames": [], "seconds": []}
    for f in _frames(cfg, n):
        t0 = time.perf_counter()
        _, rgb, mask, info = r.render_radiance(f)
        out["seconds"].append(time.perf_counter() - t0)
        out["variant"] = info["variant"]
        out["frames"].append(
            {"frame_id": f.frame_id, "centroids_px": lamp_centroids(rgb[..., 0], mask).tolist()}
        )
    return out


def compare(results: list[dict], tolerance_px: float) -> dict:
    ref = results[0]
    rows = []
    for other in results[1:]:
        a = np.array([f["centroids_px"] for f in ref["frames"]])
        b = np.array([f["centroids_px"] for f in other["frames"]])
        rows.append(
            {
                "variants": [ref["variant"], other["variant"]],
                "max_centroid_diff_px": float(np.nanmax(np.abs(a - b))),
                "agree": bool(np.nanmax(np.abs(a - b)) <= tolerance_px),
            }
        )
    timing = {
        r["variant"]: {
            "first_frame_s": r["seconds"][0],
            "next_frame_s": float(np.mean(r["seconds"][1:])) if len(r["seconds"]) > 1 else None,
        }
        for r in results
    }
    return {"tolerance_px": tolerance_px, "pairs": rows, "timing": timing}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="v2v compare-variants",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--variants", default="cuda,llvm", help="comma-separated: cuda, llvm, scalar")
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--tolerance-px", type=float, default=0.01)
    ap.add_argument("--out", default="bench/out")
    ap.add_argument("--reference", default=None, help="compare_variants.json of an earlier run")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--worker-json", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    try:
        cfg = load_config(apply_overrides(preset(a.preset), a.set))
    except (KeyError, ConfigError) as e:
        print(f"v2v compare-variants: {e}", file=sys.stderr)
        return 2
    cfg_dict = cfg.to_dict()
    if a.worker:
        Path(a.worker_json).write_text(json.dumps(worker(a.worker, cfg_dict, a.frames)))
        return 0
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    if a.reference:
        try:
            ref = json.loads(Path(a.reference).read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            print(f"v2v compare-variants: {a.reference}: not readable ({e})", file=sys.stderr)
            return 2
        mine = {"preset": a.preset, "overrides": a.set, "frames": a.frames}
        theirs = {
            "preset": ref.get("preset"),
            "overrides": ref.get("overrides"),
            "frames": len(ref.get("results", [{}])[0].get("frames", [])),
        }
        if mine != theirs:
            print(
                f"v2v compare-variants: {a.reference} was made with {theirs}, this run is {mine}",
                file=sys.stderr,
            )
            return 2
        results += ref["results"]
    for v in a.variants.split(","):
        part = out / f".compare_variants_{v}.json"
        cmd = [
            sys.executable,
            "-m",
            "render.compare_variants",
            "--worker",
            v,
            "--worker-json",
            str(part),
            "--preset",
            a.preset,
            "--frames",
            str(a.frames),
        ] + sum((["--set", s] for s in a.set), [])
        p = subprocess.run(
            cmd,
            capture_output=True,
            text=True,
            cwd=Path(__file__).resolve().parent.parent,
            env={**os.environ, "PYTHONWARNINGS": "ignore"},
        )
        if p.returncode != 0 or not part.exists():
            print(
                f"v2v compare-variants: variant {v!r} failed:\n{(p.stdout + p.stderr)[-2000:]}",
                file=sys.stderr,
            )
            return 2
        results.append(json.loads(part.read_text()))
        part.unlink()
    rep = {
        **compare(results, a.tolerance_px),
        "preset": a.preset,
        "overrides": a.set,
        "results": results,
    }
    write_text_atomic(out / "compare_variants.json", json.dumps(rep, indent=1) + "\n")
    for pair in rep["pairs"]:
        print(
            f"{pair['variants'][0]} vs {pair['variants'][1]}: max centroid difference "
            f"{pair['max_centroid_diff_px']:.2e} px ({'within' if pair['agree'] else 'OUTSIDE'} "
            f"{a.tolerance_px} px)"
        )
    for v, t in rep["timing"].items():
        nxt = (
            f"{t['next_frame_s']:.3f} s ({1 / t['next_frame_s']:.2f} frames/s)"
            if t["next_frame_s"]
            else "-"
        )
        print(f"{v}: first frame {t['first_frame_s']:.2f} s, next frames {nxt}")
    print(f"written: {out / 'compare_variants.json'}")
    return 0 if all(p["agree"] for p in rep["pairs"]) else 1


if __name__ == "__main__":
    sys.exit(main())
