"""A colour mosaic's clipped lamps as diagnose measures them (issue 25): their flux and second
moments drawn from the per-site fit (estimate.lampfit, the clipped sites censored) instead of
read off clipped pixels, and the count of frames with clipped lamps, fitted or dropped.
The window and the moments are the ones diagnose.measure reads on an unclipped lamp.
"""

from __future__ import annotations

import numpy as np


def moment_window(blob, shape, grow=3) -> tuple:
    """(X0, Y0, X1, Y1) px: the blob's box grown by `grow`, inside an image of `shape` (H, W)."""
    x0, y0, w, h = blob.bbox
    Hh, Ww = shape
    return max(0, x0 - grow), max(0, y0 - grow), min(Ww, x0 + w + grow), min(Hh, y0 + h + grow)


def window_moments(p, X0, Y0) -> tuple:
    """Per-axis second moments (px^2) of the background-free window p (h, w) whose first pixel
    is (X0, Y0)."""
    s = p.sum()
    cu = np.arange(X0, X0 + p.shape[1]) + 0.5
    cv = np.arange(Y0, Y0 + p.shape[0]) + 0.5
    mu = (p.sum(0) * cu).sum() / s
    mv = (p.sum(1) * cv).sum() / s
    return ((p.sum(0) * (cu - mu) ** 2).sum() / s, (p.sum(1) * (cv - mv) ** 2).sum() / s)


def fitted_flux_and_moments(blob, shape) -> tuple:
    """A clipped lamp's flux (radiance x px^2, the frame's units) and per-axis second moments
    (px^2) as its fit (blob.fit, estimate.lampfit: the clipped sites censored) draws the lamp
    unclipped, noise-free, over the window _moments reads (the blob's box grown 3 px, inside
    the image of `shape` (H, W)): what the moments of an unsaturated frame measure, never the
    clipped values read as linear (those lose the charge above the well and flatten the core:
    a lamp at 2 x the well reads about half its flux)."""
    from estimate.lamp_model import lamp_model
    from estimate.lampfit_core import lamp_params

    f = blob.fit
    X0, Y0, X1, Y1 = moment_window(blob, shape)
    par = lamp_params(f)
    par[5] = 0.0  # (the background: the moments' window is background-subtracted)
    img = lamp_model(
        par[None],
        (X0 + np.arange(X1 - X0 + 1.0))[None],
        (Y0 + np.arange(Y1 - Y0 + 1.0))[None],
        f.smear_per_skew,
    )[0]
    return float(img.sum()), window_moments(img, X0, Y0)


def saturation_note(saturated: list, dropped: dict) -> str:
    """The count of frames whose lamps clipped: fitted (kept, flagged saturated_fitted) and
    dropped as saturated (their reasons in Observations.dropped); "" where none clipped."""
    fitted = int(np.sum(saturated))
    lost = sum(1 for why in dropped.values() if why.startswith("saturated"))
    if not fitted and not lost:
        return ""
    return (
        f"{fitted + lost} frame(s) with clipped lamps: {fitted} saturated_fitted (a mosaic's: "
        f"centres, flux and size from the per-site fit, the clipped sites censored), {lost} "
        "dropped as saturated (a grey frame's, or a fit refused: the reasons in dropped)"
    )
