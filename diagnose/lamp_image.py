"""What the rolling shutter's geometry and LED PWM make of each lamp's image: sub-lines across
the lamp, each a chord of the disk as it was when its row was read (rolling_shape, LampImager,
lamp_image). diagnose.predict and the estimator's flicker correction call it; an effect reaches
it through its FitContext (diagnose.problem.Problem.lamp_image).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .data import Observations
from .frame_model import FrameModel, row_start

# Sub-lines per pixel of the largest lamp's apparent radius, about 6 per row it covers (a row's
# gain is a step in v: fewer alias it), and their bounds (odd: a sub-line on the centre row):
# at least 9 for the smallest lamp, at most a 32 px radius's (385 = 12 x 32 + 1).
SUBLINES_PER_ROW = 12
MIN_SUBLINES, MAX_SUBLINES = 9, 385


def rolling_shape(u_rate, v_rate, r_rate, line_time):
    """How the rolling shutter deforms a moving lamp's image, to first order in its motion.

    The row at apparent offset y' (px, from the lamp's centre row) is read line_time * y' later
    than the centre row, when the lamp has moved and grown: a point at offset (x, y) of the
    instantaneous image appears at v' = s y, u' = x + k v' and the radius is r + e y'.
    Returns (s, k, e): stretch along v s = 1 / (1 - dv/dt * line_time) (> 1 when the lamp moves
    with the readout), skew k = du/dt * line_time (px of u per row) and growth e = dr/dt *
    line_time (px of radius per row). Rates in px/s, line_time in s per row (signed: < 0 when the
    rows are read bottom to top).
    """
    # A lamp moving along v as fast as the readout would be stretched without bound; real ones
    # are far slower (30 m/s at 3.9 m, 1.2 m below the camera: s = 1.5), so 1/s >= 0.1 is ample.
    d = np.maximum(1.0 - v_rate * line_time, 0.1)
    return 1.0 / d, u_rate * line_time, r_rate * line_time


def _by_row(per_row, idx, row_base):
    """Each sub-line's value from per-row values (..., R) (lit_window's, which may carry more
    leading axes than the rows, e.g. trial waveforms) at its row index idx (..., n_sub);
    row_base: each lamp's offset into its flattened rows (lamp index x R, shaped like idx)."""
    per_row = np.asarray(per_row)
    lead = idx.shape[:-1]
    extra = per_row.ndim - 1 - len(lead)
    if extra >= 0 and per_row.shape[extra:-1] == lead:
        # One flat gather (take_along_axis would build and broadcast index grids).
        return np.take(per_row.reshape(per_row.shape[:extra] + (-1,)), row_base + idx, axis=-1)
    full = np.broadcast_shapes(per_row.shape[:-1], lead)
    per_row = np.broadcast_to(per_row, full + per_row.shape[-1:])
    return np.take_along_axis(per_row, np.broadcast_to(idx, full + idx.shape[-1:]), axis=-1)


class _Sublines(NamedTuple):
    """A lamp's apparent image cut into sub-lines (..., n_sub), independent of where it sits:
    y offset from the centre row (px), chord half-width (px), chord area weight w, the still
    disk's weight, and the skew's u shift k y (px)."""

    y: np.ndarray
    half: np.ndarray
    w: np.ndarray
    w_still: np.ndarray
    cu: np.ndarray


def _sublines(r, motion, n_sub):
    """Sub-lines at o = sin(theta), theta evenly spaced: the chord's square-root edges become
    smooth in theta, so the midpoint sums give a still disk's area and r^2/4 exactly."""
    ones = np.ones_like(r)
    s, k, e = (ones, 0.0, 0.0) if motion is None else rolling_shape(*motion)
    s, k, e = (np.asarray(a, dtype=float)[..., None] for a in (s, k, e))
    if n_sub is None:
        # (a lamp a trial model puts behind the camera is NaN: it sets nothing here)
        n_sub = (
            int(
                np.clip(
                    SUBLINES_PER_ROW * np.ceil(np.nanmax(r * s[..., 0], initial=0.0)),
                    MIN_SUBLINES,
                    MAX_SUBLINES,
                )
            )
            | 1
        )
    theta = (np.arange(n_sub) + 0.5) * np.pi / n_sub - np.pi / 2
    o, do = np.sin(theta), np.cos(theta)  # do/dtheta
    rr = r[..., None]
    # Apparent offset y' of sub-line o: the top and bottom edges solve |y'| / s = r + e y'.
    d = np.maximum(1.0 / s - e * np.sign(o), 0.05)
    y = o * rr / d  # (..., n_sub) px
    half = np.sqrt(np.maximum((rr + e * y) ** 2 - (y / s) ** 2, 0.0))  # chord half-width, px
    w = half * rr / d * do  # chord area: h dy'/dtheta
    w_still = rr * np.sqrt(1.0 - o**2) * rr * do  # the still disk's
    return _Sublines(y, half, w, w_still, k * y)


