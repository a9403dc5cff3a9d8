"""Speedometer bias and scale error.

Physics: the speedometer reads v_meas = (1 + scale) * v + bias_mps while moving (0 at rest).
The paper's rolling-shutter compensation uses v_rel = v_target - v_ego over the time between a
lamp's capture and the frame timestamp, so a speed error dv shifts the compensated position by
dv * (t_capture - t_frame) along the road (e.g. 1 m/s * 50 ms = 5 cm).
Default magnitude: UN ECE R39 allows 0 <= indicated - true <= 0.1 * true + 4 km/h (up to
3.9 m/s over at 100 km/h); manufacturers aim low in that band: bias 1 m/s, scale +0.05
(shared/PHYSICS.md).
"""

from __future__ import annotations

import numpy as np

from effects.base import Effect, Param, register


@register
class Speedometer(Effect):
    name = "speedometer"
    summary = "speedometer reads (1 + scale) v + bias while moving"
    source = "UN ECE R39: 0 <= indicated - true <= 0.1 true + 4 km/h (shared/PHYSICS.md)"
    params = (
        Param("bias_mps", 1.0, "m/s", -5.0, 5.0, "offset of the reading while moving"),
        Param("scale", 0.05, "1", -0.2, 0.2, "relative scale error of the reading"),
    )

    def logs(self, cfg, frame, row: dict) -> dict:
        v = float(row["speedometer_mps"])
        if v > 0:
            v = (1.0 + self["scale"]) * v + self["bias_mps"]
        return {**row, "speedometer_mps": v}

    def model(self, fm) -> None:
        v = fm.v_ego_mps
        fm.v_ego_mps = np.where(v > 0, (v - self["bias_mps"]) / (1.0 + self["scale"]), v)
