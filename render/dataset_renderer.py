"""The dataset renderer: one config's frames rendered, their effects applied and written into
a dataset folder (render.dataset drives it over a whole dataset, resumably; render.distributed
runs it on Dask workers).

DatasetRenderer holds one config's plans and its Mitsuba scene (one per process); render_frames
renders a list of frames here, writing each atomically with its checksum computed.
"""

from __future__ import annotations

import dataclasses

import signal
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from effects.loading import load_effect
from frames import dataset as layout
from frames.checksums import sha256_file
from frames.exr import write_frame
from scenes.config import DatasetConfig
from scenes.emission import phase_at
from scenes.targets_config import lamps_of
from scenes.track import FrameRef, frame_schedule

from . import records
from .plan import lamp_boxes, plan_frame, window_size
from .renderer import FrameRenderer, half_pixels


def load_effects(cfg: DatasetConfig) -> list:
    """The config's effects (effects.loading.load_effect of each entry), [] without any."""
    if not cfg.effects:
        return []
    return [load_effect(dict(e)) for e in cfg.effects]


class DatasetRenderer:
    """Renders frames of one config; one per process (it holds the Mitsuba scene)."""

    def __init__(self, cfg: DatasetConfig, effects):
        self.cfg, self.effects = cfg, effects
        self.tracks = cfg.expanded_tracks()
        # The scene as it is, per target vehicle (a track's target_name; "": cfg.lamps'): its
        # true lamps (Effect.target_lamps_of); the records (dataset.json, truth.json) declare
        # cfg's, what the estimator is told. Only the lamps differ between the scenes.
        names = sorted({tr.target_name for tr in self.tracks} | {""})
        self.scene_cfgs = {name: self._scene_cfg(name) for name in names}
        self.scene_cfg = self.scene_cfgs[""]
        frames = frame_schedule(cfg)
        # (width, height) of every lamp window: the largest lamp's box over all frames + margins
        boxes = [b for f in frames for b in lamp_boxes(self._scene_of(f), self._plan(f))]
        self.window = window_size(self.scene_cfg, boxes)
        self._renderer = None

    def _scene_cfg(self, target_name: str) -> DatasetConfig:
        """cfg with the true lamps of target `target_name` as its lamps (cfg itself when they
        are cfg.lamps)."""
        lamps = lamps_of(self.cfg, target_name)
        for e in self.effects:
            lamps = e.target_lamps_of(lamps, target_name)
        return self.cfg if lamps is self.cfg.lamps else dataclasses.replace(self.cfg, lamps=lamps)

    def _scene_of(self, f: FrameRef) -> DatasetConfig:
        return self.scene_cfgs[self.tracks[f.track].target_name]

    def _plan(self, f: FrameRef):
        tr, sc = self.tracks[f.track], self._scene_of(f)
        plan = plan_frame(sc, tr, f)
        for e in self.effects:
            plan = e.plan(sc, tr, plan)
        return plan

    @property
    def renderer(self):
        if self._renderer is None:
            self._renderer = FrameRenderer(self.scene_cfg, self.window)
            optics = {}
            for e in self.effects:
                optics.update(e.optics())
            if optics:
                self._renderer.set_optics(**optics)
        return self._renderer

    def _set_emission(self, t_true_s: float, track: int) -> None:
        """Lamp PWM for a frame: the waveform runs on the true clock, while the integrator's
        ray.time counts from the frame timestamp, so the phase advances f * t each frame; a
        drifting driver (emission()'s optional 4th value, Hz/s) is handed over at the frame's
        own frequency f + drift * t, its phase at t (scenes.emission.phase_at) and the drift.
        The waveform may differ per track (each vehicle its own driver): emission(track)."""
        for e in self.effects:
            em = e.emission(track)
            if em is not None:
                freq, duty, phase, drift = (*em, 0.0)[:4]
                self.renderer.set_pwm(
                    freq + drift * t_true_s,
                    duty,
                    float(phase_at(t_true_s, freq, phase, drift)) % 1.0,
                    drift,
                )

    def render_radiance(self, f: FrameRef):
        """Frame f's radiance without writing it: (plan, rgb (H, W, 3), lamp_mask (H, W), info).
        f.t_frame_s may be any instant (diagnose renders what a model believes)."""
        plan = self._plan(f)
        self._set_emission(plan.t_true_s, f.track)
        self.renderer.set_lamps(self._scene_of(f).lamps)
        rgb, mask, info = self.renderer.render(plan)
        return plan, rgb, mask, info

    def prepare(self, out: Path, f: FrameRef) -> "PendingFrame":
        """Render frame f and make its pixels what the file holds (effects, half conversion);
        PendingFrame.write() then writes it, e.g. on a writer thread while the next renders."""
        t0 = time.perf_counter()
        plan, rgb, mask, info = self.render_radiance(f)
        rng = np.random.default_rng(plan.seed)
        log = records.log_row(self.cfg, f, self.effects)
        meta = records.frame_meta(
            self.cfg,
            f,
            log,
            self.effects,
            variant=self.renderer.variant,
            lamp_windows=info["windows"],
        )
        for e in self.effects:
            rgb = e.image(rgb, meta, rng)
        if self.cfg.render.pixel_type == "half":
            rgb = half_pixels(rgb)
        return PendingFrame(
            path=layout.frame_path(out, f.frame_id),
            meta=meta,
            rgb=rgb,
            layers={"lamp_mask": half_pixels(mask)},
            row_start_s=plan.row_start_s,
            pixel_type=self.cfg.render.pixel_type,
            info=info,
            seconds=time.perf_counter() - t0,
        )


