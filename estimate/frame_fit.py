"""One frame's two lamps fitted (called by estimate.detect.detect_lamps and, for many noise
draws at once, estimate.montecarlo): windows cut around the detected blobs, the pixel noise
declared or measured on the frame, estimate.lampfit.fit_lamps on the pair."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from .lamp_model import N_PARAMS, lamp_model
from .lampfit import fit_lamps, moment_start
from .lampfit_clipped import refusal
from .lampfit_core import LampFit, lamp_params
from .pixel_noise import PixelNoise

FIT_MARGIN_PX = 3  # pixels around a lamp's above-threshold box in its window
MIN_UNCLIPPED_PX = 8  # a clipped lamp needs this many unclipped lit pixels to fit


def frame_partners(n_lamps: int) -> np.ndarray:
    """fit_lamps' same_size_as for windows that come two per frame (lamps 2k and 2k + 1: a
    frame's two lamps have one size: estimate.lampfit, the shared size)."""
    return np.arange(n_lamps) ^ 1


def measured_noise(
    read_var: float,
    fits: list[LampFit],
    windows: np.ndarray,
    origins: np.ndarray,
    valid: np.ndarray,
    gains: np.ndarray | None = None,
) -> float:
    """Shot-noise slope (variance per unit signal) from the residuals of fits made with
    variance read_var: least squares of (r^2 - read_var) = slope * s over the lamps' lit pixels
    (s = fitted signal above the background), clipped at 0. The photon-transfer curve measured
    on the lamps themselves, one frame at a time. gains (n, h, w): a mosaic's site gains g
    (windows equalised): residuals and signal at the stored level, g r and g s."""
    n, h, w = windows.shape
    gains = np.ones_like(windows) if gains is None else gains
    num = den = 0.0
    for i, f in enumerate(fits):
        p = lamp_params(f)[None]
        u_e = origins[i : i + 1, 0:1] + np.arange(w + 1)[None, :]
        v_e = origins[i : i + 1, 1:2] + np.arange(h + 1)[None, :]
        m = lamp_model(p, u_e, v_e, f.smear_per_skew)[0] if f.expected is None else f.expected
        used = valid[i] if f.fitted_pixels is None else f.fitted_pixels
        g = gains[i][used]
        s = g * (m - f.background)[used]
        r2 = (g * (windows[i] - m)[used]) ** 2
        lit = s > 0
        num += float((s[lit] * (r2[lit] - read_var)).sum())
        den += float((s[lit] ** 2).sum())
    return max(num / den, 0.0) if den > 0 else 0.0


