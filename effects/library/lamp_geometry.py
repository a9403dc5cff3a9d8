"""Target lamp geometry: the target's tail lamps are not where lamps.json declares them.

Physics: real targets' lamp centres lie 0.9 m (small cars) to 1.8 m (trucks) apart, at 0.5-1.2 m
above the road. The estimator solves the pair's position from the declared separation S (m): a
true separation S + dS images the pair (S + dS) / S as far apart, so the solved range is
Z S / (S + dS) (a 4 % wider pair: 4 % short) and the lateral offset scales alike; a lamp height
off by dH moves the lamps' rows by fy dH / Z px, which the estimator reads as a height (and,
with the camera's pitch, a range) error. Both as true minus declared, in the target's frame
(scenes.coordinates: x forward, y left, z up; the pair symmetric about the target's centre line).
Rendered through the render hook target_lamps (render.dataset_renderer: the scene's lamps are
the true ones, dataset.json and truth.json keep the declared ones, what the estimator is told).
Model side: the frame model's lamp offsets (FrameModel.lamp_offsets_m: where the lamps are,
diagnose.frame_model.world_state, and what the model's estimator solves with,
diagnose.predict.estimate), declared + these errors.
Observable with a reference (truth.json: the range is known, the image separation then fixes
the true separation); without one the fitted trajectory's range absorbs a separation error
(diagnose.reference_free's observability says so: not observable without a reference). One
geometry for every track (per-target geometry: not yet).
Default magnitude: 0.1 m of separation (a mid-size car's 1.4 m against a declared 1.3 m), no
height error (assumed).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from effects.base import Effect, Param, register


@register
class LampGeometry(Effect):
    name = "lamp_geometry"
    summary = (
        "the target's lamps are separation_error_m wider and height_error_m higher than declared"
    )
    source = "tail lamps 0.9 m (small cars) to 1.8 m (trucks) apart (issue 27); 0.1 m assumed"
    params = (
        Param("separation_error_m", 0.1, "m", -0.5, 1.0, "true minus declared lamp separation"),
        Param("height_error_m", 0.0, "m", -0.5, 0.5, "true minus declared lamp height"),
    )

    def offsets_m(self) -> np.ndarray:
        """What the true lamp offsets add to the declared ones, (2, 3) m in the target frame:
        row 0 left (+y), row 1 right (scenes.track.LAMP_SIDES)."""
        s, h = self["separation_error_m"] / 2.0, self["height_error_m"]
        return np.array([[0.0, s, h], [0.0, -s, h]])

    def target_lamps(self, lamps):
        return dataclasses.replace(
            lamps,
            separation_m=lamps.separation_m + self["separation_error_m"],
            height_m=lamps.height_m + self["height_error_m"],
        )

    def model(self, fm) -> None:
        declared = fm.obs.lamp_offsets if fm.lamp_offsets_m is None else fm.lamp_offsets_m
        fm.lamp_offsets_m = np.asarray(declared, dtype=float) + self.offsets_m()
