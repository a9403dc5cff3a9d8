"""Optical blur: a Gaussian PSF (the paper's model) and a defocus disk.

Physics: the image is convolved with a Gaussian of std sigma_px and a uniform disk of diameter
defocus_px (geometric defocus: blur diameter = aperture * |1 - s_focus / s| on the sensor).
Each adds variance to the lamp's second moments: sigma^2 and D^2 / 16 per axis.
Model side: the predicted lamp sizes (sqrt of the per-axis second moment) include them.
Default magnitude: sigma 1 px (the seed paper's Gaussian PSF); defocus at f/2.8 with 10 um
pixels focused at infinity: 4.4 px at 10 m, 0.9 px at 50 m (shared/PHYSICS.md): default 0
(defocus is set per scene).
"""

from __future__ import annotations

import numpy as np

from effects.base import Effect, Param, register


def disk_kernel(d: float) -> np.ndarray:
    r = d / 2.0
    n = int(np.ceil(r)) + 1
    y, x = np.mgrid[-n : n + 1, -n : n + 1]
    # Supersampled coverage of each pixel by the disk.
    s = (np.arange(8) + 0.5) / 8 - 0.5
    xx = x[..., None, None] + s[:, None]
    yy = y[..., None, None] + s[None, :]
    k = ((xx**2 + yy**2) <= r * r).mean(axis=(-1, -2))
    return k / k.sum()


@register
class OpticalBlur(Effect):
    name = "optical_blur"
    summary = "Gaussian PSF sigma_px and defocus disk defocus_px convolved with the image"
    source = "paper: Gaussian PSF; defocus f/2.8, 10 um px: 4.4 px at 10 m (shared/PHYSICS.md)"
    params = (
        Param("sigma_px", 1.0, "px", 0.0, 20.0, "Gaussian PSF std"),
        Param("defocus_px", 0.0, "px", 0.0, 50.0, "defocus disk diameter"),
    )
    fit_params = ("sigma_px",)

    def image(self, rgb, meta, rng):
        import cv2

        out = rgb.astype(np.float32)
        if self["sigma_px"] > 0:
            out = cv2.GaussianBlur(out, (0, 0), self["sigma_px"], borderType=cv2.BORDER_REFLECT)
        if self["defocus_px"] > 0.5:
            out = cv2.filter2D(
                out,
                -1,
                disk_kernel(self["defocus_px"]).astype(np.float32),
                borderType=cv2.BORDER_REFLECT,
            )
        return out

    def model(self, fm) -> None:
        fm.psf_var_px2 = fm.psf_var_px2 + self["sigma_px"] ** 2 + self["defocus_px"] ** 2 / 16.0
