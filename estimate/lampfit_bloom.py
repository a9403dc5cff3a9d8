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
On a colour mosaic (mosaic_bloomed) the stored sites are fitted, each site's light g L area
bloomed at the white level, the weaker colours' gains g fitted with the lamp (a bloomed
frame's measured gains read the spill: G 0.43 for 0.1); kept where the spill explains the
sites better than a clip alone (MOSAIC_BLOOM_PREFERRED_CHI2). Measured (tools/mosaic_costs.py,
small preset, 32 frames, RGGB at twice the well, bloomed): 31 usable, 2.39x / 2.02x the clean
error, error over bound 0.41 / 0.92 (before: 10 usable, 18.7x / 35.5x, 1.34 / 1.76).
"""

from __future__ import annotations

import numpy as np

from frames.response import MIN_SITE_GAIN
from frames.sensor import bloom

from .lamp_model import ellipse_box_area
from .lampfit_clipped import EDGE_FIT_MIN_RADIUS_PX, as_fit, large_clipped_lamp

N_BLOOM_PARAMS = 6
SETTLED_PX = 1e-3
_STEP = np.array([1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])  # finite-difference steps (relative: L, B)


def bloomed_lamp(q, u_edges, v_edges, well: float, sites=None, drained: bool = False):
    """Expected pixels (h, w) of one lamp with parameters q (N_BLOOM_PARAMS,), clipped and
    bloomed at `well` (the frame's units); u_edges (w + 1,), v_edges (h + 1,) px. sites: a
    colour mosaic's (h, w) int class of each site (0 the lamp's strongest colour, gain 1; k its
    k-th weaker colour, gain q[N_BLOOM_PARAMS + k - 1]), q then carrying those gains: the
    stored mosaic is bloomed, so each site's light g L area first, the spill after. None: grey.
    drained: clipped at the well with no spill (an anti-blooming drain; q's share unused)."""
    u0, v0, a, L, B, share = q[:N_BLOOM_PARAMS]
    area = ellipse_box_area(
        np.array([u0]), np.array([v0]), np.array([a]), np.array([a]), u_edges[None], v_edges[None]
    )[0]
    if sites is not None:
        area = area * np.concatenate([[1.0], q[N_BLOOM_PARAMS:]])[sites]
    if drained:
        return np.minimum(B + L * area, well)
    return bloom(B + L * area, well, float(np.clip(share, 0.0, 1.0)))


def _jacobian(q, ue, ve, well, sites=None, drained=False):
    """Central differences of bloomed_lamp in q, (h * w, q.size): bloom is piecewise linear
    (min / max), so no closed form is simpler."""
    cols = []
    for k in range(q.size):
        h = _STEP[k] * (max(abs(q[k]), 1e-3) if k in (3, 4) else 1.0) if k < 6 else 1e-4
        qp, qm = q.copy(), q.copy()
        qp[k] += h
        qm[k] -= h
        cols.append(
            (
                (
                    bloomed_lamp(qp, ue, ve, well, sites, drained)
                    - bloomed_lamp(qm, ue, ve, well, sites, drained)
                )
                / (2 * h)
            ).ravel()
        )
    return np.stack(cols, axis=1)


def fit_bloomed(
    win,
    org,
    use,
    noise,
    start,
    prior,
    well: float,
    n_iter: int = 60,
    tol_px: float = 1e-4,
    sites=None,
    gains=(),
    drained: bool = False,
) -> dict:
    """Levenberg-Marquardt fit of one window (h, w) to bloomed_lamp: use (h, w) bool the pixels
    in the likelihood (clipped ones included, at the well), noise an estimate.pixel_noise.
    PixelNoise (variance of the model's pixels), start (u0, v0, a, L, B) from the censored
    fit, prior (mean, sd) px of a. sites, gains: a mosaic's site classes (bloomed_lamp) and
    the weaker colours' gains to start from (fitted with the lamp: the site gains a bloomed
    frame shows are the spill's, frames.response.estimate_site_gains), win then the stored
    mosaic; drained: the lamp clipped with no spill (its share held). Returns {"q", "cov"
    (q.size square, inverse Fisher), "chi2" (pixels and prior), "converged", "iterations"};
    never raises."""
    h, w = win.shape
    ue = org[0] + np.arange(w + 1.0)
    ve = org[1] + np.arange(h + 1.0)
    x, sel = win.ravel(), use.ravel()
    q = np.array([*start, 0.1, *gains], dtype=float)
    n_q = q.size
    pm, pp = prior[0], 1.0 / prior[1] ** 2

    def chi2_of(q):
        m = bloomed_lamp(q, ue, ve, well, sites, drained).ravel()
        var = noise.variance(m)
        r = (x - m)[sel]
        return float((r * r / var[sel]).sum() + pp * (q[2] - pm) ** 2), m, var

    chi, m, var = chi2_of(q)
    lam, ok, it, moved = 1e-3, False, 0, np.inf
    A = np.eye(n_q)
    for it in range(1, n_iter + 1):
        J = _jacobian(q, ue, ve, well, sites, drained)[sel]
        Wt = 1.0 / var[sel]
        A = (J.T * Wt) @ J
        A[2, 2] += pp
        A[5, 5] += 1.0 if drained else 0.0  # (a share the drained model does not use: held)
        g = (J.T * Wt) @ (x - m)[sel]
        g[2] += pp * (pm - q[2])
        D = np.where(np.diag(A) > 0, np.diag(A), 1.0)
        try:
            dq = np.linalg.solve(A + lam * np.diag(D) + 1e-12 * np.eye(n_q), g)
        except np.linalg.LinAlgError:
            break
        qn = q + dq
        qn[2] = max(qn[2], 0.25)
        qn[5] = float(np.clip(qn[5], 0.0, 1.0))
        qn[N_BLOOM_PARAMS:] = np.clip(qn[N_BLOOM_PARAMS:], MIN_SITE_GAIN, 1.0)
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
    # (the share and the gains lie in [0, 1]: a prior of sd 1 keeps a lamp barely past its well,
    # whose spill the pixels do not show, from an information singular in them)
    held = np.zeros(n_q)
    held[5:] = 1.0
    try:
        cov = np.linalg.inv(A + np.diag(held))
    except np.linalg.LinAlgError:
        cov = np.full((n_q, n_q), np.nan)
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


# On a mosaic the bloom model replaces the drained one where it lowers chi^2 over the same sites by
# this many times chi^2 per site: drained lamps (tools/mosaic_costs.py bayer_clipped, 64 lamps)
# gained at most 25 from the spill's freedom (free gains let it mimic small misfits), bloomed ones
# (bayer_bloomed) 177 to 50 000 (2026-12-25).
MOSAIC_BLOOM_PREFERRED_CHI2 = 100.0


def site_classes(gain_win: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(classes (h, w) int, gains (k,)): a mosaic window's site gains (h, w) as bloomed_lamp's
    classes, 0 the largest gain (the lamp's own colour, 1), then the weaker ones in order, and
    those weaker gains relative to the largest (the fit's start)."""
    g = np.round(np.asarray(gain_win, dtype=np.float64), 9)
    values = np.unique(g)[::-1]  # largest first
    classes = np.searchsorted(-values, -g)
    return classes, values[1:] / values[0]


def mosaic_bloomed(stored, org, use, clipped, gain_win, well, noise, radius_px, flux_start):
    """A clipped lamp on a colour mosaic fitted with its spill modelled (bloomed_lamp with site
    classes): stored (h, w) the window's linear mosaic (clipped sites at the well), use (h, w)
    its pixels, clipped (h, w) those at the well, gain_win (h, w) the site gains (the weaker
    colours' fitted with the lamp from there and from a quarter of them: a frame's measured
    gains read the spill), well the white level (stored units), radius_px the expected
    radius, flux_start (u0, v0, a, L, B) the grey start. Returns (LampFit, its q) of the best
    converged start, or (None, None)."""
    classes, g0 = site_classes(gain_win)
    rad = float(radius_px) if radius_px is not None and np.isfinite(radius_px) else flux_start[2]
    prior = np.array([rad, 0.15 * rad])
    ue = org[0] + np.arange(stored.shape[1] + 1.0)
    ve = org[1] + np.arange(stored.shape[0] + 1.0)
    tries = []
    for scale in (1.0, 0.25):
        gains = np.clip(g0 * scale, MIN_SITE_GAIN, 1.0)
        q0 = np.array([flux_start[0], flux_start[1], rad, 1.0, 0.0, 0.1, *gains])
        # The flux from the charge: bloom conserves it inside the window.
        unit = bloomed_lamp(q0, ue, ve, np.inf, classes)
        charge = float(np.clip(stored - np.median(stored[~clipped & use]), 0, None)[use].sum())
        q0[3] = charge / max(float(unit[use].sum()), 1e-300)
        tries.append(
            fit_bloomed(stored, org, use, noise, q0[:5], prior, well, sites=classes, gains=gains)
        )
    ok = [t for t in tries if t["converged"]]
    if not ok:
        return None, None
    b = min(ok, key=lambda t: t["chi2"])
    # Bloomed, not drained: the spill must explain the same pixels better than a clip alone
    # (as prefer_bloomed judges a grey lamp), or the lamp keeps its censored fit.
    d = fit_bloomed(
        stored,
        org,
        use,
        noise,
        b["q"][:5],
        prior,
        well,
        sites=classes,
        gains=b["q"][6:],
        drained=True,
    )
    scale = max(min(b["chi2"], d["chi2"]) / max(int(use.sum()), 1), 1e-300)
    if not d["converged"] or b["chi2"] > d["chi2"] - MOSAIC_BLOOM_PREFERRED_CHI2 * scale:
        return None, None
    q = b["q"]
    cov = np.full((7, 7), np.nan)
    idx = [0, 1, 2, 4, 5]
    cov[np.ix_(idx, idx)] = b["cov"][:5, :5]
    fit = as_fit(np.array([q[0], q[1], q[2], 1.0, q[3], q[4], 0.0]), cov, b, int(use.sum()), 0.0)
    return fit, q