def fit_frame_lamps(
    img: np.ndarray,
    det,
    noise: PixelNoise | None,
    max_radius_px: float,
    censor: np.ndarray | None = None,
    radius_px: float | None = None,
    smear_per_skew: float = 0.0,
    sites=None,
) -> str:
    """Fit the detection's two lamps (det.left, det.right: estimate.blob.Blob) in place:
    each gets .fit (a converged LampFit) or keeps None; det.pixel_noise is set.

    img: (H, W) the frame (non-finite pixels already replaced); noise: declared PixelNoise, or
    None to measure it (read variance from the frame's background noise, shot slope from the
    lamps' residuals, measured_noise); censor: (H, W) bool of clipped pixels, left out of the
    likelihood; radius_px: the lamps' expected radius (fit_lamps); smear_per_skew: the frame's
    exposure / line time (fit_lamps); sites: a mosaic's frames.response.SiteSampling (None: a
    grey frame): the lamps fitted on its equalised sites, each weighed by its own gain, and the
    read noise measured on the strongest sites (site_read_noise); a clipped lamp there on the
    colours it does not clip (clipped_colours). Lamps larger than max_radius_px (half their
    box's larger side) are left to the moments, unless clipped. Returns a note for the
    detection's reason ("" when there is nothing to say)."""
    lamps = [det.left, det.right]
    radius = [0.5 * max(b.bbox[2], b.bbox[3]) for b in lamps]
    # A clipped lamp is fitted at any size (its moments are biased: its edge is fitted,
    # estimate.lampfit_clipped; on a mosaic its clipped sites censored, the rest per site).
    if max(radius) > max_radius_px and not any(b.n_saturated for b in lamps):
        return ""
    boxes = [b.bbox for b in lamps]
    wins, org, valid = cut_windows(img, boxes, FIT_MARGIN_PX)
    # (n, h, w) bool: the clipped pixels in each lamp's window (None: nothing clips)
    clip_win = (
        None
        if censor is None
        else cut_windows(censor.astype(np.float64), boxes, FIT_MARGIN_PX)[0] > 0.5
    )
    gains = first = None
    if sites is not None:
        # The start from the grey image's moments (weak sites quieted: their noise would
        # inflate the size), the fit on every site's own light.
        first = moment_start(wins, org, valid & np.isfinite(wins))
        eq = sites.equalised
        # (clipped sites +inf: as bright as the brightest finite one, censored below)
        fin = np.isfinite(eq)
        top = float(eq[fin].max()) if fin.any() else 0.0
        eq = np.where(fin, eq, np.where(eq == np.inf, np.float32(top), np.float32(det.background)))
        wins, _, _ = cut_windows(eq, boxes, FIT_MARGIN_PX)
        gw, _, _ = cut_windows(sites.site_gain, boxes, FIT_MARGIN_PX)
        gains = np.where(valid, gw, 1.0)
        valid_sites = valid
        if clip_win is not None:
            valid = valid & ~clipped_colours(clip_win & valid, gains, valid)
    cens = level = None
    if clip_win is not None:
        cens = clip_win & valid
        # A clipped pixel lies at or above the lowest clipped value in its window.
        level = np.array(
            [wins[k][cens[k]].min() if cens[k].any() else np.inf for k in range(len(boxes))]
        )

    def fit(noise, start=None):  # the frame's two lamps under `noise`, each its partner's pair
        return fit_lamps(
            wins,
            org,
            noise,
            start=start,
            valid=valid,
            radius_px=radius_px,
            censored=cens,
            censor_level=level,
            smear_per_skew=smear_per_skew,
            same_size_as=frame_partners(2),
            site_gain=gains,
        )

    if noise is None:
        sigma = det.noise if sites is None else site_read_noise(sites)
        read_var = sigma**2 if np.isfinite(sigma) and sigma > 0 else 0.0
        if read_var > 0:
            noise = PixelNoise(read_var, source="measured (background spread)")
        elif sites is not None and det.threshold > det.background:
            peak = max(det.left.peak, det.right.peak) - det.background
            noise = relative_shot_noise(det.threshold - det.background, peak)
        else:
            noise = PixelNoise(1.0, source="unit weights (no background noise measured)")
        fits = fit(noise, first)
        if read_var > 0 and all(f.converged for f in fits):
            slope = measured_noise(
                read_var, fits, wins, org, valid if cens is None else valid & ~cens, gains
            )
            if slope > 0:
                noise = PixelNoise(
                    read_var, slope, source="measured (background spread, lamps' residuals)"
                )
                start = np.array([lamp_params(f) for f in fits])
                fits = fit(noise, start)
    else:
        fits = fit(noise, first)
    det.pixel_noise = noise
    bloomed = set()
    if sites is not None and clip_win is not None and np.isfinite(sites.white_level):
        fits, bloomed = bloomed_mosaic_fits(
            fits,
            wins,
            gains,
            org,
            valid_sites,
            clip_win & valid_sites,
            sites.white_level,
            noise,
            radius_px,
            first,
        )
        valid = np.array([valid_sites[k] if k in bloomed else valid[k] for k in range(2)])
    notes = []
    for k, (side, b, f) in enumerate(zip(("left", "right"), lamps, fits)):
        unclipped = valid[k] if cens is None or k in bloomed else valid[k] & ~cens[k]
        if k in bloomed:  # (its clipped sites are those at the well)
            unclipped = unclipped & ~(wins[k] * gains[k] >= sites.white_level)
        lit = (
            int(((wins[k] > det.threshold) & unclipped).sum())
            if np.isfinite(det.threshold)
            else f.n_pixels
        )
        if not f.converged:
            notes.append(
                f"{side} lamp fit did not converge in {f.iterations} iterations: moments used"
            )
        elif why := refusal(f):
            notes.append(f"{side} lamp: {why}: left out")
        elif b.n_saturated and lit < MIN_UNCLIPPED_PX:
            notes.append(
                f"{side} lamp: {lit} unclipped lit pixel(s) (< {MIN_UNCLIPPED_PX}): too few to fit"
            )
        else:
            b.fit = f
            if k in bloomed:
                notes.append(
                    f"{side} lamp bloomed on the mosaic: every site fitted, spill modelled"
                )
            elif f.centre != "fit":
                notes.append(f"{side} lamp bloomed: {f.centre}, checked by its bloom-free edge fit")
    return "; ".join(notes)


