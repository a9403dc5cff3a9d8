"""Saturated lamps whose charge bloomed: a fit of the clipped, bloomed lamp's pixels.

Why: a pixel past its full well either drains the excess (an anti-blooming drain: the pixel
clips, and the lamp fit's censoring is exact: estimate.lampfit) or spills it into its column
and row neighbours (effects.library.saturation.bloom: charge conserved, the column's pixels
filled to the well beyond the lamp and the first one past them in part). Censoring a bloomed
lamp's clipped pixels tells the fit the lamp covers the column's spill: a lamp 2.2 px in
radius at twice the well moved by 0.03 px (u) and 0.07 px (v) rms, worse than fitting it as
linear (0.006, 0.04 px; 60 lamps, read noise 1 % of the well, 2026-12-25); with this fit
0.009, 0.005 px (one lamp of the 60 0.065 px off, the rest within 0.007). Here the model is
the lamp's exact pixel-integrated disk (estimate.lamp_model.ellipse_box_area), clipped and
bloomed at the well with the sideways share fitted: q = (u0, v0, a, L, B, row_share) px, px,
px, signal per covered area, background, 1. Held: a round lamp (aspect 1) read at one instant
(no rolling-shutter skew, no exposure smear): a lamp saturated at short range spans few rows.
fit_lamps keeps whichever of this and the censored fit explains the window's pixels better
(chi^2 over the same pixels, the clipped ones at the well), so a drained lamp keeps its
censored fit. Rendered (small preset, 8 m, shot and read noise, lamps at 2x the well):
position RMS 1.49 x the unsaturated frames' with this fit, 6.8 x with the bloomed lamps
censored; drained lamps 1.23 x censored, 5.0 x fitted as linear (tools/camera_limits_costs.py).
Lamps of expected radius EDGE_FIT_MIN_RADIUS_PX and more are not fitted whole: their edge is,
the clipped core and the bloom column left out (estimate.lampfit_clipped).
"""

from __future__ import annotations

import numpy as np

from frames.sensor import bloom

from .lamp_model import ellipse_box_area
from .lampfit_clipped import EDGE_FIT_MIN_RADIUS_PX, as_fit, large_clipped_lamp

N_BLOOM_PARAMS = 6
SETTLED_PX = 1e-3
_STEP = np.array([1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])  # finite-difference steps (relative: L, B)


def bloomed_lamp(q: np.ndarray, u_edges: np.ndarray, v_edges: np.ndarray, well: float):
    """Expected pixels (h, w) of one lamp with parameters q (N_BLOOM_PARAMS,), clipped and
    bloomed at `well` (the frame's units); u_edges (w + 1,), v_edges (h + 1,) px."""
    u0, v0, a, L, B, share = q
    area = ellipse_box_area(
        np.array([u0]), np.array([v0]), np.array([a]), np.array([a]), u_edges[None], v_edges[None]
    )[0]
    return bloom(B + L * area, well, float(np.clip(share, 0.0, 1.0)))


def _jacobian(q, ue, ve, well, m0):
    """Central differences of bloomed_lamp in q, (h * w, N_BLOOM_PARAMS): bloom is piecewise
    linear (min / max), so no closed form is simpler."""
    cols = []
    for k in range(N_BLOOM_PARAMS):
        h = _STEP[k] * (max(abs(q[k]), 1e-3) if k in (3, 4) else 1.0)
        qp, qm = q.copy(), q.copy()
        qp[k] += h
        qm[k] -= h
        cols.append(
            ((bloomed_lamp(qp, ue, ve, well) - bloomed_lamp(qm, ue, ve, well)) / (2 * h)).ravel()
        )
    return np.stack(cols, axis=1)