class LampImager:
    """lamp_image for lamps of fixed radius and motion at any centre row in [v_lo, v_hi]
    (N, 2): the sub-line geometry and, under PWM, each image row's exposure-window gain are
    computed once; at(v_px) then only assigns sub-lines to rows (estimate's bisection moves the
    centre row diagnose.predict.BISECTION_STEPS = 24 times, dv_at, then takes at() at the result).
    Row values depend only on the row, so at(v) equals lamp_image's."""

    def __init__(self, obs, fm, r_px, motion=None, n_sub=None, v_lo=None, v_hi=None):
        self.r = np.asarray(r_px, dtype=float)
        self.flicker = fm.lit_window is not None
        self.still = motion is None and not self.flicker
        if self.still:
            return
        self.sub = _sublines(self.r, motion, n_sub)
        self.w_still_sum = self.sub.w_still.sum(-1)
        if self.flicker:
            self._row_waveform(
                obs, fm, np.asarray(v_lo, dtype=float), np.asarray(v_hi, dtype=float)
            )

    def _row_waveform(self, obs, fm, v_lo, v_hi):
        """Each image row's PWM gain and mean lit instant over the rows any sub-line at a centre
        in [v_lo, v_hi] can reach: the waveform integrated once per row (about a twelfth of
        the sub-lines), looked up by each sub-line's row in at()."""
        y = self.sub.y
        top, bottom = v_lo[..., None] + y, v_hi[..., None] + y
        self.first = np.floor(top.min(axis=-1, keepdims=True))  # (..., 1) top row index
        with np.errstate(invalid="ignore"):  # (a NaN lamp stays NaN)
            last = np.where(
                np.isfinite(bottom) & np.isfinite(self.first), np.floor(bottom) - self.first, 0
            )
        self.n_rows = int(last.max()) + 1
        self.centres = self.first + np.arange(self.n_rows) + 0.5  # (..., R) row centres
        t0 = fm.t_claim_s[:, None, None] + row_start(
            obs, fm, self.centres
        )  # row exposure starts, s
        self.exp = fm.exposure_s[:, None, None]
        self.gain_r, self.t_in_r = fm.lit_window(t0, self.exp)  # exact, smooth to fit
        lead = self.first.shape[:-1]
        self.row_base = (np.arange(int(np.prod(lead))) * self.n_rows).reshape(lead + (1,))
        self._flat = self._flat_rows(lead)

    def _rows(self, v_px):
        """Under PWM, for lamps centred at rows v_px: the row each sub-line is in and its index
        into the prepared rows."""
        row = np.floor(v_px[..., None] + self.sub.y)
        with np.errstate(invalid="ignore"):
            idx = row - self.first
            idx = np.where(np.isfinite(idx), idx, 0)  # (a NaN lamp stays NaN)
        if idx.min() < 0 or idx.max() >= self.n_rows:
            raise ValueError(
                "LampImager: a centre row outside the [v_lo, v_hi] it was prepared for"
            )
        return row, idx.astype(np.intp)

    def _flat_rows(self, lead):
        """(each row's gain flattened over the lamps, each lamp's flat offset minus its first
        row) for dv_at's direct path, where every sub-line offset and first row is finite and
        the gains are one per lamp (not trial waveforms); else None."""
        gain = np.asarray(self.gain_r)
        extra = gain.ndim - 1 - len(lead)
        finite = np.isfinite(self.sub.y).all() and np.isfinite(self.first).all()
        if extra != 0 or gain.shape[:-1] != lead or not finite:
            return None
        # (integers in floats, far below 2^53: row + (base - first) is (row - first) + base)
        return gain.reshape(-1), self.row_base - self.first

    def dv_at(self, v_px):
        """Under PWM, only at(v_px)'s v centroid shift (px), the same numbers: what the
        estimator's bisection needs, at a third of at()'s cost. Where every number is finite
        (_flat_rows), the rows are looked up directly: a sub-line's offset y rises across the
        lamp, so its first and last sub-lines bound the rows it reaches (the same check as
        _rows', on two sub-lines instead of all; issue 28: 24 calls per evaluation)."""
        v_px = np.asarray(v_px, dtype=float)
        if self._flat is not None and np.isfinite(v_px).all():
            gain, offset = self._flat
            vv = v_px[..., None]
            row = np.floor(vv + self.sub.y)
            ends = row[..., [0, -1]] - self.first  # (the first and last sub-lines)
            if ends.min() < 0 or ends.max() >= self.n_rows:
                raise ValueError(
                    "LampImager: a centre row outside the [v_lo, v_hi] it was prepared for"
                )
            wg = self.sub.w * np.take(gain, (row + offset).astype(np.intp))
            return (wg * (row + 0.5 - vv)).sum(-1) / np.maximum(wg.sum(-1), 1e-12)
        row, idx = self._rows(v_px)
        wg = self.sub.w * _by_row(self.gain_r, idx, self.row_base)
        return (wg * (row + 0.5 - v_px[..., None])).sum(-1) / np.maximum(wg.sum(-1), 1e-12)

    def at(self, v_px, moments: bool = False):
        r, ones = self.r, np.ones_like(self.r)
        if self.still:
            m2 = r**2 / 4 + 1.0 / 12
            return (ones, 0.0 * ones, 0.0 * ones) + ((m2, m2) if moments else ())
        sub = self.sub
        if self.flicker:
            row, idx = self._rows(v_px)
            gain_row, t_in = (_by_row(a, idx, self.row_base) for a in (self.gain_r, self.t_in_r))
            vv = row + 0.5 - v_px[..., None]  # to the sub-line's row centre
            exp = self.exp
        else:
            gain_row, t_in, exp = 1.0, 0.0, 0.0
            vv = sub.y
        wg = sub.w * gain_row  # chord x row gain
        tot = np.maximum(wg.sum(-1), 1e-12)
        dv = (wg * vv).sum(-1) / tot
        dt = (wg * (t_in - exp / 2)).sum(-1) / tot
        # A lamp wholly in the dark phase would be predicted at zero flux (an infinite log
        # residual): floor it at a level no detection reaches.
        out = (np.maximum(wg.sum(-1) / self.w_still_sum, 1e-3), dv, dt)
        if not moments:
            return out
        # A chord of half-width h has u variance h^2 / 3 about its centre, which the skew moves by
        # k y'; + 1/12 for its pixels. Along v: the sub-lines' spread (+ 1/12 for a pixel's extent),
        # or with flicker the row centres, which already quantise.
        cu = sub.cu
        mu = (wg * cu).sum(-1) / tot
        m2u = (wg * (sub.half**2 / 3 + (cu - mu[..., None]) ** 2)).sum(-1) / tot + 1.0 / 12
        m2v = (wg * (vv - dv[..., None]) ** 2).sum(-1) / tot + (0.0 if self.flicker else 1.0 / 12)
        return out + (m2u, m2v)


