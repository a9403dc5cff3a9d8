"""Lamp centres without pixelisation bias: a maximum-likelihood fit of the lamp's exact
pixel-integrated image, under a Poisson-Gaussian pixel-noise model.

Why: the pixel-centre moment of a small blob is pulled towards the nearest pixel centre
("pixel locking", known from star trackers and PIV): for a disk of 1.46 px radius the moment
sits up to 0.013 px off, which at 40 m is a few centimetres of range. Fitting the image the
lamp really makes removes it.

fit_lamps strings the passes together: the start from the windows' moments and the size prior,
several starts for small lamps, a refit with the exposure smear on, and the pair's shared size.
Each pass is one Levenberg-Marquardt fit (estimate.lampfit_core: the model, the noise, the
inverse-Fisher covariance). Pixels at or above a declared white level are censored (left out;
the unclipped edge pixels still fix the centre); a saturated lamp whose charge bloomed is fitted
again with the spill modelled (estimate.lampfit_bloom) and the better of the two kept. One
frame's pair: estimate.frame_fit.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from .lamp_model import SMEAR_MIN_PX
from .lampfit_bloom import prefer_bloomed
from .lampfit_core import LampFit, fit_from_starts, lamp_params
from .pixel_noise import PixelNoise, window_floors

SMALL_LAMP_PX = 1.6  # fitted from several starts below this semi-axis
RADIUS_PRIOR_REL = 0.15  # sd of the size prior / expected radius, when it is known
RADIUS_PRIOR_LOOSE = 0.5  # sd / start radius otherwise


def _start(
    win: np.ndarray, use: np.ndarray, u_edges, v_edges, bg0: np.ndarray, gain: np.ndarray
) -> np.ndarray:
    """Moments of each window as the fit's start (n, N_PARAMS): centroid, size from the second
    moments (a uniform disk of radius r has variance r^2 / 4 + 1/12 per axis, the 1/12 being
    the pixel box), amplitude from the flux over the ellipse's area. Each pixel weighted by its
    site gain (gain (n, h, w), 1 on a grey sensor): a weak site's equalised noise, amplified
    1 / g, would otherwise swamp the moments (they clip it at 0)."""
    uc = 0.5 * (u_edges[:, 1:] + u_edges[:, :-1])  # (n, w)
    vc = 0.5 * (v_edges[:, 1:] + v_edges[:, :-1])  # (n, h)
    mean_gain = (gain * use).sum(axis=(1, 2)) / np.maximum(use.sum(axis=(1, 2)), 1)
    s = np.clip(win - bg0[:, None, None], 0.0, None) * use * gain / mean_gain[:, None, None]
    flux = s.sum(axis=(1, 2))
    flux = np.where(flux > 0, flux, 1.0)
    u = (s.sum(axis=1) * uc).sum(axis=1) / flux
    v = (s.sum(axis=2) * vc).sum(axis=1) / flux
    vu = (s.sum(axis=1) * (uc - u[:, None]) ** 2).sum(axis=1) / flux
    vv = (s.sum(axis=2) * (vc - v[:, None]) ** 2).sum(axis=1) / flux
    au = 2.0 * np.sqrt(np.clip(vu - 1.0 / 12.0, 0.04, None))
    av = 2.0 * np.sqrt(np.clip(vv - 1.0 / 12.0, 0.04, None))
    amp = flux / (np.pi * au * av)
    return np.stack([u, v, au, av / au, amp, bg0, np.zeros_like(u)], axis=1)


def moment_start(windows, origins, valid, gain=None) -> np.ndarray:
    """The fit's start from each window's moments (n, N_PARAMS) (_start), the background the
    median of the window's border pixels (the lamp sits inside); gain: site gains (None: 1).
    On a mosaic the start is best taken from the weak sites' quieted image
    (frames.response.quiet_weak_sites: the grey lamp's moments), estimate.frame_fit does."""
    win = np.where(valid, windows, 0.0)
    w, h = win.shape[2], win.shape[1]
    u_edges = origins[:, 0:1] + np.arange(w + 1)[None, :]
    v_edges = origins[:, 1:2] + np.arange(h + 1)[None, :]
    border = np.concatenate([win[:, 0, :], win[:, -1, :], win[:, :, 0], win[:, :, -1]], axis=1)
    gain = np.ones_like(win) if gain is None else gain
    return _start(win, valid, u_edges, v_edges, np.median(border, axis=1), gain)


def fit_lamps(
    windows: np.ndarray,
    origins: np.ndarray,
    noise: PixelNoise,
    start: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    radius_px: float | None = None,
    censored: np.ndarray | None = None,
    censor_level: np.ndarray | None = None,
    n_iter: int = 40,
    tol_px: float = 1e-4,
    smear_per_skew=0.0,
    same_size_as: np.ndarray | None = None,
    site_gain: np.ndarray | None = None,
) -> list[LampFit]:
    """Maximum-likelihood fit of n lamp windows at once.

    windows: (n, h, w) pixel values (the frame's units); origins: (n, 2) image (u, v) of each
    window's top-left pixel corner, px (integers for windows cut from a frame). noise: the
    pixel-noise model. start: (n, N_PARAMS) starting parameters (image frame), or None for the
    windows' moments. valid: (n, h, w) bool, pixels that belong to the window (False: outside
    the frame or another light's), or None for all. radius_px may be one value, (n,) values
    (NaN: unknown) or None. censored: (n, h, w) bool, clipped pixels,
    known only to lie at or above censor_level (n,) (the frame's units); with
    noise.white_level the pixels at or above it are censored too. A censored pixel adds to the
    likelihood only where the model falls below its level (one-sided: the fitted lamp must be
    at least that bright there). radius_px: the lamps' expected radius
    (from their known size and separation), a Gaussian prior of RADIUS_PRIOR_REL on a_u; None:
    a loose prior (RADIUS_PRIOR_LOOSE) at the start's size. Why a prior: a lamp under ~1 px
    whose image stays inside 2 x 2 pixels shows its flux, not its size, and an unconstrained
    size makes the information singular (and the centre's variance with it).
    A lamp under SMALL_LAMP_PX is fitted from several starts and the best likelihood kept: its
    edge touches neighbouring pixels by slivers only, and a pixel the model does not touch
    gives no gradient, so a single start can stop in a local minimum (a smaller disk, shifted).
    smear_per_skew: exposure / line time of the frame (one value or (n,)): the lamps' exposure
    smear along u follows from their skew (estimate.lamp_model.exposure_smear); 0: not modelled.
    noise.floor: the dark pixels' clipped noise is modelled (PixelNoise.observed) in every
    window with no used pixel below the floor (estimate.pixel_noise.window_floors).
    same_size_as: (n,) int, the window of a lamp whose image has this one's size (-1: none),
    e.g. the other tail lamp of the same frame: lamps under
    estimate.lampfit_core.MIN_FREE_ASPECT_PX then borrow its size (_shared_size_prior).
    site_gain: (n, h, w) each pixel's colour-mosaic site gain (frames.response.SiteSampling),
    the windows then holding the mosaic divided by it: a pixel's noise is the sensor's at its
    stored value g m, so its equalised variance is var(g m) / g^2 (a weak site weighs little;
    none is set to a level or dropped); the white level and floor apply to g m. None: 1.
    Returns one LampFit per window. Never raises for a bad window: a fit that cannot proceed
    (no signal, singular information) comes back with converged=False and NaN covariance.
    """
    win = np.asarray(windows, dtype=np.float64)
    n, h, w = win.shape
    org = np.asarray(origins, dtype=np.float64)
    use = np.ones_like(win, dtype=bool) if valid is None else np.asarray(valid, bool).copy()
    use &= np.isfinite(win)
    cens = np.zeros_like(use) if censored is None else np.asarray(censored, bool) & use
    level = np.full(n, np.inf) if censor_level is None else np.asarray(censor_level, float).copy()
    gain = np.ones_like(win) if site_gain is None else np.asarray(site_gain, dtype=np.float64)
    sites = None if site_gain is None else gain  # (for the passes: None keeps the grey path)
    if noise.white_level is not None:
        # (on a mosaic a site of any gain clips at the same stored level; one censor level per
        # window, in equalised units, is then exact for the strongest sites only)
        clipped = use & (win * gain >= noise.white_level)
        level = np.where(clipped.any(axis=(1, 2)), np.minimum(level, noise.white_level), level)
        cens |= clipped
    use &= ~cens
    win = np.where(use, win, 0.0)
    cl = np.where(np.isfinite(level), level, 0.0)
    floor = window_floors(win * gain, use, noise)
    if start is None:
        start = moment_start(win, org, use, gain)
    start = np.array(start, dtype=np.float64)
    rad = (
        np.full(n, np.nan)
        if radius_px is None
        else np.broadcast_to(np.asarray(radius_px, dtype=np.float64), (n,))
    )
    known = np.isfinite(rad) & (rad > 0)
    prior = np.where(
        known[:, None],
        np.stack([rad, RADIUS_PRIOR_REL * rad], 1),
        np.stack([start[:, 2], RADIUS_PRIOR_LOOSE * start[:, 2]], 1),
    )
    fits = _fit_sharp(win, org, use, cens, cl, floor, noise, start, prior, n_iter, tol_px, sites)
    # Lamps whose skew implies a smear of SMEAR_MIN_PX or more: fitted again, from the sharp
    # fit, with the smear on throughout (a model switched on and off by the skew inside one fit
    # would be discontinuous there, and the fit could hop across the switch).
    smear = np.broadcast_to(np.asarray(smear_per_skew, dtype=np.float64), (n,))
    redo = np.array(
        [
            i
            for i, f in enumerate(fits)
            if f.converged and smear[i] > 0 and abs(smear[i] * f.skew) >= SMEAR_MIN_PX
        ],
        dtype=int,
    )
    if redo.size:
        again = fit_from_starts(
            win[redo],
            org[redo],
            use[redo],
            cens[redo],
            cl[redo],
            floor[redo],
            noise,
            np.array([lamp_params(fits[i]) for i in redo]),
            prior[redo],
            n_iter,
            tol_px,
            smear[redo],
            None if sites is None else sites[redo],
        )
        for i, f in zip(redo, again):
            if f.converged:
                fits[i] = f
    if same_size_as is not None:
        fits = _refit_with_shared_size(
            fits,
            np.asarray(same_size_as, dtype=int),
            win,
            org,
            use,
            cens,
            cl,
            floor,
            noise,
            prior,
            n_iter,
            tol_px,
            sites,
        )
    bloomed = np.flatnonzero(cens.any(axis=(1, 2)) & np.isfinite(level))
    if bloomed.size and sites is None:  # saturated lamps: clipped pixels drained or bloomed
        # (a mosaic's bloom: estimate.frame_fit.bloomed_mosaic_fits, on the stored sites)
        fits = prefer_bloomed(fits, bloomed, win, org, use, cens, cl, noise, prior, smear)
    for f, e in zip(fits, smear):  # the exposure in line times, for row_time_shift
        if f.row_response is not None:
            f.row_response = replace(f.row_response, exposure_rows=float(e))
    return fits


# Two lamps of one frame have one image size: a disk parallel to the image plane projects to
# a circle of radius f r / Z, and the tail lamps share their depth Z and their rows' instant
# (to 0.1 % at a 5 degree yaw beyond 20 m). A lamp under ~1 px that lies within 2 x 2 pixels
# shows its flux and its row and column splits, not its size; its v centre follows the split
# only given the size, and the size prior alone leaves it free to grow until the disk touches
# a third row, which noise there favours: 0.44 sigma of v bias at 0.8 px, 3000 e- (the v
# centre 0.1 px from a row edge, u on a column edge). Such a lamp takes as its size prior its
# own prior combined with what the other lamp's pixels alone say of the size, and is refitted:
# one block step of the fit with a shared size, exact for the Gaussian approximation (a prior
# on one parameter adds its precision to that parameter's marginal precision, so the data's
# share of the posterior is 1 / var_post - 1 / var_prior, at mean (a_post / var_post -
# a_prior / var_prior) / that). Only a lamp within 2 x 2 pixels borrows, and only from a
# partner that is not (both judged at the expected radius). Elsewhere a lamp's own pixels show
# its size (a disk 0.02 px into a third row: to 1 %), and two well-sized lamps' fitted sizes
# differ by what the model leaves out for each (side-lane lamps' skews and exposure smears
# differ with their lateral offsets): sharing between those moved the paper's compensated
# side-lane 7-frame track 0.07 -> 0.19 sigma and the far one's z from +0.08 to -0.15 sigma
# (1000 draws, 2026-12-24). A precision test cannot tell the cases apart: at the grown disk's
# mode a flat likelihood looks precise. A lamp whose pixels refuse the shared size (chi^2,
# priors included, up by more than SHARED_SIZE_MAX_CHI2: a lamp occluded in part, a different
# lamp) keeps its own fit.
SHARED_SIZE_MAX_CHI2 = 25.0


def _size_from_data(f: LampFit, prior: np.ndarray) -> tuple[float, float]:
    """(mean, precision) of a fit's size a_u from its pixels alone, px and 1/px^2: its
    posterior marginal with the size prior (prior = (mean, sd)) taken out."""
    var = float(f.cov[2, 2])
    if not (f.converged and np.isfinite(var) and var > 0):
        return float("nan"), 0.0
    prec = max(1.0 / var - 1.0 / prior[1] ** 2, 0.0)
    if prec == 0.0:
        return float("nan"), 0.0
    return (f.a_u / var - prior[0] / prior[1] ** 2) / prec, prec


def _within_2x2(u: float, v: float, r: float) -> bool:
    """A disk of radius r px centred at (u, v) lies within two columns and two rows."""
    return math.floor(u + r) - math.floor(u - r) <= 1 and math.floor(v + r) - math.floor(v - r) <= 1


def _shared_size_prior(fits: list[LampFit], partner: np.ndarray, prior: np.ndarray):
    """The lamps that borrow their partner's size (indices) and their new size priors
    ((k, 2) mean, sd, px); see above."""
    idx, new = [], []
    for i, j in enumerate(partner):
        if j < 0 or j == i or not (fits[i].converged and fits[j].converged):
            continue
        r = prior[i, 0]  # both judged at the expected size
        if not _within_2x2(fits[i].u, fits[i].v, r) or _within_2x2(fits[j].u, fits[j].v, r):
            continue
        aj, pj = _size_from_data(fits[j], prior[j])
        if not pj > 0.0:
            continue
        p0 = 1.0 / prior[i, 1] ** 2
        prec = p0 + pj
        idx.append(i)
        new.append(((prior[i, 0] * p0 + aj * pj) / prec, 1.0 / math.sqrt(prec)))
    return np.array(idx, dtype=int), np.array(new).reshape(-1, 2)


def _refit_with_shared_size(
    fits, partner, win, org, use, cens, cl, floor, noise, prior, n_iter, tol_px, sites=None
) -> list[LampFit]:
    """fits with each small lamp refitted under its partner's size (_shared_size_prior), from
    its own fit at that size; a refit that does not converge, or that its pixels refuse,
    keeps the first."""
    idx, new_prior = _shared_size_prior(fits, partner, prior)
    if idx.size == 0:
        return fits
    start = np.array([lamp_params(fits[i]) for i in idx])
    start[:, 2] = new_prior[:, 0]  # the size the pair agrees on, flux kept
    start[:, 4] *= (np.array([fits[i].a_u for i in idx]) / new_prior[:, 0]) ** 2
    again = fit_from_starts(
        win[idx],
        org[idx],
        use[idx],
        cens[idx],
        cl[idx],
        floor[idx],
        noise,
        start,
        new_prior,
        n_iter,
        tol_px,
        np.array([fits[i].smear_per_skew for i in idx]),
        None if sites is None else sites[idx],
    )
    fits = list(fits)
    for i, f in zip(idx, again):
        if f.converged and f.chi2 <= fits[i].chi2 + SHARED_SIZE_MAX_CHI2:
            fits[i] = f
    return fits


def _fit_sharp(
    win, org, use, cens, cl, floor, noise, start, prior, n_iter, tol_px, sites=None
) -> list[LampFit]:
    """fit_lamps without the exposure smear: small lamps from several starts, the best kept."""
    n = win.shape[0]
    smear = np.zeros(n)
    small = np.flatnonzero(start[:, 2] < SMALL_LAMP_PX)
    if small.size == 0:
        return fit_from_starts(
            win, org, use, cens, cl, floor, noise, start, prior, n_iter, tol_px, smear, sites
        )
    # Extra starts for the small lamps: pushed away from the nearest pixel centre (the moments
    # are pulled towards it), and smaller or larger.
    extra, owner = [], []
    for du, dv, scale in ((1, 1, 1.0), (1, 1, 0.8)):
        q = start[small].copy()
        q[:, 0] += du * 0.06 * np.sign(q[:, 0] - np.floor(q[:, 0]) - 0.5)
        q[:, 1] += dv * 0.06 * np.sign(q[:, 1] - np.floor(q[:, 1]) - 0.5)
        q[:, 2] *= scale
        q[:, 4] /= scale**2
        extra.append(q)
        owner.append(small)
    owner = np.concatenate([np.arange(n)] + owner)
    fits = fit_from_starts(
        win[owner],
        org[owner],
        use[owner],
        cens[owner],
        cl[owner],
        floor[owner],
        noise,
        np.concatenate([start] + extra),
        prior[owner],
        n_iter,
        tol_px,
        smear[owner],
        None if sites is None else sites[owner],
    )
    best = list(fits[:n])
    for f, i in zip(fits[n:], owner[n:]):
        if f.converged and (not best[i].converged or f.chi2 < best[i].chi2):
            best[i] = f
    return best
