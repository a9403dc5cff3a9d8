"""One bright component of a frame measured: its intensity-weighted centroid, the per-row
centroids the continuous-time estimator uses at each row's own timestamp, and the variance
factors of both for i.i.d. pixel noise (estimate.detect finds the components and picks the pair).

Image coordinates follow scenes.coordinates: pixel (row i, column j) has its centre at
(u, v) = (j + 0.5, i + 0.5). The component is grown by ``grow_px`` pixels so that partially
covered edge pixels below the threshold still count; its weights are background-subtracted and
not clipped at 0 (clipping would bias the centroid when noise is present).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class Blob:
    """One connected bright region. Coordinates in pixels (image frame, see module doc)."""

    u: float  # intensity-weighted centroid, px
    v: float
    flux: float  # sum of background-subtracted signal over the blob
    area_px: int  # pixels above the threshold
    peak: float  # highest pixel value (raw)
    bbox: tuple  # (x0, y0, width, height) of the above-threshold pixels
    rows: np.ndarray  # (n,) int image rows of the component (weight > 0)
    row_u: np.ndarray  # (n,) per-row intensity-weighted centroid u, px
    row_w: np.ndarray  # (n,) per-row weight (sum of background-subtracted signal)
    row_var_u: np.ndarray  # (n,) var(row_u) / sigma_pixel^2 for i.i.d. pixel noise, px^2
    var_u: float  # var(u) / sigma_pixel^2, px^2
    var_v: float  # var(v) / sigma_pixel^2, px^2
    spread_v: float = 0.0  # intensity-weighted variance of v over the blob, px^2
    n_saturated: int = 0  # pixels at or above the saturation level (or +inf)
    n_nonfinite: int = 0  # NaN / -inf pixels inside the grown blob
    fit: object = None  # estimate.lampfit_core.LampFit: the centre without pixelisation
    # bias (lamps up to fit_max_radius_px), or None: moments only

    def summary(self) -> dict:
        return {
            "u": self.u,
            "v": self.v,
            "flux": self.flux,
            "area_px": self.area_px,
            "row_first": int(self.rows[0]) if self.rows.size else -1,
            "row_last": int(self.rows[-1]) if self.rows.size else -1,
        }


def measure_blob(
    work: np.ndarray,
    labels: np.ndarray,
    label: int,
    stats_row,
    bg: float,
    grow_px: int,
    bad: np.ndarray | None,
    sat: np.ndarray | None,
) -> Blob | None:
    """Component `label` of `labels` (its cv2 stats row: x0, y0, width, height, area) measured on
    `work` around background `bg`; bad / sat: masks of non-finite and saturated pixels (or None).
    None when the grown component holds no positive flux."""
    x0, y0, w, h, area = (int(s) for s in stats_row)
    H, W = work.shape
    X0, Y0 = max(0, x0 - grow_px), max(0, y0 - grow_px)
    X1, Y1 = min(W, x0 + w + grow_px), min(H, y0 + h + grow_px)
    own = (labels[Y0:Y1, X0:X1] == label).astype(np.uint8)
    if grow_px > 0:
        k = 2 * grow_px + 1
        own = cv2.dilate(own, np.ones((k, k), np.uint8))
    sel = own.astype(bool)
    patch = work[Y0:Y1, X0:X1].astype(np.float64)
    wgt = np.where(sel, patch - bg, 0.0)
    cols = np.arange(X0, X1, dtype=np.float64) + 0.5
    rows_c = np.arange(Y0, Y1, dtype=np.float64) + 0.5
    row_w_all = wgt.sum(axis=1)
    total = row_w_all.sum()
    if not total > 0:
        return None
    u = float((wgt.sum(axis=0) * cols).sum() / total)
    v = float((row_w_all * rows_c).sum() / total)
    # Variance factors for i.i.d. pixel noise of unit sigma: var(sum w x / sum w) = sum (x - c)^2 / W^2
    du2 = (cols[None, :] - u) ** 2
    dv2 = (rows_c[:, None] - v) ** 2
    var_u = float((sel * du2).sum() / total**2)
    var_v = float((sel * dv2).sum() / total**2)
    # Per-row centroids only on rows that cross the thresholded component: the grown margin's
    # rows above and below hold (almost) pure noise, and a ratio of noises is heavy-tailed.
    in_comp = (np.arange(Y0, Y1) >= y0) & (np.arange(Y0, Y1) < y0 + h)
    keep = (row_w_all > 0) & in_comp
    rw = row_w_all[keep]
    ru = (wgt[keep] * cols[None, :]).sum(axis=1) / rw
    rvar = (sel[keep] * (cols[None, :] - ru[:, None]) ** 2).sum(axis=1) / rw**2
    n_bad = int((bad[Y0:Y1, X0:X1] & sel).sum()) if bad is not None else 0
    n_sat = int((sat[Y0:Y1, X0:X1] & sel).sum()) if sat is not None else 0
    spread_v = float((row_w_all * (rows_c - v) ** 2).sum() / total)
    return Blob(
        u=u,
        v=v,
        flux=float(total),
        area_px=area,
        peak=float(patch[sel].max()),
        bbox=(x0, y0, w, h),
        rows=np.arange(Y0, Y1)[keep],
        row_u=ru,
        row_w=rw,
        row_var_u=rvar,
        var_u=var_u,
        var_v=var_v,
        spread_v=spread_v,
        n_saturated=n_sat,
        n_nonfinite=n_bad,
    )


def sliver_reason(left: Blob, right: Blob, lamp_size_ratio: float | None) -> str | None:
    """Why the lamp pair is cut short (a reason), or None when both show their full height."""
    if lamp_size_ratio is None:
        return None
    d_px = abs(right.u - left.u) * lamp_size_ratio  # expected lamp diameter, px
    shown = min(left.bbox[3], right.bbox[3])  # rows above the threshold
    if d_px < 2.0 or shown >= 0.5 * d_px:
        return None
    return (
        f"the lamps light {shown} row(s) of the ~{d_px:.1f} their separation implies "
        "(flicker's dark phase or an occlusion): centroids of a sliver, not of the lamps"
    )


def _cut_by_image_edge(left: Blob, right: Blob, shape: tuple) -> str | None:
    """Why a lamp of the pair is cut by the image's edge (a reason), or None. A lamp whose
    above-threshold pixels reach the first or last row or column goes on past it, and its
    centroid is that of the part inside, pulled inwards (a lamp of the small preset's 8 m tracks
    whose lowest rows fall below the frame: ~1 px). Conservative: a lamp whose faint rim alone
    touches the edge (>= the detection threshold, 5 % of the peak) is called cut too."""
    H, W = shape
    for side, b in (("left", left), ("right", right)):
        x0, y0, w, h = b.bbox
        reached = [
            name
            for name, hit in (
                ("first row", y0 <= 0),
                ("last row", y0 + h >= H),
                ("first column", x0 <= 0),
                ("last column", x0 + w >= W),
            )
            if hit
        ]
        if reached:
            return (
                f"the {side} lamp reaches the image's {' and '.join(reached)}: cut by the "
                "edge, its centroid that of the part inside"
            )
    return None


def partial_pair(
    left: Blob, right: Blob, lamp_size_ratio: float | None, shape: tuple
) -> str | None:
    """Why the pair's centroids are not the whole lamps' (a reason), or None: a sliver of them
    lit (lamp_size_ratio: lamp diameter / separation; None: not judged) or a lamp cut by the
    image's edge (shape: the image's (H, W))."""
    return sliver_reason(left, right, lamp_size_ratio) or _cut_by_image_edge(left, right, shape)
