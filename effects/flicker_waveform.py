"""The exact flicker waveform on the lamps' rows: each lamp's flux as a weighted sum of its rows'
gains (LampRows), the chi^2 of trial waveforms with the rows' exact lit_window gains
(exact_chi2), each track's phase profiled in closed form (profile_phases) and the polishing of a
search's candidates (polish, polish_tracks). The search that proposes them: effects.periodic_search
(over effects.periodogram); the effect: effects.library.led_pwm.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from scenes.emission import phase_at

# profile_phases' first grid: each track's phase tried at this many evenly spaced values (1/24
# cycle apart) before the parabola steps refine the best (their first step is that spacing).
PHASE_GRID = 24
# Rounds of a candidate's polishing grid, each shrinking its steps 3 to 4 fold: the last is at
# 1/27 to 1/64 of the first step, below what the full fit, which starts there, resolves.
POLISH_ROUNDS = 4
# polish's grid: frequencies x phases (at t_ref) x duties per round, over +-df, +-POLISH_PHASE
# cycles (the fundamental's phase is a start within a quarter cycle of the exact waveform's)
# and +-POLISH_DUTY; polish_tracks' grid: frequencies x drifts x duties (the phases profiled).
POLISH_GRID = (9, 13, 3)
POLISH_TRACKS_GRID = (7, 3, 3)
POLISH_PHASE = 0.25
POLISH_DUTY = 0.15
# A polished duty stays inside these bounds: a duty of 0 or 1 is a steady lamp, no waveform.
DUTY_BOUNDS = (0.02, 0.98)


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
    vv: np.ndarray = None  # (M, R) row centre - lamp centre, px
    rv: np.ndarray = None  # (M,) measured - predicted v centroid, px
    sv: np.ndarray = None  # (M,) its sigma, px

    @property
    def t_mean(self) -> np.ndarray:
        return (self.W * self.t).sum(-1)

    def take(self, sel) -> "LampRows":
        return LampRows(*(getattr(self, k)[sel] for k in self.__dataclass_fields__))

    @functools.cached_property
    def packed(self) -> "PackedRows":
        """The rows with a weight (PackedRows), worked out once: lamp_misfit's gains on them."""
        return PackedRows.of(self)


@dataclass
class PackedRows:
    """A LampRows' (lamp, row) entries of non-zero weight in one flat axis (K,), K ~ 0.6 M R for
    the lamps' chords (a smaller lamp's padding rows skipped), grouped by the lamps' number of
    such rows: group g (groups[g] = (first entry, rows n, its lamps' count L)) holds its entries
    as an (n, L) block, so a sum over each lamp's rows is n - 1 additions of whole rows of the
    block. Per entry: window start ts and end te (s, believed true clock), W, W vv and its lamp;
    order (M,): the lamps in the groups' order; wv (M,) = sum W vv and
    logy (M,) = log y by lamp. A lamp without weight keeps its first row."""

    ts: np.ndarray
    te: np.ndarray
    W: np.ndarray
    WV: np.ndarray
    lamp: np.ndarray
    groups: tuple
    order: np.ndarray
    wv: np.ndarray
    logy: np.ndarray

    @classmethod
    def of(cls, rows: "LampRows") -> "PackedRows":
        keep = rows.W != 0
        keep[:, 0] |= ~keep.any(-1)
        count = keep.sum(-1)
        ts_all = rows.t - rows.exposure[:, None] / 2  # (as lit_window's t_start)
        WV_all = rows.W * rows.vv
        cols, groups, order, first = {k: [] for k in ("ts", "te", "W", "WV", "lamp")}, [], [], 0
        for n in np.unique(count):
            lamps = np.flatnonzero(count == n)
            # (each lamp's weighted rows in row order, as columns of an (n, L) block)
            pos = np.sort(np.argsort(~keep[lamps], axis=-1, kind="stable")[:, :n], axis=-1).T
            at = (lamps[None, :], pos)
            cols["ts"].append(ts_all[at].ravel())
            cols["te"].append((ts_all[at] + rows.exposure[lamps][None, :]).ravel())
            cols["W"].append(rows.W[at].ravel())
            cols["WV"].append(WV_all[at].ravel())
            cols["lamp"].append(np.broadcast_to(lamps, (n, len(lamps))).ravel())
            groups.append((first, int(n), len(lamps)))
            order.append(lamps)
            first += int(n) * len(lamps)
        order = np.concatenate(order) if order else np.zeros(0, dtype=int)
        return cls(
            **{k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()},
            groups=tuple(groups),
            order=order,
            wv=WV_all.sum(-1),
            logy=np.log(rows.y),
        )

    def lamp_sums(self, x) -> np.ndarray:
        """x (C, K) per entry summed over each lamp's entries, row after row (the same
        additions in the same order whatever C): (C, M)."""
        # (C-ordered: the sums over the lamps after this add in the order they always did)
        out = np.empty((len(x), len(self.order)))
        at = 0
        for a, n, L in self.groups:
            acc = x[:, a : a + L].copy()
            for r in range(1, n):
                acc += x[:, a + r * L : a + (r + 1) * L]
            out[:, self.order[at : at + L]] = acc
            at += L
        return out


