"""Saturation and blooming: the pixel's well clips, and the charge above it spills.

Stage (ISETCam): sensor, after the photon and read noise (list it after sensor_noise), before
any processing (pixel response, compression).
Physics: a pixel holds at most well_level of signal (the frame's stored units, W m^-2 sr^-1 of
mean radiance over the exposure: full well / electrons per unit radiance). With bloom = 1 the
charge x = max(e - well, 0) above it is not lost: a share row_share goes to the two row
neighbours (left and right, half each), the rest runs along the column (up and down, half
each; the vertical CCD / CMOS bloom path), filling each pixel it reaches up to the well and
passing the remainder on; charge reaching the frame edge is drained. Charge is conserved
inside the frame (frames.sensor.bloom()). With bloom = 0 the pixel clips (an anti-blooming drain). The
header declares the white level = well_level (frames.sensor): detection then flags the lamps
"saturated" and the lamp fit leaves the clipped core and its column out (estimate.lampfit).
Model side: a stored pixel's mean is min(level, well) and its spread vanishes at the well
(pixel_stats); frames.sensor.bloom() is the prediction of a clipped, bloomed lamp's pixels (the tests
compare rendered lamps with it). Diagnose drops a grey frame's saturated lamps (flagged,
counted) and measures a colour mosaic's by their per-site fit, the clipped sites censored
(diagnose/clipped_lamps.py: its flux and size from the fitted lamp drawn unclipped), so the
well is not fitted from the frames (fittable = False): it has no say in what they measure.
Default magnitude: the small preset's lamps (radiance 1.0 in R) at twice the well (0.5):
lamps saturate at 8 m as a dashcam's do at short range; row_share 0.1 (a CCD's blooming runs
along the column, ~10 % sideways: Janesick, Scientific Charge-Coupled Devices, 2001, ch. 6).
"""

from __future__ import annotations

import numpy as np

from effects.base import Effect, Param, register
from frames.sensor import bloom, erf


def clip_stats(mean, sd, well: float):
    """A stored pixel's (mean, sd) after the well clips at `well`: the Gaussian (mean, sd)
    censored at the well, E min(Y, w) = w - E max(w - Y, 0) and its spread (closed forms of
    the clipped normal); sd 0 where the input has no spread."""
    mean = np.asarray(mean, dtype=float)
    sd = np.asarray(sd, dtype=float)
    s = np.maximum(sd, 1e-12)
    z = (well - mean) / s  # D = w - Y ~ N(w - mean, s^2), clipped at 0
    cdf = 0.5 * (1.0 + erf(z / np.sqrt(2.0)))
    pdf = np.exp(-0.5 * np.minimum(z * z, 1e4)) / np.sqrt(2.0 * np.pi)
    mu = well - mean
    e1 = mu * cdf + s * pdf
    e2 = (mu * mu + s * s) * cdf + mu * s * pdf
    m = np.where(sd > 0, well - e1, np.minimum(mean, well))
    v = np.where(sd > 0, np.maximum(e2 - e1 * e1, 0.0), 0.0)
    return m, np.sqrt(v)


@register
class Saturation(Effect):
    name = "saturation"
    summary = "the well clips at well_level; with bloom the excess spills along the column"
    source = "small preset lamps at 2x the well at 8 m; 10 % sideways (Janesick 2001, ch. 6)"
    params = (
        Param("well_level", 0.5, "W m^-2 sr^-1", 1e-6, 1e6, "stored value of a full well"),
        Param("bloom", 1.0, "1", 0.0, 1.0, "1: charge above the well spills; 0: drained"),
        Param("row_share", 0.1, "1", 0.0, 1.0, "share of the spill into the row neighbours"),
    )
    fittable = False  # diagnose drops saturated lamps: nothing left to fit the well on

    def image(self, rgb, meta, rng):
        well = self["well_level"]
        out = np.array(rgb, dtype=np.float32)
        for c in range(out.shape[2]):
            ch = out[..., c]
            if self["bloom"] >= 0.5:
                out[..., c] = bloom(ch, well, self["row_share"])
            else:
                out[..., c] = np.minimum(ch, well)
        return out

    def declared(self, meta_kwargs: dict) -> dict:
        """The header's white level: the well (or a lower one already declared)."""
        w = float(meta_kwargs.get("white_level", np.nan))
        return {
            **meta_kwargs,
            "white_level": min(w, self["well_level"]) if w == w else self["well_level"],
        }

    def model(self, fm) -> None:
        inner, well = fm.pixel_stats, self["well_level"]
        if inner is None:  # a noise-free model: nothing predicts the pixels' spread to clip
            return
        fm.pixel_stats = lambda level, exposure_s: clip_stats(*inner(level, exposure_s), well)