def bloomed_mosaic_fits(fits, wins, gains, org, valid, clipped, well, noise, radius, first):
    """(fits, the bloomed lamps' indices): on a mosaic, each clipped lamp refitted on every
    site with the spill modelled (estimate.lampfit_bloom.mosaic_bloomed: the stored mosaic,
    clipped sites at the well `well`, the weaker colours' gains fitted with it); kept where it
    converges and explains the pixels better than the lamp clipped with no spill (a drained
    lamp keeps its fit on the colours it does not clip: clipped_colours). wins, gains, valid,
    clipped (n, h, w): the equalised windows, their site gains, their sites and the clipped
    ones among them; first: the grey start (n, N_PARAMS)."""
    from .lampfit_bloom import mosaic_bloomed

    fits, bloomed = list(fits), set()
    for k in range(len(fits)):
        if not clipped[k].any():
            continue
        stored = np.where(clipped[k], well, wins[k] * gains[k])
        start = first[k] if first is not None else lamp_params(fits[k])
        f, _ = mosaic_bloomed(
            stored,
            org[k],
            valid[k],
            clipped[k],
            gains[k],
            well,
            noise,
            radius,
            start[[0, 1, 2, 4, 5]],
        )
        if f is not None:
            fits[k] = replace(f, centre="bloom model (mosaic)")
            bloomed.add(k)
    return fits, bloomed


def clipped_colours(clipped, gains, valid) -> np.ndarray:
    """(n, h, w) bool: in each lamp window of a mosaic (clipped: its clipped sites; gains,
    valid: its site gains and sites), every site of a colour that clips there
    (its gain that of a censored pixel), to be left out of the fit: the lamp is fitted on the
    colours it does not clip (a red lamp at 2 x the white level: its G sites, at 0.1 of it,
    show the whole disk), whose gains relative to each other a clipped frame still measures
    (frames.response.estimate_site_gains, each against the clipped R's neighbour mean: G 0.19
    and B 0.057 for 0.1 and 0.03). Kept, the clipped colour's edge sites, read against those
    gains, pulled the centre 0.05-0.13 px (tests/test_mosaic_diagnose.py)."""
    out = np.zeros_like(clipped)
    for k in range(len(clipped)):
        if clipped[k].any():
            out[k] = np.isin(gains[k], np.unique(gains[k][clipped[k]])) & valid[k]
    return out


def residual_scale(fits: list[LampFit]) -> float | None:
    """The factor a noise model's variances take to match the fits' residuals: their pixels'
    chi^2 (the priors' part left out: under a model far too noisy it is most of it) over its
    degrees of freedom (pixels less the parameters fitted, N_PARAMS a lamp), or None where they
    leave none (or no residual: a noiseless frame keeps its model). For a relative model
    (relative_shot_noise: 1 at the peak, thousands of times a real sensor's variance there):
    its scale (diagnose.measure.site_fit_noise)."""
    chi2 = sum(f.chi2 - f.prior_chi2 for f in fits)
    dof = sum(f.n_pixels for f in fits) - N_PARAMS * len(fits)
    return chi2 / dof if dof > 0 and chi2 > 0 and np.isfinite(chi2) else None


def relative_shot_noise(level: float, peak: float) -> PixelNoise:
    """A mosaic's noise model where no background noise can be measured (a night frame's dark
    pixels clipped at the ADC's floor: their MAD is 0): shot noise with a floor, (level + m) /
    peak, i.e. at zero light the shot noise at `level` (the detection threshold's, 5 % of the
    peak) and 1 at the lamps' peak (m, peak: above the background). Why not unit weights: they
    weigh a site of gain g by g^2 against the strongest, where shot noise (a lit lamp's) weighs
    it by g: a 10 x weaker G site carries a tenth of an R site's information, not a
    hundredth, and the fit's covariance (the bound) should say so. Why 1 at the peak: the
    fit's priors (size, skew) are absolute, and this keeps their balance with the pixels what
    the grey frames' unit weights give it (a model 20 x noisier at the peak held a fast lamp's
    skew at 0: 0.3 px off in v)."""
    peak = max(float(peak), float(level))
    return PixelNoise(
        level / peak, 1.0 / peak, source="relative shot noise (no background noise measured)"
    )


