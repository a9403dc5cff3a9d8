"""The lamp fit's core: one Levenberg-Marquardt pass over many lamp windows at once, from given
starts under given priors, and its result (LampFit). The passes that call it (several starts for
small lamps, the exposure smear, the pair's shared size) are estimate.lampfit.fit_lamps.

Model: estimate.lamp_model (the exact pixel-integrated ellipse, rolling rows, exposure smear);
noise: estimate.pixel_noise. The fit is Gauss-Newton on the Gaussian approximation of the
likelihood with variances from the current model (iteratively reweighted: the ML centre to first
order); its covariance is the inverse Fisher information G^T W G, which is also what the
Cramer-Rao bound uses. Censored pixels (at or above a level) count only while the model falls
below it. How the fitted centre answers rows read at their own instants: estimate.row_response.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .lamp_model import N_PARAMS, exposure_smear, lamp_model
from .row_response import ROW_MARGIN_PX, RowResponse

SKEW_PRIOR_SD = 0.1  # px/row: a loose prior (a lamp of 2-3 rows shows little skew)
MIN_SEMI_AXIS_PX = 0.25
# Below this semi-axis a lamp spans two or three rows, and its row split fixes one combination
# of v0 and a_v only: the aspect is then held at its start (1 for a round lamp), else fitted.
MIN_FREE_ASPECT_PX = 2.0


@dataclass
class LampFit:
    """One lamp's fitted image. Coordinates px, image frame; cov is the inverse Fisher
    information of (u0, v0, a_u, aspect, L, B, skew) under the noise model and the priors
    (absolute: px^2 for the centre; NaN rows for a parameter held fixed)."""

    u: float
    v: float
    a_u: float
    a_v: float
    amplitude: float
    background: float
    skew: float  # px of u per row (rolling shutter's staircase)
    cov: np.ndarray  # (6, 6)
    chi2: float  # sum of squared normalised residuals over the used pixels
    n_pixels: int  # pixels in the likelihood (censored ones left out)
    n_censored: int  # pixels at or above the white level, left out
    converged: bool
    iterations: int
    smear_per_skew: float = 0.0  # exposure / line time the model used (0: no smear modelled)
    # What estimate.row_response.row_time_shift needs (how the fitted centre answers each row
    # showing the lamp where and as large as it was when that row was read); None without an
    # information matrix.
    row_response: "RowResponse | None" = None
    # A clipped lamp fitted by estimate.lampfit_bloom: its model's pixels (h, w) and the pixels
    # in its likelihood (h, w) bool, for the noise measured on its residuals
    # (estimate.frame_fit.measured_noise); None: lamp_model over the unclipped pixels.
    expected: "np.ndarray | None" = None
    fitted_pixels: "np.ndarray | None" = None
    centre: str = "fit"  # "charge centroid": a bloomed lamp's (estimate.lampfit_bloom)
    checks: "dict | None" = None  # what estimate.lampfit_bloom.refusal judges (None: nothing)
    prior_chi2: float = 0.0  # the priors' part of chi2 (size, skew: not the pixels')

    @property
    def var_u(self) -> float:
        return float(self.cov[0, 0])

    @property
    def var_v(self) -> float:
        return float(self.cov[1, 1])


def lamp_params(f: LampFit) -> np.ndarray:
    """A fit's parameter vector (N_PARAMS,), in lamp_model's order."""
    return np.array([f.u, f.v, f.a_u, f.a_v / f.a_u, f.amplitude, f.background, f.skew])


def fit_from_starts(
    win, org, use, cens, level, floor, noise, start, prior, n_iter, tol_px, smear, site_gain=None
) -> list[LampFit]:
    """The fit of estimate.lampfit.fit_lamps from given starts: win (n, h, w) with unused
    pixels zeroed, use (n, h, w) bool, cens (n, h, w) bool censored pixels at or above level
    (n,), floor (n,) the noise's floor per window (NaN: none; PixelNoise.observed), start
    (n, N_PARAMS), prior (n, 2) the size prior's mean and sd, px; smear (n,) exposure / line
    time (estimate.lamp_model.exposure_smear); site_gain (n, h, w): each pixel's colour-mosaic
    site gain g (None: 1, a grey sensor), win then the mosaic / g (frames.response.SiteSampling)."""
    n, h, w = win.shape
    u_edges = org[:, 0:1] + np.arange(w + 1)[None, :]
    v_edges = org[:, 1:2] + np.arange(h + 1)[None, :]
    p = np.array(start, dtype=np.float64)
    free = np.ones((n, N_PARAMS), dtype=bool)
    free[:, 3] = p[:, 2] * np.minimum(p[:, 3], 1.0) >= MIN_FREE_ASPECT_PX
    p[~free[:, 3], 3] = 1.0
    conv = np.zeros(n, dtype=bool)
    x = win.reshape(n, -1)
    wmask = use.reshape(n, -1).astype(np.float64)
    cmask = cens.reshape(n, -1)
    n_cens = cmask.sum(axis=1)
    lam = np.full(n, 1e-3)
    gain = None if site_gain is None else np.asarray(site_gain, np.float64).reshape(n, -1)

    def residual(m, k):
        """Residuals, weights and d(expected stored value)/d(model) (len(k), h*w) of lamps k
        (the noise's floor: PixelNoise.observed): a censored pixel counts only while the
        model is below its level. On a mosaic a site of gain g stores g m with the sensor's
        noise (floor included) there: its equalised value's mean is E / g, its variance
        var / g^2, its slope unchanged."""
        if gain is None:
            expected, var, slope = noise.observed(m, floor[k, None])
        else:
            g = gain[k]
            expected, var, slope = noise.observed(g * m, floor[k, None])
            expected, var = expected / g, var / (g * g)
        below = cmask[k] & (m < level[k, None])
        r = np.where(cmask[k], np.where(below, level[k, None] - m, 0.0), x[k] - expected)
        return r, (wmask[k] + below) / var, np.where(cmask[k], 1.0, slope)

    # Gaussian priors: the size (prior (n, 2)) and the skew (0 +- SKEW_PRIOR_SD).
    prior_mean = np.zeros((n, N_PARAMS))
    prior_prec = np.zeros((n, N_PARAMS))
    prior_mean[:, 2], prior_prec[:, 2] = prior[:, 0], 1.0 / prior[:, 1] ** 2
    prior_prec[:, 6] = 1.0 / SKEW_PRIOR_SD**2

    def prior_chi2(q, k):
        return (prior_prec[k] * (q - prior_mean[k]) ** 2).sum(axis=1)

    prior_info = prior_prec[:, :, None] * np.eye(N_PARAMS)[None]

    eye = np.eye(N_PARAMS)[None]
    it = 0
    for it in range(1, n_iter + 1):
        k = np.flatnonzero(~conv)  # only the lamps still moving
        pk, ue, ve = p[k], u_edges[k], v_edges[k]
        m0, G = exposure_smear(pk, ue, ve, smear[k], jacobian=True)
        r, W, slope = residual(m0.reshape(k.size, -1), k)
        G = G * free[k, None, :] * slope[:, :, None]  # fixed columns zeroed
        JtW = G.transpose(0, 2, 1) * W[:, None, :]
        # The priors: information on a_u and the skew, pulling towards their means.
        J = JtW @ G + prior_info[k]  # (k, 7, 7)
        g = np.einsum("npk,nk->np", JtW, r) + prior_prec[k] * (prior_mean[k] - pk)
        chi0 = (r * r * W).sum(axis=1) + prior_chi2(pk, k)
        # Levenberg-Marquardt, all lamps at once: damp the diagonal (a fixed parameter's is
        # 1 with a zero gradient, so it does not move); a step that raises chi^2 is refused
        # and the damping raised for the next iteration.
        D = np.einsum("npp->np", J)
        D = np.where(D > 0, D, 1.0)
        A = J + lam[k, None, None] * D[:, :, None] * eye + (~free[k])[:, :, None] * eye
        bad = ~np.isfinite(A).all(axis=(1, 2))
        A[bad] = eye[0]
        g[bad] = 0.0
        try:
            dp = np.linalg.solve(A, g[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            dp = np.zeros_like(pk)
            for i in range(k.size):
                try:
                    dp[i] = np.linalg.solve(A[i], g[i])
                except np.linalg.LinAlgError:
                    bad[i] = True
        q = pk + dp
        q[:, 2] = np.maximum(q[:, 2], MIN_SEMI_AXIS_PX)
        q[:, 3] = np.maximum(q[:, 3], 0.2)
        rq, Wq, _ = residual(lamp_model(q, ue, ve, smear[k]).reshape(k.size, -1), k)
        # The step is judged with this iteration's weights (iteratively reweighted least
        # squares): chi^2 with the proposal's own weights is another objective, whose minimum
        # is not the likelihood equations' root where the variance changes fast with the
        # model (the floor's clipped dark pixels: 8.6 e-^2 at 0, 25 above), and the fit
        # crawled there. A censored pixel's weight switches with its own residual.
        chi = (rq * rq * np.where(cmask[k], Wq, W)).sum(axis=1) + prior_chi2(q, k)
        accepted = ~bad & (chi <= chi0 * (1 + 1e-12))
        step = np.where(accepted[:, None], q - pk, 0.0)
        lam[k] = np.where(accepted, np.maximum(lam[k] / 10.0, 1e-9), lam[k] * 10.0)
        p[k] += step
        # Converged: the proposed step moves the geometry by less than tol_px, accepted or
        # not (at the minimum chi^2's round-off refuses steps of nothing). A refused large
        # step proves nothing.
        prop = q - pk
        geo = np.abs(prop[:, :3]).max(axis=1) + (np.abs(prop[:, 3]) + np.abs(prop[:, 6])) * pk[:, 2]
        conv[k] = ~bad & (geo < tol_px)
        if conv.all():
            break
    m0, G = exposure_smear(p, u_edges, v_edges, smear, jacobian=True)
    every = np.arange(n)
    r, W, slope = residual(m0.reshape(n, -1), every)
    G = G * slope[:, :, None]
    J = (G.transpose(0, 2, 1) * W[:, None, :]) @ G + prior_info
    pchi = prior_chi2(p, every)
    covs = np.full((n, N_PARAMS, N_PARAMS), np.nan)
    for i in range(n):
        f = free[i]
        try:
            covs[i][np.ix_(f, f)] = np.linalg.inv(J[i][np.ix_(f, f)])
        except np.linalg.LinAlgError:
            pass
    # Each pixel's influence on (u0, v0), Gauss-Newton (rows u0, v0 of the inverse information
    # times G^T W; a held parameter's NaN row and column are zeros here), per unit change of
    # the model's pixel (times the floor's slope), and the pixels the lamp's rows can change
    # (its box + ROW_MARGIN_PX), for row_time_shift.
    has_cov = np.array([np.isfinite(covs[i][np.ix_(free[i], free[i])]).all() for i in range(n)])
    influence = np.einsum("nkp,nxp,nx->nkx", np.nan_to_num(covs[:, 0:2, :]), G, W * slope)
    influence = influence.reshape(n, 2, h, w)
    rv = p[:, 2] * p[:, 3] + ROW_MARGIN_PX
    ru = p[:, 2] + np.abs(p[:, 6]) * rv + np.abs(smear * p[:, 6]) + ROW_MARGIN_PX
    box = np.stack(
        [
            np.floor(p[:, 1] - rv - org[:, 1]),
            np.floor(p[:, 1] + rv + 1 - org[:, 1]),
            np.floor(p[:, 0] - ru - org[:, 0]),
            np.floor(p[:, 0] + ru + 1 - org[:, 0]),
        ],
        1,
    )
    box = np.clip(box, 0, [h, h, w, w]).astype(int)
    out = []
    for i in range(n):
        cov = covs[i]
        rr = None
        if has_cov[i]:
            i0, i1, j0, j1 = box[i]
            rr = RowResponse(
                p[i].copy(),
                org[i] + np.array([j0, i0]),
                m0[i, i0:i1, j0:j1].copy(),
                influence[i, :, i0:i1, j0:j1].copy(),
                bool(free[i, 3]),
            )
        ok = bool(conv[i]) and np.isfinite(cov[0, 0]) and cov[0, 0] > 0 and cov[1, 1] > 0
        out.append(
            LampFit(
                u=float(p[i, 0]),
                v=float(p[i, 1]),
                a_u=float(p[i, 2]),
                a_v=float(p[i, 2] * p[i, 3]),
                amplitude=float(p[i, 4]),
                background=float(p[i, 5]),
                skew=float(p[i, 6]),
                cov=cov,
                chi2=float((r[i] ** 2 * W[i]).sum() + pchi[i]),
                prior_chi2=float(pchi[i]),
                n_pixels=int(wmask[i].sum()),
                n_censored=int(n_cens[i]),
                converged=ok,
                iterations=it,
                smear_per_skew=float(smear[i]),
                row_response=rr,
            )
        )
    return out
