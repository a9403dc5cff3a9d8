"""Sensor noise: shot noise, read noise, dark current, gain, ADC quantisation and saturation.

Physics: the radiance image L (W m^-2 sr^-1) becomes electrons e = L * electrons_per_radiance
(+ dark current * exposure); shot noise is Poisson in e, read noise Gaussian (read_noise_e);
the well clips at full_well_e; the ADC maps e to DN = round(e / gain) with gain = full_well /
(2^bits - 1) e-/DN, clipped to [0, 2^bits - 1]; the frame stores DN converted back to
radiance units (so detection still sees radiance, now noisy, quantised and clipped).
Model side: noise changes the variance of the centroids, not their mean; diagnose uses the
measured background noise of each frame (estimate.detect) for its noise band, so this effect is
not fitted (fittable = False).
Default magnitude: Sony IMX363 (ISETCam): 6000 e- full well, 5 e- read noise, 10-bit ADC;
IMX490: 120 ke-, 1 e-, 12-bit (shared/PHYSICS.md). Lamp radiance 1 -> 80 % of full well.
"""
from __future__ import annotations

import numpy as np

from effects.base import Effect, Param, register


@register
class SensorNoise(Effect):
    name = "sensor_noise"
    summary = "shot + read noise, dark current, gain, ADC bits and saturation"
    source = "ISETCam IMX363: 6000 e- full well, 5 e- read, 10 bit (shared/PHYSICS.md)"
    params = (Param("electrons_per_radiance", 4800.0, "e-/(W m^-2 sr^-1)", 0.0, 1e7,
                    "electrons collected per unit radiance over the exposure"),
              Param("read_noise_e", 5.0, "e-", 0.0, 1000.0, "read noise std"),
              Param("dark_current_e_per_s", 50.0, "e-/s", 0.0, 1e6, "dark current"),
              Param("full_well_e", 6000.0, "e-", 1.0, 1e7, "saturation"),
              Param("adc_bits", 10.0, "bit", 1.0, 16.0, "ADC resolution"))
    fittable = False

    def image(self, rgb, meta, rng):
        k = self["electrons_per_radiance"]
        if k <= 0:
            return rgb
        dark = self["dark_current_e_per_s"] * float(meta.exposure_s)
        e = np.clip(rgb.astype(np.float64), 0, None) * k + dark
        e = rng.poisson(e).astype(np.float64) + rng.normal(0.0, self["read_noise_e"], e.shape)
        fw = self["full_well_e"]
        levels = 2.0 ** int(self["adc_bits"]) - 1.0
        gain = fw / levels
        dn = np.clip(np.round(np.clip(e, 0, fw) / gain), 0, levels)
        return ((dn * gain - dark) / k).astype(np.float32)
