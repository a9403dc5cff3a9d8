"""A sampled reference trajectory (truth.csv, e.g. RTK GNSS) turned into the continuous motion
diagnose predicts with: piecewise constant-acceleration fits (diagnose.sampled_truth.truth_from_samples)."""

from types import SimpleNamespace

import numpy as np

from diagnose.sampled_truth import SEGMENT_S, truth_from_samples
from scenes.config import TrajectoryConfig
from scenes.track import motion_x


def _reference(t, ego_x, ego_v, tgt_x, tgt_v, track):
    n = len(t)
    z = np.zeros(n)
    cols = {
        "frame_id": np.array([f"f{i:04d}" for i in range(n)], dtype=object),
        "track": track,
        "t_true_s": t,
        "ego_x_m": ego_x,
        "ego_y_m": z,
        "ego_speed_mps": ego_v,
        "target_x_m": tgt_x,
        "target_y_m": z + 0.5,
        "target_speed_mps": tgt_v,
        "cam_x_m": ego_x + 1.5,
        "cam_y_m": z,
        "cam_z_m": z + 1.2,
    }
    for side, y in (("left", 0.5), ("right", -0.5)):
        cols.update(
            {
                f"lamp_{side}_x_m": tgt_x,
                f"lamp_{side}_y_m": z + 0.5 + y,
                f"lamp_{side}_z_m": z + 0.8,
            }
        )
    return SimpleNamespace(
        truth=cols, root="rec", lamps={"separation_m": 1.0, "diameter_m": 0.1, "height_m": 0.8}
    )


def test_a_long_recording_with_changing_speed_is_fitted_piecewise():
    # 20 s at 36 fps, the target's speed swinging by +-3 m/s with a 6 s period: far from one
    # constant acceleration, close to one over each half second.
    t = 100.0 + np.arange(720) / 36.0
    w = 2 * np.pi / 6.0
    ego_x, ego_v = 20.0 * (t - 100), np.full_like(t, 20.0)
    tgt_x = 15.0 + 20.0 * (t - 100) - 3.0 / w * np.cos(w * (t - 100))
    tgt_v = 20.0 + 3.0 * np.sin(w * (t - 100))
    ds = _reference(t, ego_x, ego_v, tgt_x, tgt_v, np.zeros(len(t), dtype=int))
    tj, cfg, segment_of, note = truth_from_samples(ds, list(ds.truth["frame_id"]), None)
    assert len(tj["tracks"]) >= 0.9 * 20 / SEGMENT_S
    assert "segment" in note and "paper preset" in note
    err = []
    for i, fid in enumerate(ds.truth["frame_id"]):
        seg = tj["tracks"][segment_of[fid]]
        x, v = motion_x(
            TrajectoryConfig(
                **{
                    k: seg["target"][k]
                    for k in ("start_x_m", "lateral_m", "speed_mps", "accel_mps2")
                }
            ),
            t[i],
        )
        err.append(x - tgt_x[i])
    assert np.max(np.abs(err)) < 0.005  # 5 mm; one quadratic over 20 s is metres off
    assert (
        cfg["camera"]["mount_forward_m"] == 1.5
        and abs(cfg["camera"]["mount_height_m"] - 1.2) < 1e-12
    )
    assert np.allclose(tj["lamp_offsets_target_m"], [[0, 0.5, 0.8], [0, -0.5, 0.8]])


def test_unknown_track_is_one_track_and_braking_is_exact():
    # track -1 (a recording that does not say) is one track; a target braking at 3 m/s^2 over
    # one segment is a constant-acceleration motion, fitted exactly from absolute times.
    t = 50.0 + np.arange(15) / 36.0
    tgt_v = 8.0 - 3.0 * (t - 50)
    tgt_x = 10 + 8.0 * (t - 50) - 1.5 * (t - 50) ** 2
    ds = _reference(t, np.zeros_like(t), np.zeros_like(t), tgt_x, tgt_v, np.full(len(t), -1))
    tj, _, segment_of, _ = truth_from_samples(ds, list(ds.truth["frame_id"]), None)
    assert len(tj["tracks"]) == 1 and tj["tracks"][0]["track"] == -1
    seg = tj["tracks"][0]["target"]
    assert abs(seg["accel_mps2"] + 3.0) < 1e-9
    x, v = motion_x(
        TrajectoryConfig(
            **{k: seg[k] for k in ("start_x_m", "lateral_m", "speed_mps", "accel_mps2")}
        ),
        t,
    )
    assert np.allclose(x, tgt_x, atol=1e-9) and np.allclose(v, tgt_v, atol=1e-9)


def test_braking_at_unix_times_keeps_its_precision_about_the_recording_origin():
    # The same braking at Unix-like stamps (a real reference's clock, 1.7e9 s): written from
    # t = 0 the motion's start_x would be ~a t^2 / 2 ~ 4e18 m, a position float64 holds only to
    # ~500 m. About the recording's time origin (diagnose.data.recording_time_origin) it is as
    # exact as at t = 50 s.
    from diagnose.data import recording_time_origin

    t = 1.7e9 + 0.37 + np.arange(15) / 36.0
    tau = t - t[0]
    tgt_v = 8.0 - 3.0 * tau
    tgt_x = 10 + 8.0 * tau - 1.5 * tau**2
    ds = _reference(t, np.zeros_like(t), np.zeros_like(t), tgt_x, tgt_v, np.zeros(len(t), int))
    ds.logs = {"frame_id": ds.truth["frame_id"], "t_frame_s": t}
    origin = recording_time_origin(ds, list(ds.truth["frame_id"]))
    assert origin == 1.7e9  # the whole second at or before the first stamp
    tj, _, _, _ = truth_from_samples(ds, list(ds.truth["frame_id"]), None, origin)
    seg = tj["tracks"][0]["target"]
    traj = TrajectoryConfig(
        **{k: seg[k] for k in ("start_x_m", "lateral_m", "speed_mps", "accel_mps2")}
    )
    x, v = motion_x(traj, t - origin)
    assert np.allclose(x, tgt_x, atol=1e-6) and np.allclose(v, tgt_v, atol=1e-6)
    # (from t = 0 the same fit is hundreds of metres off: what the origin is for)
    tj0, _, _, _ = truth_from_samples(ds, list(ds.truth["frame_id"]), None)
    seg0 = tj0["tracks"][0]["target"]
    x0, _ = motion_x(
        TrajectoryConfig(
            **{k: seg0[k] for k in ("start_x_m", "lateral_m", "speed_mps", "accel_mps2")}
        ),
        t,
    )
    assert np.max(np.abs(x0 - tgt_x)) > 1.0
    # renders start at 0: no origin, nothing changes
    ds.logs = {"frame_id": ds.truth["frame_id"], "t_frame_s": tau}
    ds.truth["t_true_s"] = tau
    assert recording_time_origin(ds, list(ds.truth["frame_id"])) == 0.0
