"""Spread a dataset's frames over a Dask distributed cluster (``render-dataset --scheduler``).

One task per frame. Each worker process keeps one DatasetRenderer per config (module-level
cache keyed by the config's sha256), so the Mitsuba scene is built once per worker, and
writes its frames straight into the dataset folder with the same atomic write as a local run.
That needs the dataset folder at the same path on every machine (a shared file system:
NFS, CephFS, Lustre...); see docs/cluster.md. The driver (the machine running
``v2v render-dataset``) appends each frame's checksum as its result arrives, so progress, the
log and resuming after a kill work exactly as in a local run. Frames are rendered from
per-frame seeds (render.plan.frame_seed), so the bytes do not depend on which worker or in
which order they are made.

Run one worker process per machine (``dask worker --nworkers 1 --nthreads 1``): Mitsuba's
LLVM/CUDA backend already uses all of that machine's cores (or its GPU) for one frame.
"""

from __future__ import annotations

import os
import socket
import uuid
from pathlib import Path

from scenes.config import load_config

from . import records
from .dataset_renderer import DatasetRenderer, load_effects, render_frames

# config sha256 -> DatasetRenderer, in each worker process (built on its first frame).
_RENDERERS: dict = {}


def _worker_renderer(cfg_dict: dict, cfg_sha: str):
    """The worker's DatasetRenderer for this config, built once per process."""
    r = _RENDERERS.get(cfg_sha)
    if r is None:
        cfg = load_config(cfg_dict)
        got = records.config_sha256(cfg)
        if got != cfg_sha:  # a worker with other code would silently render something else
            raise RuntimeError(
                f"worker {socket.gethostname()}: config rebuilt from its dict hashes "
                f"to {got[:12]}, the driver's is {cfg_sha[:12]} (different "
                "software versions on driver and worker?)"
            )
        r = DatasetRenderer(cfg, load_effects(cfg))
        _RENDERERS.clear()  # one dataset at a time per worker: free the previous scene
        _RENDERERS[cfg_sha] = r
    return r


def render_frame_task(cfg_dict: dict, cfg_sha: str, out: str, frame) -> tuple[str, float, dict]:
    """Worker side: render one frame into out/frames atomically; returns (sha256, seconds, info).

    The frame is made as a local run makes it (render.dataset_renderer.render_frames). Raises
    whatever the render raises (the driver reports it for this frame only), or
    FileNotFoundError naming the host when out is not visible on the worker's machine.
    """
    out_p = Path(out)
    if not (out_p / "dataset.json").is_file():
        raise FileNotFoundError(
            f"worker {socket.gethostname()} (pid {os.getpid()}): {out_p} "
            "holds no dataset.json here; the dataset folder must be on a "
            "file system shared by all machines, at the same path"
        )
    [(_, outcome)] = render_frames(_worker_renderer(cfg_dict, cfg_sha), out_p, [frame])
    if isinstance(outcome, Exception):
        raise outcome
    sha, seconds, info = outcome
    info = dict(info or {})
    info["host"] = socket.gethostname()
    try:
        from dask.distributed import get_worker

        info["worker"] = get_worker().address
    except ValueError:  # called outside a worker (e.g. directly in a test)
        pass
    return sha, seconds, info


def render_on_cluster(cfg, out: Path, todo_frames, scheduler_address: str):
    """Render todo_frames on the cluster at scheduler_address; yield (frame_id, outcome).

    outcome is (sha256, seconds, info) as render_frames yields it, or the Exception
    that frame's task raised (a worker that died twice on a frame gives KilledWorker), in
    completion order. Closing the generator (e.g. KeyboardInterrupt on the driver) cancels
    the frames still queued.

    Raises:
        OSError: no scheduler answers at scheduler_address within 10 s.
    """
    from dask.distributed import Client, as_completed

    cfg_dict, cfg_sha = cfg.to_dict(), records.config_sha256(cfg)
    run_token = uuid.uuid4().hex[:8]  # fresh task keys: never reuse a result of an earlier run
    out = str(Path(out).resolve())
    try:
        client = Client(scheduler_address, timeout="10s")
    except (OSError, TimeoutError) as e:
        raise OSError(
            f"cannot reach the Dask scheduler at {scheduler_address} ({e}); start one "
            "with `dask scheduler` (docs/cluster.md)"
        ) from None
    futures = {}
    try:
        cfg_future = client.scatter(cfg_dict, broadcast=True)
        for f in todo_frames:
            fut = client.submit(
                render_frame_task,
                cfg_future,
                cfg_sha,
                out,
                f,
                key=f"render-{f.frame_id}-{run_token}",
                pure=False,
                retries=0,
            )
            futures[fut] = f.frame_id
        for fut in as_completed(list(futures)):
            fid = futures[fut]
            try:
                outcome = fut.result()
            except Exception as e:  # this frame's failure; the others go on
                outcome = e
            yield fid, outcome
            fut.release()
    finally:
        for fut in futures:
            if not fut.done():
                fut.cancel()
        client.close()