@dataclass
class PendingFrame:
    """A rendered frame not yet on disk: everything its file will hold."""

    path: Path
    meta: object  # frames.header.FrameMeta
    rgb: np.ndarray  # (H, W, 3), float16 for pixel_type "half"
    layers: dict
    row_start_s: np.ndarray  # (H,) exposure start of each row as rendered, s
    pixel_type: str
    info: dict
    seconds: float  # rendering and conversion so far

    def write(self) -> tuple[str, float, dict]:
        """Write atomically and checksum; returns (sha256, seconds in all, info)."""
        t0 = time.perf_counter()
        write_frame(
            self.path,
            self.meta,
            self.rgb,
            self.layers,
            pixel_type=self.pixel_type,
            rendered_row_start_s=self.row_start_s,
        )
        sha = sha256_file(self.path)
        return sha, self.seconds + time.perf_counter() - t0, self.info


class _SigintWatch:
    """Remembers a SIGINT: Dr.Jit turns a KeyboardInterrupt raised inside mi.render into a
    RuntimeError, which must not pass for one bad frame. Main thread only (else a no-op)."""

    def __init__(self):
        self.seen = False
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():

            def handler(signum, frame):
                self.seen = True
                raise KeyboardInterrupt

            self._old = signal.signal(signal.SIGINT, handler)
        return self

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


def render_frames(renderer: DatasetRenderer, out: Path, todo):
    """Render the frames todo into out/frames here, each written atomically and checksummed;
    yield (frame_id, (sha256, seconds, info) or the Exception) in todo's order. Frame n is
    written and checksummed on a writer thread while frame n + 1 renders (OpenEXR's compression
    and Dr.Jit's kernels run outside the GIL); each file's bytes depend on its frame alone.

    The one way frames are made: a local render_dataset, each Dask worker's task
    (render.distributed) and the benches call it. One bad frame is yielded as its Exception and
    the others go on; KeyboardInterrupt (also one Dr.Jit turned into a RuntimeError, main
    thread only) and SystemExit end the run."""
    with (
        _SigintWatch() as sigint,
        ThreadPoolExecutor(1, thread_name_prefix="frame-writer") as writer,
    ):
        pending = None  # (frame_id, Future or Exception)
        for f in todo:
            try:
                job = writer.submit(renderer.prepare(out, f).write)
            except (KeyboardInterrupt, SystemExit):
                raise  # leaving the with block lets the writer finish
            except Exception as e:  # one bad frame must not end the batch; it is reported
                if sigint.seen:
                    raise KeyboardInterrupt from e
                job = e
            if pending is not None:
                yield _outcome(*pending)
            pending = (f.frame_id, job)
        if pending is not None:
            yield _outcome(*pending)


def _outcome(frame_id: str, job):
    if isinstance(job, Exception):
        return frame_id, job
    try:
        return frame_id, job.result()
    except Exception as e:  # noqa: BLE001 - reported per frame (a full disk stops the caller)
        return frame_id, e
