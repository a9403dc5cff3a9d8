"""Rolling- vs global-shutter render time of a 3600 x 2400 frame, cold and warm (``v2v bench``).

A third, reference run is the naive band loop (render/naive_bands.py) that the rolling_shutter
sensor replaces. Cold = a fresh process with an empty Dr.Jit kernel cache (HOME pointed at an
empty folder, as Dr.Jit keeps its cache in ~/.drjit); warm = the least of three fresh processes
reusing the cache the cold run filled; side by side = both schemes in one process, the same
next frame rendered alternately (process-to-process drift left out). Each run renders the same
frame (paper preset, closing at 30 m/s) with the same samples per pixel; the time is for the
frame alone (scene load and the first render, which compiles or loads the kernels), after
imports. Ratios are taken within one bench run, as machines are noisy.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

from render.dataset import render_dataset
from render.dataset_renderer import DatasetRenderer
from render.naive_bands import render_naive
from scenes.config import apply_overrides, load_config
from scenes.presets import preset
from scenes.track import frame_schedule

MODES = {
    "global": ['shutter.mode="global"'],
    "rolling": ["shutter.band_rows=1"],
    # reference only: Mitsuba's perspective sensor, one film crop per 8-row band
    "naive-8-row-bands": ["shutter.band_rows=8"],
}
NAIVE_BAND_ROWS = 8
BASE = ["sweep.ego_speeds_mps=[30]", "sweep.target_speeds_mps=[0]", "sweep.n_frames=2"]


def _bench_config(mode: str):
    """The bench's frame for one scheme: (config, frame schedule)."""
    warnings.simplefilter("ignore")  # the paper preset's readout overrun, warned at every load
    cfg = load_config(apply_overrides(preset("paper"), BASE + MODES[mode]))
    return cfg, frame_schedule(cfg)


def _worker(mode: str) -> dict:
    cfg, frames = _bench_config(mode)
    if mode.startswith("naive"):
        dr = DatasetRenderer(cfg, [])
        plan = dr._plan(frames[0])
        t0 = time.perf_counter()
        render_naive(cfg, plan, NAIVE_BAND_ROWS, cfg.render.spp_background)
        first = time.perf_counter() - t0
        t1 = time.perf_counter()
        render_naive(cfg, plan, NAIVE_BAND_ROWS, cfg.render.spp_background)
        return {
            "mode": mode,
            "first_frame_s": first,
            "next_frame_s": time.perf_counter() - t1,
            "variant": "llvm/cuda (as chosen)",
            "spp": cfg.render.spp_background,
            "spp_background": cfg.render.spp_background,
        }
    t0 = time.perf_counter()
    dr = DatasetRenderer(cfg, [])
    plan0 = dr._plan(frames[0])
    dr.renderer.render(plan0)
    first = time.perf_counter() - t0
    second = float("inf")
    for _ in range(3):  # the least of three: the machine's noise only ever adds time
        t1 = time.perf_counter()
        dr.renderer.render(dr._plan(frames[1]))
        second = min(second, time.perf_counter() - t1)
    return {
        "mode": mode,
        "first_frame_s": first,
        "next_frame_s": second,
        "variant": dr.renderer.variant,
        "spp": cfg.render.spp,
        "spp_background": cfg.render.spp_background,
    }


def _side_by_side(n: int = 4) -> dict:
    """Global and rolling renderers in one process, the same next frame rendered alternately
    (G R R G, n times): what separate processes run one after another on a noisy 2-core machine
    cannot show, the two schemes' own cost on equal terms (s; least and median of 2n each)."""
    setups = {}
    for mode in ("global", "rolling"):
        cfg, frames = _bench_config(mode)
        dr = DatasetRenderer(cfg, [])
        dr.renderer.render(dr._plan(frames[0]))  # compile / load the kernels
        setups[mode] = (dr, dr._plan(frames[1]))
    times = {"global": [], "rolling": []}
    for _ in range(n):
        for mode in ("global", "rolling", "rolling", "global"):
            dr, plan = setups[mode]
            t0 = time.perf_counter()
            dr.renderer.render(plan)
            times[mode].append(time.perf_counter() - t0)
    least = {m: min(v) for m, v in times.items()}
    median = {m: float(sorted(v)[len(v) // 2]) for m, v in times.items()}
    return {
        "times_s": times,
        "least_s": least,
        "median_s": median,
        "ratio_least": least["rolling"] / least["global"],
        "ratio_median": median["rolling"] / median["global"],
    }


def _run(mode: str, home: Path) -> dict:
    env = dict(os.environ, HOME=str(home))
    r = subprocess.run(
        [sys.executable, "-m", "bench.rendering", "--worker", mode],
        capture_output=True,
        text=True,
        env=env,
        cwd=Path(__file__).resolve().parents[1],
    )
    if r.returncode != 0:
        raise RuntimeError(f"bench worker {mode} failed:\n{r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _bench_estimation() -> dict:
    """Render one full-resolution frame (paper preset, closing at 30 m/s) and time reading it
    against reading + detecting + solving it (bench.estimation)."""
    warnings.simplefilter("ignore")
    from .estimation import bench_estimate  # OpenCV: loaded for this part only

    with tempfile.TemporaryDirectory() as d:
        cfg = load_config(apply_overrides(preset("paper"), BASE[:2] + ["sweep.n_frames=1"]))
        render_dataset(cfg, Path(d) / "ds", quiet=True)
        return bench_estimate(Path(d) / "ds" / "frames" / "t000_f00000.exr")


def run_render_bench() -> dict:
    out = {"render": {}}
    for mode in MODES:
        with tempfile.TemporaryDirectory() as home:
            cold = _run(mode, Path(home))
            # Warm: the least of three fresh processes on the same cache (noise only adds time;
            # one warm run varied by +-30 % on 2 cores). The cold run cannot be repeated.
            warm = min((_run(mode, Path(home)) for _ in range(3)), key=lambda w: w["first_frame_s"])
        out["render"][mode] = {
            "cold_s": cold["first_frame_s"],
            "warm_s": warm["first_frame_s"],
            "in_process_next_frame_s": warm["next_frame_s"],
            "variant": cold["variant"],
        }
    g, r = out["render"]["global"], out["render"]["rolling"]
    n = out["render"]["naive-8-row-bands"]
    out["render"]["ratio_naive_over_global"] = {
        "cold": n["cold_s"] / g["cold_s"],
        "warm": n["warm_s"] / g["warm_s"],
    }
    out["render"]["ratio_rolling_over_global"] = {
        "cold": r["cold_s"] / g["cold_s"],
        "warm": r["warm_s"] / g["warm_s"],
        "next_frame": r["in_process_next_frame_s"] / g["in_process_next_frame_s"],
    }
    out["render"]["side_by_side"] = _side_by_side()
    out["estimate"] = _bench_estimation()
    return out


def main(argv=None) -> int:
    """Worker entry point: one scheme's timing in a fresh process, as JSON on stdout."""
    p = argparse.ArgumentParser(prog="python -m bench.rendering")
    p.add_argument("--worker", choices=list(MODES), required=True)
    print(json.dumps(_worker(p.parse_args(argv).worker)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
