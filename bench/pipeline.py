"""Where users wait: a dataset frame end to end (render, convert, write, checksum) against the
render alone, and evaluate's rate over a rendered dataset (decoding included).

Both are measured in one process, the two sides interleaved (alone, end to end, end to end,
alone, ...), so that a busy machine slows both alike and the ratio stands.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import tempfile
import time
import warnings
from pathlib import Path

from diagnose.data import load
from diagnose.parallel import workers
from diagnose.pipeline import run
from estimate.evaluate import estimate_dataset
from frames.checksums import append_checksum
from frames.dataset import open_dataset
from render.dataset import prepare, render_dataset
from render.dataset_renderer import DatasetRenderer, render_frames
from scenes.config import apply_overrides, load_config
from scenes.presets import preset

# The bench frames: paper preset at 3600 x 2400, closing at 30 m/s (as render timing uses).
BASE = ["sweep.ego_speeds_mps=[30]", "sweep.target_speeds_mps=[0]"]


def _config(overrides, preset_name: str = "paper"):
    warnings.simplefilter("ignore")  # the paper preset's readout overrun, warned at every load
    return load_config(apply_overrides(preset(preset_name), list(overrides)))


def bench_write_path(
    frames_per_block: int = 3, rounds: int = 2, preset_name: str = "paper"
) -> dict:
    """Seconds per frame: the render alone (DatasetRenderer.render_radiance) and a dataset frame
    end to end as render_dataset makes it (render, effects, half conversion, EXR written on the
    writer thread while the next frame renders, sha256, checksum appended). Blocks of
    frames_per_block frames, in the order A E E A per round; medians over blocks."""
    cfg = _config(BASE + [f"sweep.n_frames={frames_per_block}"], preset_name)
    alone, end_to_end, cpu = [], [], {"alone": [], "end_to_end": []}
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "ds"
        frames, effects = prepare(cfg, out)
        dr = DatasetRenderer(cfg, effects)
        dr.render_radiance(frames[0])  # compile / load the kernels

        def run_alone():
            t0, c0 = time.perf_counter(), time.process_time()
            for f in frames:
                dr.render_radiance(f)
            alone.append((time.perf_counter() - t0) / len(frames))
            cpu["alone"].append((time.process_time() - c0) / len(frames))

        def run_end_to_end():
            t0, c0 = time.perf_counter(), time.process_time()
            for fid, outcome in render_frames(dr, out, frames):
                if isinstance(outcome, Exception):
                    raise outcome
                append_checksum(out, fid, outcome[0])
            end_to_end.append((time.perf_counter() - t0) / len(frames))
            cpu["end_to_end"].append((time.process_time() - c0) / len(frames))

        for _ in range(rounds):
            run_alone()
            run_end_to_end()
            run_end_to_end()
            run_alone()
        # One frame's parts, sequential, for the breakdown.
        t0 = time.perf_counter()
        pending = dr.prepare(out, frames[0])
        t1 = time.perf_counter()
        pending.write()
        t2 = time.perf_counter()
        size = pending.path.stat().st_size
    a, e = statistics.median(alone), statistics.median(end_to_end)
    return {
        "frames_per_block": frames_per_block,
        "rounds": rounds,
        "render_alone_s": alone,
        "end_to_end_s": end_to_end,
        "render_alone_median_s": a,
        "end_to_end_median_s": e,
        "end_to_end_over_render": e / a,
        # CPU seconds of this process (all threads) per frame: what the write path adds in
        # work, whatever the machine's other load does to the wall times.
        "cpu_s": cpu,
        "cpu_end_to_end_over_render": statistics.median(cpu["end_to_end"])
        / statistics.median(cpu["alone"]),
        "one_frame_sequential": {
            "render_and_convert_s": t1 - t0,
            "write_and_checksum_s": t2 - t1,
            "file_bytes": size,
        },
        "width_px": cfg.camera.width_px,
        "height_px": cfg.camera.height_px,
    }


def bench_evaluate(dataset: Path = Path("bench/out/paper"), preset_name: str = "paper") -> dict:
    """evaluate's marginal rate on the default 54-frame dataset (paper preset), rendered into
    `dataset` (completed or reused by a later run, as render_dataset resumes): frames per
    second between the first and the last frame's result, so that start-up and the track solves
    after the loop are left out; decoding included."""
    t0 = time.perf_counter()
    report = render_dataset(_config([], preset_name), Path(dataset), quiet=True)
    t_render = time.perf_counter() - t0
    ds = open_dataset(Path(dataset))
    stamps = []
    t0 = time.perf_counter()
    estimate_dataset(ds, progress=lambda n, total: stamps.append(time.perf_counter()))
    wall = time.perf_counter() - t0
    n = len(stamps)
    rate = (n - 1) / (stamps[-1] - stamps[0]) if n > 1 else float("nan")
    rendered = len(report.rendered)
    return {
        "dataset": str(dataset),
        "frames": n,
        "marginal_frames_per_s": rate,
        "evaluate_wall_s": wall,
        "sensor_frame_rate_hz": 36.0,
        "realtime_ratio": rate / 36.0,
        "frames_rendered_now": rendered,
        "dataset_render_wall_s": t_render if rendered == n else None,
        "dataset_render_s_per_frame": t_render / n if rendered == n else None,
    }


@contextlib.contextmanager
def _env(name: str, value: str):
    """Environment variable `name` set to `value` while the bench runs (e.g. diagnose's
    measurement cache in a fresh folder: a cold start each run)."""
    before = os.environ.get(name)
    os.environ[name] = value
    try:
        yield
    finally:
        if before is None:
            os.environ.pop(name)
        else:
            os.environ[name] = before


def bench_diagnose(
    dataset: Path = Path("bench/out/paper"),
    add: str = "clock_offset:offset_s=0.002",
    preset_name: str = "paper",
    candidates=None,
) -> dict:
    """diagnose's wall time on the default 54-frame dataset (rendered by bench_evaluate, or
    here): reading and measuring every frame the first time, then with the measurements cached
    (diagnose.measure.MeasurementCache) the --add ladder with a given value (no ranking) and the
    full ranking (every library effect fitted, null runs, forward selection; in diagnose's worker
    processes and, for the ratio, in one), each writing its report, without the
    rendered image predictions (images=0; they add a render per image). candidates: rank only
    these effects (default: the whole library, as diagnose does)."""
    render_dataset(_config([], preset_name), Path(dataset), quiet=True)
    out = {}
    with tempfile.TemporaryDirectory() as d, _env("V2V_CACHE_DIR", str(Path(d) / "cache")):
        # First contact: every frame read and measured (then cached, as a user's second run).
        t0 = time.perf_counter()
        load(Path(dataset))
        out["first_measurement_s"] = time.perf_counter() - t0
        for key, kw, n_workers in (
            ("ladder_given_values_s", {"add": [add]}, None),
            ("full_ranking_s", {"candidates": candidates}, None),
            ("full_ranking_one_worker_s", {"candidates": candidates}, "1"),
        ):
            with _env("V2V_DIAGNOSE_WORKERS", n_workers or str(workers())):
                t0 = time.perf_counter()
                run(Path(dataset), "paper", Path(d) / key, images=0, quiet=True, **kw)
                out[key] = time.perf_counter() - t0
    return {
        "dataset": str(dataset),
        "add": add,
        "candidates": candidates or "all",
        **out,
        "workers": workers(),
        "ranking_speedup_of_workers": out["full_ranking_one_worker_s"] / out["full_ranking_s"],
        "goal_ladder_s": 10.0,
        "goal_full_ranking_s": 30.0,
    }
