"""A periodic signal's search over frequency (and drift): the periodogram of a waveform's
fundamental (effects.periodogram) scanned on grids whose steps follow the samples' time span,
coherently over the recording or per track, its peaks followed up in stages, with the
look-elsewhere trials counted (find_flicker, find_flicker_tracks). The samples are LampRows
(effects.flicker_waveform: a lamp's flux as its rows' gains): led_pwm's flicker searches with
it, and any periodic effect whose samples it can write as LampRows (weights W over rows at times
t, a ratio y with weights w; e.g. a vibration's frequency, not yet) can reuse the scan, grids
and trial counting unchanged. The exact waveform's scoring and polishing of the candidates:
effects.flicker_waveform.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .flicker_waveform import Candidate, LampRows, exact_chi2, polish, polish_tracks
from .periodogram import Phasors, drift_sums, grid_scan, scan, track_members
from .threads import worker_threads

# The band searched: LED drivers down to mains-rate lamps, up to 5 kHz (above,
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
N_CANDIDATES = 12  # peaks of a per-track first stage followed up coherently
N_EXACT = 3000  # first-stage peaks scored with the rows' exact gains (exact_chi2) ...
EXACT_DUTIES = (0.25, 0.5, 0.75)  # ... at these duties; the best N_POLISHED are polished
N_POLISHED = 4  # (and scored on every residual block)
N_POLISHED_TRACKS = (
    2  # find_flicker_tracks: its best, each with its frame-rate aliases polished too
)
MIN_TRACK_FRAMES = 6  # a track with its own phase and scale (3 numbers) needs more frames than that
TRACKS_SPREAD = (
    4.0  # a recording longer than this many times its longest track: a phase per track is tried
)
# The coherent first stage's cost bound, MAX_POINTS trials x this many lamps (the scale of the
# 870 000 trials x 28 lamps measured above): beyond, the first stage runs per track.
COHERENT_LAMPS = 32
# One track's own frequency (_local_frequencies): this many trials over +-2 first-stage steps.
LOCAL_POINTS = 65
# The coherent second stage scans +-STAGE2_SIGMAS of the per-track line's frequency and drift.
STAGE2_SIGMAS = 4
# Frame-rate aliases f + k fps polished beside the best per-track candidate: the flux alone
# ranks them poorly (module docstring of find_flicker_tracks).
FRAME_ALIASES = (-2, -1, 1, 2)


def in_threads(calls) -> list:
    """[fn(*args) for fn, args in calls], in order, in up to worker_threads() threads (what one
    raises is raised here): the search's independent stages (its two forms, each fold's
    polishing), each its own numbers, so the same results as one after the other (issue 28:
    led_pwm's fit set a ranking's wall time while the other worker waited)."""
    calls = list(calls)
    threads = worker_threads()
    if len(calls) < 2 or threads < 2:
        return [fn(*args) for fn, args in calls]
    with ThreadPoolExecutor(min(threads, len(calls))) as pool:
        futures = [pool.submit(fn, *args) for fn, args in calls]
        return [f.result() for f in futures]


def _grid(lo, hi, step, max_points):
    n = int(np.ceil((hi - lo) / step)) + 1
    n = min(max(n, 1), max_points)
    return np.linspace(lo, hi, n) if n > 1 else np.array([(lo + hi) / 2])


def _peaks(values, n):
    """Indices of the n largest local maxima."""
    v = np.concatenate([[-np.inf], values, [-np.inf]])
    idx = np.flatnonzero((v[1:-1] >= v[:-2]) & (v[1:-1] > v[2:]))
    return idx[np.argsort(values[idx])[::-1][:n]]


def _local_frequencies(ph, rows, groups, f_c, half, t_ref):
    """Each group's (track's) best frequency near f_c (its own phase and scale free) and its
    1-sigma from the curvature of its chi^2 reduction (Delta chi^2 = 1): (group indices with a
    peak, their frequencies, sigmas). One scan of every group at once (per_group), where one scan
    per track cost a pass of Python per track and candidate (issue 28)."""
    f = np.linspace(f_c - half, f_c + half, LOCAL_POINTS)
    red = scan(ph, rows, f, np.zeros_like(f), t_ref, groups, per_group=True)[0]  # (F, G)
    i = np.argmax(red, axis=0)
    g = np.arange(red.shape[1])
    inner = (i > 0) & (i < len(f) - 1)
    ic = np.clip(i, 1, len(f) - 2)
    r_lo, r_0, r_hi = red[ic - 1, g], red[ic, g], red[ic + 1, g]
    h = f[1] - f[0]
    curv = r_hi - 2 * r_0 + r_lo
    ok = inner & (curv < 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        f_best = f[ic] - 0.5 * (r_hi - r_lo) / curv * h  # the parabola's vertex
        sigma = np.sqrt(2.0 / -(curv / h**2))
    return g[ok], f_best[ok], sigma[ok]


def span(rows) -> float:
    return float(np.ptp(rows.t)) + float(rows.exposure.max())


def track_spans(rows) -> np.ndarray:
    """span of each track's lamps (s), by sorted track id."""
    return np.array([span(rows.take(m)) for m in track_members(rows.track)])


