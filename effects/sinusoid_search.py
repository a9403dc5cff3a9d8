"""The search over a searchable frequency (effects.base.Param(searchable=True)) of an effect of
the form amplitude x sin(2 pi f t + phase) (e.g. camera_vibration's pitch): the fit's starts and
look-elsewhere trials, shared by every such effect (Effect.fit_starts' default).

Linear in the amplitude: the effect at frequency 0 and a quarter-period phase is a constant
offset; its change of the whitened residuals per unit amplitude in frame i, g_i, gives the
residuals at any (a, b) = A (sin phase, cos phase) and frequency f as r0 + sum_i g_i s_i,
s_i = a cos(2 pi f t_i) + b sin(2 pi f t_i), t_i the frame's lamps' mean capture instant on the
vehicle clock (row start + half the exposure: the rolling shutter's row times included). Frames
leave each other's residual entries alone, so chi^2 = const + sum_i q_i (s_i - y_i)^2 with
q_i = |g_i|^2, y_i = -g_i . r0_i / q_i: a weighted Lomb-Scargle periodogram, closed form per trial
(2 x 2 normal equations). The grid: steps 1/(OVERSAMPLE T) over the Param's range from 1/T
(T the frames' time span: a slower "frequency" is no period here), the trials n / OVERSAMPLE
(effects.periodic_search's grid and counting); the N_STARTS best local maxima start the full
least squares, with the given frequency's own best (a, b) beside them.
Also reported (aliases): the chi^2 at f + k fps of the best (the frames' rate folds them onto
nearly the same samples; only the rows' instants tell them apart) and the search's other
minima, each with its chi^2 above the best, "ambiguous" within AMBIGUOUS_DCHI2.
"""

from __future__ import annotations

import numpy as np

from .fitting import FitContext, Starts, residual_frames
from .periodic_search import OVERSAMPLE, _grid, _peaks, frame_rate_hz

# Search minima the full fit starts from (with the given frequency's own start).
N_STARTS = 3
# Most grid points (a 60 s recording over 200 Hz at OVERSAMPLE 4: 48 000); beyond, coarser and
# the trials say so.
MAX_POINTS = 200_000
# Frame-rate aliases f + k fps reported beside the best frequency.
ALIAS_ORDERS = (-2, -1, 1, 2)
# An alias or another minimum whose chi^2 is within this of the best one's (2 sigma of one
# parameter) fits alike: the data cannot tell them apart.
AMBIGUOUS_DCHI2 = 4.0


def sinusoid_parts(params) -> tuple[str, str, str]:
    """(amplitude, frequency, phase) Param names of an A sin(2 pi f t + phase) effect: the
    searchable Hz parameter, the one whose range is one period (rad or cycles), the other."""
    freq = next(p.name for p in params if p.searchable and p.unit == "Hz")
    period = {"rad": 2 * np.pi, "cycles": 1.0}
    phase = next(p.name for p in params if np.isclose(p.hi - p.lo, period.get(p.unit, np.nan)))
    amp = next(p.name for p in params if p.name not in (freq, phase))
    return amp, freq, phase


def frequency_step(ctx: FitContext) -> float:
    """Least-squares scale of a frequency, Hz: 1 / the latest |t| (s) of the frames."""
    return 1.0 / max(float(np.max(np.abs(ctx.obs.t_log_s))), 1e-3)


def frame_samples(ctx: FitContext, effect, base) -> tuple[np.ndarray, ...]:
    """(t_i s, y_i, q_i) per frame (module docstring) of `effect`'s type about the model base."""
    amp, freq, phase = sinusoid_parts(effect.params)
    ev0 = ctx.evaluate(list(base))
    a_probe = next(p.default for p in effect.params if p.name == amp) or 1.0
    quarter = np.pi / 2 if next(p.unit for p in effect.params if p.name == phase) == "rad" else 0.25
    probe = type(effect)(**{**effect.values, amp: a_probe, phase: quarter})
    probe.values[freq] = 0.0  # (below the Param's range on purpose: a constant offset)
    ev1 = ctx.evaluate(list(base) + [probe])
    g = np.nan_to_num((ev1["r"] - ev0["r"]) / a_probe)
    r0 = np.nan_to_num(ev0["r"])
    frames = residual_frames(ev0, ctx.noise.blocks)
    n = ctx.obs.n
    q = np.bincount(frames, weights=g * g, minlength=n)
    gr = np.bincount(frames, weights=g * r0, minlength=n)
    ok = q > 0
    y = np.where(ok, -gr / np.where(ok, q, 1.0), 0.0)
    t = np.nanmean(ev0["pred"]["t_lamp"], axis=1)
    return np.nan_to_num(t), y, q


