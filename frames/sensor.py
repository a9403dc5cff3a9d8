"""What a camera declares about its sensor (a datasheet's numbers): full well, ADC bits, gain,
black and white level. One place for the fields, their checks and the DN arithmetic they imply.

Units: electrons (e-), digital numbers (DN: the ADC's integer output, black level included) and
the frame's stored units (frames.exr: radiance, (DN - black level) x radiance per DN).

    full_well_e      e-      where the pixel's well clips
    adc_bits         bit     ADC resolution: DN 0 .. 2^bits - 1
    gain_e_per_dn    e-/DN   conversion (0 / undeclared: the full well spread over the ADC range)
    black_level_dn   DN      the pedestal added before the ADC (so that read noise at black is
                             not clipped at DN 0); subtracted from the stored values
    white_level      stored  the stored value at which pixels clip (header attribute; camera.json
                             gives white_level_dn, the DN at which the ADC or well clips)

Rendered frames declare what the sensor_noise effect rendered with (effects.library.
sensor_noise.declared); imported frames what camera.json says (frames.importer); a frame without
a sensor declares nothing (nan / 0) and a float EXR does not clip.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import DatasetError

# The header attributes (FrameMeta fields) a sensor declaration is made of, with "undeclared".
HEADER_FIELDS = {
    "full_well_e": math.nan,
    "adc_bits": 0,
    "gain_e_per_dn": math.nan,
    "black_level_dn": 0.0,
    "white_level": math.nan,
}
MAX_ADC_BITS = 32
# A half-float frame stores the clip value rounded by up to 2^-11 relatively: pixels within
# twice that of the declared white level count as clipped.
WHITE_LEVEL_TOLERANCE = 2.0**-10


def undeclared(name: str, value) -> bool:
    """A sensor header attribute left at its "not declared" value (not written to the file)."""
    if name not in HEADER_FIELDS:
        return False
    d = HEADER_FIELDS[name]
    return (isinstance(d, float) and math.isnan(d) and math.isnan(value)) or value == d


def adc_levels(adc_bits) -> float:
    """Highest DN of an adc_bits ADC."""
    return 2.0 ** int(adc_bits) - 1.0


def adc_gain(full_well_e, adc_bits, gain_e_per_dn=0.0) -> float:
    """e- per DN: as declared, else (0 or nan) the full well spread over the ADC's range."""
    g = float(gain_e_per_dn)
    return g if math.isfinite(g) and g > 0 else float(full_well_e) / adc_levels(adc_bits)


def clip_electrons(full_well_e, adc_bits, gain_e_per_dn=0.0, black_level_dn=0.0) -> float:
    """Electrons (above black) at the highest stored value: the well or the ADC's top DN,
    whichever clips first."""
    g = adc_gain(full_well_e, adc_bits, gain_e_per_dn)
    return min(float(full_well_e), (adc_levels(adc_bits) - float(black_level_dn)) * g)


def erf(x):
    """erf(x) for arrays (numpy has none; scipy is not a dependency), from erfc's
    Chebyshev-fitted form (Numerical Recipes' erfcc): relative error of erfc below 1.2e-7
    everywhere, so the DN probabilities' tails stay accurate."""
    z = np.abs(x)
    t = 1.0 / (1.0 + 0.5 * z)
    poly = (
        -z * z
        - 1.26551223
        + t
        * (
            1.00002368
            + t
            * (
                0.37409196
                + t
                * (
                    0.09678418
                    + t
                    * (
                        -0.18628806
                        + t
                        * (
                            0.27886807
                            + t
                            * (-1.13520398 + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277)))
                        )
                    )
                )
            )
        )
    )
    erfc = t * np.exp(poly)
    return np.where(x >= 0, 1.0 - erfc, erfc - 1.0)


def saturation_threshold(white_level) -> float | None:
    """Stored value at or above which a pixel counts as clipped (estimate.detect's
    saturation_level), or None when no white level is declared."""
    w = float(white_level)
    return w * (1.0 - WHITE_LEVEL_TOLERANCE) if math.isfinite(w) else None


@dataclass(frozen=True)
class Sensor:
    """A frame's declared sensor (HEADER_FIELDS; nan / 0 where not declared)."""

    full_well_e: float = math.nan
    adc_bits: int = 0
    gain_e_per_dn: float = math.nan
    black_level_dn: float = 0.0
    white_level: float = math.nan

    @property
    def declared(self) -> bool:
        return (
            math.isfinite(self.full_well_e)
            or self.adc_bits > 0
            or math.isfinite(self.gain_e_per_dn)
            or math.isfinite(self.white_level)
        )

    def model_values(self) -> dict:
        """The declared values among sensor_noise's parameters (full well, ADC bits, gain, black
        level): what its model side takes as given instead of its defaults."""
        out = {}
        if math.isfinite(self.full_well_e):
            out["full_well_e"] = self.full_well_e
        if self.adc_bits > 0:
            out["adc_bits"] = float(self.adc_bits)
        if math.isfinite(self.gain_e_per_dn):
            out["gain_e_per_dn"] = self.gain_e_per_dn
        if self.black_level_dn:
            out["black_level_dn"] = self.black_level_dn
        return out


