"""Colour filter array: a Bayer mosaic, each pixel one colour's site.

Stage: the sensor (ISETCam's sensorCompute), before its noise and ADC: list it before
sensor_noise and pixel_response in a config.
Physics: pixel (row i, column j) is the site of colour pattern[2 (i % 2) + (j % 2)] (RGGB,
BGGR, GRBG, GBRG; frames.header.CFA_PATTERNS); it sees the light through that colour's filter.
For the red LED's light (a dominant wavelength of 615-635 nm) the site's response relative to
R is its site gain: G about a tenth, B a few per cent (typical CMOS quantum-efficiency curves,
shared/PHYSICS.md 'Real cameras and real targets': measure, do not assume). The frame is one
plane: value(i, j) = gain[site(i, j)] x L(i, j), L the detection channel's (R) radiance.
Render side: that plane (written to R, G and B alike: one plane, three copies), `declared` 1
writes the header's cfa_pattern, 0 leaves "none" (a mosaic imported as grey: the hidden case).
Model side: the model's image of a lamp on a mosaic is the grey lamp image times the site-gain
map (frames.response.mosaic); its inverse, the mosaic divided by that map, is the grey image
with no demosaic interpolation. The measurements are re-made from the frame files through it
(FrameModel.pixels: diagnose.problem re-measures): the pattern is chosen among the four
(fit_choices), the gains are the declared Params or (`gains_from_data` 1) measured on each
frame (frames.response.estimate_site_gains: each colour against the strongest colour's
neighbours over the lamps; relative to the colour the declared gains make strongest, R: with
gains measured freely, patterns that swap R and B would read alike).
Default magnitude: RGGB with gains R 1, G 0.1, B 0.03 (shared/PHYSICS.md).
"""

from __future__ import annotations

import numpy as np

from effects.base import Effect, Param, register
from frames.header import CFA_PATTERNS
from frames.response import mosaic


@register
class ColorFilterArray(Effect):
    name = "color_filter_array"
    summary = "one plane, pixel (i, j) = site gain of colour pattern[2 (i%2) + (j%2)] x light"
    source = "red LED on a CMOS Bayer sensor: G ~ 0.1, B ~ 0.03 of R (shared/PHYSICS.md)"
    params = (
        Param("pattern", 1.0, "1", 0.0, 4.0, "0 none, 1 RGGB, 2 BGGR, 3 GRBG, 4 GBRG"),
        Param("gain_r", 1.0, "1", 0.0, 1.0, "R sites' response to the lamp, relative"),
        Param("gain_g", 0.1, "1", 0.0, 1.0, "G sites' response to the lamp, relative"),
        Param("gain_b", 0.03, "1", 0.0, 1.0, "B sites' response to the lamp, relative"),
        Param("declared", 1.0, "1", 0.0, 1.0, "1: the header declares the pattern; 0: 'none'"),
        Param("gains_from_data", 1.0, "1", 0.0, 1.0, "model: 1 gains measured per frame"),
    )
    fit_params = ("pattern",)
    remeasures_frames = True  # (FrameModel.pixels: the frames are measured again)
    fit_choices = {"pattern": (1.0, 2.0, 3.0, 4.0)}

    @property
    def pattern(self) -> str:
        return CFA_PATTERNS[int(round(self["pattern"]))]

    @property
    def gains(self) -> tuple:
        return (self["gain_r"], self["gain_g"], self["gain_b"])

    def null(self) -> dict:
        return {**{p.name: p.default for p in self.params}, "pattern": 0.0}

    def image(self, rgb, meta, rng):
        if self.pattern == "none":
            return rgb
        plane = mosaic(rgb[..., 0], self.pattern, self.gains)
        return np.repeat(plane[..., None], 3, axis=-1)

    def declared(self, meta_kwargs: dict) -> dict:
        if not self["declared"] or self.pattern == "none":
            return meta_kwargs
        return {**meta_kwargs, "cfa_pattern": self.pattern}

    def model(self, fm) -> None:
        if self.pattern == "none":
            return
        gains = None if self["gains_from_data"] else self.gains
        # (measured gains are relative to the colour the declared ones make strongest: R for
        # a red LED; without it, patterns that swap R and B would read alike)
        strongest = "RGB"[int(np.argmax(self.gains))]
        fm.pixels = {
            **fm.pixels,
            "cfa_pattern": self.pattern,
            "site_gains": gains,
            "lamp_colour": strongest,
        }

    def derived(self) -> dict:
        """What the fitted values mean, for the report (a diagnosis ranking row's "derived")."""
        return {"cfa_pattern": self.pattern}
