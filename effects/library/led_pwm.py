"""LED pulse-width-modulation flicker.

Physics: the lamps are on for a fraction `duty` of each period 1/freq_hz (mean radiance kept:
gain 1/duty while on). A row integrating for exposure_s sees the mean of that waveform over its
own window, so under a rolling shutter the lamp shows stripes with a period of
1 / (freq_hz * line_time) rows; a short exposure makes them dark/bright bands that bias the
centroid toward the lit rows. Rendered in the integrator (ray.time, render/mitsuba_scene.py);
the waveform runs continuously on the true clock, so its phase moves from frame to frame
(render/dataset.py sets freq * t_frame + phase for each frame).
Model side: each lamp's predicted flux is multiplied by the chord-weighted mean of its rows'
gains (row_gain; diagnose.predict.lamp_image), which diagnose compares with the measured flux.
Default magnitude: automotive LED drivers run 150 Hz-20 kHz (TI LP8866-Q1); a bicycle lamp
100 Hz at 10 % duty (shared/PHYSICS.md). Default 200 Hz, duty 0.5.
"""
from __future__ import annotations

import numpy as np

from effects.base import Effect, Param, register


def lit_window(t_start, exposure_s, freq_hz, duty, phase_cycles):
    """What a row exposed over [t_start, t_start + exposure_s] (true clock, s) sees of the
    waveform: (gain, t_lit). gain = mean radiance over the window / nominal mean (1/duty while
    on); t_lit = mean lit instant, s after t_start (mid-window when it saw no light). Exact, so
    smooth in every parameter (diagnose fits them); arrays broadcast.

    With c the waveform's phase in cycles, F(c) counts on-cycles up to c and G(c) is their
    first moment; on-time = (F(c1) - F(c0)) / freq.
    """
    t0 = np.asarray(t_start, dtype=float)
    if freq_hz <= 0:
        return np.ones_like(t0), np.broadcast_to(np.asarray(exposure_s) / 2.0, t0.shape)

    def F(c):
        n = np.floor(c)
        return n * duty + np.minimum(c - n, duty)

    def G(c):
        n = np.floor(c)
        m = np.minimum(c - n, duty)
        return duty * n * (n - 1) / 2 + n * duty**2 / 2 + n * m + m**2 / 2

    c0 = t0 * freq_hz + phase_cycles
    c1 = (t0 + exposure_s) * freq_hz + phase_cycles
    on = F(c1) - F(c0)
    gain = on / (freq_hz * exposure_s * duty)
    c_mean = np.where(on > 0, (G(c1) - G(c0)) / np.maximum(on, 1e-300), (c0 + c1) / 2)
    return gain, (c_mean - phase_cycles) / freq_hz - t0


def row_gain(t_start, exposure_s, freq_hz, duty, phase_cycles):
    """Mean PWM gain over [t_start, t_start + exposure_s] (lit_window's gain)."""
    return lit_window(t_start, exposure_s, freq_hz, duty, phase_cycles)[0]


@register
class LedPwm(Effect):
    name = "led_pwm"
    summary = "lamps flicker at freq_hz with duty: stripes across the lamps under a rolling shutter"
    source = "automotive LED PWM 150 Hz-20 kHz (TI LP8866-Q1); bicycle 100 Hz at 10 % (shared/PHYSICS.md)"
    params = (Param("freq_hz", 200.0, "Hz", 0.0, 20000.0, "PWM frequency (0 = steady)"),
              Param("duty", 0.5, "1", 0.01, 1.0, "on fraction of a period"),
              Param("phase_cycles", 0.0, "cycles", 0.0, 1.0, "waveform phase at t = 0 of the true clock"))
    # diagnose fits it from each lamp's flux: the chord-weighted mean row gain over its rows
    # (diagnose.predict.lamp_image), starting from a frequency x phase grid.

    def null(self) -> dict:
        return {"freq_hz": 0.0, "duty": 1.0, "phase_cycles": 0.0}

    def emission(self):
        return (self["freq_hz"], self["duty"], self["phase_cycles"])

    def model(self, fm) -> None:
        fm.pwm = (self["freq_hz"], self["duty"], self["phase_cycles"])
