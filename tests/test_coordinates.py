"""The frames of scenes/coordinates.py, checked against what their docstrings say."""

import math

import numpy as np
import pytest

from scenes.coordinates import R_world_camera, attitude_from_R


def _image(R, P):
    """Normalised image coordinates (x right, y down) of world point P seen from the origin."""
    Pc = R.T @ np.asarray(P, dtype=float)
    return Pc[0] / Pc[2], Pc[1] / Pc[2]


def test_level_camera_axes():
    R = R_world_camera(0.0, 0.0, 0.0)
    assert _image(R, [10, -1, 0]) == pytest.approx((0.1, 0.0))  # right of the road: +u
    assert _image(R, [10, 0, 1]) == pytest.approx((0.0, -0.1))  # above: -v (v is down)


@pytest.mark.parametrize("roll", [4.0, 10.0])
def test_positive_roll_turns_the_scene_counter_clockwise_on_screen(roll):
    # A horizontal pair of points ahead: the right one moves up the image, the left one down;
    # on screen (v down) the line from left to right turns counter-clockwise by the roll.
    R = R_world_camera(0.0, 0.0, roll)
    xl, yl = _image(R, [10, 1, 0])
    xr, yr = _image(R, [10, -1, 0])
    assert yr < 0 < yl
    assert math.degrees(math.atan2(-(yr - yl), xr - xl)) == pytest.approx(roll, abs=1e-9)


def test_positive_pitch_tilts_the_axis_up_and_yaw_turns_it_left():
    assert _image(R_world_camera(0.0, 5.0, 0.0), [10, 0, 0])[1] > 0  # the road ahead drops
    assert _image(R_world_camera(5.0, 0.0, 0.0), [10, 0, 0])[0] > 0  # straight ahead is right
    assert attitude_from_R(R_world_camera(3.0, -2.0, 1.5)) == pytest.approx((3.0, -2.0, 1.5))


def test_array_attitudes_are_one_matrix_per_element():
    # diagnose passes per-frame (and per-lamp) angles at once; each matrix is an orthonormal
    # rotation whose angles attitude_from_R (scalar closed form) gives back.
    yaw = np.array([0.0, 3.0, -7.5])
    pitch = np.array([[1.0], [-2.0]])
    R = R_world_camera(yaw, pitch, 1.5)
    assert R.shape == (2, 3, 3, 3)
    for i in range(2):
        for j in range(3):
            np.testing.assert_allclose(R[i, j] @ R[i, j].T, np.eye(3), atol=1e-12)
            assert attitude_from_R(R[i, j]) == pytest.approx((yaw[j], pitch[i, 0], 1.5))