def periodogram(t, y, q, freqs) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """chi^2 reduction, a, b of the weighted fit y ~ a cos(2 pi f t) + b sin(2 pi f t) (weights
    q) at each frequency (chunks of a few thousand trials)."""
    red, aa, bb = (np.empty(len(freqs)) for _ in range(3))
    for i in range(0, len(freqs), 2000):
        w = 2 * np.pi * np.asarray(freqs[i : i + 2000])[:, None] * t[None]
        c, s = np.cos(w), np.sin(w)
        cc, ss, cs = (q * c * c).sum(1), (q * s * s).sum(1), (q * c * s).sum(1)
        cy, sy = (q * c * y).sum(1), (q * s * y).sum(1)
        det = cc * ss - cs * cs
        ok = det > 1e-12 * np.maximum(cc * ss, 1e-300)
        a = np.where(ok, (ss * cy - cs * sy) / np.where(ok, det, 1), 0.0)
        b = np.where(ok, (cc * sy - cs * cy) / np.where(ok, det, 1), 0.0)
        red[i : i + 2000] = a * cy + b * sy
        aa[i : i + 2000], bb[i : i + 2000] = a, b
    return red, aa, bb


def search_frequency(ctx: FitContext, effect, base, names, x0) -> Starts:
    """The starts (over `names`, x0 elsewhere) and trials of the search (module docstring), the
    alias set in Starts.aliases."""
    amp, freq, phase = sinusoid_parts(effect.params)
    p_f = next(p for p in effect.params if p.name == freq)
    t, y, q = frame_samples(ctx, effect, base)
    T = float(np.ptp(t)) if t.size else 0.0
    if not T > 0 or not np.any(q > 0):
        return Starts((x0,))
    lo = max(p_f.lo, 1.0 / T)
    grid = _grid(lo, p_f.hi, 1.0 / (OVERSAMPLE * T), MAX_POINTS)
    red, a, b = periodogram(t, y, q, grid)
    trials = max(1, int(round(len(grid) / OVERSAMPLE)))
    top = [int(i) for i in _peaks(red, N_STARTS)]
    given = float(x0[names.index(freq)]) if freq in names else p_f.default
    g_red, g_a, g_b = periodogram(t, y, q, np.array([given]))
    cands = [(grid[i], a[i], b[i]) for i in top] + [(given, g_a[0], g_b[0])]
    vectors = []
    for f, ai, bi in cands:
        x = np.array(x0, dtype=float)
        vals = {freq: f, amp: float(np.hypot(ai, bi)), phase: float(np.arctan2(ai, bi))}
        if next(p.unit for p in effect.params if p.name == phase) == "cycles":
            vals[phase] /= 2 * np.pi
        for k, v in vals.items():
            if k in names:
                x[names.index(k)] = v
        vectors.append(x)
    best = top[0] if top else None
    fps = frame_rate_hz(t, ctx.obs.track)
    aliases = []
    if best is not None:
        f_best = float(grid[best])
        others = [(f"minimum {j + 1}", float(grid[i])) for j, i in enumerate(top[1:])]
        folds = [(f"{k:+d} x fps", f_best + k * fps) for k in ALIAS_ORDERS if fps is not None]
        folds = [(lab, f) for lab, f in folds if p_f.lo <= f <= p_f.hi]
        fs = np.array([f for _, f in others + folds])
        r_al = periodogram(t, y, q, fs)[0] if fs.size else np.array([])
        for (lab, f), r in zip(others + folds, r_al):
            d = float(red[best] - r)
            aliases.append(
                {"kind": lab, "freq_hz": f, "dchi2": d, "ambiguous": bool(d < AMBIGUOUS_DCHI2)}
            )
    return Starts(tuple(vectors), trials=trials, aliases=aliases)
