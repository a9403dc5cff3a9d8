"""The flicker search's linear forms (issue 28) against the direct forms they replace: grid_scan
against scan of every (frequency, drift) trial over every lamp, _local_frequencies against one
scan and parabola per track."""

import numpy as np

from effects.flicker_waveform import LampRows
from effects.periodogram import Phasors, grid_scan, scan
from effects.periodic_search import _local_frequencies


def _rows(seed=4, n_tracks=12, frames=6, n_rows=5, f_true=731.0, drift=0.2):
    """Tracks of `frames` frames ~1/36 s apart, 3 s apart from each other; two lamps a frame;
    the flux ratio a drifting cosine (one phase over the recording) plus noise."""
    rng = np.random.default_rng(seed)
    track = np.repeat(np.arange(n_tracks), 2 * frames)
    jitter = np.repeat(rng.uniform(-3e-3, 3e-3, n_tracks * frames), 2)
    t_lamp = track * 3.0 + np.tile(np.repeat(np.arange(frames) / 36.0, 2), n_tracks) + jitter
    t = t_lamp[:, None] + 3e-5 * np.arange(n_rows)[None]
    y = (
        1.0
        + 0.05 * np.cos(2 * np.pi * (f_true * t_lamp + 0.5 * drift * t_lamp**2))
        + 0.01 * rng.normal(size=len(track))
    )
    n = len(track)  # (W, t, exposure, y, w, track, vv, rv, sv)
    flat, zeros = np.full((n, n_rows), 1.0 / n_rows), np.zeros((n, n_rows))
    return LampRows(flat, t, np.full(n, 1e-3), y, np.full(n, 1e4), track, zeros, 0 * y, 1 + 0 * y)


def test_grid_scan_is_the_scan_of_every_trial():
    rows = _rows()
    ph = Phasors(rows, (600.0, 900.0))
    t_ref = float(np.average(rows.t_mean, weights=rows.w))
    one = np.zeros(len(rows.y), dtype=int)
    # a narrow window (no table point crossed: the same to rounding) and one across table
    # points (H's linear interpolation extended: within the table's 0.1 %)
    for fg, ag, tol in (
        (np.linspace(731.0, 731.1, 9), np.linspace(-0.05, 0.45, 11), 1e-9),
        (np.linspace(700.0, 760.0, 41), np.linspace(0.0, 0.4, 5), 3e-3),
    ):
        ff, aa = (x.ravel() for x in np.meshgrid(fg, ag, indexing="ij"))
        red, amp, s = scan(ph, rows, ff, aa, t_ref, one)
        red_g, amp_g, s_g = grid_scan(ph, rows, fg, ag, t_ref)
        np.testing.assert_allclose(s_g, s, rtol=1e-12)
        np.testing.assert_allclose(red_g, red, atol=tol * red.max())
        np.testing.assert_allclose(amp_g, amp, atol=tol * np.abs(amp).max())
    assert np.argmax(red_g) == np.argmax(red)


def test_local_frequencies_are_each_tracks_own_scan():
    rows = _rows(n_tracks=9)
    ph = Phasors(rows, (600.0, 900.0))
    t_ref = float(np.average(rows.t_mean, weights=rows.w))
    groups = np.unique(rows.track, return_inverse=True)[1]
    found, f_best, sigma = _local_frequencies(ph, rows, groups, 731.5, 4.0, t_ref)
    expected = []
    for k in range(groups.max() + 1):  # (one scan per track, its peak's parabola)
        sel = groups == k
        f = np.linspace(731.5 - 4.0, 731.5 + 4.0, 65)
        red = scan(
            ph.take(sel), rows.take(sel), f, np.zeros_like(f), t_ref, np.zeros(sel.sum(), int)
        )[0]
        i = int(np.argmax(red))
        if 0 < i < len(f) - 1 and red[i + 1] - 2 * red[i] + red[i - 1] < 0:
            c = red[i + 1] - 2 * red[i] + red[i - 1]
            h = f[1] - f[0]
            expected.append(
                (k, f[i] - 0.5 * (red[i + 1] - red[i - 1]) / c * h, np.sqrt(-2 * h**2 / c))
            )
    assert len(expected) >= 5
    assert list(found) == [k for k, _, _ in expected]
    np.testing.assert_allclose(f_best, [f for _, f, _ in expected], rtol=1e-10)
    np.testing.assert_allclose(sigma, [s for _, _, s in expected], rtol=1e-6)