def _number(v, name: str, where: str, integer: bool = False) -> float:
    if (
        isinstance(v, bool)
        or not isinstance(v, (int, float))
        or not math.isfinite(v)
        or (integer and v != int(v))
    ):
        raise DatasetError(
            f"{where}: {name} = {v!r}: expected a finite {'integer' if integer else 'number'}"
        )
    return float(v)


def check_declared(values: dict, where: str, white_key: str = "white_level") -> dict:
    """Check the declared sensor fields present in `values` (camera.json's, with white_key
    "white_level_dn", or a frame header's); returns them as numbers. DatasetError names `where`
    (the file), the field, its value and what was expected."""
    out = {}
    for name in ("full_well_e", "gain_e_per_dn", "black_level_dn", white_key):
        v = values.get(name)
        if v is not None and not (isinstance(v, float) and math.isnan(v)):  # nan: undeclared
            out[name] = _number(v, name, where)
    if values.get("adc_bits", 0) not in (0, None):
        out["adc_bits"] = int(_number(values["adc_bits"], "adc_bits", where, integer=True))
        if not 1 <= out["adc_bits"] <= MAX_ADC_BITS:
            raise DatasetError(
                f"{where}: adc_bits = {out['adc_bits']}: expected 1 <= adc_bits <= {MAX_ADC_BITS}"
            )
    for name in ("full_well_e", "gain_e_per_dn"):
        if name in out and out[name] <= 0:
            raise DatasetError(
                f"{where}: {name} = {out[name]!r}: expected > 0 "
                f"({'e-' if name == 'full_well_e' else 'e-/DN'})"
            )
    top = adc_levels(out["adc_bits"]) if "adc_bits" in out else math.inf
    black = out.get("black_level_dn", 0.0)
    if not 0 <= black < top:
        raise DatasetError(
            f"{where}: black_level_dn = {black!r}: expected 0 <= black_level_dn < "
            f"{'2^adc_bits - 1 = %g' % top if math.isfinite(top) else 'the ADC top'}"
        )
    if white_key in out and white_key.endswith("_dn") and not black < out[white_key] <= top:
        raise DatasetError(
            f"{where}: {white_key} = {out[white_key]!r}: expected black_level_dn "
            f"({black:g}) < {white_key} <= 2^adc_bits - 1"
            + (f" = {top:g}" if math.isfinite(top) else "")
        )
    if white_key in out and not white_key.endswith("_dn") and out[white_key] <= 0:
        raise DatasetError(f"{where}: {white_key} = {out[white_key]!r}: expected > 0")
    return out


# Blooming (effects/library/saturation.py has the physics and its source): the charge above a
# full well spills along the column and to the row neighbours. Here because both the effect
# (its render and model faces) and the lamp fit (estimate/lampfit_bloom.py) use it.
def _sweep(e: np.ndarray, give: np.ndarray, well: float, rows) -> None:
    """Carry `give` (charge each pixel passes on, (H, W)) along the columns through rows (in
    order), each pixel taking up to its room below the well; in place on e."""
    carry = np.zeros(e.shape[1])
    for i in rows:
        take = np.minimum(carry, well - e[i])
        e[i] += take
        carry = carry - take + give[i]


def bloom(signal: np.ndarray, well: float, row_share: float = 0.1) -> np.ndarray:
    """One channel (H, W) after its well clips at `well` (stored units) and the charge above
    it spills: row_share of it to the row neighbours (half each), the rest along the column
    (half up, half down), each pixel reached filled up to the well (module docstring).
    Returns a new float64 (H, W) array, every value <= well."""
    e = np.array(signal, dtype=np.float64)
    x = np.clip(e - well, 0.0, None)
    if not x.any():
        return e
    e = np.minimum(e, well)
    side = 0.5 * row_share * x
    e[:, 1:] += side[:, :-1]
    e[:, :-1] += side[:, 1:]
    x2 = np.clip(e - well, 0.0, None)  # a row neighbour filled past the well spills too
    e = np.minimum(e, well)
    col = 0.5 * ((1.0 - row_share) * x + x2)  # per direction
    H = e.shape[0]
    _sweep(e, col, well, range(H))
    _sweep(e, col, well, range(H - 1, -1, -1))
    return e
