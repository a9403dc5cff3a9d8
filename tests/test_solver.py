"""The paper's linear least-squares solver and the track filters, on exact synthetic points."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from estimate.solver import capture_time_s, intrinsics, solve_position
from estimate.track import ego_displacement, group_tracks
from estimate.velocity import local_velocity
from frames.header import FrameMeta
from scenes.coordinates import R_world_camera

K = intrinsics(3500.0, 3500.0, 1800.0, 1200.0)  # the paper's camera


def _project(P, R, K):
    """Pinhole written out in the test: camera coords Pc = R^T P, u = fx Xc/Zc + cx."""
    Pc = P @ R
    return np.stack(
        [K[0, 0] * Pc[:, 0] / Pc[:, 2] + K[0, 2], K[1, 1] * Pc[:, 1] / Pc[:, 2] + K[1, 2]], axis=1
    )


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(3, 80),
    y=st.floats(-5, 5),
    z=st.floats(-1, 1),
    sep=st.floats(0.5, 2),
    yaw=st.floats(-10, 10),
    pitch=st.floats(-8, 8),
    roll=st.floats(-8, 8),
)
def test_noise_free_points_give_position_to_1e9(x, y, z, sep, yaw, pitch, roll):
    R = R_world_camera(yaw, pitch, roll)
    left = np.array([x, y + sep / 2, z])
    d = np.array([0.0, -sep, 0.0])
    uv = _project(np.stack([left, left + d]), R, K)
    sol = solve_position(uv, R, K, d)
    mid = left + d / 2
    assert np.linalg.norm(sol.mid - mid) <= 1e-9 * np.linalg.norm(mid)
    assert np.abs(sol.residual_px).max() < 1e-6


@settings(max_examples=40, deadline=None)
@given(v=st.floats(-30, 30), t1=st.floats(0, 0.1), t2=st.floats(0, 0.1), x=st.floats(5, 60))
def test_compensation_recovers_reference_position_exactly(v, t1, t2, x):
    """Each lamp imaged where it was at its own capture time; the compensated solve returns the
    positions at t_ref, the uncompensated one is off by v (t_capture - t_ref)."""
    R = R_world_camera(0, 0, 0)
    left_ref = np.array([x, 0.5, 0.0])
    d = np.array([0.0, -1.0, 0.0])
    vel = np.array([v, 0.0, 0.0])
    t_ref = 1.0
    pts = np.stack([left_ref + vel * t1, left_ref + d + vel * t2])
    uv = _project(pts, R, K)
    sol = solve_position(uv, R, K, d, np.array([t_ref + t1, t_ref + t2]), t_ref, vel)
    assert np.linalg.norm(sol.mid - (left_ref + d / 2)) < 1e-9 * x
    # Same capture time for both lamps: the uncompensated answer is where they were then.
    pts_same = np.stack([left_ref + vel * t1, left_ref + d + vel * t1])
    unc = solve_position(_project(pts_same, R, K), R, K, d)
    assert unc.mid[0] - (left_ref[0]) == pytest.approx(v * t1, abs=1e-8)


def test_capture_time_interpolates_the_header_timing():
    meta = FrameMeta(
        "x",
        0.0,
        10,
        100,
        1.0,
        1.0,
        5.0,
        50.0,
        "rolling",
        0.1,
        0.001,
        "T/H",
        "top_to_bottom",
        "first_row_start",
        0.002,
    )
    # Centroid v = 41.75 px is fractional row 41.25 (row i's centre is at i + 0.5).
    assert capture_time_s(41.75, meta.row_start_s(), 0.002) == pytest.approx(41.25e-3 + 1e-3)
    bu = FrameMeta(**{**meta.__dict__, "readout_direction": "bottom_to_top"})
    assert capture_time_s(41.75, bu.row_start_s(), 0.002) == pytest.approx(57.75e-3 + 1e-3)
    mid = FrameMeta(**{**meta.__dict__, "timestamp_ref": "mean_row_mid"})
    assert capture_time_s(41.75, mid.row_start_s(), 0.002) == pytest.approx(
        41.25e-3 - (99e-3 / 2 + 1e-3) + 1e-3
    )


def test_local_velocity_is_exact_for_lines_and_unbiased_for_constant_acceleration():
    t = np.arange(12) / 36.0
    assert np.allclose(local_velocity(t, 3.0 + 12.5 * t), 12.5)
    x = 2.0 + 10 * t + 0.5 * 4.0 * t**2
    v = local_velocity(t, x, window=7)
    inner = slice(3, 9)  # centred windows: no bias from acceleration
    assert np.allclose(v[inner], 10 + 4.0 * t[inner], atol=1e-9)
    assert np.isnan(local_velocity(t[:1], x[:1])).all()


def test_ego_displacement_trapezoid():
    t = np.array([0.0, 0.1, 0.2])
    assert np.allclose(ego_displacement(t, [10.0, 12.0, 14.0]), [0.0, 1.1, 2.4])


def test_group_tracks_by_column_and_by_time_gaps():
    g = group_tracks(
        ["a", "b", "c", "d"], [0.1, 0.0, 0.0, 0.2], track=[1, 1, 0, 1], frame_index=[1, 0, 0, 2]
    )
    assert g == [[2], [1, 0, 3]]
    t = [0.0, 0.03, 0.06, 1.0, 1.03]
    assert group_tracks(list("abcde"), t) == [[0, 1, 2], [3, 4]]


def test_batched_solve_recovers_every_frame_of_a_batch():
    # Several frames at once, each with its own attitude, intrinsics and motion: each frame's
    # lamps are projected by hand here and the batch gives back every left lamp.
    from estimate.solver import solve_left_lamp

    rng = np.random.default_rng(3)
    N = 5
    P1 = np.stack([rng.uniform(8, 40, N), rng.uniform(-3, 3, N), rng.uniform(-1, 1, N)], 1)
    Rs = np.stack([R_world_camera(*rng.uniform(-2, 2, 3)) for _ in range(N)])
    Ks = np.stack([intrinsics(f, f, 180.0, 120.0) for f in rng.uniform(300, 3500, N)])
    shift = np.zeros((N, 2, 3))
    shift[:, 1] = [0.0, -1.0, 0.0]
    shift[:, :, 0] += rng.uniform(-0.5, 0.5, (N, 2))  # motion between capture times
    uv = np.empty((N, 2, 2))
    for n in range(N):
        for lamp in range(2):
            Pc = Rs[n].T @ (P1[n] + shift[n, lamp])
            uv[n, lamp] = [
                Ks[n][0, 0] * Pc[0] / Pc[2] + Ks[n][0, 2],
                Ks[n][1, 1] * Pc[1] / Pc[2] + Ks[n][1, 2],
            ]
    got = solve_left_lamp(uv, Rs, Ks, shift)[0]
    assert np.allclose(got, P1, rtol=1e-9, atol=1e-9)
