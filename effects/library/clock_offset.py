"""Offset between the camera's clock and the vehicle's (speedometer / IMU / truth) clock.

Physics: the frame timestamp is written on the camera clock, t_cam = t_vehicle + offset_s.
An estimator that labels its position with t_cam reports where the target was offset_s
earlier: at relative speed v_rel the error is v_rel * offset_s along the road (0 at v_rel = 0).
Default magnitude: camera-IMU offsets of a few ms are common (Kalibr calibrates them to about
+-2 ms); 0.2 s has been reported on a consumer stereo camera (shared/PHYSICS.md). Default 5 ms.
Confounding: with every lamp on the same rows, a clock offset and a readout error shift the
capture times alike; diagnose flags the correlation.
"""

from __future__ import annotations

from effects.base import Effect, Param, register


@register
class ClockOffset(Effect):
    name = "clock_offset"
    summary = "frame timestamps on the camera clock run offset_s ahead of the vehicle clock"
    source = "camera-IMU offsets a few ms (Kalibr +-2 ms), 0.2 s on a consumer camera (shared/PHYSICS.md)"
    params = (
        Param("offset_s", 0.005, "s", -0.5, 0.5, "camera timestamp minus vehicle-clock time"),
    )

    def logs(self, cfg, frame, row: dict) -> dict:
        # frame_meta copies the log's t_frame_s into the header, so both carry the offset.
        return {**row, "t_frame_s": float(row["t_frame_s"]) + self["offset_s"]}

    def model(self, fm) -> None:
        fm.t_claim_s = fm.t_claim_s - self["offset_s"]
