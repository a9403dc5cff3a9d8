"""The pixel noise of a bloomed lamp's charge centroid (estimate.lampfit_clipped.charge_centroid),
measured on the lamp's own column totals where the frame's noise model has no shot term.

Why: a bloomed lamp's charge is conserved along its columns (frames.sensor.bloom), so the u of its
charge centroid moves only with the columns' totals, each the shot noise of the lamp's light in
that column plus its rows' read noise. The frame's noise model takes its shot slope from the
fitted edge pixels, and a bloomed lamp's unclipped edge is thin (a 4.5 px lamp at twice the
well: ~10 lit pixels, their residuals at the read noise after 8 parameters): the slope came out
0 and the u sd 0.35x its spread over noise draws (tests/test_bloomed_bound.py, 2026-12-25).
Units: the frame's (stored, linear), px.
"""

from __future__ import annotations

import numpy as np

RADIUS_SEARCH = np.linspace(0.85, 1.15, 31)  # x the edge fit's radius (column_model)


def column_model(p, factor, ue, ve, smear, well, share):
    """(light (h, w), column totals (w,)) above the background p[5] of the lamp p with its
    radius times factor: the light before the clip, and each column's charge once the share
    of its excess above `well` that went to the row neighbours moved with it (the rest stays
    in the column: the bloom conserves it)."""
    from .lamp_model import lamp_model

    q = np.array(p, float)
    q[2] *= factor
    light = lamp_model(q[None], ue[None], ve[None], smear)[0] - q[5]
    x = np.clip(light - (well - q[5]), 0.0, None).sum(axis=0)  # each column's excess
    M = light.sum(axis=0) - share * x
    M[1:] += 0.5 * share * x[:-1]
    M[:-1] += 0.5 * share * x[1:]
    return light, M


def scaled_rss(totals, M) -> float:
    """Residual sum of squares of column totals (w,) about the column model M (w,) scaled to
    them by least squares."""
    a = float((totals * M).sum() / max(float((M * M).sum()), 1e-300))
    return float(((totals - a * M) ** 2).sum())


def column_noise(totals, M, noise, n_rows: int) -> float:
    """Shot slope (variance per unit signal) of a bloomed lamp's charge: the frame's noise's
    (noise.shot_per_unit), or, where larger and the noise is not declared, the one its column
    totals (totals (w,), above the background) show about the lamp's (M (w,): column_model)
    scaled to them: least squares of r_j^2 - n_rows read_var = slope x a M_j over the lit
    columns, times their number over it less 3 (the scale, the radius and the centroid taken
    from them). Why: the frame's slope comes from the lamps' fitted edge pixels, and a bloomed
    lamp's edge is thin (a 4.5 px lamp at twice the well: ~10 unclipped lit pixels, residuals
    at the read noise), so it was 0 and the centroid's u sd 0.35x its spread over noise draws
    (2026-12-25); the lamp's charge, all of it in the column totals, holds the shot noise."""
    k = float(noise.shot_per_unit)
    if str(noise.source).startswith("declared") or not M.max() > 0:
        return k
    lit = M > 0.05 * M.max()
    n = int(lit.sum())
    if n < 6:
        return k
    a = float((totals * M).sum() / (M * M).sum())  # the lamp's scale (its flux from the charge)
    r = totals - a * M
    m = a * M[lit]
    slope = float((m * (r[lit] ** 2 - n_rows * noise.read_var)).sum() / (m * m).sum())
    return max(k, slope * n / (n - 3))
