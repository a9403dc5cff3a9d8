"""Large clipped lamps: the unclipped edge fitted, the clipped core and the bloom column left
out (estimate.lampfit_bloom.prefer_bloomed sends lamps of expected radius from
EDGE_FIT_MIN_RADIUS_PX here; issue 25).

Why: a lamp past its well keeps its position only in its edge. Drained (its clipped core as
tall as wide: is_bloomed), the core is censored (the model must reach the well there) and the
edge fitted (fit_clipped_edge). Bloomed, the charge running along a column depends on that
column's total and lands past the lamp, and a clipped pixel may be spill far from it: fitting
the whole bloomed lamp (estimate.lampfit_bloom.fit_bloomed) did not converge for lamps of
~11 px, and its accepted fits were 5-34 cm off (2026-12-24). So the clipped pixels and the
pixels the column's charge lands on are left out, the row share into the edge is fitted, and
the centre is the lamp's charge centroid (charge_centroid: the spill conserves charge), kept
only where the bloom-free edge fit agrees with it (refusal). A fit whose chi^2 per pixel says
the model does not explain the pixels is refused too: never a wrong centre called measured.
Measured (tools/pixel_costs.py --scale 0.6667, 2400 x 1600, lamps 7.8 px at twice the well,
8 frames): drained 1.28x / 1.15x the clean error (compensated / continuous-time), 8 of 8
usable; bloomed 1.13x / 1.08x, 7 of 8 (one refused: chi^2 per pixel 3.2); 9 x 2 frames: bloomed
error over bound 1.16 (its u variance from the column totals: estimate.bloom_noise).
"""

from __future__ import annotations

import numpy as np

EDGE_FIT_MIN_RADIUS_PX = 3.0  # lamps from this expected radius are fitted here
SKEW_PRIOR_SD = 0.1  # px/row, as estimate.lampfit_core's
SETTLED_PX = 1e-3  # a step moving the centre by less, lowering chi^2 by nothing: settled


def spill_landing(clipped: np.ndarray) -> np.ndarray:
    """Pixels (h, w) bool a column's bloom can end on: unclipped, right above or below a clipped
    pixel. The column's charge runs through full pixels and stops in the first one with room
    (frames.sensor.bloom), so any pixel it reached and left unclipped is one of these."""
    up = np.zeros_like(clipped)
    up[:-1] = clipped[1:]
    down = np.zeros_like(clipped)
    down[1:] = clipped[:-1]
    return (up | down) & ~clipped


def _sideways(x: np.ndarray) -> np.ndarray:
    """Each pixel's sum of its two row neighbours' x (h, w) or (h, w, k): the row share's
    receipt before the 0.5 s factor (frames.sensor.bloom's first step)."""
    out = np.zeros_like(x)
    out[:, 1:] += x[:, :-1]
    out[:, :-1] += x[:, 1:]
    return out


def edge_model(p, share, ue, ve, well, smear_per_skew=0.0, jacobian=False):
    """The unclipped pixels (h, w) of a lamp p (N_PARAMS, lamp_model's order) whose pixels
    above `well` spilled the share `share` of their excess into their row neighbours: the lamp
    plus 0.5 share (excess left + excess right). Valid wherever the column's spill does not
    land (spill_landing) and the pixel is not clipped. With jacobian: also d/d(p, share)
    (h * w, N_PARAMS + 1)."""
    from .lamp_model import exposure_smear

    m, G = exposure_smear(p[None], ue[None], ve[None], smear_per_skew, jacobian)
    m = m[0]
    excess = np.clip(m - well, 0.0, None)
    out = m + 0.5 * share * _sideways(excess)
    if not jacobian:
        return out, None
    h, w = m.shape
    G = G[0].reshape(h, w, -1)
    Gs = G + 0.5 * share * _sideways(G * (m > well)[:, :, None])
    J = np.concatenate([Gs, 0.5 * _sideways(excess)[:, :, None]], axis=2)
    return out, J.reshape(h * w, -1)


