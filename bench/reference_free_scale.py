"""diagnose without a reference at the scale of real recordings: what the fitted trajectories
cost against frames.

    .venv/bin/python -m bench.reference_free_scale [--frames 96,960,9600] [--out FILE]

The reference-free stages of `v2v diagnose` (diagnose.reference_free): the problem (the start
fit of every track's trajectory and the camera height, and the nuisance Jacobian in per-track
blocks), the observability table of every candidate effect, and one profiled evaluation (the
ranking's unit of work). The frames are bench.diagnose_scale's recording (16 tracks of 6 frames,
360 x 240, rendered once) replicated as there, then loaded as if it had no reference (truth.json
removed from a copy): the trajectories are fitted. Noise floors: the constants (diagnose.noise.
Noise()), so that the stages timed are the reference-free ones. The fitted exponent is the
least-squares slope of log seconds against log frames; each size runs in a forked child (its
own peak memory).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import multiprocessing
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from frames.atomic import write_text_atomic

from .diagnose_scale import bench_dataset, exponent, replicate
from .scale import _reset_peak_rss, _worker_peak_rss_bytes

FRAMES = (96, 960, 9600)
EVALUATIONS = 3  # profiled evaluations timed per size (their mean is reported)


def without_reference(ds: Path) -> Path:
    """A copy of dataset `ds` beside it with truth.json and truth.csv left out (made once)."""
    out = ds.with_name(ds.name + "_no_reference")
    if not (out / "dataset.json").is_file():
        tmp = out.with_name(out.name + ".partial")
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(ds, tmp, ignore=shutil.ignore_patterns("truth.json", "truth.csv"))
        shutil.rmtree(out, ignore_errors=True)
        tmp.rename(out)
    return out


def replicated_without_reference(ref_obs, free_obs, frames: int):
    """free_obs (loaded without a reference) with the per-frame measurements of ref_obs
    replicated to `frames` frames (bench.diagnose_scale.replicate: its tracks repeated later,
    jittered at their sigma); no trajectories: diagnose.reference_free fits them."""
    from diagnose.data import subset

    rep = replicate(ref_obs, -(-frames // ref_obs.n))
    out = copy.copy(free_obs)
    for f in dataclasses.fields(free_obs):
        v = getattr(free_obs, f.name)
        per_frame = isinstance(v, np.ndarray) and v.shape[:1] == (free_obs.n,)
        if per_frame and f.name not in ("lamp_offsets", "R_true"):
            setattr(out, f.name, getattr(rep, f.name))
    out.rows, out.tracks, out.nuisance = rep.rows, [], None
    return subset(out, np.arange(frames)) if out.n > frames else out


def stages(obs) -> dict:
    """Seconds (wall and CPU) of the reference-free stages on obs (module docstring)."""
    from diagnose import reference_free as RF
    from diagnose.noise import Noise
    from diagnose.select import candidates
    from effects.loading import load_library

    reg = load_library()
    names = [n for n in candidates([]) if not reg[n].remeasures_frames]  # (no frame files)
    t0, c0 = time.perf_counter(), time.process_time()
    prob = RF.Problem(obs, Noise())
    t1, c1 = time.perf_counter(), time.process_time()
    rows = RF.observability(prob, names)
    t2, c2 = time.perf_counter(), time.process_time()
    for _ in range(EVALUATIONS):
        ev = prob.evaluate([])
    t3, c3 = time.perf_counter(), time.process_time()
    return {
        "frames": int(obs.n),
        "tracks": int(len(prob.nu.t0_s)),
        "problem_s": t1 - t0,
        "problem_cpu_s": c1 - c0,
        "observability_s": t2 - t1,
        "observability_cpu_s": c2 - c1,
        "evaluation_s": (t3 - t2) / EVALUATIONS,
        "evaluation_cpu_s": (c3 - c2) / EVALUATIONS,
        "seconds": t3 - t0,
        "cpu_s": c3 - c0,
        "ms_per_frame": 1e3 * (t3 - t0) / obs.n,
        "chi2_dof": ev["chi2"] / len(ev["r"]),
        "not_observable": RF.unobservable_effects(rows),
    }


def _child(ref_obs, free_obs, frames: int, conn) -> None:
    try:
        _reset_peak_rss()
        res = stages(replicated_without_reference(ref_obs, free_obs, frames))
        res["peak_rss_bytes"] = _worker_peak_rss_bytes()
        conn.send(res)
    except Exception as e:  # (reported by the parent, with its type)
        conn.send({"error": f"{type(e).__name__}: {e}"})
    finally:
        conn.close()


def measure(ref_obs, free_obs, frames: int) -> dict:
    ctx = multiprocessing.get_context("fork")
    a, b = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_child, args=(ref_obs, free_obs, frames, b))
    p.start()
    b.close()
    res = a.recv()
    p.join()
    if "error" in res:
        raise RuntimeError(f"reference-free stages on {frames} frames failed: {res['error']}")
    return res


def reference_free_scale(frames=FRAMES, dataset: Path | None = None) -> dict:
    from diagnose.data import load

    ds = Path(dataset or bench_dataset())
    ref_obs, free_obs = load(ds), load(without_reference(ds), without_reference=True)
    runs = [measure(ref_obs, free_obs, n) for n in frames]
    n = [r["frames"] for r in runs]
    return {
        "dataset": str(ds),
        "runs": runs,
        "exponent": exponent(n, [r["seconds"] for r in runs]) if len(runs) > 1 else None,
        "exponent_cpu": exponent(n, [r["cpu_s"] for r in runs]) if len(runs) > 1 else None,
    }


def summary_lines(res: dict) -> list[str]:
    lines = [
        f"  {'frames':>7s} {'tracks':>6s} {'problem s':>9s} {'observ. s':>9s} {'eval. s':>8s} "
        f"{'CPU s':>7s} {'ms/frame':>8s} {'peak GiB':>8s}"
    ]
    for r in res["runs"]:
        lines.append(
            f"  {r['frames']:7d} {r['tracks']:6d} {r['problem_s']:9.2f} "
            f"{r['observability_s']:9.2f} {r['evaluation_s']:8.3f} {r['cpu_s']:7.1f} "
            f"{r['ms_per_frame']:8.2f} {r['peak_rss_bytes'] / 2**30:8.2f}"
        )
    if res["exponent"] is not None:
        lines.append(f"  exponent {res['exponent']:.3f} (CPU time: {res['exponent_cpu']:.3f})")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m bench.reference_free_scale", description=__doc__.split("\n")[0]
    )
    p.add_argument("--frames", default=",".join(map(str, FRAMES)))
    p.add_argument("--out", type=Path, default=Path("bench/out/reference_free_scale.json"))
    a = p.parse_args(argv)
    res = reference_free_scale([int(x) for x in a.frames.split(",")])
    write_text_atomic(a.out, json.dumps(res, indent=1, default=float) + "\n")
    print("diagnose without a reference against frames (replicated observations):")
    print("\n".join(summary_lines(res)))
    print(f"written: {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
