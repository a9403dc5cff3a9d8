"""LED pulse-width-modulation flicker, from a driver whose frequency may drift slowly.

Physics: the lamps are on for a fraction `duty` of each period 1/f (mean radiance kept: gain
1/duty while on). The driver's frequency drifts linearly on the true clock, f(t) = freq_hz +
drift_hz_per_s * t (t in s; thermal drift of a driver is slow: over one exposure it is
constant), so its phase is c(t) = phase_cycles + freq_hz t + drift t^2 / 2 cycles
(scenes.emission.phase_at). A row integrating for exposure_s sees the mean of that waveform over
its own window, so under a rolling shutter the lamp shows stripes with a period of
1 / (f * line_time) rows; a short exposure makes them dark/bright bands that bias the centroid
toward the lit rows. Rendered in the integrator (ray.time, render/mitsuba_scene.py) with each
frame's own frequency and phase (render/dataset.py) and each row's exact lit fraction.
The waveform (on-time count, a row's lit fraction and lit instant) is scenes.emission's, shared
by the renderer's kernel and this model side.
Model side: the believed emission (FrameModel.lit_window); each lamp's predicted flux is the
chord-weighted mean of its rows' gains (diagnose.predict.lamp_image), compared with the measured
flux. The fit starts from a search whose frequency resolution follows the recording's time
span (fit_starts; look-elsewhere trials counted): see `find_flicker`.
A phase per track: on a road each vehicle has its own driver, and over tens of seconds no
oscillator keeps its phase. Given track_phase_cycles (a list by track id, in place of
phase_cycles), track k's waveform is c_k(t) = phase_k + freq_hz t + drift t^2 / 2 cycles, t in s
on the true clock (phase_k: cycles at t = 0, so renderer and model need no track start); the
frequency, drift and duty stay shared (one kind of driver, its thermal drift). The renderer
takes each frame's track (emission(track)), the model each frame's obs.track. Where the tracks
lie far apart in time (spread_in_time) the search also tries this form (find_flicker_tracks)
and keeps it when it beats one phase by more than ln n per extra phase (BIC); the fit then
holds each phase where its track's frames are (with_values: a frequency step moves a track's
phase by (t - its mean time) per Hz, not t) and re-fits the phases between least-squares rounds
in closed form per track (profile, profile_phases: a track's phase moves only its own lamps'
residuals), counted in the fit's k. The fitted phases are reported at t = 0 (FitResult.profiled);
what the data fix is each track's phase at its own frames.
Default magnitude: automotive LED drivers run 150 Hz-20 kHz (TI LP8866-Q1); a bicycle lamp
100 Hz at 10 % duty (shared/PHYSICS.md). Default 200 Hz, duty 0.5, no drift.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from effects.base import Effect, EffectError, Param, register
from scenes.emission import lit_gain, lit_window, phase_at

# The search (find_flicker). Band: the drivers above, down to mains-rate lamps, up to 5 kHz (above,
# a 1 ms exposure averages the flicker to < 6 % of its fundamental).
SEARCH_BAND_HZ = (50.0, 5000.0)
# Grid steps per independent cell: frequency 1 / (4 T) over a span T, drift 1 / T^2 (its phase
# drift T^2 / 8 at the span's ends moves by 1/8 cycle per step).
OVERSAMPLE = 4
# Most grid points of the first stage (measured 2026-12-16: the 870 000 trials x 28 lamps of a
# 44 s sparse recording take 4.5 s on the shared 2-core machine); beyond, the grid is coarsened
# and the trials count says so.
MAX_POINTS = 1_000_000
MAX_POINTS_TRACKS = 200_000  # (frequency, drift) trials of find_flicker_tracks (measured 2026-12-17: 133 000 trials x
                             # 84 lamps of 12 four-frame tracks take 8 s on the shared 2-core machine)
MAX_STAGE2 = 40_000  # (frequency, drift) trials around one peak of a per-track first stage
N_CANDIDATES = 12    # peaks of a per-track first stage followed up coherently
N_EXACT = 3000       # first-stage peaks scored with the rows' exact gains (exact_chi2) ...
EXACT_DUTIES = (0.25, 0.5, 0.75)   # ... at these duties; the best N_POLISHED are polished
N_POLISHED = 4                     # (and scored on every residual block)
N_POLISHED_TRACKS = 2   # find_flicker_tracks: its best, each with its frame-rate aliases polished too
MIN_TRACK_FRAMES = 6  # a track with its own phase and scale (3 numbers) needs more frames than that
TRACKS_SPREAD = 4.0   # a recording longer than this many times its longest track: a phase per track is tried


def row_gain(t_start, exposure_s, freq_hz, duty, phase_cycles):
    """Mean PWM gain over [t_start, t_start + exposure_s] (lit_window's gain)."""
    return lit_window(t_start, exposure_s, freq_hz, duty, phase_cycles)[0]


@dataclass
class LampRows:
    """Each detected lamp's flux as a weighted sum of its image rows' gains (one lamp per entry,
    m = frame * 2 + lamp): weights W (M, R) summing to 1, row mid-exposure times t (M, R) on the
    believed true clock (s), exposure (M,) s, the flux ratio measured / predicted-without-flicker
    y (M,) (common scale free), its weight w (M,) = 1 / sigma^2 and the lamp's track (M,)."""
    W: np.ndarray
    t: np.ndarray
    exposure: np.ndarray
    y: np.ndarray
    w: np.ndarray
    track: np.ndarray
    vv: np.ndarray = None     # (M, R) row centre - lamp centre, px
    rv: np.ndarray = None     # (M,) measured - predicted v centroid, px
    sv: np.ndarray = None     # (M,) its sigma, px

    @property
    def t_mean(self) -> np.ndarray:
        return (self.W * self.t).sum(-1)

    def take(self, sel) -> "LampRows":
        return LampRows(*(getattr(self, k)[sel] for k in self.__dataclass_fields__))


def lamp_rows(prob, base) -> LampRows:
    """LampRows of the base model's prediction. The weights are lamp_image's own: it is called
    with a probe waveform whose gain is 1 + (row == j), so its flux gain is linear in the rows'."""
    from diagnose.predict import lamp_image
    ev = prob.evaluate(list(base))
    fm, pr, obs = ev["fm"], ev["pred"], prob.obs
    r_px = obs.K[:, 0, None] * obs.cfg.lamps.diameter_m / 2 / pr["depth"]
    seen = {}

    def probe(t0, exposure):
        seen["t0"], seen["exposure"] = t0, exposure
        n_rows = t0.shape[-1]
        one_hot = np.concatenate([np.zeros((1, n_rows)), np.eye(n_rows)])
        return 1.0 + one_hot.reshape((n_rows + 1,) + (1,) * (t0.ndim - 1) + (n_rows,)), np.zeros_like(t0)

    fmx = copy.copy(fm)
    fmx.lit_window = probe
    g, dv = lamp_image(obs, fmx, pr["uv"][..., 1], r_px, pr["motion"])[:2]      # (R + 1, N, 2)
    W = np.moveaxis(g[1:] - g[:1], 0, -1)                                  # (N, 2, R)
    # dv_j (A + W_j) = A dv_0 + W_j vv_j, A = g_0: each row's offset from the lamp's centre
    with np.errstate(invalid="ignore", divide="ignore"):
        vv = np.moveaxis((dv[1:] * g[1:] - g[:1] * dv[:1]) / (g[1:] - g[:1]), 0, -1)
    W = np.nan_to_num(W).reshape(-1, W.shape[-1])
    vv = np.nan_to_num(vv).reshape(W.shape)
    tot = W.sum(-1)
    ok = tot > 0
    t = (seen["t0"] + seen["exposure"] / 2).reshape(-1, W.shape[-1])
    resid = prob._flux_residual(obs.flux, pr["flux"]).ravel()
    ok &= np.isfinite(resid) & np.isfinite(t).all(-1)
    y = np.exp(np.where(ok, resid, 0.0))
    w = 1.0 / (prob.noise.flux_floor * y) ** 2
    rv = (obs.uv[..., 1] - pr["uv"][..., 1]).ravel()
    ok &= np.isfinite(rv)
    return LampRows(W=W[ok] / tot[ok, None], t=np.nan_to_num(t)[ok],
                    exposure=np.repeat(fm.exposure_s, 2)[ok], y=y[ok], w=w[ok],
                    track=np.repeat(obs.track, 2)[ok], vv=vv[ok], rv=rv[ok],
                    sv=prob.sig_uv[..., 1].ravel()[ok])


def _lamp_misfit(rows: LampRows, freq, duty, phase, drift):
    """For trial waveforms (arrays (C,); phase (C,) or one per lamp (C, M)): each lamp's
    log flux misfit log(y / G) (C, M) and v-centroid misfit in sigmas (C, M), with the rows'
    exact lit_window gains."""
    ex = (slice(None), None, None)
    phase = np.asarray(phase, dtype=float)
    e = rows.exposure[:, None]
    g = lit_gain(rows.t - e / 2, e, np.asarray(freq)[ex], np.asarray(duty)[ex],
                 phase[ex] if phase.ndim == 1 else phase[..., None], np.asarray(drift)[ex])  # (C, M, R)
    G = np.maximum((rows.W * g).sum(-1), 1e-3)
    shift = (rows.W * rows.vv * g).sum(-1) / G - (rows.W * rows.vv).sum(-1)
    return np.log(rows.y) - np.log(G), (rows.rv - shift) / rows.sv


def exact_chi2(rows: LampRows, flux_floor: float, freq, duty, phase, drift) -> np.ndarray:
    """chi^2 of trial waveforms (arrays (C,); phase may be one per lamp, (C, M)) on the lamps'
    flux (common scale free) and v centroid shift toward the lit rows, with the rows' exact
    lit_window gains (C,)."""
    d, v = _lamp_misfit(rows, freq, duty, phase, drift)
    d -= np.average(d, axis=-1, weights=rows.w)[:, None]
    return ((d / flux_floor) ** 2).sum(-1) + (v ** 2).sum(-1)


def profile_phases(rows: LampRows, flux_floor: float, freq, duty, drift, n_grid: int = 24, start=None):
    """Each track's best phase (cycles at t = 0 of the true clock) for waveforms (C,) of
    frequency, duty and drift shared by every track: the phase of track k moves only its own
    lamps' chi^2 terms, so one grid of n_grid phases scores all tracks at once, then two
    parabola steps refine each (continuous in the shared values, but where the grid's best
    switches). The common flux scale (every track's lamps share it): on the grid, where the
    grid's phases average the gains out; in the steps, where the current phases leave it. start
    (C, n_tracks): phases near the optimum (a neighbouring trial's): the grid is skipped and a
    third parabola step taken. Returns (phases (C, n_tracks), indexed by track id; exact_chi2
    at them (C,))."""
    freq, duty, drift = (np.asarray(x, dtype=float) for x in (freq, duty, drift))
    tid = rows.track
    K = int(tid.max()) + 1
    onehot = np.zeros((len(tid), K))
    onehot[np.arange(len(tid)), tid] = 1.0
    C = len(freq)
    rep = lambda x, n: np.repeat(x, n)

    def per_track(trial, dbar=None):                   # trial (C, n, K) -> chi^2 terms (C, n, K)
        n = trial.shape[1]
        ph = trial[..., tid].reshape(C * n, -1)
        d, v = (x.reshape(C, n, -1) for x in _lamp_misfit(rows, rep(freq, n), rep(duty, n), ph, rep(drift, n)))
        if dbar is None:        # (the grid: the scale where the phases average the gains out)
            dbar = np.average(d.mean(1), axis=-1, weights=rows.w)
        return (((d - dbar[:, None, None]) / flux_floor) ** 2 + v ** 2) @ onehot

    if start is None:
        grid = np.broadcast_to((np.arange(n_grid) / n_grid)[None, :, None], (C, n_grid, K))
        best = np.take_along_axis(grid, per_track(grid).argmin(1)[:, None], 1)[:, 0]   # (C, K)
    else:
        best = np.asarray(start, dtype=float).reshape(C, K)
    h = 1.0 / n_grid
    for _ in range(2 if start is None else 3):
        d, _ = _lamp_misfit(rows, freq, duty, best[:, tid], drift)
        dbar = np.average(d, axis=-1, weights=rows.w)
        c = per_track(best[:, None] + np.array([-h, 0.0, h])[None, :, None], dbar)
        curv = c[:, 0] - 2 * c[:, 1] + c[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            step = np.where(curv > 0, 0.5 * (c[:, 0] - c[:, 2]) / curv, np.where(c[:, 0] < c[:, 2], -1.0, 1.0))
        best = best + np.clip(step, -1.0, 1.0) * h
        h /= 6
    best %= 1.0
    return best, exact_chi2(rows, flux_floor, freq, duty, best[:, tid], drift)


class Phasors:
    """Each lamp's weighted mean of exp(2 pi i c(t)) over its rows' exposures, for trial waveforms
    c(t) = f_ref (t - t_ref) + drift (t - t_ref)^2 / 2: exp(2 pi i c(t_m)) at the lamp's mean
    time t_m times its shape H_m(f) = sum_r W_r sinc(f exposure) exp(2 pi i f (t_r - t_m)) at the
    local frequency f (the exposure averages a row's phasor by the sinc). H varies over
    1 / (the lamp's spread of row times, ms): tabulated once at steps of 1/32 of that and
    interpolated, so a trial costs one complex exponential per lamp."""

    def __init__(self, rows: LampRows, band):
        self.t_m = rows.t_mean
        spread = float(np.max(np.ptp(rows.t, axis=-1) + rows.exposure))
        step = 1.0 / (32.0 * max(spread, 1e-4))
        self.f0, self.step = band[0] / 2, step
        f = np.arange(self.f0, 2 * band[1] + step, step)
        dt = rows.t - self.t_m[:, None]
        self.H = np.stack([(rows.W * np.sinc(fi * rows.exposure[:, None]) * np.exp(2j * np.pi * fi * dt)).sum(-1)
                           for fi in f])                                   # (n_table, M)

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
    ind = np.zeros((len(groups), G))
    ind[np.arange(len(groups)), groups] = 1.0
    w_ind = rows.w[:, None] * ind                      # (M, G)
    sw = w_ind.sum(0)
    s = np.full(G, np.average(rows.y, weights=rows.w)) if shared_scale else rows.y @ w_ind / sw
    yc = rows.y - s[groups]                            # centred: the scale is fitted first
    c, q = z.real, -z.imag
    Sc, Sq = c @ w_ind, q @ w_ind                      # (F, G)
    k = 0.0 if shared_scale else 1.0
    Acc = (c * c) @ w_ind - k * Sc * Sc / sw
    Aqq = (q * q) @ w_ind - k * Sq * Sq / sw
    Acq = (c * q) @ w_ind - k * Sc * Sq / sw
    bc, bq = c @ (w_ind * yc[:, None]), q @ (w_ind * yc[:, None])
    eps = 1e-12 * (Acc + Aqq)
    Acc, Aqq = Acc + eps, Aqq + eps
    det = Acc * Aqq - Acq * Acq
    with np.errstate(invalid="ignore", divide="ignore"):
        xc = np.where(det > 0, (Aqq * bc - Acq * bq) / det, 0.0)
        xq = np.where(det > 0, (Acc * bq - Acq * bc) / det, 0.0)
    red = xc * bc + xq * bq                            # (F, G)
    return red.sum(-1), xc + 1j * xq, s


@dataclass
class Candidate:
    chi2: float           # exact_chi2 on the flux and v-centroid shift
    freq_hz: float        # at t = 0 of the true clock
    drift_hz_per_s: float
    duty: float
    phase_cycles: float
    track_phases: np.ndarray | None = None   # one phase per track (by track id), cycles at t = 0


def _scan(ph: Phasors, rows, freqs, drifts, t_ref, groups, chunk: int = 200_000, shared_scale=False):
    """fundamental_fit's reduction (and amplitude) over trial (f_ref, drift) pairs, in chunks
    of about `chunk` lamp phasors."""
    red = np.empty(len(freqs))
    amp = np.empty((len(freqs), int(groups.max()) + 1), dtype=complex)
    step = max(1, chunk // max(len(rows.y), 1))
    for i in range(0, len(freqs), step):
        z = ph(freqs[i:i + step], drifts[i:i + step], t_ref)
        red[i:i + step], amp[i:i + step], s = fundamental_fit(rows, z, groups, shared_scale)
    return red, amp, s


def _grid(lo, hi, step, max_points):
    n = int(np.ceil((hi - lo) / step)) + 1
    n = min(max(n, 1), max_points)
    return np.linspace(lo, hi, n) if n > 1 else np.array([(lo + hi) / 2])


def _peaks(values, n):
    """Indices of the n largest local maxima."""
    v = np.concatenate([[-np.inf], values, [-np.inf]])
    idx = np.flatnonzero((v[1:-1] >= v[:-2]) & (v[1:-1] > v[2:]))
    return idx[np.argsort(values[idx])[::-1][:n]]


def _local_frequency(ph, rows, f_c, half, t_ref):
    """One track's best frequency near f_c (its own phase and scale free) and its 1-sigma from
    the curvature of its chi^2 reduction (Delta chi^2 = 1), or None where it has no peak."""
    f = np.linspace(f_c - half, f_c + half, 65)
    red = _scan(ph, rows, f, np.zeros_like(f), t_ref, np.zeros(len(rows.y), dtype=int))[0]
    i = int(np.argmax(red))
    if i in (0, len(f) - 1):
        return None
    h = f[1] - f[0]
    curv = red[i + 1] - 2 * red[i] + red[i - 1]
    if not curv < 0:
        return None
    f_best = f[i] - 0.5 * (red[i + 1] - red[i - 1]) / curv * h       # the parabola's vertex
    return f_best, float(np.sqrt(2.0 / -(curv / h**2)))


def _span(rows) -> float:
    return float(np.ptp(rows.t)) + float(rows.exposure.max())


def _stage1_plan(rows: LampRows, band):
    """find_flicker's first stage: (per track?, the tracks long enough for it (indices into
    the sorted track ids), its span T1 (s), whether its grid resolves the comb). A coherent
    scan over a span too long for MAX_POINTS, with no track long enough for its own phase,
    cannot resolve the comb: it is kept to a fifth of the cost, its trials counted."""
    tracks = np.unique(rows.track, return_inverse=True)[1]
    T = _span(rows)
    long_tracks = [k for k in range(tracks.max() + 1) if (tracks == k).sum() >= 2 * MIN_TRACK_FRAMES]
    per_track = bool((band[1] - band[0]) * OVERSAMPLE * T * len(rows.y) > MAX_POINTS * 32 and long_tracks)
    T1 = max(_span(rows.take(tracks == k)) for k in long_tracks) if per_track else T
    return per_track, long_tracks, T1, (band[1] - band[0]) * OVERSAMPLE * T1 <= MAX_POINTS


def find_flicker(rows: LampRows, flux_floor: float, band=SEARCH_BAND_HZ) -> tuple[list[Candidate], int]:
    """Where the flicker may be: (the N_POLISHED best trials by exact_chi2, best first;
    independent trials of the search).

    The flux ratio is linear in the waveform's Fourier series; its fundamental, with a free
    complex amplitude, makes the chi^2 reduction of a trial waveform a closed form (a
    periodogram, fundamental_fit). Each stage at the resolution its time span needs:
    1. frequency steps 1/(4 T) over the band, coherently over the whole recording (span T)
       where that costs at most MAX_POINTS trials x 32 lamps: its N_EXACT best peaks go to 3.
       Else per track (phase and scale free per track, the reductions summed; tracks of at
       least MIN_TRACK_FRAMES frames), T the longest track's span: a drifting driver keeps its
       per-track peaks (the drift across one track is small), and
    2. around each of the N_CANDIDATES best peaks: each track's own frequency, a straight line
       through them in time (frequency at the recording's mean time and drift, with their
       errors), then one coherent phase over the whole recording, scanned over +-4 sigma of
       both at steps of 1/(4 T) and 1/T^2 (T: the recording's span; at most MAX_STAGE2 trials).
    3. The flux's fundamental leaves frame-rate aliases nearly tied (a frame's two lamps give
       one flux): the best trials are ranked on the rows' exact gains, flux and v-centroid
       shift (_exact_rank; the phase from the fundamental amplitude's argument at each of
       EXACT_DUTIES).
    """
    if len(rows.y) < 4:     # a scale and a complex amplitude: nothing left to search with
        return [], 1
    ph = Phasors(rows, band)
    tracks = np.unique(rows.track, return_inverse=True)[1]
    t = rows.t_mean
    t_ref = float(np.average(t, weights=rows.w))
    T = _span(rows)
    one = np.zeros(len(t), dtype=int)
    per_track, long_tracks, T1, resolved = _stage1_plan(rows, band)
    if per_track:
        sel1 = np.isin(tracks, long_tracks)
        groups1 = np.unique(tracks[sel1], return_inverse=True)[1]
    else:
        sel1, groups1 = np.ones(len(t), bool), one
    f1 = _grid(band[0], band[1], 1.0 / (OVERSAMPLE * T1), MAX_POINTS if resolved else MAX_POINTS // 5)
    red1, amp1, s1 = _scan(ph.take(sel1), rows.take(sel1), f1, np.zeros_like(f1), t_ref, groups1)
    step1 = f1[1] - f1[0]
    trials1 = max(1, int(round(len(f1) / OVERSAMPLE)))
    if not per_track:
        top = _peaks(red1, N_EXACT)
        return _exact_rank(rows, flux_floor, f1[top], np.zeros(len(top)), amp1[top, 0] / s1[0], t_ref,
                           step1), trials1
    trials2, trial_f, trial_a, trial_b = 1, [], [], []
    for i in _peaks(red1, N_CANDIDATES):
        f_c, a_c, s_f, s_a = float(f1[i]), 0.0, step1, 0.0
        loc = []
        for k in long_tracks:
            sel = tracks == k
            r = _local_frequency(ph.take(sel), rows.take(sel), f_c, 2 * step1, t_ref)
            if r is not None:
                loc.append((float(np.average(t[sel], weights=rows.w[sel])), *r))
        if len(loc) >= 2:       # a line through the tracks' frequencies: f(t_ref) and drift
            tk, fk, sk = map(np.array, zip(*loc))
            A = np.stack([np.ones_like(tk), tk - t_ref], 1) / sk[:, None]
            cov = np.linalg.pinv(A.T @ A)
            f_c, a_c = cov @ A.T @ (fk / sk)
            s_f, s_a = np.sqrt(np.maximum(np.diag(cov), 0))
        fg = _grid(f_c - 4 * s_f, f_c + 4 * s_f, 1.0 / (OVERSAMPLE * T), 4 * int(np.sqrt(MAX_STAGE2)))
        ag = _grid(a_c - 4 * s_a, a_c + 4 * s_a, 1.0 / T**2, MAX_STAGE2 // len(fg)) if s_a > 0 else np.array([a_c])
        ff, aa = (x.ravel() for x in np.meshgrid(fg, ag, indexing="ij"))
        red2, amp, s = _scan(ph, rows, ff, aa, t_ref, one)
        trials2 = max(trials2, int(np.ceil(8 * s_f * T)) * max(1, int(np.ceil(8 * s_a * T**2))))
        best = np.argsort(red2)[::-1][:N_EXACT // N_CANDIDATES]
        trial_f += list(ff[best])
        trial_a += list(aa[best])
        trial_b += list(amp[best, 0] / s[0])
    return (_exact_rank(rows, flux_floor, np.array(trial_f), np.array(trial_a), np.array(trial_b), t_ref,
                        1.0 / (OVERSAMPLE * T)),
            trials1 * N_CANDIDATES * trials2)


def _exact_rank(rows, flux_floor, f_ref, drift, B, t_ref, df) -> list[Candidate]:
    """The N_POLISHED best of trial (f_ref, drift) with their fundamental's relative amplitude
    B, by exact_chi2 at EXACT_DUTIES (the phase from B's argument for each duty), each polished
    (frequency within +-df)."""
    duty = np.repeat(np.asarray(EXACT_DUTIES)[None], len(f_ref), 0).ravel()
    f_ref, drift, B = (np.repeat(np.asarray(x)[:, None], len(EXACT_DUTIES), 1).ravel() for x in (f_ref, drift, B))
    phase_ref = np.angle(B) / (2 * np.pi) + duty / 2           # c(t_ref), cycles
    f0 = f_ref - drift * t_ref
    phase0 = (phase_ref - f0 * t_ref - 0.5 * drift * t_ref**2) % 1.0
    chi2 = np.concatenate([exact_chi2(rows, flux_floor, *(x[i:i + 2000] for x in (f0, duty, phase0, drift)))
                           for i in range(0, len(f0), 2000)])
    out = []
    for j in np.argsort(chi2):
        if len(out) == N_POLISHED:
            break
        if all(abs(f0[j] - c.freq_hz) > 1e-9 for c in out):
            out.append(_polish(rows, flux_floor, Candidate(float(chi2[j]), float(f0[j]), float(drift[j]),
                                                           float(duty[j]), float(phase0[j])), df, t_ref))
    return sorted(out, key=lambda c: c.chi2)


def _polish(rows, flux_floor, c: Candidate, df: float, t_ref: float, rounds: int = 4) -> Candidate:
    """exact_chi2 on a shrinking grid of frequency (+-df), phase at t_ref (+-1/4 cycle) and duty
    (+-0.15) around c (the fundamental's phase is a start, not the exact waveform's)."""
    a = c.drift_hz_per_s
    f_ref = c.freq_hz + a * t_ref
    ph_ref = c.phase_cycles + c.freq_hz * t_ref + 0.5 * a * t_ref**2
    duty, best = c.duty, c.chi2
    dp, dd = 0.25, 0.15
    for _ in range(rounds):
        F, P, D = np.meshgrid(f_ref + np.linspace(-df, df, 9), ph_ref + np.linspace(-dp, dp, 13),
                              np.clip(duty + np.array([-dd, 0.0, dd]), 0.02, 0.98), indexing="ij")
        F, P, D = F.ravel(), P.ravel(), D.ravel()
        f0 = F - a * t_ref
        chi2 = exact_chi2(rows, flux_floor, f0, D, (P - f0 * t_ref - 0.5 * a * t_ref**2) % 1.0, np.full(F.size, a))
        j = int(np.argmin(chi2))
        if chi2[j] < best:
            best, f_ref, ph_ref, duty = float(chi2[j]), float(F[j]), float(P[j]), float(D[j])
        df, dp, dd = df / 4, dp / 4, dd / 3
    f0 = f_ref - a * t_ref
    return Candidate(best, f0, a, duty, (ph_ref - f0 * t_ref - 0.5 * a * t_ref**2) % 1.0)


def spread_in_time(rows: LampRows) -> bool:
    """Tracks far apart in time (the recording spans more than TRACKS_SPREAD times its longest
    track): where a phase of each track's own is worth trying."""
    ids = np.unique(rows.track)
    if len(ids) < 2:
        return False
    return _span(rows) > TRACKS_SPREAD * max(_span(rows.take(rows.track == k)) for k in ids)


def find_flicker_tracks(rows: LampRows, flux_floor: float, band=SEARCH_BAND_HZ,
                        drift_max: float = 1.0) -> tuple[list[Candidate], int]:
    """find_flicker for a driver whose phase is each track's own (its frequency, drift and duty
    shared): (the N_POLISHED best trials, each with a phase per track; independent trials).
    1. The fundamental's periodogram with a complex amplitude per track and one flux scale,
       summed over the tracks, on a grid of frequency at the recording's mean time (steps
       1/(4 T1), T1 the longest track's span: no phase links the tracks) x drift (steps that
       move the frequency at the recording's ends, +-T/2, by 1/(4 T1) too; |drift| <= drift_max Hz/s), at
       most MAX_POINTS_TRACKS trials (the drift grid coarsened first); the N_EXACT best frequencies
       (each at its best drift) go to 2.
    2. The exact gains rank them at EXACT_DUTIES (each track's phase from its amplitude's
       argument); the N_POLISHED_TRACKS best, and the +-1, +-2 frame-rate aliases of the best,
       are polished with each track's phase profiled (profile_phases) on a shrinking grid of
       frequency, drift and duty."""
    ids = np.unique(rows.track)
    groups = np.unique(rows.track, return_inverse=True)[1]
    if len(rows.y) < 2 * len(ids) + 2:      # a complex amplitude per track and a scale
        return [], 1
    ph = Phasors(rows, band)
    t_ref = float(np.average(rows.t_mean, weights=rows.w))
    T = _span(rows)
    T1 = max(_span(rows.take(rows.track == k)) for k in ids)
    f1 = _grid(band[0], band[1], 1.0 / (OVERSAMPLE * T1), MAX_POINTS)
    a1 = _grid(-drift_max, drift_max, 2.0 / (OVERSAMPLE * T1 * T), max(1, MAX_POINTS_TRACKS // len(f1)))
    ff, aa = (x.ravel() for x in np.meshgrid(f1, a1, indexing="ij"))
    red, amp, s = _scan(ph, rows, ff, aa, t_ref, groups, shared_scale=True)
    red, amp = red.reshape(len(f1), len(a1)), amp.reshape(len(f1), len(a1), -1)
    best_a = red.argmax(1)
    top = _peaks(red[np.arange(len(f1)), best_a], N_EXACT)
    trials = max(1, int(round(len(f1) / OVERSAMPLE * max(1.0, 2 * drift_max * T1 * T))))
    f_ref, drift = f1[top], a1[best_a[top]]
    B = amp[top, best_a[top]] / s[0]                                        # (C, G)
    duty = np.repeat(np.asarray(EXACT_DUTIES)[None], len(top), 0).ravel()
    n_d = len(EXACT_DUTIES)
    f_ref, drift, B = np.repeat(f_ref, n_d), np.repeat(drift, n_d), np.repeat(B, n_d, 0)
    f0 = f_ref - drift * t_ref
    phase = (np.angle(B) / (2 * np.pi) + duty[:, None] / 2 - (f0 * t_ref + 0.5 * drift * t_ref**2)[:, None]) % 1.0
    chi2 = np.concatenate([exact_chi2(rows, flux_floor, f0[i:i + 500], duty[i:i + 500], phase[i:i + 500][:, groups],
                                      drift[i:i + 500]) for i in range(0, len(f0), 500)])
    df, da = 1.0 / (OVERSAMPLE * T1), (a1[1] - a1[0] if len(a1) > 1 else 0.0)
    out = []
    for j in np.argsort(chi2):
        if len(out) == N_POLISHED_TRACKS:
            break
        if all(abs(f0[j] - c.freq_hz) > 2 * df for c in out):
            out.append(_polish_tracks(rows, flux_floor, f_ref[j], drift[j], duty[j], t_ref, df, da))
    # Frames of a track 1/fps apart see the same phase at f and f +- fps: only the stripes across
    # a lamp (a few rows, ms) tell these aliases apart, which the flux ranks poorly; each is
    # polished and left to the full residual (fit_starts).
    best = min(out, key=lambda c: c.chi2)
    fps = 1.0 / _frame_period(rows)
    for k in (-2, -1, 1, 2):
        f_alias = best.freq_hz + best.drift_hz_per_s * t_ref + k * fps
        if band[0] < f_alias < band[1] and all(abs(f_alias - c.freq_hz - c.drift_hz_per_s * t_ref) > 2 * df for c in out):
            out.append(_polish_tracks(rows, flux_floor, f_alias, best.drift_hz_per_s, best.duty, t_ref, df, da))
    return sorted(out, key=lambda c: c.chi2), trials


def track_means(rows: LampRows) -> np.ndarray:
    """Each track's weighted mean lamp time (s, by track id; 0 for an id without lamps)."""
    n = int(rows.track.max()) + 1
    return (np.bincount(rows.track, rows.w * rows.t_mean, n) / np.maximum(np.bincount(rows.track, rows.w, n), 1e-300))


def _frame_period(rows: LampRows) -> float:
    """The median time between a track's consecutive frames, s."""
    gaps = [np.diff(np.unique(np.round(rows.t_mean[rows.track == k], 6))) for k in np.unique(rows.track)]
    gaps = np.concatenate(gaps) if gaps else np.array([])
    gaps = gaps[gaps > 1e-5]
    return float(np.median(gaps)) if gaps.size else np.inf


def _polish_tracks(rows, flux_floor, f_ref, drift, duty, t_ref, df, da, rounds: int = 4) -> Candidate:
    """exact_chi2 with each track's phase profiled (profile_phases) on a shrinking grid of the
    frequency at t_ref (+-df), drift (+-da) and duty (+-0.15)."""
    best, dd = None, 0.15
    t_k = track_means(rows)
    for _ in range(rounds):
        F, A, D = (x.ravel() for x in np.meshgrid(f_ref + np.linspace(-df, df, 7), drift + np.linspace(-da, da, 3),
                                                   np.clip(duty + np.array([-dd, 0.0, dd]), 0.02, 0.98), indexing="ij"))
        # each track's phase where its frames are from the grid's centre, then refined per trial
        centre = profile_phases(rows, flux_floor, [f_ref - drift * t_ref], [duty], [drift])[0]
        at_k = centre + phase_at(t_k, f_ref - drift * t_ref, 0.0, drift)
        start = at_k - phase_at(t_k[None], (F - A * t_ref)[:, None], 0.0, A[:, None])
        phases, chi2 = profile_phases(rows, flux_floor, F - A * t_ref, D, A, start=start)
        j = int(np.argmin(chi2))
        if best is None or chi2[j] < best.chi2:
            best = Candidate(float(chi2[j]), float(F[j] - A[j] * t_ref), float(A[j]), float(D[j]), 0.0, phases[j])
            f_ref, drift, duty = float(F[j]), float(A[j]), float(D[j])
        df, da, dd = df / 3, da / 3, dd / 3
    return best


_ROWS_CACHE: dict = {}


def cached_lamp_rows(prob, base) -> LampRows:
    """lamp_rows of (prob, base), kept for the few (data, base model) pairs a fit profiles on."""
    key = (id(prob), id(prob.obs), tuple((e.name, tuple(sorted(e.values.items()))) for e in base))
    if key not in _ROWS_CACHE:
        if len(_ROWS_CACHE) >= 4:
            _ROWS_CACHE.pop(next(iter(_ROWS_CACHE)))
        _ROWS_CACHE[key] = (prob, lamp_rows(prob, base))     # (prob kept: its id stays its own)
    return _ROWS_CACHE[key][1]


def track_anchors(obs) -> np.ndarray:
    """Each track's mean frame time (s, the vehicle's clock, by track id): where a phase of the
    track's own is held while its frequency moves (with_values)."""
    tid = np.asarray(obs.track, dtype=int)
    n = int(tid.max()) + 1 if tid.size else 0
    cnt = np.bincount(tid, minlength=n)
    return np.bincount(tid, weights=obs.t_log_s, minlength=n) / np.maximum(cnt, 1)


@register
class LedPwm(Effect):
    name = "led_pwm"
    summary = "lamps flicker at freq_hz with duty: stripes across the lamps under a rolling shutter"
    source = "automotive LED PWM 150 Hz-20 kHz (TI LP8866-Q1); bicycle 100 Hz at 10 % (shared/PHYSICS.md)"
    params = (Param("freq_hz", 200.0, "Hz", 0.0, 20000.0, "PWM frequency at t = 0 of the true clock (0 = steady)"),
              Param("duty", 0.5, "1", 0.01, 1.0, "on fraction of a period"),
              Param("phase_cycles", 0.0, "cycles", 0.0, 1.0, "waveform phase at t = 0 of the true clock"),
              Param("drift_hz_per_s", 0.0, "Hz/s", -1.0, 1.0, "slow drift of the frequency on the true clock"))
    # (a driver's thermal drift is far slower than 1 Hz/s; over a recording of 0.1 s the drift
    # and the frequency trade off, and a wider range only lets the fit slide along that valley)
    # (the count of the last search; fit_starts sets it on the instance it searched with)
    search_trials = 1

    def __init__(self, track_phase_cycles=None, **values):
        """track_phase_cycles: a phase per track (a list indexed by track id, cycles at t = 0 of
        the true clock: track k's waveform is phase_k + freq_hz t + drift t^2 / 2), in place of
        phase_cycles; None: one phase for the whole recording."""
        super().__init__(**values)
        self.track_phases = None
        if track_phase_cycles is not None and self["phase_cycles"] != 0.0:
            # (one phase would be silently ignored: the tracks' own phases replace it)
            raise EffectError(f"effect 'led_pwm': phase_cycles = {values['phase_cycles']!r} and "
                              f"track_phase_cycles given together: expected one of them (track "
                              f"phases replace the recording's phase)")
        if track_phase_cycles is not None:
            ph = np.asarray(track_phase_cycles, dtype=float) if isinstance(track_phase_cycles, (list, tuple, np.ndarray)) else None
            if ph is None or ph.ndim != 1 or ph.size == 0 or not np.isfinite(ph).all():
                raise EffectError(f"effect 'led_pwm': track_phase_cycles = {track_phase_cycles!r}: expected a "
                                  f"list of finite numbers, one phase (cycles) per track id")
            self.track_phases = ph % 1.0

    def describe(self) -> dict:
        return {"name": self.name, "params": {**self.values, **self.profiled()}}

    def profiled(self) -> dict:
        return {} if self.track_phases is None else {"track_phase_cycles": [float(p) for p in self.track_phases]}

    def fitted_names(self) -> tuple:
        names = super().fitted_names()
        return names if self.track_phases is None else tuple(n for n in names if n != "phase_cycles")

    def null(self) -> dict:
        return {"freq_hz": 0.0, "duty": 1.0, "phase_cycles": 0.0, "drift_hz_per_s": 0.0}

    def _phase(self, track):
        if self.track_phases is None or track is None:
            return self["phase_cycles"] if self.track_phases is None else None
        track = np.asarray(track, dtype=int)
        bad = (track < 0) | (track >= len(self.track_phases))
        if np.any(bad):
            raise EffectError(f"effect 'led_pwm': track {int(track[bad].flat[0])} has no phase in track_phase_cycles "
                              f"(ids 0..{len(self.track_phases) - 1})")
        return self.track_phases[track]

    def emission(self, track=None):
        phase = self._phase(track)
        if phase is None:
            raise EffectError("effect 'led_pwm': a phase per track needs the frame's track")
        return (self["freq_hz"], self["duty"], float(phase), self["drift_hz_per_s"])

    def model(self, fm) -> None:
        f, duty, drift = self["freq_hz"], self["duty"], self["drift_hz_per_s"]
        if f <= 0:
            return
        phase = self._phase(fm.obs.track)           # (N,) per frame, or one number

        def window(t0, exposure):
            ph = phase if np.ndim(phase) == 0 else np.reshape(phase, (-1,) + (1,) * (np.ndim(t0) - 1))
            return lit_window(t0, exposure, f, duty, ph, drift)
        fm.lit_window = window

    def with_values(self, values: dict, obs=None) -> "LedPwm":
        """At other Param values, each track's phase held where its frames are (track_anchors):
        a step of the frequency then moves a track's phase by (t - its mean time) per Hz, not
        by t (tens of cycles per Hz at t = 60 s)."""
        out = type(self)(**values)
        if self.track_phases is not None:
            t_k = np.zeros(len(self.track_phases))
            if obs is not None:
                a = track_anchors(obs)[:len(t_k)]
                t_k[:len(a)] = a
            at_k = self.track_phases + phase_at(t_k, self["freq_hz"], 0.0, self["drift_hz_per_s"])
            out.track_phases = (at_k - phase_at(t_k, out["freq_hz"], 0.0, out["drift_hz_per_s"])) % 1.0
        return out

    def profile(self, prob, base):
        """Each track's phase re-fitted (profile_phases on the base model's LampRows) at this
        frequency, drift and duty; None for one phase over the recording."""
        if self.track_phases is None or self["freq_hz"] <= 0:
            return None
        rows = cached_lamp_rows(prob, base)
        phases = profile_phases(rows, prob.noise.flux_floor, [self["freq_hz"]], [self["duty"]],
                                [self["drift_hz_per_s"]])[0][0]
        out = type(self)(**self.values)
        out.track_phases = self.track_phases.copy()
        seen = np.unique(rows.track)
        out.track_phases[seen] = phases[seen]
        return out

    def fit_steps(self, obs, names) -> dict:
        """The phase at time t moves by t per Hz and t^2 / 2 per Hz/s: steps that move it by
        a thousandth of a cycle at the recording's latest instant; with a phase per track, held
        at the track's mean time (with_values), at the longest track's ends."""
        t = max(float(np.max(np.abs(obs.t_log_s))), 1e-3)
        if self.track_phases is None:
            return {"freq_hz": 1.0 / t, "drift_hz_per_s": min(2.0 / t**2, 2e-3)}
        tid = np.asarray(obs.track, dtype=int)
        half = max(max(float(np.ptp(obs.t_log_s[tid == k])) for k in np.unique(tid)) / 2, 1e-3)
        return {"freq_hz": 1.0 / half, "drift_hz_per_s": min(1.0 / (half * t), 2e-3)}

    def fit_starts(self, prob, base, names, x0, search: bool, n_best: int = 2) -> list:
        """The search (find_flicker) on the flux residual alone (the only thing PWM changes to
        first order); where the tracks lie far apart in time (spread_in_time) also with a phase
        per track (find_flicker_tracks). The candidates are scored on every residual block with
        the exact waveform (the lamps' stripes, which the flux's fundamental does not see, tell
        frame-rate aliases apart), a phase per track counted against its extra numbers (BIC,
        ln n each); the full fit starts from the n_best of the better form (the null, f = 0, is
        flat: no slope to follow from there). With freq_hz held, the search keeps to it."""
        if not search:
            return [x0]
        rows = cached_lamp_rows(prob, base)
        floor = prob.noise.flux_floor
        held_f = x0[names.index("freq_hz")] if "freq_hz" in names else 0.0
        # (a held frequency, freq_hz at t = 0: the search keeps to where the drift may take it)
        band = SEARCH_BAND_HZ if held_f <= 0 else (max(held_f - 1.0 - _span(rows), 1.0), held_f + 1.0 + _span(rows))
        spread = spread_in_time(rows)
        # (one phase is not searched where its scan cannot resolve the comb and a phase per
        # track is tried: tracks of a few frames spread over a long recording)
        forms = [] if spread and not _stage1_plan(rows, band)[3] else [("one", *find_flicker(rows, floor, band))]
        if spread:
            forms.append(("tracks", *find_flicker_tracks(rows, floor, band)))
        scored = []
        for form, cands, trials in forms:
            for c in cands:
                x = np.array(x0, dtype=float)
                vals = {p.name: float(np.clip(getattr(c, p.name), p.lo, p.hi)) for p in self.params}
                for k, v in vals.items():
                    if k in names:
                        x[names.index(k)] = v
                e = type(self)(**{**self.values, **vals}, track_phase_cycles=c.track_phases)
                ev = prob.evaluate(list(base) + [e])
                extra = 0 if c.track_phases is None else len(np.unique(rows.track)) - 1
                scored.append((ev["chi2"] + extra * np.log(len(ev["r"])), form, x, e, trials))
        scored.sort(key=lambda c: c[0])
        if not scored:
            return [x0]
        form, best = scored[0][1], scored[0][3]
        # (this instance is the fit's template: its phases per track are held where its own
        # frequency puts them, with_values)
        self.search_trials = scored[0][4]
        self.values, self.track_phases = dict(best.values), best.track_phases
        return [x for _, fm, x, _, _ in scored if fm == form][:n_best if form == "one" else 1]
