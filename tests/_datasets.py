"""Shared helpers for the dataset tests: run the real ``v2v`` CLI, cache clean reference renders."""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# 4 frames per track x 2 tracks of the 'small' preset (360 x 240): renders in about 1 s.
SMALL_SETS = ("sweep.n_frames=4",)
# The walk-through's 32 frames (docs/diagnose.md): 8 tracks of 4 frames at ego 10 and 30 m/s
# toward a parked target, gaps 8 and 14 m, lateral 0 and 1 m, camera 1.2 m up.
WALKTHROUGH_SETS = (
    "sweep.ego_speeds_mps=[10,30]",
    "sweep.target_speeds_mps=[0]",
    "sweep.gaps_m=[8,14]",
    "sweep.lateral_offsets_m=[0,1.0]",
    "sweep.n_frames=4",
    "camera.mount_height_m=1.2",
)


def v2v(*args: str, timeout: float = 120, check: bool = False) -> subprocess.CompletedProcess:
    """Run ``python -m v2vcli ARGS`` as a user would (a fresh process), capturing its output."""
    p = subprocess.run(
        [sys.executable, "-m", "v2vcli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if check and p.returncode != 0:
        raise AssertionError(f"v2v {' '.join(args)} exited {p.returncode}:\n{p.stdout}\n{p.stderr}")
    return p


def render_args(out: Path, sets=SMALL_SETS, quiet: bool = True) -> list[str]:
    args = ["render-dataset", "--preset", "small", "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    return args + (["--quiet"] if quiet else [])


_TMP = Path(tempfile.mkdtemp(prefix="v2v-ref-"))


@functools.cache
def reference(sets: tuple = SMALL_SETS) -> Path:
    """A clean, uninterrupted render of the small preset with these overrides (read-only use)."""
    out = _TMP / hashlib.sha256(repr(sets).encode()).hexdigest()[:12]
    v2v(*render_args(out, sets), check=True)
    return out


def _one_diagnose_worker() -> None:
    os.environ["V2V_DIAGNOSE_WORKERS"] = "1"


@contextlib.contextmanager
def diagnose_in_this_process():
    """V2V_DIAGNOSE_WORKERS=1 while it lasts (restored after): diagnose fits in this process.
    For a full-library diagnosis run while `make test`'s other worker keeps the second core
    busy: forked workers would add their cost, not speed (the same results for any number of
    workers: tests/test_diagnose_predict.py; dataset_pool says what they cost)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("V2V_DIAGNOSE_WORKERS", "1")
        yield


def dataset_pool(max_workers: int | None = None):
    """Spawned processes (each its own Dr.Jit and effect registry; the environment inherited)
    for rendering and diagnosing several datasets at once, one per core by default. Each runs
    diagnose in itself (V2V_DIAGNOSE_WORKERS=1, the same results for any number of workers,
    diagnose.parallel): the pool is already the parallelism, and diagnose's own forked workers
    only add their cost on top (2026-12-25, one 32-frame hidden-effect run: 16.0 s CPU in one
    process, 23.2 s with two forked workers; most likely each re-measuring the frames for the
    pixel-format candidates, which diagnose.problem.Problem.measured keeps per process)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(
        max_workers=max_workers or os.cpu_count() or 1,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_one_diagnose_worker,
    )


def copy_dataset(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def frame_bytes(root: Path) -> dict[str, bytes]:
    """frame file name -> bytes, for every final (non-temporary) file in frames/."""
    return {
        p.name: p.read_bytes()
        for p in sorted((Path(root) / "frames").iterdir())
        if not p.name.startswith(".tmp-")
    }


def final_frames(root: Path) -> list[Path]:
    d = Path(root) / "frames"
    return (
        sorted(p for p in d.iterdir() if p.suffix == ".exr" and not p.name.startswith(".tmp-"))
        if d.is_dir()
        else []
    )


def exr_header_bytes(data: bytes) -> int:
    """Length of a scanline EXR file's header (magic, version, attributes, the terminating
    null), parsed here from the format's layout (name\\0 type\\0 int32 size, value) so that a
    test can cut a file inside its pixel data, wherever its header ends."""
    at = 8
    while data[at] != 0:
        for _ in range(2):  # the attribute's name, then its type
            at = data.index(b"\0", at) + 1
        at += 4 + int.from_bytes(data[at : at + 4], "little")
    return at + 1


def popen_render(out: Path, sets) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "v2vcli", *render_args(out, sets)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


DN_PER_RADIANCE = 40000.0


def export_as_camera(ds, rec):
    """Write ds's frames as a camera would give them: 16-bit PNGs (quantised, headerless, BGR on
    disk) plus camera.json, logs.csv, truth.csv, lamps.json. Returns the camera description."""
    import json

    import cv2
    import numpy as np
    from frames.exr import read_frame

    (rec / "images").mkdir(parents=True)
    meta = None
    for p in sorted((ds / "frames").glob("*.exr")):
        fr = read_frame(p)
        meta = fr.meta
        dn = np.clip(np.round(fr.rgb * DN_PER_RADIANCE), 0, 65535).astype(np.uint16)
        assert cv2.imwrite(str(rec / "images" / f"{p.stem}.png"), dn[..., ::-1])
    cam = {
        k: getattr(meta, k)
        for k in (
            "width_px",
            "height_px",
            "fx_px",
            "fy_px",
            "cx_px",
            "cy_px",
            "shutter_mode",
            "readout_s",
            "exposure_s",
            "readout_direction",
            "timestamp_ref",
            "line_time_convention",
        )
    }
    cam["radiance_per_dn"] = 1.0 / DN_PER_RADIANCE
    (rec / "camera.json").write_text(json.dumps(cam))
    for name in ("logs.csv", "truth.csv"):
        shutil.copy(ds / name, rec / name)
    (rec / "lamps.json").write_text(
        json.dumps(json.loads((ds / "dataset.json").read_text())["lamps"])
    )
    return cam


def render_preset(out: Path, name: str, sets=(), effects=()) -> Path:
    """Render preset `name` with these config overrides and render-side effects into `out`, in
    this process (the renderer's own warnings silenced); every frame must render."""
    import json
    import warnings
    from render.dataset import render_dataset
    from scenes.config import apply_overrides, load_config
    from scenes.presets import preset

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        cfg = load_config(
            apply_overrides(preset(name), list(sets) + [f"effects={json.dumps(list(effects))}"])
        )
    assert not render_dataset(cfg, Path(out), quiet=True).failed
    return Path(out)


def render_small(out: Path, sets=(), effects=()) -> Path:
    """The 'small' preset (360 x 240): render_preset."""
    return render_preset(out, "small", sets, effects)


def flicker_fit_and_ladders(root: Path, sets, pwm: dict):
    """A small-preset recording rendered with LED PWM `pwm` (led_pwm's params) and its clean
    twin: (the Problem, led_pwm fitted from its search, the ladder [model, + the fit, + the true
    waveform], the clean data's model step)."""
    from diagnose.data import load
    from diagnose.fit import fit_effect, full_effect, make_effect
    from diagnose.problem import Problem
    from diagnose.ladder import ladder

    prob = Problem(load(render_small(root / "flicker", sets, [{"name": "led_pwm", "params": pwm}])))
    fr = fit_effect(prob, "led_pwm")
    steps = ladder(prob, [], [full_effect(fr)])
    steps.append(ladder(prob, [], [make_effect("led_pwm", pwm)])[1])  # at the truth
    clean = ladder(Problem(load(render_small(root / "clean", sets))), [], [])[0]
    return prob, fr, steps, clean
