"""LED tail-lamp detection in one frame: image array in, two lamp blobs (or a status) out.

Pure function of the pixels (no timing, no files). Image coordinates follow scenes.coordinates:
pixel (row i, column j) has its centre at (u, v) = (j + 0.5, i + 0.5), origin at the top-left
corner of the top-left pixel.

Method:
- background = median and noise = 1.4826 * MAD of the frame's finite pixels (a strided subsample
  of at most ~250k pixels: the lamps cover a tiny fraction of the frame, so both statistics are
  robust to them, and the subsample keeps a 3600 x 2400 frame cheap);
- threshold = background + max(k_sigma * noise, peak_fraction * (peak - background)): the noise
  term rejects noise, the peak term keeps a noise-free (night, rendered) frame from thresholding
  at exactly the background;
- 8-connected components of the thresholded image (cv2.connectedComponentsWithStats);
- each component is grown by ``grow_px`` pixels so that partially covered edge pixels below
  the threshold still count, and its centroid is intensity-weighted over background-subtracted
  pixels (not clipped at 0: clipping would bias the centroid when noise is present);
- per row of each blob: the weight and the intensity-weighted centroid u of that row, which the
  continuous-time estimator uses at that row's own timestamp (one blob's measurement:
  estimate.blob);
- the left lamp (+y in the world) is the blob at the smaller u;
- with more than two blobs (street lamps, reflections, other vehicles), the pair is chosen by
  the lamps' geometry and track continuity when a PairGeometry is given (estimate.pairing),
  else as the brightest level pair of similar flux.

A frame with zero or one blob, extra blobs, lamps cut to a sliver of rows (given the lamps'
geometry), saturated or non-finite pixels gets a status and a reason, never an exception.
``usable`` says whether its two lamp centroids can be trusted.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from frames.signal_stats import SignalStats, signal_stats

from .blob import Blob, measure_blob, partial_pair, sliver_reason
from .frame_fit import FIT_MARGIN_PX, fit_frame_lamps
from .codec_ringing import without_ringing
from .pairing import choose_pair
from .site_colour import judge_components

# Moments of lamps above this radius are pixelisation-bias free to ~0.002 px (measured, see
# docs/estimation.md): the lamp fit is for smaller ones.
FIT_MAX_RADIUS_PX = 6.5

STATUSES = (
    "ok",
    "extra_blobs",
    "ambiguous",
    "no_lamps",
    "one_lamp",
    "partial_lamps",
    "saturated",
    "saturated_fitted",
    "nan_pixels",
    "unreadable",
    "no_log_row",
    "missing_frame",
)


@dataclass
class Detection:
    """What one frame shows: a status, a reason, and the left/right lamp blobs if found."""

    status: str
    reason: str
    usable: bool  # True: left and right are trustworthy lamp centroids
    left: Blob | None = None
    right: Blob | None = None
    blobs: list = field(default_factory=list)  # every component found, brightest first
    background: float = float("nan")
    noise: float = float("nan")
    threshold: float = float("nan")
    n_nonfinite: int = 0
    n_saturated: int = 0
    pixel_noise: object = None  # estimate.pixel_noise.PixelNoise of the lamp fits (None: no fit)
    n_ringing: int = 0  # blobs left out as a codec's ringing (estimate.codec)


def _pick_pair(blobs: list[Blob], max_candidates: int = 24) -> tuple[int, int] | None:
    """Indices of the two lamps among more than two blobs, or None.

    The target's lamps are side by side at the same height and equally bright, so a pair must
    lie roughly on one image row (|dv| <= max(3 px, 0.25 |du|), i.e. up to ~14 deg of relative
    roll) with a flux ratio <= 4; among such pairs the one whose dimmer member is brightest wins
    (other lights - street lamps, reflections - rarely come as a matched level pair).
    """
    best, best_score = None, -np.inf
    cand = blobs[:max_candidates]
    for i in range(len(cand)):
        for j in range(i + 1, len(cand)):
            a, b = cand[i], cand[j]
            du, dv = abs(a.u - b.u), abs(a.v - b.v)
            ratio = max(a.flux, b.flux) / min(a.flux, b.flux)
            if du <= 0 or dv > max(3.0, 0.25 * du) or ratio > 4.0:
                continue
            score = min(a.flux, b.flux)
            if score > best_score:
                best, best_score = (i, j), score
    return best


def detect_lamps(
    signal: np.ndarray,
    *,
    k_sigma: float = 8.0,
    peak_fraction: float = 0.05,
    grow_px: int = 2,
    saturation_level: float | None = None,
    lamp_size_ratio: float | None = None,
    pixel_noise=None,
    fit_max_radius_px: float = 0.0,
    stats: SignalStats | None = None,
    smear_per_skew: float = 0.0,
    geometry=None,
    previous=None,
    sites=None,
    codec=None,
) -> Detection:
    """Find the two tail lamps in one frame's signal channel.

    signal: (H, W) linear radiance (the R channel for red tail lamps), any float dtype.
    k_sigma: threshold in units of the frame's MAD noise above the median background.
    peak_fraction: threshold floor as a fraction of (peak - background).
    grow_px: pixels added around each component for the centroid (partially covered edges).
    saturation_level: pixel value at which the sensor clips (None: a float EXR does not clip;
        +inf pixels always count as saturated).
    lamp_size_ratio: lamp diameter / lamp separation (the lamps' geometry, e.g. 0.1 m / 1 m).
        With it, a lamp that lights fewer than half the rows its size implies (diameter from the
        measured separation, judged from 2 px up) is "partial_lamps": the dark phase of LED
        flicker or an occlusion cut it, and a sliver's centroid is not the lamp's. A lamp
        reaching the image's first or last row or column is "partial_lamps" too (cut by the
        edge: estimate.blob.cut_by_image_edge).
    pixel_noise: estimate.pixel_noise.PixelNoise, the camera's declared photon-transfer curve, or
        None to measure it from the frame (estimate.frame_fit.measured_noise).
    fit_max_radius_px: lamps up to this radius (from the blob's size) also get the
        maximum-likelihood fit of their pixel-integrated image (Blob.fit, estimate.lampfit),
        whose centre is free of the moments' pixelisation bias; 0 (the default: moments only,
        as diagnose predicts them) turns the fit off; estimate.evaluate passes
        FIT_MAX_RADIUS_PX. Above it the moments' bias is below ~0.002 px and the fit is
        skipped for speed. With the fit on, clipped lamps are modelled ("saturated_fitted").
    smear_per_skew: the frame's exposure / line time (estimate.lamp_model.smear_per_skew_of): the
        fit models the lamps' exposure smear along u from their rolling-shutter skew; 0: not.
    stats: the frame's frames.signal_stats.SignalStats (None: computed here). With them only
        the rows rows_to_read names are looked at: the others may be left undecoded.
    geometry: estimate.pairing.PairGeometry: with more than two blobs, the target's pair is
        chosen by the lamps' geometry, one pair per vehicle and continuity (estimate.pairing;
        "ambiguous" when two do equally well); None: the brightest level pair (_pick_pair).
    previous: ((u, v) left, (u, v) right) px of the previous frame's pair in the same track
        (with geometry only), or None.
    sites: a colour mosaic's frames.response.SiteSampling (signal then its linear_signal): the
        lamp fits weigh each site by its own gain (estimate.lampfit); None: a grey frame.
    codec: the compression effect the header declares (estimate.codec.codec_of) or None: blobs
        that are a brighter blob's codec ringing are left out and counted (n_ringing, reason).
    Returns a Detection; never raises for bad pixels (they become a status and a reason).
    """
    img = np.asarray(signal)
    if img.ndim != 2:
        raise ValueError(f"detect_lamps: expected a 2-D image, got shape {img.shape}")
    img = img.astype(np.float32, copy=False)
    # The whole frame is used only through its statistics (frames.signal_stats: background,
    # noise, per-row maxima and non-finite counts); every pixel access below is on the rows
    # rows_to_read names, so a reader may decode only those (frames.exr.read_signal_rows).
    st = signal_stats(img) if stats is None else stats
    bg, noise = st.background, st.noise
    if not np.isfinite(bg):
        return Detection(
            "nan_pixels", "no finite pixel in the frame", False, n_nonfinite=st.n_nonfinite
        )
    bad = sat = None
    work = img
    rowmax = st.row_max.copy()
    n_nonfinite_all = st.n_nonfinite
    bad_rows = np.flatnonzero(st.row_nonfinite)
    if bad_rows.size:
        sub = img[bad_rows]
        finite = np.isfinite(sub)
        posinf = sub == np.inf
        fin_max = float(st.row_max.max())  # the brightest finite pixel
        # NaN / -inf carry no light: background; overflow: as bright as the brightest real pixel.
        fixed = np.where(finite, sub, np.where(posinf, np.float32(fin_max), np.float32(bg)))
        work = img.copy()
        work[bad_rows] = fixed
        bad = np.zeros(img.shape, dtype=bool)
        bad[bad_rows] = ~finite & ~posinf
        sat = np.zeros(img.shape, dtype=bool)
        sat[bad_rows] = posinf
        rowmax[bad_rows] = fixed.max(axis=1)
    if saturation_level is not None:
        s2 = np.zeros(img.shape, dtype=bool)
        sat_rows = np.flatnonzero(rowmax >= saturation_level)
        s2[sat_rows] = work[sat_rows] >= saturation_level
        sat = s2 if sat is None else (sat | s2)
    peak = float(rowmax.max())
    det = Detection(
        "no_lamps",
        "",
        False,
        background=bg,
        noise=noise,
        n_nonfinite=n_nonfinite_all,
        n_saturated=int(sat.sum()) if sat is not None else 0,
    )
    if not peak > bg + k_sigma * noise or not peak > bg:
        det.reason = (
            f"nothing above the background: peak {peak:.4g}, background {bg:.4g}, "
            f"noise {noise:.3g} (k = {k_sigma})"
        )
        return det
    thr = bg + max(k_sigma * noise, peak_fraction * (peak - bg))
    det.threshold = thr
    # Work on the box around every above-threshold pixel (plus the growth margin): the same
    # components as the whole frame, for a fraction of the cost at 3600 x 2400.
    H, W = work.shape
    hit_rows = np.flatnonzero(rowmax > thr)
    m = grow_px + 1
    Y0, Y1 = max(0, hit_rows[0] - m), min(H, hit_rows[-1] + 1 + m)
    colmax = work[Y0:Y1].max(axis=0)
    hit_cols = np.flatnonzero(colmax > thr)
    X0, X1 = max(0, hit_cols[0] - m), min(W, hit_cols[-1] + 1 + m)
    crop = np.ascontiguousarray(work[Y0:Y1, X0:X1])
    bad_c = None if bad is None else bad[Y0:Y1, X0:X1]
    sat_c = None if sat is None else sat[Y0:Y1, X0:X1]
    mask = (crop > thr).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    blobs, notes, components = [], [], range(1, n)
    if sites is not None:  # a mosaic: weak-site specks and lights of another colour left out
        colours = judge_components(
            labels,
            stats,
            n,
            sites.equalised[Y0:Y1, X0:X1],
            sites.site_gain[Y0:Y1, X0:X1],
            bg,
        )
        components = colours.keep
        if colours.note():
            notes.append(colours.note())
    for c in components:
        b = measure_blob(crop, labels, c, stats[c], bg, grow_px, bad_c, sat_c)
        if b is not None:
            b.u += X0
            b.v += Y0
            b.row_u = b.row_u + X0
            b.rows = b.rows + Y0
            b.bbox = (b.bbox[0] + X0, b.bbox[1] + Y0, b.bbox[2], b.bbox[3])
            blobs.append(b)
    blobs.sort(key=lambda b: -b.flux)
    if codec is not None:
        blobs, det.n_ringing, note = without_ringing(codec, blobs)
        notes += [note] if note else []
    det.blobs = blobs
    if not blobs:
        det.reason = "; ".join(
            [f"no component above threshold {thr:.4g} with positive flux"] + notes
        )
        return det
    if len(blobs) == 1:
        det.status = "one_lamp"
        det.reason = "; ".join(
            [f"one blob at (u, v) = ({blobs[0].u:.1f}, {blobs[0].v:.1f}); two expected"] + notes
        )
        return det
    if len(blobs) == 2:
        pair = (0, 1)
    elif geometry is not None:
        choice = choose_pair(geometry, blobs, previous)
        if choice.pair is None:
            det.status = "ambiguous" if choice.status == "ambiguous" else "extra_blobs"
            det.reason = "; ".join([choice.reason] + notes)
            return det
        pair = choice.pair
        notes.append(choice.reason)
        bright = _pick_pair(blobs)
        if bright not in (None, pair) and _sliver(blobs, pair, lamp_size_ratio):
            if not _sliver(blobs, bright, lamp_size_ratio):
                # A lamp broken into pieces (a colour mosaic read as grey: its sites are
                # lit unevenly) can hold a pair of pieces at the lamps' geometry: the lamps
                # are then the brightest level pair, whole.
                pair = bright
                notes.append(
                    "the geometry's pair was a sliver of rows; took the brightest level "
                    "pair of similar flux instead"
                )
    else:
        pair = _pick_pair(blobs)
        if pair is None:
            det.status = "extra_blobs"
            det.reason = "; ".join(
                [
                    f"{len(blobs)} blobs and no pair of them looks like two level, equally bright lamps"
                ]
                + notes
            )
            return det
        notes.append(
            f"{len(blobs)} blobs; picked the brightest level pair of similar flux "
            f"(blobs {pair[0]} and {pair[1]} by flux rank)"
        )
    a, b = blobs[pair[0]], blobs[pair[1]]
    det.left, det.right = (a, b) if a.u < b.u else (b, a)
    lamp_bad = det.left.n_nonfinite + det.right.n_nonfinite
    lamp_sat = det.left.n_saturated + det.right.n_saturated
    det.usable = True
    det.status = "extra_blobs" if len(blobs) > 2 else "ok"
    if lamp_bad:
        det.status, det.usable = "nan_pixels", False
        notes.insert(0, f"{lamp_bad} NaN/-inf pixel(s) inside the lamp blobs: centroids unreliable")
    elif lamp_sat:
        det.status, det.usable = "saturated", False
        notes.insert(
            0, f"{lamp_sat} saturated pixel(s) in the lamp blobs: clipped centroid weights"
        )
    elif (cut := partial_pair(det.left, det.right, lamp_size_ratio, work.shape)) is not None:
        det.status, det.usable = "partial_lamps", False
        notes.insert(0, cut)
    elif n_nonfinite_all:
        det.status = "nan_pixels"
        notes.append(
            f"{n_nonfinite_all} non-finite pixel(s) away from the lamps, replaced by the "
            "background; centroids unaffected"
        )
    if fit_max_radius_px > 0 and det.status not in ("nan_pixels", "partial_lamps"):
        radius = (
            None
            if lamp_size_ratio is None
            else 0.5 * lamp_size_ratio * abs(det.right.u - det.left.u)
        )
        note = fit_frame_lamps(
            work, det, pixel_noise, fit_max_radius_px, sat, radius, smear_per_skew, sites
        )
        if note:
            notes.append(note)
        if det.status == "saturated" and det.left.fit is not None and det.right.fit is not None:
            # Clipped pixels are censored in the fit; its centres stand on the unclipped edge.
            det.status, det.usable = "saturated_fitted", True
            notes[0] += (
                "; modelled: the clipped pixels are left out of the lamp fits, whose "
                "centres rest on the unclipped edge pixels"
            )
    det.reason = "; ".join(notes)
    return det


def _sliver(blobs: list, pair: tuple, lamp_size_ratio) -> bool:
    """Whether the pair (indices into blobs) lights too few rows for lamps of its spacing."""
    a, b = blobs[pair[0]], blobs[pair[1]]
    left, right = (a, b) if a.u < b.u else (b, a)
    return sliver_reason(left, right, lamp_size_ratio) is not None


def rows_to_read(
    stats: SignalStats,
    *,
    k_sigma: float = 8.0,
    peak_fraction: float = 0.05,
    grow_px: int = 2,
    saturation_level: float | None = None,
) -> tuple[int, int]:
    """The image rows [y0, y1) detect_lamps(..., stats=stats) with these parameters looks at:
    the rows above its threshold, grown by the centroid margin and by the lamp fit's windows
    (padded to the taller lamp: at most the hit rows' span more), and every row holding a
    non-finite or saturated pixel. (0, 0) when no pixel rises above the threshold."""
    H = stats.row_max.shape[0]
    if not np.isfinite(stats.background):
        return 0, 0
    rowmax = stats.row_max
    peak = float(rowmax.max())  # detect_lamps' peak: non-finite rows do not raise it
    bg, noise = stats.background, stats.noise
    need = stats.row_nonfinite > 0
    if peak > bg + k_sigma * noise and peak > bg:
        # A row with +inf counts as at the peak there: non-finite rows join the hit span.
        hit = np.flatnonzero(
            (rowmax > bg + max(k_sigma * noise, peak_fraction * (peak - bg))) | need
        )
        pad = max(grow_px + 1, FIT_MARGIN_PX + int(hit[-1] - hit[0] + 1))
        need = need.copy()
        need[max(0, hit[0] - pad) : min(H, hit[-1] + 1 + pad)] = True
    if saturation_level is not None:
        need |= rowmax >= saturation_level
    rows = np.flatnonzero(need)
    return (int(rows[0]), int(rows[-1]) + 1) if rows.size else (0, 0)
