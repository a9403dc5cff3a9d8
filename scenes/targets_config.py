"""Named target vehicles with lamps of their own (``targets`` in a dataset config): a truck's
1.6 m pair among cars' 1.0 m (issue 27). A track says which target it follows
(TrackConfig.target_name, or the sweep's target_names); "" is the target ``lamps`` describes.

A plain frozen dataclass validated by scenes.config (this module imports nothing of the project,
so scenes.config can import it). Frames: scenes.coordinates (the target frame: x forward, y
left, z up, origin on the road under the centre of the rear face).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field


def _num(lo=None, hi=None, lo_open=False, doc=""):
    """Field metadata read by scenes.config's range check: a number in [lo, hi]."""
    return {"lo": lo, "hi": hi, "lo_open": lo_open, "doc": doc}


@dataclass(frozen=True)
class TargetConfig:
    """A named target vehicle whose lamps are not ``lamps``': the tracks whose target_name is
    ``name`` follow it. Only the pair's geometry differs (diameter and radiance stay ``lamps``');
    dataset.json's "lamps" declares it per track ("per_track": track id -> separation_m,
    height_m and "target": name), what the estimator is told."""

    name: str = "truck"
    separation_m: float = field(default=1.6, metadata=_num(0, 5, True, "centre to centre"))
    height_m: float = field(default=0.8, metadata=_num(0, 5, True, "centre above the road"))


def target_errors(cfg) -> list[str]:
    """What is inconsistent in cfg's targets (messages naming the key), [] when nothing: names
    unique and non-empty, pairs wider than the lamps, every track's and the sweep's
    target_name one of them (or "")."""
    names = [t.name for t in cfg.targets]
    errs = []
    for i, t in enumerate(cfg.targets):
        if not t.name or names.count(t.name) > 1:
            errs.append(
                f"targets[{i}].name = {t.name!r}: expected a non-empty name no other target has"
            )
        if cfg.lamps.diameter_m >= t.separation_m:
            errs.append(
                f"targets[{i}].separation_m = {t.separation_m}: expected more than "
                f"lamps.diameter_m = {cfg.lamps.diameter_m} (the disks would overlap)"
            )
    known = f'expected one of {names} or "" (the target lamps describes)'
    for i, n in enumerate(cfg.sweep.target_names):
        if n and n not in names:
            errs.append(f"sweep.target_names[{i}] = {n!r}: {known}")
    for i, tr in enumerate(cfg.tracks):
        if tr.target_name and tr.target_name not in names:
            errs.append(f"tracks[{i}].target_name = {tr.target_name!r}: {known}")
    return errs


def lamps_of(cfg, target_name: str = ""):
    """The declared lamps (scenes.config.LampsConfig) of cfg's target vehicle `target_name`
    ("": cfg.lamps); KeyError naming it for a target cfg does not have."""
    if not target_name:
        return cfg.lamps
    for t in cfg.targets:
        if t.name == target_name:
            return dataclasses.replace(cfg.lamps, separation_m=t.separation_m, height_m=t.height_m)
    raise KeyError(
        f"target_name {target_name!r}: not among targets {[t.name for t in cfg.targets]}"
    )
