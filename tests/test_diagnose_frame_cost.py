"""The per-frame cost of an evaluation (issue 28): the shortcuts diagnose.predict, frame_model and
parallel take give the numbers of the general computation they replace."""

from __future__ import annotations

import platform

import numpy as np

from diagnose import parallel
from diagnose.frame_model import attitudes
from diagnose.predict import track_moments
from scenes.coordinates import R_world_camera


def _lamps(n=40, seed=3):
    """Lamps of 2-40 px radius moving up to 3000 px/s on a 30 us line time, 2 ms exposure."""
    rng = np.random.default_rng(seed)
    r = rng.uniform(2.0, 40.0, (n, 2))
    first = rng.normal(0.0, 1000.0, (3, n, 2))  # du/dt, dv/dt, dr/dt px/s
    return r, first, np.full((n, 2), 3e-5)


def test_first_order_picture_on_one_instant_is_the_general_quadrature():
    # predict's first-order picture: no exposure (exposure_s None: one instant) and a straight
    # track (higher None: no terms); the general quadrature with two coinciding instants and
    # zero 2nd/3rd derivatives is the same picture.
    r, first, lt = _lamps()
    fast = track_moments(r, first, None, lt, None)
    general = track_moments(r, first, np.zeros(first.shape + (2,)), lt, np.zeros_like(r))
    np.testing.assert_allclose(fast, general, rtol=1e-12, atol=1e-12)


def test_still_lamp_moments_are_the_disk_s():
    # No motion, no exposure: the image is the still disk, centred, with second moments r^2/4
    # per axis (the disk's closed form; continuous rows, no pixel 1/12).
    r, first, lt = _lamps()
    m = track_moments(r, np.zeros_like(first), None, lt, None)
    np.testing.assert_allclose(m[..., :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(m[..., 2], r**2 / 4, rtol=2e-3)
    np.testing.assert_allclose(m[..., 3], r**2 / 4, rtol=2e-3)


class _Angles:
    def __init__(self, yaw, pitch, roll):
        self.yaw_deg, self.pitch_deg, self.roll_deg = yaw, pitch, roll
        self.pitch_offsets_deg = []


def test_fixed_attitudes_are_shared_by_value_only():
    rng = np.random.default_rng(0)
    a = [rng.uniform(-3, 3, 50) for _ in range(3)]
    first = attitudes(_Angles(*(x.copy() for x in a)))
    again = attitudes(_Angles(*(x.copy() for x in a)))  # another model, the same angles
    assert again is first
    np.testing.assert_array_equal(first, R_world_camera(*a))
    moved = [a[0], a[1] + 1e-9, a[2]]  # a model that tilts the camera: its own matrices
    np.testing.assert_array_equal(attitudes(_Angles(*moved)), R_world_camera(*moved))
    assert not np.array_equal(attitudes(_Angles(*moved)), first)


def test_keeping_freed_memory_is_set_on_glibc_and_changes_no_number():
    x = np.random.default_rng(1).normal(size=(960, 2, 49))
    before = np.sqrt(np.abs(x)).sum(-1)
    assert parallel.keep_freed_memory() == (platform.libc_ver()[0] == "glibc")
    np.testing.assert_array_equal(np.sqrt(np.abs(x)).sum(-1), before)
