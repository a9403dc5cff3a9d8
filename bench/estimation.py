"""Timing of the estimation stage on one frame: what it costs next to just reading the EXR.

Issue 3, item 7: estimating a frame (detection + solve) should cost at most 1.5 x reading its
EXR, and the stage should keep up with the 36 fps sensor on 2 cores. ``bench_estimate`` measures
both; ``v2v bench`` (bench.cli) prints them next to the render figures.
"""

from __future__ import annotations

import multiprocessing
import os
import statistics
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2  # loaded by estimate.detect in any case
import numpy as np

from estimate.detect import detect_lamps
from estimate.measure import observe_frame
from estimate.solver import solve_position
from frames.exr import read_frame


def _estimate_one(frame) -> np.ndarray:
    """Detection + capture times + the paper's uncompensated and compensated solves of one frame
    (zero IMU attitude, v_rel = -30 m/s: the cost does not depend on the values)."""
    det = detect_lamps(frame.signal)
    if not det.usable:
        return np.full(3, np.nan)
    log = {"imu_yaw_deg": 0.0, "imu_pitch_deg": 0.0, "imu_roll_deg": 0.0, "speedometer_mps": 30.0}
    o = observe_frame(det, frame.meta, log, {"separation_m": 1.0})
    solve_position(o.uv, o.R_world_cam, o.K, o.lamp_offset_m)
    return solve_position(
        o.uv,
        o.R_world_cam,
        o.K,
        o.lamp_offset_m,
        o.t_capture_s,
        o.t_frame_s,
        np.array([-30.0, 0.0, 0.0]),
    ).mid


def _read_and_estimate(path: str) -> float:
    cv2.setNumThreads(1)  # one core per worker: the 2-core budget is 2 workers
    t0 = time.perf_counter()
    _estimate_one(read_frame(Path(path)))
    return time.perf_counter() - t0


def bench_estimate(
    exr_path, repeats: int = 5, workers: int = 2, frame_rate_hz: float = 36.0
) -> dict:
    """Time reading one EXR versus reading + detecting + solving it, and the throughput of
    ``workers`` processes (one core each) against the sensor's frame rate.

    Returns a dict (seconds, medians over ``repeats``): read_s, estimate_s (detection + solve
    only), read_estimate_s, ratio_estimate_to_read = estimate_s / read_s (goal <= 1.5),
    ratio_total_to_read = read_estimate_s / read_s, fps_workers (frames per second read and
    estimated by ``workers`` processes), realtime_ratio = fps_workers / frame_rate_hz (goal
    >= 1, reading included), fps_estimate_only_workers / realtime_ratio_estimate_only (the same
    for detection + solve alone, ``workers`` cores, frames already in memory), and the frame size.
    Raises DatasetError for an unreadable frame.
    """
    path = Path(exr_path)
    old = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        reads, ests = [], []
        frame = read_frame(path)  # warm the page cache and imports
        _estimate_one(frame)
        for _ in range(repeats):
            t0 = time.perf_counter()
            frame = read_frame(path)
            t1 = time.perf_counter()
            _estimate_one(frame)
            t2 = time.perf_counter()
            reads.append(t1 - t0)
            ests.append(t2 - t1)
    finally:
        cv2.setNumThreads(old)
    n_jobs = max(2 * workers, repeats)
    # spawn, not fork: this process already runs OpenEXR's and Dr.Jit's thread pools, and a
    # forked child inherits their locks but not their threads (it would hang).
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=multiprocessing.get_context("spawn")
    ) as ex:
        list(ex.map(_read_and_estimate, [str(path)] * workers))  # start-up
        t0 = time.perf_counter()
        list(ex.map(_read_and_estimate, [str(path)] * n_jobs))
        wall = time.perf_counter() - t0
    read_s, est_s = statistics.median(reads), statistics.median(ests)
    fps = n_jobs / wall
    return {
        "frame": str(path),
        "width_px": frame.meta.width_px,
        "height_px": frame.meta.height_px,
        "read_s": read_s,
        "estimate_s": est_s,
        "read_estimate_s": read_s + est_s,
        "ratio_estimate_to_read": est_s / read_s,
        "ratio_total_to_read": (read_s + est_s) / read_s,
        "workers": workers,
        "fps_workers": fps,
        "frame_rate_hz": frame_rate_hz,
        "realtime_ratio": fps / frame_rate_hz,
        "fps_estimate_only_workers": workers / est_s,
        "realtime_ratio_estimate_only": workers / est_s / frame_rate_hz,
        "cpu_count": os.cpu_count(),
    }


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(bench_estimate(sys.argv[1]), indent=1))