def fit_clipped_edge(
    win,
    org,
    use,
    clipped,
    well: float,
    noise,
    start,
    prior,
    bloomed: bool,
    smear_per_skew: float = 0.0,
    n_iter: int = 80,
    tol_px: float = 1e-4,
) -> dict:
    """Levenberg-Marquardt fit of a clipped lamp's unclipped edge, one window (h, w).

    The clipped core (clipped (h, w) bool, at or above `well`) is left out. bloomed False: a
    drained well, the clipped pixels censored (the model must reach the well there, one-sided),
    every other used pixel fitted, share held at 0. bloomed True: the clipped pixels and the
    column's landing pixels (spill_landing) left out, as the column's charge says nothing
    certain of the lamp (it depends on each column's total, and a clipped pixel may be spill
    far from the lamp), and the row share fitted (edge_model). start: (N_PARAMS,) lamp_model
    parameters; prior (mean, sd) px of a_u; a skew prior 0 +- SKEW_PRIOR_SD px/row.
    Returns {"p", "share", "cov" ((N_PARAMS, N_PARAMS) inverse Fisher, share marginalised),
    "chi2" (pixels and priors), "chi2_pixels", "n_pixels", "fitted" (h, w) the pixels used,
    "expected" (h, w), "converged", "iterations"}; never raises."""
    from .lamp_model import N_PARAMS

    h, w = win.shape
    ue = org[0] + np.arange(w + 1.0)
    ve = org[1] + np.arange(h + 1.0)
    fitted = use & ~clipped
    if bloomed:
        fitted &= ~spill_landing(clipped & use)
    cens = (use & clipped).ravel() if not bloomed else np.zeros(h * w, bool)
    sel = fitted.ravel()
    x = win.ravel()
    k = N_PARAMS + 1
    q = np.array([*start, 0.1 if bloomed else 0.0], dtype=float)
    free = np.ones(k, bool)
    free[k - 1] = bloomed
    # Bloomed, the lamp's top and bottom arcs are the column's: its height is not seen, and
    # the lamp is held round (a disk facing the camera; the rolling rows' stretch is ~1e-3, a
    # 6 degree view 0.5 %).
    free[3] = not bloomed
    q[3] = q[3] if not bloomed else 1.0
    pm = np.zeros(k)
    pp = np.zeros(k)
    pm[2], pp[2] = prior[0], 1.0 / prior[1] ** 2
    pp[6] = 1.0 / SKEW_PRIOR_SD**2

    def terms(q, jac):
        m, J = edge_model(q[:N_PARAMS], q[-1], ue, ve, well, smear_per_skew, jac)
        m = m.ravel()
        below = cens & (m < well)
        r = np.where(sel, x - m, np.where(below, well - m, 0.0))
        W = np.where(sel | below, 1.0 / noise.variance(np.where(below, well, m)), 0.0)
        return m, J, r, W

    def chi2_of(r, W, q):
        return float((r * r * W).sum() + (pp * (q - pm) ** 2).sum())

    m, J, r, W = terms(q, True)
    chi = chi2_of(r, W, q)
    lam, ok, it = 1e-3, False, 0
    A = np.eye(k)
    for it in range(1, n_iter + 1):
        J = J * free
        A = (J.T * W) @ J + np.diag(pp)
        g = (J.T * W) @ r + pp * (pm - q)
        D = np.where(np.diag(A) > 0, np.diag(A), 1.0)
        A_ = A + lam * np.diag(D) + np.diag(~free * 1.0)
        try:
            dq = np.linalg.solve(A_, g)
        except np.linalg.LinAlgError:
            break
        qn = q + dq
        qn[2] = max(qn[2], 0.25)
        qn[3] = max(qn[3], 0.2)
        qn[-1] = float(np.clip(qn[-1], 0.0, 1.0))
        mn, Jn, rn, Wn = terms(qn, True)
        # Judged with this iteration's weights (as estimate.lampfit_core: IRLS).
        chn = float((rn * rn * np.where(cens, Wn, W)).sum() + (pp * (qn - pm) ** 2).sum())
        step = float(np.abs(dq[:3]).max() + (abs(dq[3]) + abs(dq[6])) * q[2])
        gain = 0.0
        if chn <= chi * (1 + 1e-12):
            gain = chi - chn
            q, m, J, r, W, lam = qn, mn, Jn, rn, Wn, max(lam / 10, 1e-9)
            chi = chi2_of(r, W, q)
        else:
            lam *= 10
        # Converged: a step of nothing, or one that lowers chi^2 by nothing while the centre
        # moves by less than SETTLED_PX (a valley along the flux and the share).
        if step < tol_px or (gain < 1e-7 * chi and np.abs(dq[:2]).max() < SETTLED_PX):
            ok = True
            break
        if lam > 1e8:  # no step lowers chi^2 any more: a kink's minimum (a pixel's clip)
            ok = True
            break
    J = J * free
    A = (J.T * W) @ J + np.diag(pp)
    cov = np.full((N_PARAMS, N_PARAMS), np.nan)
    try:
        full = np.full((k, k), np.nan)  # (a held parameter's row and column NaN)
        full[np.ix_(free, free)] = np.linalg.inv(A[np.ix_(free, free)])
        cov[:, :] = full[:N_PARAMS, :N_PARAMS]
    except np.linalg.LinAlgError:
        ok = False
    ok = ok and bool(np.isfinite(cov[0, 0]) and cov[0, 0] > 0 and cov[1, 1] > 0)
    pix = float((r[sel] ** 2 * W[sel]).sum())
    return {
        "p": q[:N_PARAMS],
        "share": float(q[-1]),
        "cov": cov,
        "chi2": chi,
        "chi2_pixels": pix,
        "n_pixels": int(sel.sum()),
        "fitted": fitted,
        "expected": m.reshape(h, w),
        "converged": ok,
        "iterations": it,
    }


