"""Sensor noise: shot noise, read noise, dark current, gain, ADC quantisation and saturation.

Physics: the radiance image L (W m^-2 sr^-1) becomes electrons e = L * electrons_per_radiance
(+ dark current * exposure); shot noise is Poisson in e, read noise Gaussian (read_noise_e);
the well clips at full_well_e; the ADC maps e to DN = round(e / gain) + black_level_dn with
gain = gain_e_per_dn (0: full_well / (2^bits - 1)) e-/DN, clipped to [0, 2^bits - 1]; the
frame stores (DN - black) converted back to radiance units (so detection still sees radiance,
now noisy, quantised and clipped). The header declares the sensor (full well, bits, gain, black
and the stored white level: frames.sensor), as a camera's datasheet does.
Model side: noise changes the spread of the pixels, not the mean of the centroids. Diagnose
measures it as a photon-transfer curve (EMVA 1288 style): the spread of horizontally adjacent
pixel pairs inside each lamp's flat interior and in the dark background (diagnose.measure), against
`pixel_stats` below; the conversion (electrons_per_radiance) and the read noise are fitted. Dark
current (50 e-/s x 1 ms = 0.05 e-) is far below the read noise and is not separable from it;
full well, ADC bits, gain and black level are taken as the frames' headers declare them
(frames.sensor; the effect's own values where nothing is declared): they set where the lamps
clip and the DN step near black. On a 10 000 e-/unit, 60 000 e- well, 14-bit sensor the fit
with the declared values is within 20 % (tests/test_sensor_declared.py); with the defaults
(6000 e-, 10 bit) the lamps would clip in the model and the conversion came out 41 % low.
Default magnitude: Sony IMX363 (ISETCam): 6000 e- full well, 5 e- read noise, 10-bit ADC;
IMX490: 120 ke-, 1 e-, 12-bit (shared/PHYSICS.md). Lamp radiance 1 -> 80 % of full well.
"""

from __future__ import annotations

import math

import numpy as np

from effects.base import Effect, Param, register
from frames.sensor import adc_gain, adc_levels, clip_electrons, erf

# Beyond this many DN of spread the quantised distribution is summed as a Gaussian plus the
# uniform rounding term (q^2 / 12); below it, DN level by DN level (exact near black and clip).
_DN_SUM_LIMIT = 24.0


def pixel_stats(
    level,
    exposure_s,
    electrons_per_radiance,
    read_noise_e,
    dark_current_e_per_s,
    full_well_e,
    adc_bits,
    gain_e_per_dn=0.0,
    black_level_dn=0.0,
):
    """Expected mean and standard deviation of one stored pixel value (radiance units) whose
    true value is `level` (radiance, array): Gaussian approximation of Poisson + read noise in
    electrons, clipped to the well, rounded to DN above the black level, clipped to the ADC
    range, converted back as image() does. (level, 0) where k <= 0 (no noise)."""
    level = np.asarray(level, dtype=float)
    k = float(electrons_per_radiance)
    if k <= 0:
        return level.copy(), np.zeros_like(level)
    dark = dark_current_e_per_s * np.asarray(exposure_s, dtype=float)
    mean_e = np.clip(level, 0, None) * k + dark
    sd_e = np.sqrt(mean_e + read_noise_e**2)
    dark = np.broadcast_to(dark, mean_e.shape)
    gain = adc_gain(full_well_e, adc_bits, gain_e_per_dn)  # e- per DN
    # DN counted from the black level: -black .. top (the ADC's range), electrons to top_e.
    black = float(black_level_dn)
    top, top_e = (
        adc_levels(adc_bits) - black,
        clip_electrons(full_well_e, adc_bits, gain_e_per_dn, black),
    )
    # Far from black and from the clip: a Gaussian plus the uniform rounding term, q^2 / 12.
    mean = np.array(np.clip(level, 0, None), dtype=float)
    sd = np.array(np.sqrt(sd_e**2 + gain**2 / 12.0) / k, dtype=float)
    near = np.ravel(
        (sd_e / gain < _DN_SUM_LIMIT)
        | (mean_e - 6 * sd_e < -black * gain)
        | (mean_e + 6 * sd_e > top_e)
    )
    if near.any():
        mflat, sflat = mean.reshape(-1), sd.reshape(-1)
        m = np.ravel(mean_e)[near]
        s = np.maximum(np.ravel(sd_e)[near], 1e-9)
        lo = np.maximum(-black, np.floor((m - 8 * s) / gain))
        hi = np.minimum(top, np.ceil(np.minimum(m + 8 * s, full_well_e) / gain))
        lo = np.minimum(lo, hi)  # a level beyond the clip: all its mass at the top DN
        # DN n collects electrons in [(n - 1/2) g, (n + 1/2) g); the lowest and highest DN also
        # take the tails (clip at 0, the well and the ADC; beyond 8 sigma the mass is nil). All
        # near points at once: DN lo .. lo + width - 1 per row, the CDF held at 1 above hi.
        n = lo[:, None] + np.arange(int((hi - lo).max()) + 1)
        upper = ((n + 0.5) * gain - m[:, None]) / (s[:, None] * math.sqrt(2.0))
        cdf = np.where(n < hi[:, None], 0.5 * (1.0 + erf(upper)), 1.0)
        p = np.diff(np.concatenate([np.zeros((len(m), 1)), cdf], axis=1), axis=1)
        mu = (p * n).sum(axis=1)
        mflat[near] = (mu * gain - np.ravel(dark)[near]) / k
        sflat[near] = np.sqrt(np.maximum((p * (n - mu[:, None]) ** 2).sum(axis=1), 0.0)) * gain / k
    return mean, sd


