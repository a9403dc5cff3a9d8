"""Poisson-Gaussian pixel noise in a frame's units (radiance): the noise model the lamp fits
(estimate.lampfit) weigh their pixels by and the Cramer-Rao bounds use.

A pixel of mean m has variance
    var = read_var + shot_per_unit * max(m, 0)
(photon-transfer curve: shot_per_unit = 1 / electrons_per_radiance, read_var = (read_noise_e^2
+ gain^2 / 12) / electrons_per_radiance^2), PixelNoise. Pixels at or above a declared white
level are censored by the fit; below the ADC's lowest code (the floor) a dark pixel's noise is
clipped, which PixelNoise.observed models.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from frames.sensor import adc_gain, clip_electrons, erf


@dataclass(frozen=True)
class PixelNoise:
    """Poisson-Gaussian pixel noise in the frame's units (radiance): var = read_var +
    shot_per_unit * max(mean, 0). white_level: stored value at which pixels clip (None: no
    clip). floor: stored value of the ADC's lowest code (None: none), below which the noise
    of a dark pixel is clipped (a sensor without a black-level pedestal; see observed).
    source: where the numbers come from (declared / measured)."""

    read_var: float
    shot_per_unit: float = 0.0
    white_level: float | None = None
    source: str = "declared"
    floor: float | None = None

    def variance(self, mean: np.ndarray) -> np.ndarray:
        return self.read_var + self.shot_per_unit * np.clip(mean, 0.0, None)

    def observed(self, mean: np.ndarray, floor=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(expected stored value, its variance, d expected / d mean) of pixels whose light
        gives `mean`; floor: self.floor, or one per pixel (broadcast; NaN: none there).
        Without a floor: (mean, variance(mean), 1). With one, a stored value is
        max(floor, Y), Y ~ N(mean, variance(mean)): with D = Y - floor ~ N(mu, s^2), z = mu / s,
        E max(0, D) = mu Phi(z) + s phi(z), E max(0, D)^2 = (mu^2 + s^2) Phi(z) + mu s phi(z),
        and d E / d mean = Phi(z) (s held). Why: clipped noise raises a dark pixel's mean by up
        to 0.4 s (2 e- at 5 e- read noise): a lamp's faint edge rows read brighter than its
        light. A 0.8 px lamp at 3000 e- whose disk pokes 0.02 px into a third row (the tests'
        far track) had its v centre 0.16 sigma off with the clip left out, 0.07 with it
        modelled, 0.04 on a sensor with a pedestal (4000 draws each, 2026-12-24)."""
        var = self.variance(mean)
        floor = self.floor if floor is None else floor
        if floor is None:
            return mean, var, np.ones_like(mean)
        clip = np.isfinite(floor)
        c = np.where(clip, floor, 0.0)
        s = np.sqrt(var)
        mu = mean - c
        z = np.where(clip, mu / s, np.inf)
        cdf = 0.5 * (1.0 + erf(z / math.sqrt(2.0)))
        pdf = np.exp(-0.5 * np.minimum(z * z, 1e4)) / math.sqrt(2.0 * math.pi)
        e1 = mu * cdf + s * pdf
        e2 = (mu * mu + var) * cdf + mu * s * pdf
        return (
            np.where(clip, c + e1, mean),
            np.where(clip, np.maximum(e2 - e1 * e1, 1e-6 * self.read_var), var),
            cdf,
        )