# A large clipped lamp's clipped pixels span this many times more rows than columns (+ 1 px):
# its charge bloomed along the columns (a drained lamp's clipped core is as tall as wide; a
# lamp at twice the well blooms to about twice its height).
BLOOMED_TALL = 1.25
BLOOMED_TALLER_PX = 2  # or this many rows more than columns (a mild bloom of a large lamp)
# The charge centroid of a bloomed lamp is kept where it agrees with the bloom-free edge fit
# within this many of the edge fit's sd (+ CENTROID_AGREE_PX) per axis.
CENTROID_AGREE_SIGMA = 4.0
CENTROID_AGREE_PX = 0.02
# A round clipped core bloomed all the same where charge sits where its columns' lands:
TALLER_ASPECT = 0.05  # the drained fit this much taller than wide (a disk: 1 to 0.5 %)
LANDING_EXCESS = 0.01  # mean residual there, of the well
LANDING_T = 6.0  # and standard errors
EDGE_MAX_CHI2_DOF = 3.0  # a large lamp's edge fit with a worse chi^2 / pixel is refused


def is_bloomed(clipped: np.ndarray) -> bool:
    """Whether a window's clipped pixels (h, w) bool run along the columns past a round core
    (BLOOMED_TALL)."""
    rows = np.flatnonzero(clipped.any(axis=1))
    cols = np.flatnonzero(clipped.any(axis=0))
    if rows.size == 0:
        return False
    height, width = rows[-1] - rows[0] + 1, cols[-1] - cols[0] + 1
    return height > min(BLOOMED_TALL * width + 1, width + BLOOMED_TALLER_PX)