def fit_bloomed(
    win, org, use, noise, start, prior, well: float, n_iter: int = 60, tol_px: float = 1e-4
) -> dict:
    """Levenberg-Marquardt fit of one window (h, w) to bloomed_lamp: use (h, w) bool the pixels
    in the likelihood (clipped ones included, at the well), noise an estimate.pixel_noise.
    PixelNoise (variance of the model's pixels), start (u0, v0, a, L, B) from the censored
    fit, prior (mean, sd) px of a. Returns {"q", "cov" (N_BLOOM_PARAMS square, inverse
    Fisher), "chi2" (pixels and prior), "converged", "iterations"}; never raises."""
    h, w = win.shape
    ue = org[0] + np.arange(w + 1.0)
    ve = org[1] + np.arange(h + 1.0)
    x, sel = win.ravel(), use.ravel()
    q = np.array([*start, 0.1], dtype=float)
    pm, pp = prior[0], 1.0 / prior[1] ** 2

    def chi2_of(q):
        m = bloomed_lamp(q, ue, ve, well).ravel()
        var = noise.variance(m)
        r = (x - m)[sel]
        return float((r * r / var[sel]).sum() + pp * (q[2] - pm) ** 2), m, var

    chi, m, var = chi2_of(q)
    lam, ok, it, moved = 1e-3, False, 0, np.inf
    A = np.eye(N_BLOOM_PARAMS)
    for it in range(1, n_iter + 1):
        J = _jacobian(q, ue, ve, well, m)[sel]
        Wt = 1.0 / var[sel]
        A = (J.T * Wt) @ J
        A[2, 2] += pp
        g = (J.T * Wt) @ (x - m)[sel]
        g[2] += pp * (pm - q[2])
        D = np.where(np.diag(A) > 0, np.diag(A), 1.0)
        try:
            dq = np.linalg.solve(A + lam * np.diag(D) + 1e-12 * np.eye(N_BLOOM_PARAMS), g)
        except np.linalg.LinAlgError:
            break
        qn = q + dq
        qn[2] = max(qn[2], 0.25)
        qn[5] = float(np.clip(qn[5], 0.0, 1.0))
        chn, mn, varn = chi2_of(qn)
        if chn <= chi * (1 + 1e-12):
            gain, moved = chi - chn, float(np.abs(qn[:3] - q[:3]).max())
            q, chi, m, var, lam = qn, chn, mn, varn, max(lam / 10, 1e-9)
        else:
            gain, lam = 0.0, lam * 10
        # Converged: a step of nothing, or none that lowers chi^2 any more (bloom's kinks,
        # where the clip switches a pixel on and off, leave a minimum that refuses steps).
        if np.abs(dq[:3]).max() < tol_px or lam > 1e6 or 0 < gain < 1e-6 * chi:
            ok = True
            break
    try:
        cov = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        cov = np.full((N_BLOOM_PARAMS, N_BLOOM_PARAMS), np.nan)
        ok = False
    # A fit still crawling along a kink by less than SETTLED_PX a step has settled there.
    ok = (ok or moved < SETTLED_PX) and bool(
        np.isfinite(cov[0, 0]) and cov[0, 0] > 0 and cov[1, 1] > 0
    )
    return {"q": q, "cov": cov, "chi2": chi, "converged": ok, "iterations": it}


# A bloomed fit replaces the censored one where its chi^2 over the same pixels is lower by this
# much: it has one parameter more than a drained lamp needs (the sideways share).
BLOOM_PREFERRED_CHI2 = 10.0


def prefer_bloomed(fits, idx, win, org, use, cens, level, noise, prior, smear) -> list:
    """fits with each clipped window's lamp (idx) refitted: below EDGE_FIT_MIN_RADIUS_PX
    (expected radius) as bloomed (fit_bloomed: the clipped pixels at the well, the spill
    modelled), kept where it explains the pixels better than the censored fit by
    BLOOM_PREFERRED_CHI2; from it, on its edge (estimate.lampfit_clipped.large_clipped_lamp).
    smear: (n,) exposure / line time."""
    from .lampfit_core import lamp_params

    fits = list(fits)
    lamp_index = [0, 1, 2, 4, 5]  # q's u0, v0, a, L, B in lamp_model's parameter order
    for i in idx:
        f = fits[i]
        seen = use[i] | cens[i]
        raw = np.where(cens[i], level[i], win[i])
        if prior[i, 0] >= EDGE_FIT_MIN_RADIUS_PX:
            fits[i] = large_clipped_lamp(
                raw, org[i], seen, cens[i], level[i], noise, prior[i], smear[i]
            )
            continue
        # From the censored fit, and at the expected size with its flux (the censored fit
        # stretches the lamp along the bloomed column).
        first = lamp_params(f)[lamp_index]
        sized = first.copy()
        sized[2] = prior[i, 0]
        sized[3] = first[3] * f.a_u * f.a_v / prior[i, 0] ** 2
        tries = [
            fit_bloomed(raw, org[i], seen, noise, q0, prior[i], level[i]) for q0 in (first, sized)
        ]
        b = min(tries, key=lambda t: (not t["converged"], t["chi2"]))
        # The margin in units of the better fit's chi^2 per pixel (1 under the right noise
        # model; the pixels' variance under unit weights, where no noise was measured).
        scale = max(min(b["chi2"], f.chi2) / max(int(seen.sum()), 1), 1e-300)
        if not b["converged"] or b["chi2"] > f.chi2 - BLOOM_PREFERRED_CHI2 * scale:
            continue
        cov = np.full((7, 7), np.nan)
        cov[np.ix_(lamp_index, lamp_index)] = b["cov"][:5, :5]
        q = b["q"]
        fits[i] = as_fit(
            np.array([q[0], q[1], q[2], 1.0, q[3], q[4], 0.0]), cov, b, int(seen.sum()), 0.0
        )
    return fits
