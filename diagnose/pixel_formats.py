"""The pixel formats a ranking's candidates will score, measured once before their fits fork.

A candidate whose model face re-reads the frames (Effect.remeasures_frames: a tone curve, a
colour mosaic) scores every value of its discrete grid (Effect.fit_choices: four mosaic
patterns, sRGB and six gammas) by measuring every frame again under that pixel format
(diagnose.problem.Problem.measured, diagnose.data.remeasure). Made inside a forked candidate
fit, those measurements die with the worker: each ranking (the first, each re-ranking) measured
the eleven formats again, and the suite measured 23 s of CPU against 16 s in one process on a
32-frame dataset. Measured here first, one format per worker, and kept in the parent's Problem,
every fork after it finds them (the same values: remeasure is deterministic).
"""

from __future__ import annotations

import itertools

from effects.loading import load_library

from . import parallel
from .frame_model import frame_model


def choice_formats(obs, model: list, names) -> list[dict]:
    """The distinct pixel formats (FrameModel.pixels) that the candidates `names`' fit_choices
    grids give on top of `model` (effects), in a fixed order; {} (the declared one) left out."""
    reg = load_library()
    out, seen = [], set()
    for name in names:
        cls = reg.get(name)
        if cls is None or not cls.remeasures_frames or not cls.fit_choices:
            continue
        grid = [(p, cls.fit_choices[p]) for p in cls.fit_params if p in cls.fit_choices]
        for values in itertools.product(*(v for _, v in grid)):
            effect = cls(**dict(zip((p for p, _ in grid), values)))
            pixels = frame_model(obs, list(model) + [effect]).pixels
            key = format_key(pixels)
            if pixels and key not in seen:
                seen.add(key)
                out.append(pixels)
    return out


def format_key(pixels: dict) -> tuple:
    """The key Problem.measured keeps a pixel format's measurements under."""
    return tuple(sorted(pixels.items()))


def prefetch(prob, formats: list[dict], workers: int) -> int:
    """prob's measurements under each format it does not keep yet, made in up to `workers`
    forked processes (diagnose.parallel.fork_map) and kept in prob; how many were made."""
    if not prob.frames_measured:
        return 0
    todo = [p for p in formats if format_key(p) not in prob.remeasured]
    made = parallel.fork_map(prob.measured, [(p,) for p in todo], workers)
    for pixels, got in zip(todo, made):
        prob.remeasured[format_key(pixels)] = got
    return len(todo)
