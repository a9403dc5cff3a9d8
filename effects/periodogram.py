"""The periodogram of a periodic signal's fundamental on samples that each average it over their
rows' exposures: each lamp's phasor for trial waveforms (Phasors), the closed-form least squares
of a scale and a complex amplitude per group of lamps (fundamental_fit), and its chi^2 reduction
over many trials in chunks (scan). The grids, stages and trial counting that call it:
effects.periodic_search.
"""

from __future__ import annotations

import copy

import numpy as np

from .flicker_waveform import GROUP_SUMS_ABOVE, LampRows, group_sums

# A lamp's phasor shape is tabulated at 1/TABLE_STEPS of the frequency over which it varies (1 /
# its rows' time spread): linear interpolation is then good to ~(pi / 32)^2 / 8 = 0.1 %.
TABLE_STEPS = 32


class Phasors:
    """Each lamp's weighted mean of exp(2 pi i c(t)) over its rows' exposures, for trial waveforms
    c(t) = f_ref (t - t_ref) + drift (t - t_ref)^2 / 2: exp(2 pi i c(t_m)) at the lamp's mean
    time t_m times its shape H_m(f) = sum_r W_r sinc(f exposure) exp(2 pi i f (t_r - t_m)) at the
    local frequency f (the exposure averages a row's phasor by the sinc). H varies over
    1 / (the lamp's spread of row times, ms): tabulated once at steps of 1/TABLE_STEPS of that and
    interpolated, so a trial costs one complex exponential per lamp."""

    def __init__(self, rows: LampRows, band):
        self.t_m = rows.t_mean
        spread = float(np.max(np.ptp(rows.t, axis=-1) + rows.exposure))
        step = 1.0 / (TABLE_STEPS * max(spread, 1e-4))
        self.f0, self.step = band[0] / 2, step
        f = np.arange(self.f0, 2 * band[1] + step, step)
        dt = rows.t - self.t_m[:, None]
        self.H = np.stack(
            [
                (rows.W * np.sinc(fi * rows.exposure[:, None]) * np.exp(2j * np.pi * fi * dt)).sum(
                    -1
                )
                for fi in f
            ]
        )  # (n_table, M)

    def take(self, sel) -> "Phasors":
        out = copy.copy(self)
        out.t_m, out.H = self.t_m[sel], self.H[:, sel]
        return out

    def __call__(self, f_ref, drift, t_ref: float) -> np.ndarray:
        f = np.asarray(f_ref, dtype=float)[:, None]
        a = np.asarray(drift, dtype=float)[:, None]
        tau = self.t_m[None] - t_ref
        x = np.clip((f + a * tau - self.f0) / self.step, 0, len(self.H) - 1.000001)
        i = x.astype(np.intp)
        u = x - i
        m = np.arange(self.H.shape[1])
        H = self.H[i, m] * (1 - u) + self.H[i + 1, m] * u
        return H * np.exp(2j * np.pi * (tau * (f + 0.5 * a * tau)))


def fundamental_fit(rows: LampRows, z: np.ndarray, groups: np.ndarray, shared_scale: bool = False):
    """Weighted least squares of the flux ratio y = s_g + Re(B_g z) for each trial (rows of z)
    and each group g of lamps (groups (M,) ints 0..G-1: one scale s and complex amplitude B per
    group). Returns (chi^2 reduction over fitting s alone (F,), B (F, G), s (G,)).
    With c = Re z, q = -Im z (the regressors of Re B, Im B): the normal equations from weighted
    sums per group, centred by sum w x x' - (sum w x)(sum w x') / sum w.
    shared_scale: one s for every group (tracks of a few frames, whose flux a scale of their
    own would nearly use up), the recording's weighted mean; the B_g then from uncentred sums
    (the fundamental averages out over the groups' independent phases)."""
    G = int(groups.max()) + 1
    if G <= GROUP_SUMS_ABOVE:  # (a product with the weighted one-hot matrix, as it always was)
        ind = np.zeros((len(groups), G))
        ind[np.arange(len(groups)), groups] = 1.0
        w_ind = rows.w[:, None] * ind  # (M, G)

        def wsum(x, y=None):  # sum of w x (y) per group
            return x @ (w_ind if y is None else w_ind * y[:, None])

        sw = w_ind.sum(0)
    else:  # (many tracks: segmented sums, linear in the lamps; effects.flicker_waveform)

        def wsum(x, y=None):
            return group_sums(x * (rows.w if y is None else rows.w * y), groups, G)

        sw = wsum(np.ones(len(groups)))
    s = np.full(G, np.average(rows.y, weights=rows.w)) if shared_scale else wsum(rows.y) / sw
    yc = rows.y - s[groups]  # centred: the scale is fitted first
    c, q = z.real, -z.imag
    Sc, Sq = wsum(c), wsum(q)  # (F, G)
    k = 0.0 if shared_scale else 1.0
    Acc = wsum(c * c) - k * Sc * Sc / sw
    Aqq = wsum(q * q) - k * Sq * Sq / sw
    Acq = wsum(c * q) - k * Sc * Sq / sw
    bc, bq = wsum(c, yc), wsum(q, yc)
    eps = 1e-12 * (Acc + Aqq)
    Acc, Aqq = Acc + eps, Aqq + eps
    det = Acc * Aqq - Acq * Acq
    with np.errstate(invalid="ignore", divide="ignore"):
        xc = np.where(det > 0, (Aqq * bc - Acq * bq) / det, 0.0)
        xq = np.where(det > 0, (Acc * bq - Acq * bc) / det, 0.0)
    red = xc * bc + xq * bq  # (F, G)
    return red.sum(-1), xc + 1j * xq, s


def scan(ph: Phasors, rows, freqs, drifts, t_ref, groups, chunk: int = 200_000, shared_scale=False):
    """fundamental_fit's reduction (and amplitude) over trial (f_ref, drift) pairs, in chunks
    of about `chunk` lamp phasors."""
    red = np.empty(len(freqs))
    amp = np.empty((len(freqs), int(groups.max()) + 1), dtype=complex)
    step = max(1, chunk // max(len(rows.y), 1))
    for i in range(0, len(freqs), step):
        z = ph(freqs[i : i + step], drifts[i : i + step], t_ref)
        red[i : i + step], amp[i : i + step], s = fundamental_fit(rows, z, groups, shared_scale)
    return red, amp, s