def site_read_noise(sites) -> float:
    """A mosaic's background noise at its strongest sites (1.4826 x MAD of the equalised values
    where the site gain is the largest: there the equalised value is the stored one), the
    frame's units: the read noise the per-site noise model scales by 1 / g^2 elsewhere."""
    g = sites.site_gain
    strong = sites.equalised[g >= g.max() * (1 - 1e-6)]
    strong = strong[np.isfinite(strong)][:: max(1, strong.size // 250_000)]
    if strong.size == 0:
        return float("nan")
    return 1.4826 * float(np.median(np.abs(strong - np.median(strong))))


def fit_detections(
    images: list[np.ndarray],
    dets: list,
    noise: PixelNoise,
    radius_px: list[float | None],
    smear_per_skew: float = 0.0,
) -> None:
    """Fit the two lamps of many detections (e.g. noise draws of one frame) in one batch, in
    place (Blob.fit, Detection.pixel_noise): what fit_frame_lamps does for one frame with a
    declared noise model, with the per-call overhead shared. images: the frames (H, W); dets:
    their estimate.detect.Detection (usable, no clipped pixels); radius_px: expected lamp
    radius per detection (None: unknown); smear_per_skew: the frames' exposure / line time."""
    boxes = [[d.left.bbox, d.right.bbox] for d in dets]
    hh = max(b[3] for bb in boxes for b in bb) + 2 * FIT_MARGIN_PX
    ww = max(b[2] for bb in boxes for b in bb) + 2 * FIT_MARGIN_PX
    cut = [cut_windows(img, bb, FIT_MARGIN_PX, (hh, ww)) for img, bb in zip(images, boxes)]
    wins = np.concatenate([c[0] for c in cut])
    org = np.concatenate([c[1] for c in cut])
    valid = np.concatenate([c[2] for c in cut])
    rad = np.repeat([np.nan if r is None else r for r in radius_px], 2)
    fits = fit_lamps(
        wins,
        org,
        noise,
        valid=valid,
        radius_px=rad,
        smear_per_skew=smear_per_skew,
        same_size_as=frame_partners(len(rad)),
    )
    for k, d in enumerate(dets):
        d.pixel_noise = noise
        for b, f in zip((d.left, d.right), fits[2 * k : 2 * k + 2]):
            b.fit = f if f.converged else None


def cut_windows(
    img: np.ndarray,
    boxes: list[tuple[int, int, int, int]],
    margin_px: int,
    size: tuple[int, int] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Equal-sized windows around boxes (x0, y0, w, h) of an image, for fit_lamps.

    Each window is the box grown by margin_px, all padded to the largest (or to size = (h, w)
    px); pixels outside the image are marked invalid. Returns (windows (n, H, W), origins
    (n, 2) px, valid (n, H, W))."""
    Himg, Wimg = img.shape
    hh = max(b[3] for b in boxes) + 2 * margin_px
    ww = max(b[2] for b in boxes) + 2 * margin_px
    if size is not None:
        hh, ww = max(hh, size[0]), max(ww, size[1])
    wins = np.zeros((len(boxes), hh, ww))
    valid = np.zeros((len(boxes), hh, ww), dtype=bool)
    origins = np.zeros((len(boxes), 2))
    for k, (x0, y0, w, h) in enumerate(boxes):
        # Centre the padded window on the box.
        X0 = x0 - margin_px - (ww - w - 2 * margin_px) // 2
        Y0 = y0 - margin_px - (hh - h - 2 * margin_px) // 2
        xs, ys = max(0, X0), max(0, Y0)
        xe, ye = min(Wimg, X0 + ww), min(Himg, Y0 + hh)
        wins[k, ys - Y0 : ye - Y0, xs - X0 : xe - X0] = img[ys:ye, xs:xe]
        valid[k, ys - Y0 : ye - Y0, xs - X0 : xe - X0] = True
        origins[k] = (X0, Y0)
    return wins, origins, valid