@dataclass
class Candidate:
    chi2: float  # exact_chi2 on the flux and v-centroid shift
    freq_hz: float  # at t = 0 of the true clock
    drift_hz_per_s: float
    duty: float
    phase_cycles: float
    track_phases: np.ndarray | None = None  # one phase per track (by track id), cycles at t = 0


# lamp_misfit's trials are scored this many (trial, lamp, row) gains at a time (the rows with a
# weight, LampRows.packed): the gains' chain of elementwise steps then runs in the processor's
# cache instead of through memory (2000 trials x 1920 lamps x 7 rows at once took 2.9 times as
# long, measured 2026-12-25; issue 28).
MISFIT_CHUNK = 1 << 18


def lamp_misfit(rows: LampRows, freq, duty, phase, drift):
    """For trial waveforms (arrays (C,); phase (C,) or one per lamp (C, M)): each lamp's
    log flux misfit log(y / G) (C, M) and v-centroid misfit in sigmas (C, M), with the rows'
    exact lit_window gains (MISFIT_CHUNK gains at a time; each trial's numbers are its own)."""
    freq, duty, phase, drift = (np.asarray(x, dtype=float) for x in (freq, duty, phase, drift))
    if freq.ndim == 0:  # (one trial: its misfits (M,))
        return tuple(m[0] for m in lamp_misfit(rows, freq[None], duty, phase[None], drift))
    n = len(freq)
    duty, drift = (np.broadcast_to(x, (n,)) for x in (duty, drift))
    step = max(1, MISFIT_CHUNK // max(rows.packed.W.size, 1))
    if n <= step:
        return _lamp_misfit(rows, freq, duty, phase, drift)
    parts = [
        _lamp_misfit(rows, *(x[i : i + step] for x in (freq, duty, phase, drift)))
        for i in range(0, len(freq), step)
    ]
    return tuple(np.concatenate(p, axis=0) for p in zip(*parts))


def _lamp_misfit(rows: LampRows, freq, duty, phase, drift):
    """lamp_misfit for one chunk of trials, on the rows with a weight (LampRows.packed). The
    gains are scenes.emission.lit_gain's, step by step in place (the same operations on the same
    numbers, without its temporaries): c = phase + t (f + drift t / 2) at each window's ends,
    gain = (on_cycles(c1) - on_cycles(c0)) / ((c1 - c0) duty)."""
    p = rows.packed
    f, d, a = (np.reshape(x, (-1, 1)) for x in (freq, duty, drift))
    ph = (
        np.reshape(np.broadcast_to(phase, f.shape[:1]), (-1, 1))
        if phase.ndim <= 1
        else phase[:, p.lamp]
    )
    half_a = 0.5 * a
    c0 = half_a * p.ts  # (C, K)
    c0 += f
    c0 *= p.ts
    c0 += ph
    c1 = half_a * p.te
    c1 += f
    c1 *= p.te
    c1 += ph
    den = c1 - c0
    den *= d
    on = np.floor(c1)  # on_cycles(c1) = n d + min(c1 - n, d), n = floor(c1)
    c1 -= on
    np.minimum(c1, d, out=c1)
    on *= d
    on += c1
    n0 = np.floor(c0)  # minus on_cycles(c0)
    c0 -= n0
    np.minimum(c0, d, out=c0)
    n0 *= d
    n0 += c0
    on -= n0
    on /= den  # the gains (C, K)
    G = np.maximum(p.lamp_sums(on * p.W), 1e-3)
    shift = p.lamp_sums(on * p.WV) / G - p.wv
    return p.logy - np.log(G), (rows.rv - shift) / rows.sv


# Where a chi^2 sums trial waveforms' misfits over the lamps (exact_chi2, profile_phases), this
# many (trial, lamp) misfits at a time: memory bounded whatever the recording's length (an hour
# at 36 fps: 260 000 lamps, where 2000 trials at once took 4 GB per array; issue 28): 8 MB per
# array, the search's two forms running at once (periodic_search.in_threads; at 1 << 22 a
# worker's peak at 960 frames rose 0.20 -> 0.33 GiB with them). Each trial's numbers are its
# own, so the chunks give the same numbers.
TRIAL_LAMPS = 1 << 20


def trial_chunks(n_trials: int, lamps_per_trial: int) -> list[slice]:
    """Slices of n_trials trials, each of about TRIAL_LAMPS / lamps_per_trial (at least 1)."""
    step = max(1, TRIAL_LAMPS // max(int(lamps_per_trial), 1))
    return [slice(i, i + step) for i in range(0, max(int(n_trials), 1), step)]


def _take(x, sl):
    return x[sl] if np.ndim(x) else x


def exact_chi2(rows: LampRows, flux_floor: float, freq, duty, phase, drift) -> np.ndarray:
    """chi^2 of trial waveforms (arrays (C,); phase may be one per lamp, (C, M)) on the lamps'
    flux (common scale free) and v centroid shift toward the lit rows, with the rows' exact
    lit_window gains (C,); trial_chunks at a time."""
    freq, duty, phase, drift = (np.asarray(x, dtype=float) for x in (freq, duty, phase, drift))
    n = max(len(x) if x.ndim else 1 for x in (freq, duty, phase, drift))
    parts = []
    for sl in trial_chunks(n, len(rows.y)):
        d, v = lamp_misfit(rows, *(_take(x, sl) for x in (freq, duty, phase, drift)))
        d -= np.average(d, axis=-1, weights=rows.w)[:, None]
        parts.append(((d / flux_floor) ** 2).sum(-1) + (v**2).sum(-1))
    return np.concatenate(parts)


# Above this many groups (tracks) sums per group are segmented sums (group_sums), O(samples),
# instead of a product with the one-hot matrix, O(samples x groups): quadratic in a recording's
# frames where its tracks grow with it (issue 28: 6x the time for 2x the frames at 160 tracks).
# At or below it the product stays (BLAS is faster there, and the sums keep their bits).
GROUP_SUMS_ABOVE = 16


def group_sums(x, groups, n_groups: int) -> np.ndarray:
    """x (..., M) summed over its last axis per group (groups (M,) ints 0..n_groups-1):
    (..., n_groups), what x @ onehot(groups) gives (a group without members sums to 0)."""
    x = np.asarray(x)
    groups = np.asarray(groups)
    if n_groups <= GROUP_SUMS_ABOVE:
        onehot = np.zeros((len(groups), n_groups))
        onehot[np.arange(len(groups)), groups] = 1.0
        return x @ onehot
    order = np.argsort(groups, kind="stable")
    g = groups[order]
    starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
    out = np.zeros(x.shape[:-1] + (n_groups,), dtype=np.result_type(x.dtype, float))
    out[..., g[starts]] = np.add.reduceat(x[..., order], starts, axis=-1)
    return out


def profile_phases(
    rows: LampRows, flux_floor: float, freq, duty, drift, n_grid: int = PHASE_GRID, start=None
):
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
    C = len(freq)

    def rep(x, n):
        return np.repeat(x, n)

    def per_track(trial, dbar=None):  # trial (C, n, K) -> chi^2 terms (C, n, K)
        n = trial.shape[1]
        parts = []
        for sl in trial_chunks(C, n * len(tid)):  # (memory bounded: TRIAL_LAMPS)
            c = len(range(C)[sl])
            ph = trial[sl][..., tid].reshape(c * n, -1)
            f, du, a = (rep(x[sl], n) for x in (freq, duty, drift))
            d, v = (x.reshape(c, n, -1) for x in lamp_misfit(rows, f, du, ph, a))
            if dbar is None:  # (the grid: the scale where the phases average the gains out)
                db = np.average(d.mean(1), axis=-1, weights=rows.w)
            else:
                db = dbar[sl]
            parts.append(group_sums(((d - db[:, None, None]) / flux_floor) ** 2 + v**2, tid, K))
        return np.concatenate(parts)

    if start is None:
        grid = np.broadcast_to((np.arange(n_grid) / n_grid)[None, :, None], (C, n_grid, K))
        best = np.take_along_axis(grid, per_track(grid).argmin(1)[:, None], 1)[:, 0]  # (C, K)
    else:
        best = np.asarray(start, dtype=float).reshape(C, K)
    h = 1.0 / n_grid
    for _ in range(2 if start is None else 3):
        d, _ = lamp_misfit(rows, freq, duty, best[:, tid], drift)
        dbar = np.average(d, axis=-1, weights=rows.w)
        c = per_track(best[:, None] + np.array([-h, 0.0, h])[None, :, None], dbar)
        curv = c[:, 0] - 2 * c[:, 1] + c[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            step = np.where(
                curv > 0, 0.5 * (c[:, 0] - c[:, 2]) / curv, np.where(c[:, 0] < c[:, 2], -1.0, 1.0)
            )
        best = best + np.clip(step, -1.0, 1.0) * h
        h /= 6
    best %= 1.0
    return best, exact_chi2(rows, flux_floor, freq, duty, best[:, tid], drift)


def track_means(rows: LampRows) -> np.ndarray:
    """Each track's weighted mean lamp time (s, by track id; 0 for an id without lamps)."""
    n = int(rows.track.max()) + 1
    return np.bincount(rows.track, rows.w * rows.t_mean, n) / np.maximum(
        np.bincount(rows.track, rows.w, n), 1e-300
    )


def polish(
    rows, flux_floor, c: Candidate, df: float, t_ref: float, rounds: int = POLISH_ROUNDS
) -> Candidate:
    """exact_chi2 on a shrinking grid of frequency (+-df), phase at t_ref (+-POLISH_PHASE) and duty
    (+-POLISH_DUTY) around c (the fundamental's phase is a start, not the exact waveform's)."""
    a = c.drift_hz_per_s
    f_ref = c.freq_hz + a * t_ref
    ph_ref = c.phase_cycles + c.freq_hz * t_ref + 0.5 * a * t_ref**2
    duty, best = c.duty, c.chi2
    dp, dd = POLISH_PHASE, POLISH_DUTY
    n_f, n_p, n_d = POLISH_GRID
    for _ in range(rounds):
        F, P, D = np.meshgrid(
            f_ref + np.linspace(-df, df, n_f),
            ph_ref + np.linspace(-dp, dp, n_p),
            np.clip(duty + np.linspace(-dd, dd, n_d), *DUTY_BOUNDS),
            indexing="ij",
        )
        F, P, D = F.ravel(), P.ravel(), D.ravel()
        f0 = F - a * t_ref
        chi2 = exact_chi2(
            rows, flux_floor, f0, D, (P - f0 * t_ref - 0.5 * a * t_ref**2) % 1.0, np.full(F.size, a)
        )
        j = int(np.argmin(chi2))
        if chi2[j] < best:
            best, f_ref, ph_ref, duty = float(chi2[j]), float(F[j]), float(P[j]), float(D[j])
        df, dp, dd = df / 4, dp / 4, dd / 3
    f0 = f_ref - a * t_ref
    return Candidate(best, f0, a, duty, (ph_ref - f0 * t_ref - 0.5 * a * t_ref**2) % 1.0)


def polish_tracks(
    rows, flux_floor, f_ref, drift, duty, t_ref, df, da, rounds: int = POLISH_ROUNDS
) -> Candidate:
    """exact_chi2 with each track's phase profiled (profile_phases) on a shrinking grid of the
    frequency at t_ref (+-df), drift (+-da) and duty (+-POLISH_DUTY)."""
    best, dd = None, POLISH_DUTY
    n_f, n_a, n_d = POLISH_TRACKS_GRID
    t_k = track_means(rows)
    for _ in range(rounds):
        F, A, D = (
            x.ravel()
            for x in np.meshgrid(
                f_ref + np.linspace(-df, df, n_f),
                drift + np.linspace(-da, da, n_a),
                np.clip(duty + np.linspace(-dd, dd, n_d), *DUTY_BOUNDS),
                indexing="ij",
            )
        )
        # each track's phase where its frames are from the grid's centre, then refined per trial
        centre = profile_phases(rows, flux_floor, [f_ref - drift * t_ref], [duty], [drift])[0]
        at_k = centre + phase_at(t_k, f_ref - drift * t_ref, 0.0, drift)
        start = at_k - phase_at(t_k[None], (F - A * t_ref)[:, None], 0.0, A[:, None])
        phases, chi2 = profile_phases(rows, flux_floor, F - A * t_ref, D, A, start=start)
        j = int(np.argmin(chi2))
        if best is None or chi2[j] < best.chi2:
            best = Candidate(
                float(chi2[j]), float(F[j] - A[j] * t_ref), float(A[j]), float(D[j]), 0.0, phases[j]
            )
            f_ref, drift, duty = float(F[j]), float(A[j]), float(D[j])
        df, da, dd = df / 3, da / 3, dd / 3
    return best