def lamp_image(
    obs: Observations,
    fm: FrameModel,
    v_px,
    r_px,
    motion=None,
    n_sub: int | None = None,
    moments: bool = False,
):
    """What the rolling shutter's geometry and LED PWM make of each lamp's image (N, 2):
    (flux gain over a still disk's, shift of the v centroid off the centre row in px, shift of
    the effective instant inside the exposure in s) and with `moments` also the lamp's second
    moments along u and v as pixel-centre sums see them (px^2; a still sharp disk without
    flicker: r^2/4 + the pixel's 1/12 each).

    Sub-lines across the lamp, each a chord of the disk as it was when its row was read:
    - motion = (du/dt, dv/dt, dr/dt px/s, line time s per row) of each lamp (predict): the
      apparent lamp is stretched, skewed and egg-shaped (rolling_shape), its flux scales with its
      apparent area (each row integrates its own exposure) and its v centroid moves toward the
      rows read when it was larger. None: a still lamp (the estimator's PWM correction).
    - PWM: every row integrates the waveform over its own exposure window (true clock); the
      flux is the chord-weighted mean row gain, the v centroid moves toward the lit rows and the
      instant the lamp is seen toward the lit part of each row's exposure. With flicker the v
      centroid and moment are taken at the row centres, as a detector's pixel sums are: a lamp
      with one lit row has its centroid at that row's centre whatever part of it is lit.
    v_px: the lamp's centre row coordinate; r_px its image radius.
    n_sub: sub-lines across the lamp; default about 6 per row of the largest lamp (a row's gain
    is a step in v: fewer sub-lines alias it).
    """
    v_px = np.asarray(v_px, dtype=float)
    return LampImager(obs, fm, r_px, motion, n_sub, v_px, v_px).at(v_px, moments)
