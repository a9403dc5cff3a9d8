"""Static camera pitch / roll error: the IMU (or the mount calibration) reports an attitude
that differs from the camera's true one.

Physics: the true attitude is R_world_camera(yaw, pitch + pitch_error, roll + roll_error)
(scenes.coordinates); the log says (yaw, pitch, roll). A pitch error dp moves the lamps by
fy * tan(dp) rows (0.5 deg at f = 3500 px: 31 px) and the solved position by Z * dp vertically;
a roll error rotates the lamp pair about the principal point.
Default magnitude: a camera-to-vehicle mount calibrated to ~0.5 deg, and the body's pitch
changing by ~0.5-1 deg with load and braking (typical ADAS camera calibration tolerance).
"""

from __future__ import annotations

from effects.base import Effect, Param, register


@register
class CameraAttitude(Effect):
    name = "camera_attitude"
    summary = "true camera pitch/roll = logged + error (IMU / mount calibration error)"
    source = "ADAS mount calibration ~0.5 deg; load / braking pitch ~0.5-1 deg"
    params = (
        Param("pitch_error_deg", 0.5, "deg", -5.0, 5.0, "true minus logged pitch"),
        Param("roll_error_deg", 0.0, "deg", -5.0, 5.0, "true minus logged roll"),
    )

    def logs(self, cfg, frame, row: dict) -> dict:
        # Frames are rendered with the config's (true) attitude; the IMU reports it wrongly.
        return {
            **row,
            "imu_pitch_deg": float(row["imu_pitch_deg"]) - self["pitch_error_deg"],
            "imu_roll_deg": float(row["imu_roll_deg"]) - self["roll_error_deg"],
        }

    def model(self, fm) -> None:
        fm.pitch_deg = fm.pitch_deg + self["pitch_error_deg"]
        fm.roll_deg = fm.roll_deg + self["roll_error_deg"]
