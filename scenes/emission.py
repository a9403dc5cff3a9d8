"""The lamps' emission waveform: steady, or rectangular pulse-width modulation (LED PWM).

A PWM lamp is on for a fraction ``duty`` of each period 1/freq_hz, at radiance nominal/duty (the
mean radiance is the lamps' nominal one). With c = freq * t + phase the waveform's phase in
cycles (t seconds on the true clock), on_cycles(c) counts the lit cycles up to c; the lit time
over [t0, t1] is (on_cycles(c1) - on_cycles(c0)) / freq. A driver whose frequency drifts slowly,
freq(t) = freq_hz + drift_hz_per_s * t, has the phase c(t) = phase + freq_hz t + drift t^2 / 2
(phase_at); over one row's exposure window (ms) its frequency is constant to < 1e-6. The counting functions use plain
arithmetic and a given floor/minimum, so the renderer's Dr.Jit kernel (render/mitsuba_scene.py,
which samples lit instants) and the numpy model (lit_window: a row's mean gain and mean lit
instant, used by the renderer's exact lit fraction and by the LED-flicker effect's model) run
the same formula.
"""

from __future__ import annotations

import numpy as np


def on_cycles(c, duty, floor=np.floor, minimum=np.minimum):
    """Lit cycles of the waveform up to phase c (cycles)."""
    n = floor(c)
    return n * duty + minimum(c - n, duty)


def phase_at_on_cycles(y, duty, floor=np.floor, minimum=np.minimum):
    """Inverse of on_cycles: the first phase (cycles) at which y lit cycles have passed."""
    n = floor(y / duty)
    return n + minimum(y - n * duty, duty)


def _on_cycles_moment(c, duty):
    """First moment of the lit phase up to c: integral of c' over the lit parts of [0, c]."""
    n = np.floor(c)
    m = np.minimum(c - n, duty)
    return duty * n * (n - 1) / 2 + n * duty**2 / 2 + n * m + m**2 / 2


def phase_at(t, freq_hz, phase_cycles, drift_hz_per_s=0.0):
    """The waveform's phase (cycles) at true-clock time t (s): phase + f t + drift t^2 / 2."""
    t = np.asarray(t, dtype=float)
    return phase_cycles + t * (freq_hz + 0.5 * drift_hz_per_s * t)


def lit_window(t_start, exposure_s, freq_hz, duty, phase_cycles, drift_hz_per_s=0.0):
    """What a row exposed over [t_start, t_start + exposure_s] (true clock, s) sees of the
    waveform: (gain, t_lit). gain = mean radiance over the window / nominal mean (1/duty while
    on); t_lit = mean lit instant, s after t_start (mid-window when it saw no light). Exact for a
    steady frequency, so smooth in every parameter (diagnose fits them); with a drift the window's
    frequency is its mean, (c1 - c0) / exposure (module docstring). Arrays broadcast (freq_hz,
    phase and drift too: trial waveforms); a scalar freq_hz <= 0: steady. The frequency must
    stay positive over the windows (freq_hz + drift t > 0)."""
    t0 = np.asarray(t_start, dtype=float)
    if np.ndim(freq_hz) == 0 and freq_hz <= 0:
        return np.ones_like(t0), np.broadcast_to(np.asarray(exposure_s) / 2.0, t0.shape)
    c0, c1, on = _window_cycles(t0, exposure_s, freq_hz, duty, phase_cycles, drift_hz_per_s)
    gain = on / ((c1 - c0) * duty)
    c_mean = np.where(
        on > 0,
        (_on_cycles_moment(c1, duty) - _on_cycles_moment(c0, duty)) / np.maximum(on, 1e-300),
        (c0 + c1) / 2,
    )
    return gain, (c_mean - c0) * exposure_s / (c1 - c0)


def lit_gain(t_start, exposure_s, freq_hz, duty, phase_cycles, drift_hz_per_s=0.0):
    """lit_window's gain alone (the same numbers, without the lit instant's moments): for
    scoring many trial waveforms. freq_hz > 0."""
    c0, c1, on = _window_cycles(
        np.asarray(t_start, dtype=float), exposure_s, freq_hz, duty, phase_cycles, drift_hz_per_s
    )
    return on / ((c1 - c0) * duty)


def _window_cycles(t0, exposure_s, freq_hz, duty, phase_cycles, drift_hz_per_s):
    """The waveform's phase (cycles) at a window's start and end and its lit cycles between."""
    c0 = phase_at(t0, freq_hz, phase_cycles, drift_hz_per_s)
    c1 = phase_at(t0 + exposure_s, freq_hz, phase_cycles, drift_hz_per_s)
    return c0, c1, on_cycles(c1, duty) - on_cycles(c0, duty)
