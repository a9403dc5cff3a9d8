"""Target acceleration or braking that the model's constant-speed target does not have.

Physics: from t0 = the first frame of its track (vehicle clock) the target accelerates by a
more than its track's own motion: position + a (t - t0)^2 / 2 along the road, speed + a (t - t0),
until a braking target reaches v = 0, where it stays (a parked one does not move at all;
scenes.track.motion_x_accelerated, the one formula render, truth and model share). The paper's
compensation uses v_rel over the readout and a constant-speed target, so both the image and the
compensated position drift.
Default magnitude: -3.4 m/s^2 (design braking deceleration, AASHTO); emergency braking is
0.6-1.1 g (shared/PHYSICS.md).
truth.csv carries the braked motion (truth hook); truth.json keeps the config's trajectories
and lists this effect; the model side moves the targets of those trajectories the same way.
"""

from __future__ import annotations

import numpy as np

from effects.base import Effect, Param, register
from scenes.track import motion_x, motion_x_accelerated


@register
class TargetAcceleration(Effect):
    name = "target_acceleration"
    summary = "target accelerates at accel_mps2 from the start of its track"
    source = "design braking 3.4 m/s^2 (AASHTO); emergency 0.6-1.1 g (shared/PHYSICS.md)"
    params = (Param("accel_mps2", -3.4, "m/s^2", -11.0, 5.0, "target acceleration along +x"),)

    def _extra(self, traj, t, t0_s):
        """Added displacement (m) and speed (m/s) at times t of a target on trajectory traj
        accelerating from t0_s, over the trajectory's own motion (scenes.track)."""
        x1, v1 = motion_x_accelerated(traj, t, t0_s, self["accel_mps2"])
        x0, v0 = motion_x(traj, t)
        return x1 - x0, v1 - v0

    def plan(self, cfg, track, plan):
        dx = np.zeros_like(plan.cam_pos_target)
        dv = np.zeros_like(plan.cam_vel_target)
        dx[:, 0], dv[:, 0] = self._extra(track.target, plan.t_true_s + plan.row_start_s, track.t0_s)
        # The scene is in the target frame: the camera moves by minus the target's displacement.
        return plan.with_(
            cam_pos_target=plan.cam_pos_target - dx, cam_vel_target=plan.cam_vel_target - dv
        )

    def truth(self, cfg, frame, row: dict) -> dict:
        track = cfg.expanded_tracks()[frame.track]
        dx, dv = (float(x) for x in self._extra(track.target, frame.t_frame_s, track.t0_s))
        row = dict(row)
        for key in ("target_x_m", "lamp_left_x_m", "lamp_right_x_m", "rel_x_m"):
            row[key] += dx
        row["target_speed_mps"] += dv
        return row

    def model(self, fm) -> None:
        # The believed target motion gains what the render side adds (same kinematics).
        inner = fm.target_motion

        def motion(traj, t, t0_s):
            x, v = inner(traj, t, t0_s)
            dx, dv = self._extra(traj, t, t0_s)
            return x + dx, v + dv

        fm.target_motion = motion