def large_clipped_lamp(win, org, use, clipped, well, noise, prior, smear):
    """A clipped lamp of expected radius >= EDGE_FIT_MIN_RADIUS_PX (window (h, w), clipped
    (h, w) bool at or above `well`, prior (mean, sd) px of its radius, smear exposure / line
    time), as a LampFit: drained (its clipped core round: is_bloomed; the drained fit not
    stretched along the columns, no charge where a column's would land: spilled), the edge fit
    with the core censored (fit_clipped_edge); bloomed, the charge centroid (charge_centroid)
    with the bloom-free edge fit's size and flux. Its `checks` say what refusal judges once
    the frame's noise is final (estimate.frame_fit); converged False where the edge fit did
    not converge or the centroid could not be taken."""
    # From the window's charge centroid above its border's median (a clipped or bloomed lamp
    # keeps its centroid where it is symmetric; the censored fit f may have stopped anywhere),
    # the expected size, round, the flux spread over that size (the spill conserves charge),
    # at least at the well.
    h, w = win.shape
    x = np.where(use, win, np.nan)
    bg = float(np.nanmedian(np.concatenate([x[0], x[-1], x[:, 0], x[:, -1]])))
    bg = bg if np.isfinite(bg) else 0.0
    s = np.where(use, np.clip(win - bg, 0.0, None), 0.0)
    q = max(float(s.sum()), 1e-300)
    u0 = org[0] + float((s.sum(axis=0) * (np.arange(w) + 0.5)).sum()) / q
    v0 = org[1] + float((s.sum(axis=1) * (np.arange(h) + 0.5)).sum()) / q
    flux = float(np.where(use, win - bg, 0.0).sum())
    L0 = max(flux / (np.pi * prior[0] ** 2), well)
    start = np.array([u0, v0, prior[0], 1.0, L0, bg, 0.0])
    bloomed = is_bloomed(clipped & use)
    e = fit_clipped_edge(win, org, use, clipped, well, noise, start, prior, bloomed, smear)
    if not bloomed and (
        e["p"][3] > 1 + TALLER_ASPECT or spilled(win, e["expected"], clipped & use, well)
    ):
        # A mild bloom: the core about round, but the drained fit stretched along the
        # columns, or charge where the column's lands.
        bloomed = True
        e = fit_clipped_edge(win, org, use, clipped, well, noise, start, prior, True, smear)
    checks = {"chi2_pixels": e["chi2_pixels"], "dof": max(e["n_pixels"] - 8, 1)}
    extra = dict(expected=e["expected"], fitted_pixels=e["fitted"], checks=checks)
    if not bloomed:
        return as_fit(e["p"], e["cov"], e, e["n_pixels"], smear, **extra)
    uc, vc, var = charge_centroid(win, org, use, clipped, e["p"], noise, smear, well, e["share"])
    cov = e["cov"].copy()
    checks["centroid_minus_edge_px"] = (uc - e["p"][0], vc - e["p"][1])
    checks["edge_sd_px"] = tuple(np.sqrt(np.diag(cov)[:2]))
    cov[0:2, :] = 0.0
    cov[:, 0:2] = 0.0
    cov[0, 0], cov[1, 1] = var
    p = e["p"].copy()
    p[0], p[1] = uc, vc
    e["converged"] = e["converged"] and bool(np.isfinite(uc) and np.isfinite(vc))
    return as_fit(p, cov, e, e["n_pixels"], smear, centre="charge centroid", **extra)


def spilled(win, expected, clipped, well: float) -> bool:
    """Whether a drained fit's pixels where a column's charge would land (spill_landing) hold
    charge it does not explain: their mean residual above LANDING_EXCESS of the well and
    LANDING_T standard errors (the residuals' own spread: no noise model needed). A drained
    lamp's landing pixels are its top and bottom edge, as well fitted as the rest."""
    land = spill_landing(clipped)
    r = (win - expected)[land]
    if r.size < 3:
        return False
    se = float(r.std(ddof=1)) / np.sqrt(r.size)
    return bool(r.mean() > LANDING_EXCESS * well and r.mean() > LANDING_T * se)


def refusal(f) -> str:
    """Why a large clipped lamp's converged fit f (large_clipped_lamp, under the frame's final
    noise model) is not to be used, or "": its edge's chi^2 per degree of freedom above
    EDGE_MAX_CHI2_DOF (the model does not explain the pixels), or a charge centroid the
    bloom-free edge fit refuses (CENTROID_AGREE_SIGMA: the spill was not symmetric)."""
    c = f.checks
    if not c:
        return ""
    if c["chi2_pixels"] > EDGE_MAX_CHI2_DOF * c["dof"]:
        return (
            f"clipped edge fit chi^2/dof {c['chi2_pixels'] / c['dof']:.2f} "
            f"(> {EDGE_MAX_CHI2_DOF}): the model does not explain its pixels"
        )
    if "centroid_minus_edge_px" in c:
        d = np.abs(c["centroid_minus_edge_px"])
        lim = CENTROID_AGREE_SIGMA * np.array(c["edge_sd_px"]) + CENTROID_AGREE_PX
        if not np.all(d <= lim):
            return (
                f"bloomed: charge centroid {d[0]:.3f}, {d[1]:.3f} px from the bloom-free edge "
                f"fit (allowed {lim[0]:.3f}, {lim[1]:.3f}): the spill is not symmetric"
            )
    return ""


