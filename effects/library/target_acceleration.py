"""Target acceleration or braking that the model's constant-speed target does not have.

Physics: the target's position gains a (t - t0)^2 / 2 along the road and its speed a (t - t0),
t0 = the first frame of its track (vehicle clock). The paper's compensation uses v_rel over the
readout and a constant-speed target, so both the image and the compensated position drift.
Default magnitude: -3.4 m/s^2 (design braking deceleration, AASHTO); emergency braking is
0.6-1.1 g (shared/PHYSICS.md).
truth.csv carries the braked motion (truth hook); truth.json keeps the config's trajectories
and lists this effect, which is how diagnose (diagnose.predict.world_state) adds the model's
acceleration to them.
"""
from __future__ import annotations

import numpy as np

from effects.base import Effect, Param, register


@register
class TargetAcceleration(Effect):
    name = "target_acceleration"
    summary = "target accelerates at accel_mps2 from the start of its track"
    source = "design braking 3.4 m/s^2 (AASHTO); emergency 0.6-1.1 g (shared/PHYSICS.md)"
    params = (Param("accel_mps2", -3.4, "m/s^2", -11.0, 5.0, "target acceleration along +x"),)

    def _extra(self, track, tau):
        """Added displacement (m) and speed (m/s) after tau s; a braking target stops at v = 0
        rather than reversing (its own speed is track.target.speed_mps)."""
        a, v0 = self["accel_mps2"], track.target.speed_mps
        tau = np.asarray(tau, dtype=float)
        tc = np.minimum(tau, v0 / -a) if a < 0 else tau
        # Once stopped, also cancel the constant-speed motion the track itself carries on with.
        return 0.5 * a * tc**2 - v0 * (tau - tc), a * tc

    def plan(self, cfg, track, plan):
        tau = np.maximum(plan.t_true_s + plan.row_start_s - track.t0_s, 0.0)
        dx = np.zeros_like(plan.cam_pos_target)
        dv = np.zeros_like(plan.cam_vel_target)
        dx[:, 0], dv[:, 0] = self._extra(track, tau)
        # The scene is in the target frame: the camera moves by minus the target's displacement.
        return plan.with_(cam_pos_target=plan.cam_pos_target - dx,
                          cam_vel_target=plan.cam_vel_target - dv)

    def truth(self, cfg, frame, row: dict) -> dict:
        track = cfg.expanded_tracks()[frame.track]
        dx, dv = (float(x) for x in self._extra(track, max(frame.t_frame_s - track.t0_s, 0.0)))
        row = dict(row)
        for key in ("target_x_m", "lamp_left_x_m", "lamp_right_x_m", "rel_x_m"):
            row[key] += dx
        row["target_speed_mps"] += dv
        return row

    def model(self, fm) -> None:
        fm.target_accel_mps2 = fm.target_accel_mps2 + self["accel_mps2"]
