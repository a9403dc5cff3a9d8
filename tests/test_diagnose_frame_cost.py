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


def _lamp_rows(n_lamps=60, n_rows=5, n_tracks=6, seed=2):
    """LampRows of lamps 30 us per row apart, 1 ms exposures, flux ratios and v-centroid
    misfits of a few percent and tenths of a pixel."""
    from effects.flicker_waveform import LampRows

    rng = np.random.default_rng(seed)
    W = rng.uniform(0.2, 1.0, (n_lamps, n_rows))
    W /= W.sum(-1, keepdims=True)
    t = np.sort(rng.uniform(0.0, 8.0, n_lamps))[:, None] + 3e-5 * np.arange(n_rows)
    return LampRows(
        W=W,
        t=t,
        exposure=np.full(n_lamps, 1e-3),
        y=rng.uniform(0.95, 1.05, n_lamps),
        w=rng.uniform(0.5, 2.0, n_lamps),
        track=np.repeat(np.arange(n_tracks), n_lamps // n_tracks),
        vv=np.arange(n_rows) - (n_rows - 1) / 2 + 0.0 * W,
        rv=rng.normal(0.0, 0.1, n_lamps),
        sv=np.full(n_lamps, 0.05),
    )


def test_exact_chi2_in_chunks_is_the_direct_sum(monkeypatch):
    # An independent computation: each trial alone, from scenes.emission.lit_window's gains.
    import effects.flicker_waveform as fw
    from scenes.emission import lit_window

    rows, floor = _lamp_rows(), 0.02
    rng = np.random.default_rng(4)
    f = rng.uniform(100.0, 900.0, 17)
    duty, phase, drift = rng.uniform(0.1, 0.9, 17), rng.uniform(0, 1, 17), rng.normal(0, 0.5, 17)
    want = []
    for c in range(17):
        e = rows.exposure[:, None]
        g = lit_window(rows.t - e / 2, e, f[c], duty[c], phase[c], drift[c])[0]
        G = np.maximum((rows.W * g).sum(-1), 1e-3)
        shift = (rows.W * rows.vv * g).sum(-1) / G - (rows.W * rows.vv).sum(-1)
        d = np.log(rows.y / G)
        d = d - np.sum(rows.w * d) / np.sum(rows.w)
        want.append(np.sum((d / floor) ** 2) + np.sum(((rows.rv - shift) / rows.sv) ** 2))
    np.testing.assert_allclose(fw.exact_chi2(rows, floor, f, duty, phase, drift), want, rtol=1e-9)
    whole = fw.exact_chi2(rows, floor, f, duty, phase, drift)
    monkeypatch.setattr(fw, "TRIAL_LAMPS", 2 * len(rows.y))  # 2 trials a chunk, 9 chunks
    assert len(fw.trial_chunks(17, len(rows.y))) == 9
    np.testing.assert_array_equal(fw.exact_chi2(rows, floor, f, duty, phase, drift), whole)


def test_profiled_phases_in_chunks_are_the_whole_grid_s(monkeypatch):
    import effects.flicker_waveform as fw

    rows, floor = _lamp_rows(), 0.02
    f, duty, drift = np.array([310.0, 455.5, 620.0]), np.array([0.3, 0.5, 0.7]), np.zeros(3)
    whole = fw.profile_phases(rows, floor, f, duty, drift)
    monkeypatch.setattr(fw, "TRIAL_LAMPS", 1)  # one trial a chunk
    parts = fw.profile_phases(rows, floor, f, duty, drift)
    np.testing.assert_array_equal(parts[0], whole[0])
    np.testing.assert_array_equal(parts[1], whole[1])


def test_phasor_table_is_the_direct_sum():
    from effects.periodogram import Phasors

    rows = _lamp_rows()
    ph = Phasors(rows, (50.0, 2000.0))
    for k in (0, 7, len(ph.H) // 2, len(ph.H) - 1):
        fk = ph.f0 + k * ph.step
        dt = rows.t - rows.t_mean[:, None]
        want = np.sum(rows.W * np.sinc(fk * 1e-3) * np.exp(2j * np.pi * fk * dt), axis=-1)
        np.testing.assert_allclose(ph.H[k], want, rtol=1e-12, atol=1e-14)