def stage1_plan(rows: LampRows, band):
    """find_flicker's first stage: (per track?, the tracks long enough for it (indices into
    the sorted track ids), its span T1 (s), whether its grid resolves the comb). A coherent
    scan over a span too long for MAX_POINTS, with no track long enough for its own phase,
    cannot resolve the comb: it is kept to a fifth of the cost, its trials counted."""
    tracks = np.unique(rows.track, return_inverse=True)[1]
    T = span(rows)
    long_tracks = [int(k) for k in np.flatnonzero(np.bincount(tracks) >= 2 * MIN_TRACK_FRAMES)]
    per_track = bool(
        (band[1] - band[0]) * OVERSAMPLE * T * len(rows.y) > MAX_POINTS * COHERENT_LAMPS
        and long_tracks
    )
    T1 = float(track_spans(rows)[long_tracks].max()) if per_track else T
    return per_track, long_tracks, T1, (band[1] - band[0]) * OVERSAMPLE * T1 <= MAX_POINTS


def find_flicker(
    rows: LampRows, flux_floor: float, band=SEARCH_BAND_HZ, phasors: Phasors | None = None
) -> tuple[list[Candidate], int]:
    """Where the flicker may be: (the N_POLISHED best trials by exact_chi2, best first;
    independent trials of the search).

    The flux ratio is linear in the waveform's Fourier series; its fundamental, with a free
    complex amplitude, makes the chi^2 reduction of a trial waveform a closed form (a
    periodogram, fundamental_fit). Each stage at the resolution its time span needs:
    1. frequency steps 1/(4 T) over the band, coherently over the whole recording (span T)
       where that costs at most MAX_POINTS trials x COHERENT_LAMPS lamps: its N_EXACT best peaks go to 3.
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
    phasors: Phasors(rows, band) made by the caller (both forms share one table: fit_starts).
    """
    if len(rows.y) < 4:  # a scale and a complex amplitude: nothing left to search with
        return [], 1
    ph = Phasors(rows, band) if phasors is None else phasors
    tracks = np.unique(rows.track, return_inverse=True)[1]
    t = rows.t_mean
    t_ref = float(np.average(t, weights=rows.w))
    T = span(rows)
    one = np.zeros(len(t), dtype=int)
    per_track, long_tracks, T1, resolved = stage1_plan(rows, band)
    if per_track:
        sel1 = np.isin(tracks, long_tracks)
        groups1 = np.unique(tracks[sel1], return_inverse=True)[1]
    else:
        sel1, groups1 = np.ones(len(t), bool), one
    f1 = _grid(
        band[0], band[1], 1.0 / (OVERSAMPLE * T1), MAX_POINTS if resolved else MAX_POINTS // 5
    )
    red1, amp1, s1 = scan(ph.take(sel1), rows.take(sel1), f1, np.zeros_like(f1), t_ref, groups1)
    step1 = f1[1] - f1[0]
    trials1 = max(1, int(round(len(f1) / OVERSAMPLE)))
    if not per_track:
        top = _peaks(red1, N_EXACT)
        return _exact_rank(
            rows, flux_floor, f1[top], np.zeros(len(top)), amp1[top, 0] / s1[0], t_ref, step1
        ), trials1
    trials2, trial_f, trial_a, trial_b = 1, [], [], []
    members = track_members(tracks)
    # (the long tracks' lamps, grouped by track, scanned together: _local_frequencies)
    idx = np.concatenate([members[k] for k in long_tracks])
    sub = np.repeat(np.arange(len(long_tracks)), [len(members[k]) for k in long_tracks])
    ph_long, rows_long = ph.take(idx), rows.take(idx)
    t_long = np.array(
        [float(np.average(t[members[k]], weights=rows.w[members[k]])) for k in long_tracks]
    )
    for i in _peaks(red1, N_CANDIDATES):
        f_c, a_c, s_f, s_a = float(f1[i]), 0.0, step1, 0.0
        found, fk, sk = _local_frequencies(ph_long, rows_long, sub, f_c, 2 * step1, t_ref)
        if len(found) >= 2:  # a line through the tracks' frequencies: f(t_ref) and drift
            tk = t_long[found]
            A = np.stack([np.ones_like(tk), tk - t_ref], 1) / sk[:, None]
            cov = np.linalg.pinv(A.T @ A)
            f_c, a_c = cov @ A.T @ (fk / sk)
            s_f, s_a = np.sqrt(np.maximum(np.diag(cov), 0))
        fg = _grid(
            f_c - STAGE2_SIGMAS * s_f,
            f_c + STAGE2_SIGMAS * s_f,
            1.0 / (OVERSAMPLE * T),
            4 * int(np.sqrt(MAX_STAGE2)),
        )
        ag = (
            _grid(
                a_c - STAGE2_SIGMAS * s_a,
                a_c + STAGE2_SIGMAS * s_a,
                1.0 / T**2,
                MAX_STAGE2 // len(fg),
            )
            if s_a > 0
            else np.array([a_c])
        )
        ff, aa = (x.ravel() for x in np.meshgrid(fg, ag, indexing="ij"))
        # (over a grid of drifts the phasors factor into frequency x drift: grid_scan, the
        # exponentials (J + L) x lamps, the trials x lamps a matrix product; one drift: scan)
        red2, amp, s = (
            grid_scan(ph, rows, fg, ag, t_ref)
            if len(ag) > 1
            else scan(ph, rows, ff, aa, t_ref, one)
        )
        trials2 = max(
            trials2,
            int(np.ceil(2 * STAGE2_SIGMAS * s_f * T))
            * max(1, int(np.ceil(2 * STAGE2_SIGMAS * s_a * T**2))),
        )
        best = np.argsort(red2)[::-1][: N_EXACT // N_CANDIDATES]
        trial_f += list(ff[best])
        trial_a += list(aa[best])
        trial_b += list(amp[best, 0] / s[0])
    return (
        _exact_rank(
            rows,
            flux_floor,
            np.array(trial_f),
            np.array(trial_a),
            np.array(trial_b),
            t_ref,
            1.0 / (OVERSAMPLE * T),
        ),
        trials1 * N_CANDIDATES * trials2,
    )


def _exact_rank(rows, flux_floor, f_ref, drift, B, t_ref, df) -> list[Candidate]:
    """The N_POLISHED best of trial (f_ref, drift) with their fundamental's relative amplitude
    B, by exact_chi2 at EXACT_DUTIES (the phase from B's argument for each duty), each polished
    (frequency within +-df)."""
    duty = np.repeat(np.asarray(EXACT_DUTIES)[None], len(f_ref), 0).ravel()
    f_ref, drift, B = (
        np.repeat(np.asarray(x)[:, None], len(EXACT_DUTIES), 1).ravel() for x in (f_ref, drift, B)
    )
    phase_ref = np.angle(B) / (2 * np.pi) + duty / 2  # c(t_ref), cycles
    f0 = f_ref - drift * t_ref
    phase0 = (phase_ref - f0 * t_ref - 0.5 * drift * t_ref**2) % 1.0
    chi2 = np.concatenate(
        [
            exact_chi2(rows, flux_floor, *(x[i : i + 2000] for x in (f0, duty, phase0, drift)))
            for i in range(0, len(f0), 2000)
        ]
    )
    out = []
    for j in np.argsort(chi2):
        if len(out) == N_POLISHED:
            break
        if all(abs(f0[j] - c.freq_hz) > 1e-9 for c in out):
            out.append(
                polish(
                    rows,
                    flux_floor,
                    Candidate(
                        float(chi2[j]),
                        float(f0[j]),
                        float(drift[j]),
                        float(duty[j]),
                        float(phase0[j]),
                    ),
                    df,
                    t_ref,
                )
            )
    return sorted(out, key=lambda c: c.chi2)


def spread_in_time(rows: LampRows) -> bool:
    """Tracks far apart in time (the recording spans more than TRACKS_SPREAD times its longest
    track): where a phase of each track's own is worth trying."""
    ids = np.unique(rows.track)
    if len(ids) < 2:
        return False
    return span(rows) > TRACKS_SPREAD * float(track_spans(rows).max())


def find_flicker_tracks(
    rows: LampRows,
    flux_floor: float,
    band=SEARCH_BAND_HZ,
    drift_max: float = 1.0,
    phasors: Phasors | None = None,
) -> tuple[list[Candidate], int]:
    """find_flicker for a driver whose phase is each track's own (its frequency, drift and duty
    shared): (the N_POLISHED best trials, each with a phase per track; independent trials).
    1. The fundamental's periodogram with a complex amplitude per track and one flux scale,
       summed over the tracks (drift_sums: each track's tabulated over its own frequency and
       interpolated), on a grid of frequency at the recording's mean time (steps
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
    if len(rows.y) < 2 * len(ids) + 2:  # a complex amplitude per track and a scale
        return [], 1
    ph = Phasors(rows, band) if phasors is None else phasors
    t_ref = float(np.average(rows.t_mean, weights=rows.w))
    T = span(rows)
    T1 = float(track_spans(rows).max())
    f1 = _grid(band[0], band[1], 1.0 / (OVERSAMPLE * T1), MAX_POINTS)
    a1 = _grid(
        -drift_max, drift_max, 2.0 / (OVERSAMPLE * T1 * T), max(1, MAX_POINTS_TRACKS // len(f1))
    )
    red = drift_sums(ph, rows, groups, f1, a1, t_ref, float(np.average(rows.y, weights=rows.w)))
    best_a = red.argmax(1)
    top = _peaks(red[np.arange(len(f1)), best_a], N_EXACT)
    trials = max(1, int(round(len(f1) / OVERSAMPLE * max(1.0, 2 * drift_max * T1 * T))))
    f_ref, drift = f1[top], a1[best_a[top]]
    # (each track's amplitude at the chosen trials, from their own phasors)
    _, amp, s = scan(ph, rows, f_ref, drift, t_ref, groups, shared_scale=True)
    B = amp / s[0]  # (C, G)
    duty = np.repeat(np.asarray(EXACT_DUTIES)[None], len(top), 0).ravel()
    n_d = len(EXACT_DUTIES)
    f_ref, drift, B = np.repeat(f_ref, n_d), np.repeat(drift, n_d), np.repeat(B, n_d, 0)
    f0 = f_ref - drift * t_ref
    phase = (
        np.angle(B) / (2 * np.pi)
        + duty[:, None] / 2
        - (f0 * t_ref + 0.5 * drift * t_ref**2)[:, None]
    ) % 1.0
    chi2 = np.concatenate(
        [
            exact_chi2(
                rows,
                flux_floor,
                f0[i : i + 500],
                duty[i : i + 500],
                phase[i : i + 500][:, groups],
                drift[i : i + 500],
            )
            for i in range(0, len(f0), 500)
        ]
    )
    df, da = 1.0 / (OVERSAMPLE * T1), (a1[1] - a1[0] if len(a1) > 1 else 0.0)
    out = []
    for j in np.argsort(chi2):
        if len(out) == N_POLISHED_TRACKS:
            break
        if all(abs(f0[j] - c.freq_hz) > 2 * df for c in out):
            out.append(polish_tracks(rows, flux_floor, f_ref[j], drift[j], duty[j], t_ref, df, da))
    # Frames of a track 1/fps apart see the same phase at f and f +- fps: only the stripes across
    # a lamp (a few rows, ms) tell these aliases apart, which the flux ranks poorly; each is
    # polished and left to the full residual (fit_starts).
    best = min(out, key=lambda c: c.chi2)
    fps = frame_rate_hz(rows.t_mean, rows.track)
    for k in FRAME_ALIASES if fps is not None else ():
        f_alias = best.freq_hz + best.drift_hz_per_s * t_ref + k * fps
        if band[0] < f_alias < band[1] and all(
            abs(f_alias - c.freq_hz - c.drift_hz_per_s * t_ref) > 2 * df for c in out
        ):
            out.append(
                polish_tracks(
                    rows, flux_floor, f_alias, best.drift_hz_per_s, best.duty, t_ref, df, da
                )
            )
    return sorted(out, key=lambda c: c.chi2), trials


# Two samples of a track closer than this (s) are one frame (its two lamps a few rows apart).
SAME_FRAME_S = 1e-5


def frame_rate_hz(t_s, track) -> float | None:
    """Frames per second of a recording: 1 / the median gap between a track's consecutive
    frames (t_s: sample instants, s, any order; track: each sample's track). None where no
    track has two frames: there are then no frame-rate aliases f + k fps (the one place this is
    decided; a 0 or an inf for "none" each broke a caller once)."""
    t_s, track = np.asarray(t_s, dtype=float), np.asarray(track)
    gaps = [np.diff(np.unique(np.round(t_s[track == k], 6))) for k in np.unique(track)]
    gaps = np.concatenate(gaps) if gaps else np.array([])
    gaps = gaps[gaps > SAME_FRAME_S]
    return 1.0 / float(np.median(gaps)) if gaps.size else None
