"""The frame-rate aliases of a searched flicker frequency, completed on both sides of the best
(effects.library.led_pwm's alias set; issue 27).

Physics: frames 1/fps apart see a waveform at f and at f + k fps (k any integer) in the same
phase, and one at -(f + k fps) in the mirrored phase (a real waveform's frequency -f is f): only
the few rows across a lamp (ms) tell these apart. The search (effects.periodic_search) polishes
the +-1, +-2 x fps aliases of its best flux-only candidate; where the full residual then prefers
one of those, the best's own aliases are left on one side only: 471.6 Hz = 400 + 2 x 36 fps was
reported with +1..+4 x fps, never with 400 Hz (-2 x fps), the truth. So the set is completed:
f_best + k fps for k = +-1 .. +-FOLD_ORDER (a negative one folded to |f_best + k fps|) that the
search did not score, each polished on the flux (its phase and duty free, its frequency within a
cell) for the caller to score on every residual block.
"""

from __future__ import annotations

import numpy as np

from .flicker_waveform import Candidate, exact_chi2, polish, polish_tracks
from .periodic_search import EXACT_DUTIES, OVERSAMPLE, in_threads, span, track_spans

# Aliases f_best + k fps reported on each side of the best: k = +-1 .. +-FOLD_ORDER.
FOLD_ORDER = 4
# Phases a fold's polishing starts from are the best of this many evenly spaced ones (a fold's
# phase is not the best's: the mirror flips it, and tracks' start times shift it).
FOLD_PHASES = 16


def fold_frequencies(f_best: float, fps: float, band) -> list[tuple[str, float]]:
    """(kind, frequency Hz) of f_best + k fps for k = +-1 .. +-FOLD_ORDER inside band (lo, hi),
    nearest first; a negative one folded to its magnitude, kind "-k x fps, folded"."""
    out = []
    for k in sorted(range(-FOLD_ORDER, FOLD_ORDER + 1), key=lambda k: (abs(k), k)):
        f = f_best + k * fps
        if k and band[0] <= abs(f) <= band[1]:
            out.append((f"{k:+d} x fps" + ("" if f >= 0 else ", folded"), abs(f)))
    return out


def fold_tolerance_hz(rows, per_track: bool) -> float:
    """How near a polished candidate lies to the fold it started from: its polishing's first
    frequency step, 1 / (OVERSAMPLE T) (T: the longest track's span with a phase per track, no
    phase linking the tracks; else the recording's)."""
    T = float(track_spans(rows).max()) if per_track else span(rows)
    return 1.0 / (OVERSAMPLE * T)


def fold_kind(f: float, f_best: float, fps: float | None, tol_hz: float = 0.0) -> str:
    """How f relates to f_best: "+k x fps", "-k x fps, folded" (f = |f_best - k fps| with
    f_best < k fps) within 1 % of fps or tol_hz (fold_tolerance_hz), else "minimum"."""
    if fps is None:
        return "minimum"
    tol = max(0.01 * fps, tol_hz)
    k = round((f - f_best) / fps)
    if k and abs(f - f_best - k * fps) < tol:
        return f"{k:+d} x fps"
    m = round((f + f_best) / fps)  # f = -(f_best - m fps)
    if m and abs(f + f_best - m * fps) < tol:
        return f"{-m:+d} x fps, folded"
    return "minimum"


def missing_folds(rows, flux_floor, band, best, fps, scored_hz, per_track: bool) -> list:
    """Candidates (flicker_waveform.Candidate) at the folds of best (a Candidate-like mapping:
    freq_hz, drift_hz_per_s, duty) the search did not score (none of scored_hz that fold,
    fold_kind), each polished on the flux: with a phase per track profiled
    (per_track) or one phase started at the best of FOLD_PHASES x EXACT_DUTIES."""
    if fps is None:
        return []
    t_ref = float(np.average(rows.t_mean, weights=rows.w))
    T, T1 = span(rows), float(track_spans(rows).max())
    a = float(best["drift_hz_per_s"])
    f_best = float(best["freq_hz"])
    tol = fold_tolerance_hz(rows, per_track)
    calls = []  # (each fold polished on its own: in_threads)
    for kind, f in fold_frequencies(f_best, fps, band):
        if any(fold_kind(g, f_best, fps, tol) == kind for g in scored_hz):
            continue
        drift = -a if kind.endswith("folded") else a  # (the mirror: -f(t) = -f0 - a t)
        if per_track:
            df, da = 1.0 / (OVERSAMPLE * T1), 2.0 / (OVERSAMPLE * T1 * T)
            calls.append(
                (
                    polish_tracks,
                    (rows, flux_floor, f + drift * t_ref, drift, best["duty"], t_ref, df, da),
                )
            )
        else:
            calls.append((_polish_fold, (rows, flux_floor, f, drift, t_ref, T)))
    return in_threads(calls)


def _polish_fold(rows, flux_floor, f, drift, t_ref, T):
    """One phase's fold at f (Hz, drift Hz/s) polished from the best of FOLD_PHASES x
    EXACT_DUTIES."""
    ph = np.repeat(np.arange(FOLD_PHASES) / FOLD_PHASES, len(EXACT_DUTIES))
    duty = np.tile(np.asarray(EXACT_DUTIES, dtype=float), FOLD_PHASES)
    chi2 = exact_chi2(rows, flux_floor, np.full(ph.size, f), duty, ph, np.full(ph.size, drift))
    j = int(np.argmin(chi2))
    start = Candidate(float(chi2[j]), f, drift, float(duty[j]), float(ph[j]))
    return polish(rows, flux_floor, start, 1.0 / (OVERSAMPLE * T), t_ref)