@register
class SensorNoise(Effect):
    name = "sensor_noise"
    summary = "shot + read noise, dark current, gain, ADC bits and saturation"
    source = "ISETCam IMX363: 6000 e- full well, 5 e- read, 10 bit (shared/PHYSICS.md)"
    pixel_noise = True
    params = (
        Param(
            "electrons_per_radiance",
            4800.0,
            "e-/(W m^-2 sr^-1)",
            0.0,
            1e7,
            "electrons collected per unit radiance over the exposure",
        ),
        Param("read_noise_e", 5.0, "e-", 0.0, 1000.0, "read noise std"),
        Param("dark_current_e_per_s", 50.0, "e-/s", 0.0, 1e6, "dark current"),
        Param("full_well_e", 6000.0, "e-", 1.0, 1e7, "saturation"),
        Param("adc_bits", 10.0, "bit", 1.0, 16.0, "ADC resolution"),
        Param(
            "gain_e_per_dn",
            0.0,
            "e-/DN",
            0.0,
            1e6,
            "ADC conversion (0: the full well over the ADC range)",
        ),
        Param("black_level_dn", 0.0, "DN", 0.0, 65535.0, "pedestal added before the ADC"),
    )
    fit_params = ("electrons_per_radiance", "read_noise_e")
    fit_from_default = True  # k = 0 (the null) is "no noise", k -> 0+ infinite noise

    def null(self) -> dict:
        # No noise (k = 0); the ADC as declared by default.
        return {
            "electrons_per_radiance": 0.0,
            "read_noise_e": 0.0,
            "dark_current_e_per_s": 0.0,
            "full_well_e": 6000.0,
            "adc_bits": 10.0,
            "gain_e_per_dn": 0.0,
            "black_level_dn": 0.0,
        }

    def image(self, rgb, meta, rng):
        k = self["electrons_per_radiance"]
        if k <= 0:
            return rgb
        dark = self["dark_current_e_per_s"] * float(meta.exposure_s)
        e = np.clip(rgb.astype(np.float64), 0, None) * k + dark
        e = rng.poisson(e).astype(np.float64) + rng.normal(0.0, self["read_noise_e"], e.shape)
        fw, bits, black = self["full_well_e"], self["adc_bits"], self["black_level_dn"]
        gain = adc_gain(fw, bits, self["gain_e_per_dn"])
        dn = np.clip(np.round(np.minimum(e, fw) / gain) + black, 0, adc_levels(bits))
        return (((dn - black) * gain - dark) / k).astype(np.float32)

    def declared(self, meta_kwargs: dict) -> dict:
        """The camera's header states its sensor: full well, ADC bits, gain, black level and
        the stored value at which pixels clip (frames.sensor)."""
        k = self["electrons_per_radiance"]
        if k <= 0:
            return meta_kwargs
        fw, bits, black = self["full_well_e"], self["adc_bits"], self["black_level_dn"]
        gain = adc_gain(fw, bits, self["gain_e_per_dn"])
        top_dn = min(adc_levels(bits) - black, np.round(fw / gain))
        dark = self["dark_current_e_per_s"] * float(meta_kwargs["exposure_s"])
        return {
            **meta_kwargs,
            "full_well_e": fw,
            "adc_bits": int(bits),
            "gain_e_per_dn": gain,
            "black_level_dn": black,
            "white_level": float((top_dn * gain - dark) / k),
        }

    def model(self, fm) -> None:
        vals = {p.name: self[p.name] for p in self.params}
        # The frames' declared sensor (a datasheet) rather than this effect's defaults.
        sensor = getattr(fm.obs, "sensor", None)
        if sensor is not None:
            vals.update(sensor.model_values())
        fm.pixel_stats = lambda level, exposure_s: pixel_stats(level, exposure_s, **vals)
