"""Vignetting: illumination falls off toward the image corners.

Physics: relative illumination g(r) = 1 - falloff * (r / r_corner)^2, r the distance from the
principal point in pixels, r_corner the half diagonal (a cos^4 law and mechanical vignetting
are both close to quadratic at these angles). The image is multiplied by g.
Model side: the predicted lamp flux is multiplied by g at the lamp's image position.
Default magnitude: corner illumination 0.19-0.54 of the centre at f/2.8 and 0.67-0.81 from
f/5.6 (lensfun, shared/PHYSICS.md): falloff 0.5 (corner at 0.5).
"""

from __future__ import annotations

import numpy as np

from effects.base import Effect, Param, register


def gain(u, v, cx, cy, W, H, falloff):
    r2 = ((np.asarray(u) - cx) ** 2 + (np.asarray(v) - cy) ** 2) / ((W / 2.0) ** 2 + (H / 2.0) ** 2)
    return 1.0 - falloff * r2


@register
class Vignetting(Effect):
    name = "vignetting"
    summary = "illumination 1 - falloff (r / r_corner)^2 toward the corners"
    source = "lensfun: corners 0.19-0.54 at f/2.8, 0.67-0.81 from f/5.6 (shared/PHYSICS.md)"
    params = (Param("falloff", 0.5, "1", 0.0, 0.95, "1 - corner illumination / centre"),)

    def image(self, rgb, meta, rng):
        H, W = rgb.shape[:2]
        v, u = np.mgrid[0:H, 0:W] + 0.5
        g = gain(u, v, meta.cx_px, meta.cy_px, W, H, self["falloff"]).astype(np.float32)
        return rgb * g[..., None]

    def model(self, fm) -> None:
        inner, obs, f = fm.flux_gain, fm.obs, self["falloff"]
        cx, cy = obs.K[:, 2, None], obs.K[:, 3, None]
        fm.flux_gain = lambda u, v: inner(u, v) * gain(u, v, cx, cy, obs.W, obs.H, f)
