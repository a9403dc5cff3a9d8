"""A codec's ringing as detection leaves it out (estimate.codec has the physics): blobs next
to a brighter one, within the codec's reach and under its ringing fraction of that one's peak.
Units: px (image frame), stored units for levels.
"""

from __future__ import annotations

import math

import numpy as np

# Ringing left out up to MARGIN x the calibrated fraction and REACH_MARGIN_PX beyond its reach:
# the calibration's 96 lamps see most, not all, block phases and lamp shapes.
MARGIN = 1.5
REACH_MARGIN_PX = 3.0
# When no white level is declared, a lamp's core is taken at this fraction of full scale (the
# compression effect's default: radiance 1 stored under 1.25).
DEFAULT_PEAK_FRACTION = 0.8


def radius_key(radius_px: float) -> float:
    """A lamp radius on 0.25 px steps within [0.5, 24] px (cached calibrations)."""
    return round(min(max(float(radius_px), 0.5), 24.0) * 4.0) / 4.0  # 0.25 px steps (cache)


def level_key(codec, peak: float) -> float:
    """A lamp's peak as a fraction of full scale, in 0.1 steps (cache)."""
    pf = peak / codec["full_scale"] if np.isfinite(peak) and peak > 0 else DEFAULT_PEAK_FRACTION
    return min(max(round(pf * 10.0) / 10.0, 0.1), 1.0)


def ringing(codec, blobs) -> tuple[float, float]:
    """(fraction, reach px) under which a blob next to a brighter one is the codec's ringing,
    for the brightest blob's size and level (MARGIN, REACH_MARGIN_PX)."""
    top = blobs[0]
    pf = level_key(codec, top.peak)
    n = codec.noise(radius_key(math.sqrt(top.area_px / math.pi)), pf * codec["full_scale"])
    return MARGIN * n["ringing_fraction"], n["ringing_reach_px"] + REACH_MARGIN_PX


def ringing_blobs(blobs, fraction: float, reach_px: float) -> list[int]:
    """Indices of the blobs (brightest first, estimate.blob.Blob) that are a brighter blob's
    ringing: within reach_px (Chebyshev, between the dim blob's centroid and the bright one's
    bounding box) and with a peak at most fraction x its peak; or inside its bounding box,
    whatever their peak (a few pixels of the lamp's own edge the codec cut off it: H.264 crf 23
    on a 6 px lamp, measured 2026-12-25)."""
    out = []
    for i, b in enumerate(blobs):
        for a in blobs[:i]:
            x0, y0, w, h = a.bbox
            du = max(x0 - b.u, b.u - (x0 + w), 0.0)
            dv = max(y0 - b.v, b.v - (y0 + h), 0.0)
            inside = du == 0.0 and dv == 0.0
            if inside or (max(du, dv) <= reach_px and b.peak <= fraction * a.peak):
                out.append(i)
                break
    return out


def without_ringing(codec, blobs) -> tuple[list, int, str]:
    """(blobs kept, how many were left out as a brighter blob's codec ringing, a note saying so
    or ""); blobs sorted brightest first."""
    if len(blobs) < 2:
        return blobs, 0, ""
    frac, reach = ringing(codec, blobs)
    drop = set(ringing_blobs(blobs, frac, reach))
    if not drop:
        return blobs, 0, ""
    note = (
        f"{len(drop)} blob(s) left out as the codec's ringing (peak <= {frac:.2f} x a "
        f"brighter blob's, within {reach:.0f} px)"
    )
    return [b for i, b in enumerate(blobs) if i not in drop], len(drop), note