def pixel_noise_from_sensor(
    electrons_per_radiance: float,
    read_noise_e: float,
    full_well_e: float,
    adc_bits: float,
    gain_e_per_dn: float = 0.0,
    black_level_dn: float = 0.0,
    source: str = "declared",
) -> PixelNoise:
    """PixelNoise of a sensor declared by its photon-transfer parameters (effects.library.
    sensor_noise's: e- per unit radiance, read noise e-, full well e-, ADC bits, gain e-/DN
    (0: the full well over the ADC range), black level DN; frames.sensor).

    The white level is where the well or the ADC clips, in radiance units; the floor is DN 0,
    -black_level_dn * gain / electrons_per_radiance (0 without a pedestal: the dark pixels'
    noise is clipped there). Raises ValueError for a non-positive conversion (no noise model
    can be built from it)."""
    k = float(electrons_per_radiance)
    if not k > 0:
        raise ValueError(f"electrons_per_radiance = {electrons_per_radiance!r}: expected > 0")
    gain = adc_gain(full_well_e, adc_bits, gain_e_per_dn)  # e- per DN
    read_var = (float(read_noise_e) ** 2 + gain**2 / 12.0) / k**2
    return PixelNoise(
        read_var=read_var,
        shot_per_unit=1.0 / k,
        source=source,
        white_level=clip_electrons(full_well_e, adc_bits, gain_e_per_dn, black_level_dn) / k,
        floor=-float(black_level_dn) * gain / k,
    )


def read_declared_sensor(path: Path) -> dict | None:
    """A camera's declared photon-transfer parameters from a JSON file (a datasheet's numbers):
    {"electrons_per_radiance", "read_noise_e", "full_well_e", "adc_bits"} and optionally
    "gain_e_per_dn" (0: the full well over the ADC range) and "black_level_dn" (the pedestal,
    0: the dark pixels' noise clips at 0), or the same under a "sensor_noise" key, as
    {field: float}. Returns None if the file does not exist; raises ValueError naming the file
    and the field for a bad one."""
    path = Path(path)
    if not path.exists():
        return None
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON ({e})") from None
    d = d.get("sensor_noise", d) if isinstance(d, dict) else d
    # Each field and the least value that makes a noise model (a zero full well would clip
    # every pixel; zero electrons per radiance has no shot noise to speak of).
    fields = {
        "electrons_per_radiance": (0.0, False),
        "read_noise_e": (0.0, True),
        "full_well_e": (0.0, False),
        "adc_bits": (1.0, True),
        "gain_e_per_dn": (0.0, True),
        "black_level_dn": (0.0, True),
    }
    optional = ("gain_e_per_dn", "black_level_dn")
    vals = {}
    for f, (least, inclusive) in fields.items():
        if f in optional and not (isinstance(d, dict) and f in d):
            continue
        v = d.get(f) if isinstance(d, dict) else None
        ok = (
            not isinstance(v, bool)
            and isinstance(v, (int, float))
            and math.isfinite(v)
            and (v >= least if inclusive else v > least)
        )
        if not ok:
            raise ValueError(
                f"{path}: {f} = {v!r}: expected a finite number "
                f"{'>=' if inclusive else '>'} {least:g}"
            )
        vals[f] = float(v)
    return vals


def read_sensor_option(path: Path) -> dict:
    """read_declared_sensor for a file a user named on the command line: a missing file is a
    ValueError too ("PATH: no such file")."""
    vals = read_declared_sensor(path)
    if vals is None:
        raise ValueError(f"{path}: no such file")
    return vals


def read_declared_noise(path: Path) -> PixelNoise | None:
    """PixelNoise of the sensor a JSON file declares (read_declared_sensor; None if there is no
    such file)."""
    vals = read_declared_sensor(path)
    return (
        None
        if vals is None
        else pixel_noise_from_sensor(**vals, source=f"declared ({Path(path).name})")
    )


def window_floors(win: np.ndarray, use: np.ndarray, noise: PixelNoise) -> np.ndarray:
    """The noise's floor for each window (n,), NaN where there is none or where a used pixel
    lies below it (the frame cannot come from that ADC: a float render with its noise
    unclipped, say, judged by its own pixels rather than by what was declared)."""
    n = win.shape[0]
    if noise.floor is None:
        return np.full(n, np.nan)
    tol = 1e-3 * math.sqrt(noise.read_var) + 1e-9 * abs(noise.floor)
    below = (use & (win < noise.floor - tol)).any(axis=(1, 2))
    return np.where(below, np.nan, float(noise.floor))
