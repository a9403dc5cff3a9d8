"""The paper-sweep preset's wall time, here (all cores) and on a local 2-worker Dask cluster,
extrapolated from an evenly spread subset of its frames (the whole sweep takes hours).

    .venv/bin/python -m bench.scale [--frames 8] [--out bench/out/scale.json]

Each side renders the same subset into its own folder after one warm-up frame (kernels compiled
or loaded from Dr.Jit's cache), so the rate is the steady one; the extrapolation is
frames x seconds per frame and says so. Memory: the peak resident size of this process
(local) and of each worker process (Dask) while rendering (the high-water mark reset first).
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
import warnings
from contextlib import ExitStack
from pathlib import Path

from frames.atomic import write_text_atomic
from frames.checksums import append_checksum
from render.dataset import prepare
from render.dataset_renderer import DatasetRenderer, render_frames
from render.distributed import render_on_cluster
from scenes.config import load_config
from scenes.presets import preset


def _subset(frames, n: int):
    step = max(1, len(frames) // n)
    return frames[::step][:n]


def _drain(results, out: Path) -> int:
    n = 0
    for fid, outcome in results:
        if isinstance(outcome, Exception):
            raise RuntimeError(f"frame {fid} failed: {outcome}") from outcome
        append_checksum(out, fid, outcome[0])
        n += 1
    return n


def _reset_peak_rss() -> bool:
    """Start this process's peak resident size afresh (Linux: writing 5 to clear_refs resets
    VmHWM), so the peak read after rendering is the rendering's, not that of whatever ran
    before in the process (`v2v bench`'s other parts) or of a parent it was forked from (a
    child inherits the parent's high-water mark). False where it cannot be reset."""
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _worker_peak_rss_bytes() -> int:
    """Peak resident size since _reset_peak_rss (VmHWM), else the process's whole-life peak."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def scale(
    preset_name: str = "paper-sweep", n: int = 8, workers: int = 2, scheduler: str | None = None
) -> dict:
    """Seconds per frame over n frames spread over the preset (after a warm-up), here and on a
    Dask cluster: a local one of `workers` processes (one thread each), or the one at
    `scheduler`; the whole preset's wall time extrapolated from them (labelled so), and the peak
    memory of this process and of each worker."""
    warnings.simplefilter("ignore")
    cfg = load_config(preset(preset_name))
    res = {
        "preset": preset_name,
        "width_px": cfg.camera.width_px,
        "height_px": cfg.camera.height_px,
        "wall_time": "extrapolated: frames in the preset x seconds per frame over the subset",
    }
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "local"
        frames, effects = prepare(cfg, out)
        subset = _subset(frames, n + 1)
        res["frames_in_preset"] = len(frames)
        res["subset"] = [f.frame_id for f in subset]
        res["peak_since_reset"] = _reset_peak_rss()
        dr = DatasetRenderer(cfg, effects)
        _drain(render_frames(dr, out, subset[:1]), out)  # warm-up
        t0 = time.perf_counter()
        _drain(render_frames(dr, out, subset[1:]), out)
        per = (time.perf_counter() - t0) / n
        res["local"] = {
            "s_per_frame": per,
            "frames": n,
            "extrapolated_hours": per * len(frames) / 3600,
            "peak_rss_bytes": _worker_peak_rss_bytes(),
        }
        del dr
        from dask.distributed import Client, LocalCluster

        out_c = Path(d) / "cluster"
        prepare(cfg, out_c)
        with ExitStack() as stack:
            if scheduler is None:
                scheduler = stack.enter_context(
                    LocalCluster(
                        n_workers=workers,
                        threads_per_worker=1,
                        processes=True,
                        dashboard_address=None,
                    )
                ).scheduler_address
            client = stack.enter_context(Client(scheduler))
            n_workers = len(client.scheduler_info()["workers"])
            client.run(_reset_peak_rss)
            _drain(render_on_cluster(cfg, out_c, subset[:n_workers], scheduler), out_c)  # warm-up
            t0 = time.perf_counter()
            _drain(render_on_cluster(cfg, out_c, subset[1:], scheduler), out_c)
            per_c = (time.perf_counter() - t0) / n
            rss = client.run(_worker_peak_rss_bytes)
        res["dask"] = {
            "workers": n_workers,
            "threads_per_worker": 1,
            "s_per_frame": per_c,
            "frames": n,
            "extrapolated_hours": per_c * len(frames) / 3600,
            "peak_rss_bytes_per_worker": sorted(rss.values()),
        }
    return res


def summary_lines(res: dict) -> list[str]:
    """The scale result as printed (`python -m bench.scale`, `v2v bench`)."""
    lines = []
    for side in ("local", "dask"):
        r = res[side]
        mem = r.get("peak_rss_bytes") or max(r["peak_rss_bytes_per_worker"])
        where = "here" if side == "local" else f"Dask, {r['workers']} workers"
        lines.append(
            f"  {where:18s} {r['s_per_frame']:.2f} s/frame over {r['frames']} frames -> "
            f"{res['frames_in_preset']} frames in {r['extrapolated_hours']:.2f} h "
            f"(extrapolated); peak memory {mem / 2**30:.2f} GiB per process"
        )
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.scale", description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="paper-sweep")
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--out", type=Path, default=Path("bench/out/scale.json"))
    args = p.parse_args(argv)
    res = scale(args.preset, args.frames)
    write_text_atomic(args.out, json.dumps(res, indent=1) + "\n")
    print(f"{res['preset']}:")
    print("\n".join(summary_lines(res)))
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
