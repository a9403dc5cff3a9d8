"""Pixel response: the tone curve and bit depth a camera stores its pixels through.

Stage: the image processor (ISETCam's ipCompute), after the sensor (mosaic, noise, ADC): list it
after color_filter_array and sensor_noise in a config.
Physics: a dashcam or phone stores v = white * curve(L / white) quantised to `bits` bits, L the
linear light in stored units (radiance), white the declared white level (1 where none is
declared); curve = IEC 61966-2-1 sRGB (12.92 x below 0.0031308, else 1.055 x^(1/2.4) - 0.055)
or a power law x^(1/G) (frames.response, which holds the formulas once). The lamp's core is
compressed, its edge lifted: moments of the stored values are not those of the light, and the
noise no longer follows photon statistics.
Render side: the rendered linear frame encoded and quantised, the frame stored as a camera
stores it; `declared` 1 writes the header's pixel_response ("srgb", "gamma:G"), 0 leaves it
"linear" (a recording imported as a user must today: the hidden case diagnose finds).
Model side: the measurements re-made from the frame files with the curve undone (FrameModel.
pixels, the measurement's pixel format: diagnose.problem re-measures under it); the fit scores
sRGB and a gamma grid (fit_choices: the curve changes the measurements, not a prediction, so
each trial is one re-measurement) and reports the curve's slope at mid-level
(frames.response.slope_at_mid_level: sRGB 1.08, gamma 2.2: 1.04) in its ranking row's
"derived" (derived()).
Default magnitude: sRGB at 8 bits, what most dashcams and phones store (shared/PHYSICS.md, 'Real
cameras and real targets'; IEC 61966-2-1:1999).
"""

from __future__ import annotations

from effects.base import Effect, Param, register
from frames.response import encode, slope_at_mid_level

CURVES = ("linear", "srgb", "gamma")


def response_name(curve: float, gamma: float) -> str:
    """The header's pixel_response for curve index (CURVES) and G: linear, srgb or gamma:G."""
    kind = CURVES[int(round(curve))]
    return f"gamma:{gamma:g}" if kind == "gamma" else kind


@register
class PixelResponse(Effect):
    name = "pixel_response"
    summary = "stored = white * curve(light / white) (sRGB or light^(1/G)), quantised to bits"
    source = "IEC 61966-2-1 sRGB at 8 bit: most dashcams and phones (shared/PHYSICS.md)"
    params = (
        Param("curve", 1.0, "1", 0.0, 2.0, "0 linear, 1 sRGB (IEC 61966-2-1), 2 gamma"),
        Param("gamma", 2.2, "1", 1.0, 4.0, "G of the power law light^(1/G) (curve 2)"),
        Param("bits", 8.0, "bit", 0.0, 16.0, "stored bit depth (0: not quantised)"),
        Param("declared", 1.0, "1", 0.0, 1.0, "1: the header declares the curve; 0: 'linear'"),
    )
    fit_params = ("curve", "gamma")
    remeasures_frames = True  # (FrameModel.pixels: the frames are measured again)
    # sRGB (gamma moot) and power laws around 2.2: slopes at mid-level 0.97-1.26, steps < 6 %.
    fit_choices = {"curve": (1.0, 2.0), "gamma": (1.8, 2.0, 2.2, 2.4, 2.6, 2.8)}

    @property
    def response(self) -> str:
        return response_name(self["curve"], self["gamma"])

    def null(self) -> dict:
        return {"curve": 0.0, "gamma": 2.2, "bits": 8.0, "declared": 1.0}

    def image(self, rgb, meta, rng):
        if self.response == "linear" and self["bits"] == 0:
            return rgb
        return encode(rgb, self.response, meta.white_level, int(self["bits"]))

    def declared(self, meta_kwargs: dict) -> dict:
        if not self["declared"]:
            return meta_kwargs
        return {**meta_kwargs, "pixel_response": self.response}

    def model(self, fm) -> None:
        if self.response != "linear":
            fm.pixels = {**fm.pixels, "pixel_response": self.response}

    def derived(self) -> dict:
        """What the fitted values mean, for the report (a diagnosis ranking row's "derived")."""
        return {
            "response": self.response,
            "slope_at_mid_level": slope_at_mid_level(self.response),
        }
