"""LED pulse-width-modulation flicker, from a driver whose frequency may drift slowly.

Physics: the lamps are on for a fraction `duty` of each period 1/f (mean radiance kept: gain
1/duty while on). The driver's frequency drifts linearly on the true clock, f(t) = freq_hz +
drift_hz_per_s * t (t in s; thermal drift of a driver is slow: over one exposure it is
constant), so its phase is c(t) = phase_cycles + freq_hz t + drift t^2 / 2 cycles
(scenes.emission.phase_at). A row integrating for exposure_s sees the mean of that waveform over
its own window, so under a rolling shutter the lamp shows stripes with a period of
1 / (f * line_time) rows; a short exposure makes them dark/bright bands that bias the centroid
toward the lit rows. Rendered in the integrator (ray.time, render/mitsuba_scene.py) with each
frame's own frequency and phase (render/dataset_renderer.py) and each row's exact lit fraction.
The waveform (on-time count, a row's lit fraction and lit instant) is scenes.emission's, shared
by the renderer's kernel and this model side.
Model side: the believed emission (FrameModel.lit_window); each lamp's predicted flux is the
chord-weighted mean of its rows' gains (the FitContext's lamp_image), compared with the measured
flux. The fit starts from a search whose frequency resolution follows the recording's time
span (fit_starts; look-elsewhere trials counted): effects.periodic_search.find_flicker, on the
lamps' rows (lamp_rows, effects.flicker_waveform.LampRows).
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
import functools

import numpy as np

from effects.base import Effect, EffectError, Param, register
from effects.fitting import FitContext, Starts
from effects.flicker_waveform import LampRows, profile_phases
from effects.frame_aliases import fold_kind, fold_tolerance_hz, missing_folds
from effects.periodogram import Phasors
from effects.periodic_search import (
    SEARCH_BAND_HZ,
    find_flicker,
    find_flicker_tracks,
    frame_rate_hz,
    in_threads,
    span,
    spread_in_time,
    stage1_plan,
)
from scenes.emission import lit_window, phase_at

# lamp_rows kept for this many (data, base model) pairs: a fit profiles on one or two.
ROWS_CACHE_SIZE = 4
# The search's candidates the full fit starts from, with one phase for the recording (with a
# phase per track: its best alone, each start a profiled fit).
N_STARTS = 2


def row_gain(t_start, exposure_s, freq_hz, duty, phase_cycles):
    """Mean PWM gain over [t_start, t_start + exposure_s] (lit_window's gain)."""
    return lit_window(t_start, exposure_s, freq_hz, duty, phase_cycles)[0]


def lamp_rows(prob: FitContext, base) -> LampRows:
    """LampRows of the base model's prediction. The weights are lamp_image's own: it is called
    with a probe waveform whose gain is 1 + (row == j), so its flux gain is linear in the rows'."""
    ev = prob.evaluate(list(base))
    fm, pr, obs = ev["fm"], ev["pred"], prob.obs
    r_px = obs.K[:, 0, None] * obs.cfg.lamps.diameter_m / 2 / pr["depth"]
    seen = {}

    def probe(t0, exposure):
        seen["t0"], seen["exposure"] = t0, exposure
        n_rows = t0.shape[-1]
        one_hot = np.concatenate([np.zeros((1, n_rows)), np.eye(n_rows)])
        return 1.0 + one_hot.reshape(
            (n_rows + 1,) + (1,) * (t0.ndim - 1) + (n_rows,)
        ), np.zeros_like(t0)

    fmx = copy.copy(fm)
    fmx.lit_window = probe
    g, dv = prob.lamp_image(fmx, pr["uv"][..., 1], r_px, pr["motion"])[:2]  # (R + 1, N, 2)
    W = np.moveaxis(g[1:] - g[:1], 0, -1)  # (N, 2, R)
    # dv_j (A + W_j) = A dv_0 + W_j vv_j, A = g_0: each row's offset from the lamp's centre
    with np.errstate(invalid="ignore", divide="ignore"):
        vv = np.moveaxis((dv[1:] * g[1:] - g[:1] * dv[:1]) / (g[1:] - g[:1]), 0, -1)
    W = np.nan_to_num(W).reshape(-1, W.shape[-1])
    vv = np.nan_to_num(vv).reshape(W.shape)
    tot = W.sum(-1)
    ok = tot > 0
    t = (seen["t0"] + seen["exposure"] / 2).reshape(-1, W.shape[-1])
    resid = prob.flux_residual(obs.flux, pr["flux"]).ravel()
    ok &= np.isfinite(resid) & np.isfinite(t).all(-1)
    y = np.exp(np.where(ok, resid, 0.0))
    w = 1.0 / (prob.noise.flux_floor * y) ** 2
    rv = (obs.uv[..., 1] - pr["uv"][..., 1]).ravel()
    ok &= np.isfinite(rv)
    return LampRows(
        W=W[ok] / tot[ok, None],
        t=np.nan_to_num(t)[ok],
        exposure=np.repeat(fm.exposure_s, 2)[ok],
        y=y[ok],
        w=w[ok],
        track=np.repeat(obs.track, 2)[ok],
        vv=vv[ok],
        rv=rv[ok],
        sv=prob.sig_uv[..., 1].ravel()[ok],
    )


_ROWS_CACHE: dict = {}


def cached_lamp_rows(prob: FitContext, base) -> LampRows:
    """lamp_rows of (prob, base), kept for the few (data, base model) pairs a fit profiles on."""
    key = (id(prob), id(prob.obs), tuple((e.name, tuple(sorted(e.values.items()))) for e in base))
    if key not in _ROWS_CACHE:
        if len(_ROWS_CACHE) >= ROWS_CACHE_SIZE:
            _ROWS_CACHE.pop(next(iter(_ROWS_CACHE)))
        _ROWS_CACHE[key] = (prob, lamp_rows(prob, base))  # (prob kept: its id stays its own)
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
    params = (
        Param(
            "freq_hz",
            200.0,
            "Hz",
            0.0,
            20000.0,
            "PWM frequency at t = 0 of the true clock (0 = steady)",
        ),
        Param("duty", 0.5, "1", 0.01, 1.0, "on fraction of a period"),
        Param("phase_cycles", 0.0, "cycles", 0.0, 1.0, "waveform phase at t = 0 of the true clock"),
        Param(
            "drift_hz_per_s",
            0.0,
            "Hz/s",
            -1.0,
            1.0,
            "slow drift of the frequency on the true clock",
        ),
    )
    # (a driver's thermal drift is far slower than 1 Hz/s; over a recording of 0.1 s the drift
    # and the frequency trade off, and a wider range only lets the fit slide along that valley)

    def __init__(self, track_phase_cycles=None, **values):
        """track_phase_cycles: a phase per track (a list indexed by track id, cycles at t = 0 of
        the true clock: track k's waveform is phase_k + freq_hz t + drift t^2 / 2), in place of
        phase_cycles; None: one phase for the whole recording."""
        super().__init__(**values)
        self.track_phases = None
        if track_phase_cycles is not None and self["phase_cycles"] != 0.0:
            # (one phase would be silently ignored: the tracks' own phases replace it)
            raise EffectError(
                f"effect 'led_pwm': phase_cycles = {values['phase_cycles']!r} and "
                f"track_phase_cycles given together: expected one of them (track "
                f"phases replace the recording's phase)"
            )
        if track_phase_cycles is not None:
            ph = (
                np.asarray(track_phase_cycles, dtype=float)
                if isinstance(track_phase_cycles, (list, tuple, np.ndarray))
                else None
            )
            if ph is None or ph.ndim != 1 or ph.size == 0 or not np.isfinite(ph).all():
                raise EffectError(
                    f"effect 'led_pwm': track_phase_cycles = {track_phase_cycles!r}: expected a "
                    f"list of finite numbers, one phase (cycles) per track id"
                )
            self.track_phases = ph % 1.0

    def describe(self) -> dict:
        return {"name": self.name, "params": {**self.values, **self.profiled()}}

    def profiled(self) -> dict:
        return (
            {}
            if self.track_phases is None
            else {"track_phase_cycles": [float(p) for p in self.track_phases]}
        )

    def fitted_names(self) -> tuple:
        names = super().fitted_names()
        return (
            names if self.track_phases is None else tuple(n for n in names if n != "phase_cycles")
        )

    def null(self) -> dict:
        return {"freq_hz": 0.0, "duty": 1.0, "phase_cycles": 0.0, "drift_hz_per_s": 0.0}

    def _phase(self, track):
        if self.track_phases is None or track is None:
            return self["phase_cycles"] if self.track_phases is None else None
        track = np.asarray(track, dtype=int)
        bad = (track < 0) | (track >= len(self.track_phases))
        if np.any(bad):
            raise EffectError(
                f"effect 'led_pwm': track {int(track[bad].flat[0])} has no phase in track_phase_cycles "
                f"(ids 0..{len(self.track_phases) - 1})"
            )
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
        phase = self._phase(fm.obs.track)  # (N,) per frame, or one number

        def window(t0, exposure):
            ph = (
                phase
                if np.ndim(phase) == 0
                else np.reshape(phase, (-1,) + (1,) * (np.ndim(t0) - 1))
            )
            return lit_window(t0, exposure, f, duty, ph, drift)

        fm.lit_window = window

    def with_values(self, values: dict, ctx: FitContext | None = None) -> "LedPwm":
        """At other Param values, each track's phase held where its frames are (track_anchors):
        a step of the frequency then moves a track's phase by (t - its mean time) per Hz, not
        by t (tens of cycles per Hz at t = 60 s)."""
        out = type(self)(**values)
        if self.track_phases is not None:
            t_k = np.zeros(len(self.track_phases))
            if ctx is not None:
                a = track_anchors(ctx.obs)[: len(t_k)]
                t_k[: len(a)] = a
            at_k = self.track_phases + phase_at(t_k, self["freq_hz"], 0.0, self["drift_hz_per_s"])
            out.track_phases = (
                at_k - phase_at(t_k, out["freq_hz"], 0.0, out["drift_hz_per_s"])
            ) % 1.0
        return out

    def profile(self, prob: FitContext, base):
        """Each track's phase re-fitted (profile_phases on the base model's LampRows) at this
        frequency, drift and duty; None for one phase over the recording."""
        if self.track_phases is None or self["freq_hz"] <= 0:
            return None
        rows = cached_lamp_rows(prob, base)
        phases = profile_phases(
            rows, prob.noise.flux_floor, [self["freq_hz"]], [self["duty"]], [self["drift_hz_per_s"]]
        )[0][0]
        out = type(self)(**self.values)
        out.track_phases = self.track_phases.copy()
        seen = np.unique(rows.track)
        out.track_phases[seen] = phases[seen]
        return out

    def fit_steps(self, ctx: FitContext, names) -> dict:
        """The phase at time t moves by t per Hz and t^2 / 2 per Hz/s: steps that move it by
        a thousandth of a cycle at the recording's latest instant; with a phase per track, held
        at the track's mean time (with_values), at the longest track's ends."""
        t = max(float(np.max(np.abs(ctx.obs.t_log_s))), 1e-3)
        if self.track_phases is None:
            return {"freq_hz": 1.0 / t, "drift_hz_per_s": min(2.0 / t**2, 2e-3)}
        half = max(
            max(ctx.time_span_s(k) for k in np.unique(np.asarray(ctx.obs.track, dtype=int))) / 2,
            1e-3,
        )
        return {"freq_hz": 1.0 / half, "drift_hz_per_s": min(1.0 / (half * t), 2e-3)}

    def fit_starts(self, prob: FitContext, base, names, x0, search: bool) -> Starts:
        """The search (find_flicker) on the flux residual alone (the only thing PWM changes to
        first order); where the tracks lie far apart in time (spread_in_time) also with a phase
        per track (find_flicker_tracks). The candidates are scored on every residual block with
        the exact waveform (the lamps' stripes, which the flux's fundamental does not see, tell
        frame-rate aliases apart), a phase per track counted against its extra numbers (BIC,
        ln n each); the full fit starts from the N_STARTS best of the better form (the null, f =
        0, is flat: no slope to follow from there), with the best as its template (its phases
        per track held where its own frequency puts them, with_values) and the search's
        trials. With freq_hz held, the search keeps to it.
        Every ranking searches in full on its own base model's residual: a re-ranking does not
        reuse an earlier ranking's search. Only the same search inputs (rows, floor, band) would
        give the same starts, and a chosen effect changes them all (the rows' times, weights
        and flux ratios); measured on the 960-frame bench (docs/speed.md, "reusing the flicker
        search"), the first ranking's best (4648 Hz, duty 0.02, a phase per track: a time
        shift mimicked) raises chi^2 by 3e4 once clock_offset is in, where the re-ranking
        finds 3505 Hz (one phase), and after readout_time 4440 Hz."""
        if not search:
            return Starts((x0,))
        rows = cached_lamp_rows(prob, base)
        floor = prob.noise.flux_floor
        held_f = x0[names.index("freq_hz")] if "freq_hz" in names else 0.0
        # (a held frequency, freq_hz at t = 0: the search keeps to where the drift may take it)
        band = (
            SEARCH_BAND_HZ
            if held_f <= 0
            else (max(held_f - 1.0 - span(rows), 1.0), held_f + 1.0 + span(rows))
        )
        spread = spread_in_time(rows)
        # (one phase is not searched where its scan cannot resolve the comb and a phase per
        # track is tried: tracks of a few frames spread over a long recording)
        searches = (
            [] if spread and not stage1_plan(rows, band)[3] else [("one", find_flicker)]
        ) + ([("tracks", find_flicker_tracks)] if spread else [])
        rows.packed  # (worked out once, before the searches share it: in_threads)
        # (the lamps' phasor table, the same for both forms: made once, shared)
        ph = Phasors(rows, band) if searches and len(rows.y) >= 4 else None
        found = in_threads(
            (functools.partial(search, phasors=ph), (rows, floor, band)) for _, search in searches
        )
        forms = [(form, *res) for (form, _), res in zip(searches, found)]

        def score(c, form, trials):
            x = np.array(x0, dtype=float)
            vals = {p.name: float(np.clip(getattr(c, p.name), p.lo, p.hi)) for p in self.params}
            for k, v in vals.items():
                if k in names:
                    x[names.index(k)] = v
            e = type(self)(**{**self.values, **vals}, track_phase_cycles=c.track_phases)
            ev = prob.evaluate(list(base) + [e])
            extra = 0 if c.track_phases is None else len(np.unique(rows.track)) - 1
            return (ev["chi2"] + extra * np.log(len(ev["r"])), form, x, e, trials)

        scored = [score(c, form, trials) for form, cands, trials in forms for c in cands]
        scored.sort(key=lambda c: c[0])
        if not scored:
            return Starts((x0,))
        # the best's frame-rate aliases on both sides, scored too (effects.frame_aliases)
        _, form, _, top, trials = scored[0]
        fps = frame_rate_hz(rows.t_mean, rows.track)
        seen = [s[3]["freq_hz"] for s in scored]
        folds = missing_folds(rows, floor, band, top, fps, seen, form == "tracks")
        scored = sorted(scored + [score(c, form, trials) for c in folds], key=lambda c: c[0])
        form, best, trials = scored[0][1], scored[0][3], scored[0][4]
        vectors = [x for _, fm, x, _, _ in scored if fm == form][: N_STARTS if form == "one" else 1]
        return Starts(tuple(vectors), trials=trials, template=best, aliases=alias_set(scored, rows))


def alias_set(scored, rows) -> tuple:
    """The search's other candidates (fit_starts' scored: chi^2 on every residual block, its
    frame-rate aliases f + k fps among them) as Starts.aliases: each one's frequency, its kind
    (k x fps from the best where it is one, else "minimum"), chi^2 above the best and
    "ambiguous" within AMBIGUOUS_DCHI2 (the data cannot tell it from the best)."""
    from effects.sinusoid_search import AMBIGUOUS_DCHI2

    fps = frame_rate_hz(rows.t_mean, rows.track)  # None: no frame-rate aliases
    chi2_best, f_best = scored[0][0], scored[0][3]["freq_hz"]
    cell = 1.0 / (2.0 * span(rows))  # (half the frequency resolution of the recording's span)
    tol = fold_tolerance_hz(rows, scored[0][1] == "tracks")
    out, seen, kinds = [], [f_best], set()
    for chi2, _, _, e, _ in scored[1:]:
        f = e["freq_hz"]
        kind = fold_kind(f, f_best, fps, tol)
        if any(abs(f - g) < cell for g in seen) or kind in kinds:  # (one minimum, polished apart)
            continue
        seen.append(f)
        kinds |= {kind} - {"minimum"}
        d = float(chi2 - chi2_best)
        out.append(
            {"kind": kind, "freq_hz": float(f), "dchi2": d, "ambiguous": d < AMBIGUOUS_DCHI2}
        )
    return tuple(out)
