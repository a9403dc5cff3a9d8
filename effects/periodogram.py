"""The periodogram of a periodic signal's fundamental on samples that each average it over their
rows' exposures: each lamp's phasor for trial waveforms (Phasors), the closed-form least squares
of a scale and a complex amplitude per group of lamps (fundamental_fit), and its chi^2 reduction
over many trials in chunks (scan), and its sum over tracks of free phases across a grid of
drifts (drift_sums). The grids, stages and trial counting that call it:
effects.periodic_search.
"""

from __future__ import annotations

import copy

import numpy as np

from .flicker_waveform import GROUP_SUMS_ABOVE, LampRows, group_sums

# find_flicker_tracks' first stage: each track's reduction is tabulated over its own frequency at
# this many points per first-stage step and interpolated (drift_sums), instead of scanning every
# (frequency, drift) pair over every lamp.
TRACK_TABLE_REFINE = 2
# Tracks per block of drift_sums' tables (memory: table points x this many numbers).
TRACK_BLOCK = 256


# A lamp's phasor shape is tabulated at 1/TABLE_STEPS of the frequency over which it varies (1 /
# its rows' time spread): linear interpolation is then good to ~(pi / 32)^2 / 8 = 0.1 %.
TABLE_STEPS = 32
# The table is made this many (frequency, lamp, row) terms at a time (16 MiB of complex numbers).
TABLE_CHUNK = 1 << 20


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
        # (TABLE_CHUNK (frequency, lamp, row) terms at a time: one frequency per pass cost a
        # pass of Python per table point; each point's numbers are its own, the same either way)
        parts, n, e = [], max(1, TABLE_CHUNK // max(rows.W.size, 1)), rows.exposure[:, None]
        for i in range(0, len(f), n):
            fi = f[i : i + n, None, None]
            parts.append((rows.W * np.sinc(fi * e) * np.exp(2j * np.pi * fi * dt)).sum(-1))
        self.H = np.concatenate(parts)  # (n_table, M)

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


def fundamental_fit(
    rows: LampRows,
    z: np.ndarray,
    groups: np.ndarray,
    shared_scale: bool = False,
    per_group: bool = False,
    scale: float | None = None,
):
    """Weighted least squares of the flux ratio y = s_g + Re(B_g z) for each trial (rows of z)
    and each group g of lamps (groups (M,) ints 0..G-1: one scale s and complex amplitude B per
    group). Returns (chi^2 reduction over fitting s alone (F,), B (F, G), s (G,)).
    With c = Re z, q = -Im z (the regressors of Re B, Im B): the normal equations from weighted
    sums per group, centred by sum w x x' - (sum w x)(sum w x') / sum w.
    shared_scale: one s for every group (tracks of a few frames, whose flux a scale of their
    own would nearly use up), the recording's weighted mean; the B_g then from uncentred sums
    (the fundamental averages out over the groups' independent phases); scale: that s given
    (the whole recording's, for a part of its groups). per_group: the reduction of each group
    (F, G), not their sum."""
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
    if shared_scale:
        s = np.full(G, np.average(rows.y, weights=rows.w) if scale is None else scale)
    else:
        s = wsum(rows.y) / sw
    yc = rows.y - s[groups]  # centred: the scale is fitted first
    c, q = z.real, -z.imag
    Sc, Sq = wsum(c), wsum(q)  # (F, G)
    k = 0.0 if shared_scale else 1.0
    Acc = wsum(c * c) - k * Sc * Sc / sw
    Aqq = wsum(q * q) - k * Sq * Sq / sw
    Acq = wsum(c * q) - k * Sc * Sq / sw
    bc, bq = wsum(c, yc), wsum(q, yc)
    red, B = _normal_solution(Acc, Aqq, Acq, bc, bq)  # (F, G)
    return red if per_group else red.sum(-1), B, s


def _normal_solution(Acc, Aqq, Acq, bc, bq):
    """The 2 x 2 normal equations of (Re B, Im B) from their centred sums: (chi^2 reduction,
    B)."""
    eps = 1e-12 * (Acc + Aqq)
    Acc, Aqq = Acc + eps, Aqq + eps
    det = Acc * Aqq - Acq * Acq
    with np.errstate(invalid="ignore", divide="ignore"):
        xc = np.where(det > 0, (Aqq * bc - Acq * bq) / det, 0.0)
        xq = np.where(det > 0, (Acc * bq - Acq * bc) / det, 0.0)
    return xc * bc + xq * bq, xc + 1j * xq


def scan(
    ph: Phasors,
    rows,
    freqs,
    drifts,
    t_ref,
    groups,
    chunk: int = 200_000,
    shared_scale=False,
    per_group=False,
    scale=None,
):
    """fundamental_fit's reduction (and amplitude) over trial (f_ref, drift) pairs, in chunks
    of about `chunk` lamp phasors (per_group, scale: as fundamental_fit's)."""
    G = int(groups.max()) + 1
    red = np.empty((len(freqs), G) if per_group else len(freqs))
    amp = np.empty((len(freqs), G), dtype=complex)
    step = max(1, chunk // max(len(rows.y), 1))
    for i in range(0, len(freqs), step):
        z = ph(freqs[i : i + step], drifts[i : i + step], t_ref)
        red[i : i + step], amp[i : i + step], s = fundamental_fit(
            rows, z, groups, shared_scale, per_group, scale
        )
    return red, amp, s


def track_members(track) -> list[np.ndarray]:
    """Each track's entries (indices into `track`, in their order), by sorted track id: one
    sort, linear in the entries, where a mask per track costs entries x tracks (quadratic in a
    recording whose tracks grow with it: issue 28)."""
    track = np.asarray(track)
    order = np.argsort(track, kind="stable")
    return np.split(order, np.flatnonzero(track[order][1:] != track[order][:-1]) + 1)


def drift_sums(ph: Phasors, rows, groups, f1, a1, t_ref: float, scale: float) -> np.ndarray:
    """The periodogram with a complex amplitude per track (groups (M,) 0..G-1) and one flux
    scale `scale`, summed over the tracks, on the grid f1 (frequency at t_ref, Hz) x a1 (drift,
    Hz/s): (len(f1), len(a1)). With its phase free a track's reduction depends on the waveform
    only through its local frequency f + a (t_k - t_ref) (t_k its lamps' weighted mean time; the
    common phase over the track is its amplitude's): the drift within a track, a x its
    half-span, moves that frequency by < 0.1 Hz and its phase by a dt^2 / 2 < 0.003 cycles for
    0.15 s tracks at 1 Hz/s. So each track's reduction is scanned once over frequency at drift 0
    (steps 1 / TRACK_TABLE_REFINE of f1's) and interpolated at every trial's local frequency:
    table points x lamps + trials x tracks, where every (frequency, drift) pair over every lamp
    costs trials x lamps, the drift grid growing with the recording's span (quadratic in its
    frames: issue 28). Within 1 % of that direct scan's peak (tests/test_diagnose_scale.py),
    except where a track's frames are evenly spaced and its local frequency is near a half
    multiple of their rate: its two amplitude components are then nearly degenerate and its
    reduction (a fit of noise) hangs on sub-cycle phases either way."""
    members = track_members(groups)
    t_m = rows.t_mean
    tau = np.array([np.average(t_m[m], weights=rows.w[m]) for m in members]) - t_ref
    reach = float(np.max(np.abs(a1))) * float(np.max(np.abs(tau)))
    df = (f1[1] - f1[0]) / TRACK_TABLE_REFINE if len(f1) > 1 else 1.0
    ff = np.arange(f1[0] - reach - df, f1[-1] + reach + 2 * df, df)
    total = np.zeros((len(f1), len(a1)))
    for b in range(0, len(members), TRACK_BLOCK):
        blk = members[b : b + TRACK_BLOCK]
        idx = np.concatenate(blk)
        sub = np.repeat(np.arange(len(blk)), [len(m) for m in blk])
        red = scan(
            ph.take(idx),
            rows.take(idx),
            ff,
            np.zeros_like(ff),
            t_ref,
            sub,
            shared_scale=True,
            per_group=True,
            scale=scale,
        )[0]  # (len(ff), tracks of the block)
        # f1 steps by TRACK_TABLE_REFINE table points, so a track's trials at one drift sit at
        # x = x0 + TRACK_TABLE_REFINE j on its table, one fraction u for all of them: rows of
        # a strided view of the tables (row p: entries p, p + REFINE, ...), weighted by a
        # product, where indices and weights per (trial, track) cost several passes each
        flat = np.ascontiguousarray(red.T).ravel()  # (track, table point)
        view = np.lib.stride_tricks.as_strided(
            flat,
            (len(flat) - TRACK_TABLE_REFINE * (len(f1) - 1), len(f1)),
            (flat.strides[0], TRACK_TABLE_REFINE * flat.strides[0]),
            writeable=False,
        )
        row0 = np.arange(len(blk)) * len(ff)
        for j, a in enumerate(a1):
            x = (f1[0] + a * tau[b : b + len(blk)] - ff[0]) / df
            i = np.clip(x.astype(np.intp), 0, len(ff) - 2 - TRACK_TABLE_REFINE * (len(f1) - 1))
            u = x - i
            total[:, j] += (1 - u) @ view[row0 + i] + u @ view[row0 + i + 1]
    return total


# grid_scan's lamps per block: its (trials, lamps) phasor factors stay a few MiB.
GRID_SCAN_ENTRIES = 1 << 18


def grid_scan(ph: Phasors, rows, fg, ag, t_ref: float):
    """scan with one group (one scale and complex amplitude over every lamp) on the grid
    fg (frequency at t_ref, Hz) x ag (drift, Hz/s), meshgrid order "ij": (reduction (J L,),
    amplitude (J L, 1), scale (1,)) as scan's. Where scan makes every trial's phasor for every
    lamp (trials x lamps complex exponentials), the phasor factors: exp(2 pi i tau (f + a tau /
    2)) = exp(2 pi i f tau) exp(pi i a tau^2), and the lamp's shape H at its local frequency
    f + a tau is linear in f over the grid (H is the table's linear interpolation: exact between
    two table points, within the table's own 0.1 % where fg's span crosses one), so the weighted
    sums of z, y z and z^2 the normal equations need are products of a (J, lamps) and a
    (lamps, L) matrix: the complex exponentials cost (J + L) x lamps, the sums a matrix product
    (issue 28: find_flicker's second stage, whose grid grows with the tracks, cost trials x
    lamps in exponentials, quadratic in the frames)."""
    fg, ag = np.asarray(fg, dtype=float), np.asarray(ag, dtype=float)
    w, y = rows.w, rows.y
    sw = float(w.sum())
    s = float(w @ y) / sw
    wy = w * (y - s)
    f_mid = 0.5 * (fg[0] + fg[-1])
    d = (fg - f_mid)[:, None]  # (J, 1)
    tau = ph.t_m - t_ref
    J, L = len(fg), len(ag)
    Z, Zy, Z2 = (np.zeros((J, L), dtype=complex) for _ in range(3))
    n0, n1, n2 = (np.zeros(L) for _ in range(3))
    step = max(1, GRID_SCAN_ENTRIES // max(J, L))
    for b in range(0, len(tau), step):
        tb, m = tau[b : b + step], np.arange(b, min(b + step, len(tau)))
        x = np.clip((f_mid + ag[:, None] * tb[None] - ph.f0) / ph.step, 0, len(ph.H) - 1.000001)
        i = x.astype(np.intp)
        u = x - i
        h_lo, h_hi = ph.H[i, m], ph.H[i + 1, m]
        H0 = h_lo * (1 - u) + h_hi * u  # (L, lamps): H at f_mid + a tau
        H1 = (h_hi - h_lo) / ph.step  # its slope in f, per Hz
        P = np.exp(1j * np.pi * ag[:, None] * tb[None] ** 2)
        E = np.exp(2j * np.pi * fg[:, None] * tb[None])  # (J, lamps)
        wb, wyb = w[m], wy[m]
        A0, A1 = H0 * P, H1 * P
        Z += E @ (wb * A0).T + d * (E @ (wb * A1).T)
        Zy += E @ (wyb * A0).T + d * (E @ (wyb * A1).T)
        E2, P2 = E * E, P * P
        Z2 += (
            E2 @ (wb * H0 * H0 * P2).T
            + 2 * d * (E2 @ (wb * H0 * H1 * P2).T)
            + d**2 * (E2 @ (wb * H1 * H1 * P2).T)
        )
        n0 += (wb * np.abs(H0) ** 2).sum(-1)
        n1 += (wb * (H0 * H1.conj()).real).sum(-1)
        n2 += (wb * np.abs(H1) ** 2).sum(-1)
    N = n0[None] + 2 * d * n1[None] + d**2 * n2[None]  # sum w |z|^2
    # z = c - i q: sum w c^2 = (|z|^2 + Re z^2) / 2, sum w q^2 = (|z|^2 - Re z^2) / 2,
    # sum w c q = -Im z^2 / 2; then centred as fundamental_fit's
    Sc, Sq = Z.real, -Z.imag
    Acc = 0.5 * (N + Z2.real) - Sc * Sc / sw
    Aqq = 0.5 * (N - Z2.real) - Sq * Sq / sw
    Acq = -0.5 * Z2.imag - Sc * Sq / sw
    red, B = _normal_solution(Acc, Aqq, Acq, Zy.real, -Zy.imag)
    return red.ravel(), B.reshape(-1, 1), np.array([s])