def charge_centroid(win, org, use, clipped, p, noise, smear=0.0, well=np.inf, share=0.0):
    """(u, v, (var_u, var_v)) px, px^2: a bloomed lamp's charge centroid above the background
    p[5]. The spill conserves charge: a share to the row neighbours by halves, the rest along
    the column, so u keeps the lamp's centroid (a lamp symmetric in each row). In v each
    column's excess goes by halves to the ends of its clipped run: the column's centroid
    becomes the midpoint of where its charge lands, which the run's whole-pixel ends quantise
    (a disk of 8 px at twice the well: up to 0.2 px in a column, 0.04 px over the lamp). So
    var_u is a centroid's: sum over columns (u_j - u)^2 Var(column j's charge) / q^2, each
    column's charge the shot noise of the lamp's light in it (p before the clip, at the
    charge centroid; its share of the spill to the row neighbours, `share` of the excess above
    `well`, moved) plus the window's rows' read noise (column_noise: the shot slope measured on
    the column totals themselves where the frame's noise has none); var_v that pixel noise
    plus the scatter of the clipped columns' centroids about their line (the skew) over their
    number: the quantisation measured on the lamp itself. NaN where the clipped pixels reach
    the window's top or bottom row (charge may have run out of it) or the window leaves the
    frame."""
    from .bloom_noise import RADIUS_SEARCH, column_model, column_noise, scaled_rss

    h, w = win.shape
    nan = float("nan")
    rows = np.flatnonzero((clipped & use).any(axis=1))
    if rows.size == 0 or rows[0] == 0 or rows[-1] == h - 1 or not use.all():
        return nan, nan, (nan, nan)
    uc = org[0] + np.arange(w) + 0.5
    vc = org[1] + np.arange(h) + 0.5
    s = win - p[5]
    q = float(s.sum())
    if not q > 0:
        return nan, nan, (nan, nan)
    u = float((s.sum(axis=0) * uc).sum() / q)
    v = float((s.sum(axis=1) * vc).sum() / q)
    ue = org[0] + np.arange(w + 1.0)
    ve = org[1] + np.arange(h + 1.0)
    pc = np.array(p, float)
    pc[0], pc[1] = u, v
    totals = s.sum(axis=0)
    # The lamp's light (h, w) above the background at the charge centroid, its radius the one
    # (within RADIUS_SEARCH of the edge fit's) whose column totals match the charge's best.
    light, M = min(
        (column_model(pc, f, ue, ve, smear, well, share) for f in RADIUS_SEARCH),
        key=lambda lm: scaled_rss(totals, lm[1]),
    )
    shot = column_noise(totals, M, noise, h)
    # u: each column's charge as it is (the bloom keeps it in the column), its shot noise and
    # its rows' read noise; v: each pixel's light before the spill, scaled to the charge.
    var_col = shot * np.clip(totals, 0.0, None) + h * noise.read_var
    var_u = float(((uc - u) ** 2 * var_col).sum() / q**2)
    scale = float((totals * M).sum() / max(float((M * M).sum()), 1e-300))
    var = noise.read_var + shot * np.clip(scale * light, 0.0, None)
    var_v = float(((vc[:, None] - v) ** 2 * var).sum() / q**2)
    return u, v, (var_u, var_v + column_scatter(s, clipped, uc, vc))


def column_scatter(s, clipped, uc, vc) -> float:
    """Variance (px^2) of a lamp's v centroid from its clipped columns' centroids' scatter:
    each column's charge-weighted v about a line in u (least squares, weights the columns'
    charge), the weighted residual variance over the effective number of columns."""
    cols = np.flatnonzero(clipped.any(axis=0))
    if cols.size < 4:
        return float("nan")
    qc = s[:, cols].sum(axis=0)
    vcol = (s[:, cols] * vc[:, None]).sum(axis=0) / qc
    wgt = np.clip(qc, 0.0, None)
    A = np.stack([np.ones(cols.size), uc[cols] - uc[cols].mean()], axis=1)
    coef = np.linalg.lstsq(A * np.sqrt(wgt)[:, None], vcol * np.sqrt(wgt), rcond=None)[0]
    r = vcol - A @ coef
    n_eff = wgt.sum() ** 2 / (wgt**2).sum()
    return float((wgt * r * r).sum() / wgt.sum() / max(n_eff - 2, 1.0))


def as_fit(p, cov, b: dict, n_pixels: int, smear: float, **extra):
    """A LampFit of parameters p (lamp_model's order) from a fit's dict b ("chi2",
    "converged", "iterations"); extra: LampFit's optional fields."""
    from .lampfit_core import LampFit

    return LampFit(
        u=float(p[0]),
        v=float(p[1]),
        a_u=float(p[2]),
        a_v=float(p[2] * p[3]),
        amplitude=float(p[4]),
        background=float(p[5]),
        skew=float(p[6]),
        cov=cov,
        chi2=b["chi2"],
        n_pixels=n_pixels,
        n_censored=0,
        converged=b["converged"],
        iterations=b["iterations"],
        smear_per_skew=float(smear),
        **extra,
    )
