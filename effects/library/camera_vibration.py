"""Camera pitch vibration: the mount oscillates in pitch, unseen by a low-rate IMU log.

Physics: pitch(t) = logged + A sin(2 pi f t + phi), t on the vehicle clock. Under a rolling
shutter each row sees its own pitch, so the lamps move vertically by fy * A sin(...) and a
rate A 2 pi f shears them during readout; exposure smears them by fy * A 2 pi f * exposure.
Fitted: amplitude and phase from the fit, the frequency from a search over its range
(searchable: effects.sinusoid_search, each frame at its lamps' capture instant, rows included).
Default magnitude: 0.05 deg at 12 Hz (body/seat resonance 1-2 Hz and mount/engine 10-30 Hz;
a 5 deg/s pitch rate over 10 ms smears 3.1 px at f = 3500 px, shared/PHYSICS.md).
"""

from __future__ import annotations

import math

import numpy as np

from effects.base import Effect, Param, register
from scenes.coordinates import R_world_camera, attitude_from_R


@register
class CameraVibration(Effect):
    name = "camera_vibration"
    summary = "pitch oscillates A sin(2 pi f t + phase) about the logged attitude"
    source = "mount vibration 10-30 Hz; 5 deg/s smears 3.1 px in 10 ms (shared/PHYSICS.md)"
    params = (
        Param("amplitude_deg", 0.05, "deg", 0.0, 2.0, "pitch amplitude"),
        Param("freq_hz", 12.0, "Hz", 0.1, 200.0, "vibration frequency", searchable=True),
        Param("phase_rad", 0.0, "rad", -math.pi, math.pi, "phase at t = 0"),
    )
    # (freq_hz too: searchable, from a search over its range, effects.sinusoid_search)
    fit_params = ("amplitude_deg", "phase_rad")

    def null(self) -> dict:
        return {"amplitude_deg": 0.0, "freq_hz": self["freq_hz"], "phase_rad": 0.0}

    def delta_deg(self, t):
        return self["amplitude_deg"] * np.sin(
            2 * math.pi * self["freq_hz"] * np.asarray(t) + self["phase_rad"]
        )

    def plan(self, cfg, track, plan):
        t = plan.t_true_s + plan.row_start_s
        w = 2 * math.pi * self["freq_hz"]
        d = self.delta_deg(t)
        rate = self["amplitude_deg"] * w * np.cos(w * t + self["phase_rad"])  # deg/s
        R = np.empty_like(plan.R_target_cam)
        Rr = np.empty_like(plan.R_rate)
        eps = 1e-4
        for i in range(len(t)):
            y, p, r = attitude_from_R(plan.R_target_cam[i])
            R[i] = R_world_camera(y, p + d[i], r)
            Rr[i] = plan.R_rate[i] + (R_world_camera(y, p + d[i] + eps, r) - R[i]) / eps * rate[i]
        return plan.with_(R_target_cam=R, R_rate=Rr)

    def model(self, fm) -> None:
        fm.pitch_offsets_deg.append(self.delta_deg)
