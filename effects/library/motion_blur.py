"""Exposure-time motion blur: the true exposure is longer than the declared one.

Physics: each row integrates for exposure_s; the lamps move by (du/dt) * exposure_s during it,
a smear of variance (du/dt * T)^2 / 12 along the motion, and the mean capture instant moves to
row start + T / 2. Rendered by the sensor's per-row velocity (render/plan.py) with the longer T.
Model side: the predicted capture time uses the longer exposure and the predicted lamp size
includes the smear.
Default magnitude: a night exposure of 10 ms where 1 ms is declared (auto-exposure at night);
5 deg/s pitch rate over 10 ms smears 3.1 px at f = 3500 px (shared/PHYSICS.md).
"""

from __future__ import annotations

import numpy as np

from effects.base import Effect, Param, register


@register
class MotionBlur(Effect):
    name = "motion_blur"
    summary = "true exposure = declared + extra_exposure_s: capture time and smear"
    source = "night auto-exposure ~10 ms; 5 deg/s over 10 ms = 3.1 px (shared/PHYSICS.md)"
    params = (Param("extra_exposure_s", 0.009, "s", -0.01, 0.05, "true minus declared exposure"),)

    def plan(self, cfg, track, plan):
        return plan.with_(exposure_s=max(1e-6, plan.exposure_s + self["extra_exposure_s"]))

    def model(self, fm) -> None:
        # As plan(): an exposure cannot be shorter than nothing (a fit would otherwise buy a
        # free shift of the capture instant with a negative one).
        fm.exposure_s = np.maximum(1e-6, fm.exposure_s + self["extra_exposure_s"])
