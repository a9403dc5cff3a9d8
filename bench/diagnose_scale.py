"""diagnose at the scale of real recordings: seconds and peak memory against frames.

    .venv/bin/python -m bench.diagnose_scale [--frames 96,960,9600] [--out bench/out/diagnose_scale.json]

The frames beyond a rendered dataset are its observations replicated (replicate): the same
tracks repeated later in the recording (times shifted, the truth trajectories with them), each
replica's measured centroids, sizes and fluxes perturbed by Gaussian noise of the declared
sigma, so that the cost is that of a long recording (more tracks, a longer span) without
rendering and reading thousands of frames. The fitted exponent is the least-squares slope of
log seconds against log frames; an hour (130 000 frames at 36 fps) is extrapolated from the
largest run's per-frame cost, and says so.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import multiprocessing
import os
import resource
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from frames.atomic import write_text_atomic

from .scale import _reset_peak_rss, _worker_peak_rss_bytes

# The rendered recording the frames are replicated from: 2 ego speeds x 2 target speeds x 2 gaps
# x 2 lateral offsets = 16 tracks of 6 frames (96 frames, 360 x 240), the camera clock 12 ms
# late (hidden: the diagnosis must find it).
DATASET_SETS = (
    "sweep.ego_speeds_mps=[10,30]",
    "sweep.target_speeds_mps=[0,5]",
    "sweep.gaps_m=[10,16]",
    "sweep.lateral_offsets_m=[0,0.5]",
    "sweep.n_frames=6",
    "camera.mount_height_m=1.2",
)
HIDDEN = [{"name": "clock_offset", "params": {"offset_s": 0.012}}]
FRAMES = (96, 960, 9600)
# An hour at the paper camera's 36 fps.
HOUR_FRAMES = 129_600
GOAL_MS_PER_FRAME_960 = 20.0
GOAL_EXPONENT = 1.05


def replicate(obs, copies: int, seed: int = 0, jitter: bool = True):
    """Observations `obs` repeated `copies` times as one recording: copy j's tracks are the
    originals shifted later by j x (the recording's span + 1 s) (log times, truth.json t0_s and
    the start positions with them, so the truth at each frame's instant is unchanged), its track
    numbers after the earlier copies', its frame ids suffixed "_rJ". jitter: copies after the
    first get Gaussian noise on the centroids (the detector's own sigma, var_uv x noise^2, with
    0.01 px in quadrature), sizes (0.5 %) and fluxes (0.5 %), so replicas are not exact
    duplicates. Only for tracks at constant speed (accel 0): a shifted accelerating track would
    not be the same motion (ValueError)."""
    if copies < 1:
        raise ValueError(f"copies = {copies}: expected >= 1")
    for tr in obs.tracks:
        for side in ("ego", "target"):
            if float(tr[side].get("accel_mps2", 0.0)) != 0.0:
                raise ValueError(
                    f"replicate: track with {side}.accel_mps2 = {tr[side]['accel_mps2']}: "
                    "expected constant-speed tracks (a time-shifted acceleration changes it)"
                )
    rng = np.random.default_rng(seed)
    span = float(np.ptp(obs.t_log_s)) + 1.0
    n_tracks = len(obs.tracks)
    parts, tracks = [], []
    for j in range(copies):
        dt = j * span
        for tr in obs.tracks:
            t = copy.deepcopy(tr)
            t["t0_s"] = float(tr["t0_s"]) + dt
            for side in ("ego", "target"):  # x(t + dt) of the copy = x(t) of the original
                t[side]["start_x_m"] = (
                    float(tr[side]["start_x_m"]) - float(tr[side]["speed_mps"]) * dt
                )
            tracks.append(t)
        o = copy.copy(obs)
        o.frame_id = np.array([f"{f}_r{j}" for f in obs.frame_id]) if j else obs.frame_id.copy()
        o.track = obs.track + j * n_tracks
        o.t_log_s = obs.t_log_s + dt
        if j and jitter:
            nz = np.nan_to_num(obs.noise)[:, None, None]
            sd = np.sqrt(0.01**2 + nz**2 * obs.var_uv)
            o.uv = obs.uv + rng.normal(size=obs.uv.shape) * sd
            o.m2 = obs.m2 * (1 + 0.01 * rng.normal(size=obs.m2.shape))
            o.flux = obs.flux * (1 + 0.005 * rng.normal(size=obs.flux.shape))
        parts.append(o)
    per_frame = [
        f.name
        for f in dataclasses.fields(obs)
        if isinstance(getattr(obs, f.name), np.ndarray)
        and getattr(obs, f.name).shape[:1] == (obs.n,)
        and f.name not in ("lamp_offsets", "R_true")
    ]
    out = copy.copy(obs)
    for name in per_frame:
        setattr(out, name, np.concatenate([getattr(p, name) for p in parts]))
    out.rows = [r for p in parts for r in p.rows]
    out.tracks = tracks
    out.notes = list(obs.notes) + [f"observations replicated {copies} times (bench)"]
    return out


def bench_dataset(root: Path = Path("bench/out/diagnose_scale_ds")) -> Path:
    """The 96-frame recording (DATASET_SETS, HIDDEN), rendered once (render_dataset resumes)."""
    from render.dataset import render_dataset
    from scenes.config import apply_overrides, load_config
    from scenes.presets import preset

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the small preset keeps the paper's readout overrun
        cfg = load_config(
            apply_overrides(preset("small"), list(DATASET_SETS) + [f"effects={json.dumps(HIDDEN)}"])
        )
    render_dataset(cfg, Path(root), quiet=True)
    return Path(root)


def _cpu_s() -> float:
    """CPU seconds of this process and of its children that have ended (user + system)."""
    ch = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + ch.ru_utime + ch.ru_stime


def diagnose_core(obs, share, n_null: int = 2) -> dict:
    """What `v2v diagnose` computes, without the report: the problem (noise floors measured),
    the ranking and forward selection (diagnose.subsample.select_informed: on the informative
    frames, confirmed on all), the final model's evaluation. Seconds of each part, the chosen
    effects' values and sigmas."""
    from diagnose.problem import Problem
    from diagnose.select import candidates
    from diagnose.subsample import select_informed
    from effects.loading import load_library

    c0 = _cpu_s()
    t0 = time.perf_counter()
    prob = Problem(obs)
    t1 = time.perf_counter()
    # Effects that re-measure the frames from their files under the pixel format they fit
    # (Effect.remeasures_frames) cannot be scored on replicated frames (replicate), which have
    # no files: they are left out here.
    reg = load_library()
    names = [n for n in candidates([]) if not reg[n].remeasures_frames]
    sel = select_informed(prob, [], share, n_null=n_null, names=names)
    t2 = time.perf_counter()
    ev = prob.evaluate(sel["final_effects"])
    t3 = time.perf_counter()
    sub = {k: v for k, v in sel["subsampling"].items() if k != "frame_ids_ranked"}
    return {
        "frames": int(obs.n),
        "seconds": t3 - t0,
        "problem_s": t1 - t0,
        "selection_s": t2 - t1,
        "final_evaluation_s": t3 - t2,
        "ms_per_frame": 1e3 * (t3 - t0) / obs.n,
        # (this process and its finished diagnose workers: what a shared machine's wall time
        # hides; a Dask cluster's workers are not counted)
        "cpu_s": _cpu_s() - c0,
        "chosen": {f.name: {"values": f.values, "errors": f.errors} for f in sel["chosen"]},
        "chi2_dof_after": ev["chi2"] / len(ev["r"]),
        "subsampling": sub,
    }


def _measure_child(base_obs, frames: int, share, workers: str, scheduler, conn) -> None:
    """In a forked child (its own peak memory; the observations inherited, so the child reads
    no EXR file: diagnose.parallel): replicate to `frames`, diagnose_core."""
    try:
        from diagnose import parallel

        os.environ["V2V_DIAGNOSE_WORKERS"] = workers
        _reset_peak_rss()
        t0 = time.perf_counter()
        obs = base_obs
        copies = -(-frames // obs.n)
        obs = replicate(obs, copies)
        if obs.n > frames:  # (whole tracks, the last copy cut)
            from diagnose.data import subset

            obs = subset(obs, np.arange(frames))
        prep = time.perf_counter() - t0
        with parallel.on_cluster(scheduler):
            res = diagnose_core(obs, share)
        res["load_and_replicate_s"] = prep
        res["peak_rss_bytes"] = _worker_peak_rss_bytes()
        # (the largest of its forked diagnose workers, which have all ended: the pages shared
        # with this process counted in it too, so this + workers x it bounds the sum)
        res["workers_peak_rss_bytes"] = (
            resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss * 1024
        )
        conn.send(res)
    except Exception as e:  # (reported by the parent, with its type)
        conn.send({"error": f"{type(e).__name__}: {e}"})
    finally:
        conn.close()


def measure(base_obs, frames: int, share=0.95, workers: str = "2", scheduler=None) -> dict:
    """diagnose_core on `frames` frames (base_obs replicated) in a fresh forked process (peak
    memory its own; the forked diagnose workers' not counted: each holds a copy of the same
    problem)."""
    ctx = multiprocessing.get_context("fork")
    a, b = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_measure_child, args=(base_obs, frames, share, workers, scheduler, b))
    p.start()
    b.close()
    res = a.recv()
    p.join()
    if "error" in res:
        raise RuntimeError(f"diagnose on {frames} frames failed: {res['error']}")
    return res


def exponent(frames, seconds) -> float:
    """Least-squares slope of log seconds against log frames."""
    return float(np.polyfit(np.log(frames), np.log(seconds), 1)[0])


def diagnose_scale(
    frames=FRAMES, share=0.95, dask_frames: int | None = 960, dataset: Path | None = None
) -> dict:
    """Seconds and peak memory of diagnose_core against frames (in diagnose's worker processes,
    $V2V_DIAGNOSE_WORKERS or 2), the fitted exponent, an hour extrapolated from the largest
    run's per-frame cost (said so); at dask_frames also in one process and on a local Dask
    cluster of 2 workers (one thread each)."""
    from diagnose.data import load
    from diagnose.parallel import workers

    ds = dataset or bench_dataset()
    obs = load(ds)
    n_workers = str(workers())
    runs = [measure(obs, n, share, n_workers) for n in frames]
    secs = [r["seconds"] for r in runs]
    out = {
        "dataset": str(ds),
        "frames_made_how": (
            "the 96 rendered frames' observations replicated (bench.diagnose_scale.replicate: "
            "the 16 tracks repeated later in the recording, measurements jittered at their sigma)"
        ),
        "information_share": share,
        "workers": int(n_workers),
        "runs": runs,
        "exponent": exponent([r["frames"] for r in runs], secs) if len(runs) > 1 else None,
        "exponent_cpu": exponent([r["frames"] for r in runs], [r["cpu_s"] for r in runs])
        if len(runs) > 1
        else None,
        "goal_exponent": GOAL_EXPONENT,
        "goal_ms_per_frame_960": GOAL_MS_PER_FRAME_960,
    }
    last, first = runs[-1], runs[0]
    # memory: the process's fixed part (imports) plus the growth per frame between the smallest
    # and the largest run (a straight line through the two)
    grow = (
        (last["peak_rss_bytes"] - first["peak_rss_bytes"]) / (last["frames"] - first["frames"])
        if last["frames"] > first["frames"]
        else 0.0
    )
    out["hour"] = {
        "frames": HOUR_FRAMES,
        "extrapolated_s": last["seconds"] / last["frames"] * HOUR_FRAMES,
        "extrapolated_cpu_s": last["cpu_s"] / last["frames"] * HOUR_FRAMES,
        "peak_rss_bytes_per_frame": grow,
        "extrapolated_peak_rss_bytes": last["peak_rss_bytes"]
        + max(grow, 0.0) * (HOUR_FRAMES - last["frames"]),
        "how": f"extrapolated: {HOUR_FRAMES} frames x the {last['frames']}-frame run's "
        "seconds per frame; memory: its peak plus the growth per frame between the smallest "
        "and the largest run",
    }
    # with the forked workers: this process's peak + workers x the largest worker's (shared
    # pages counted in each: an upper bound), extrapolated the same way
    both = [r["peak_rss_bytes"] + int(n_workers) * r["workers_peak_rss_bytes"] for r in runs]
    grow_all = (
        (both[-1] - both[0]) / (last["frames"] - first["frames"])
        if last["frames"] > first["frames"]
        else 0.0
    )
    out["hour"]["extrapolated_peak_rss_with_workers_bytes"] = both[-1] + max(grow_all, 0.0) * (
        HOUR_FRAMES - last["frames"]
    )
    if dask_frames:
        from dask.distributed import LocalCluster

        one = measure(obs, dask_frames, share, "1")
        with LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster:
            on_dask = measure(obs, dask_frames, share, "1", cluster.scheduler_address)
        out["side_by_side"] = {
            "frames": dask_frames,
            "one_process_ms_per_frame": one["ms_per_frame"],
            "dask_2_workers_ms_per_frame": on_dask["ms_per_frame"],
            "dask_same_chosen": on_dask["chosen"] == one["chosen"],
        }
    return out


def summary_lines(res: dict) -> list[str]:
    lines = [
        f"  {'frames':>7s} {'seconds':>8s} {'ms/frame':>9s} {'CPU s':>8s} {'peak GiB':>9s} "
        f"{'worker GiB':>10s}  chosen"
    ]
    for r in res["runs"]:
        ch = ", ".join(
            k
            + " "
            + ", ".join(f"{p}={v:.6g}+-{c['errors'][p]:.2g}" for p, v in c["values"].items())
            for k, c in r["chosen"].items()
        )
        lines.append(
            f"  {r['frames']:7d} {r['seconds']:8.1f} {r['ms_per_frame']:9.1f} {r['cpu_s']:8.1f} "
            f"{r['peak_rss_bytes'] / 2**30:9.2f} {r.get('workers_peak_rss_bytes', 0) / 2**30:10.2f}  "
            f"{ch or 'none'}"
        )
    if res.get("exponent") is not None:
        lines.append(
            f"  exponent {res['exponent']:.3f} (CPU time: {res['exponent_cpu']:.3f}; "
            f"goal <= {res['goal_exponent']})"
        )
    h = res["hour"]
    lines.append(
        f"  an hour ({h['frames']} frames): {h['extrapolated_s'] / 3600:.2f} h, "
        f"{h['extrapolated_peak_rss_bytes'] / 2**30:.1f} GiB, with the workers <= "
        f"{h['extrapolated_peak_rss_with_workers_bytes'] / 2**30:.1f} GiB ({h['how']})"
    )
    if "side_by_side" in res:
        s = res["side_by_side"]
        lines.append(
            f"  {s['frames']} frames: one process {s['one_process_ms_per_frame']:.1f} ms/frame, "
            f"Dask 2 workers {s['dask_2_workers_ms_per_frame']:.1f} ms/frame "
            f"(same chosen effects: {s['dask_same_chosen']})"
        )
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m bench.diagnose_scale", description=__doc__.split("\n")[0]
    )
    p.add_argument("--frames", default=",".join(map(str, FRAMES)))
    p.add_argument("--share", type=float, default=0.95, help="information share (1: off)")
    p.add_argument("--dask-frames", type=int, default=960, help="0: no Dask side by side")
    p.add_argument("--out", type=Path, default=Path("bench/out/diagnose_scale.json"))
    a = p.parse_args(argv)
    res = diagnose_scale([int(x) for x in a.frames.split(",")], a.share, a.dask_frames or None)
    write_text_atomic(a.out, json.dumps(res, indent=1, default=float) + "\n")
    print("diagnose against frames (replicated observations):")
    print("\n".join(summary_lines(res)))
    print(f"written: {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
