"""The flicker search's cost (issue 28): the packed rows' gains are scenes.emission's on the
padded rows, the search's stages in threads give the results one after the other gives, and
Problem.evaluate's kept results are the ones it would compute again."""

from __future__ import annotations

import numpy as np
import pytest

from effects import flicker_waveform as fw
from effects import periodic_search as ps
from effects.frame_aliases import missing_folds


def _rows(n_lamps=48, n_rows=6, seed=5, flicker_hz=None):
    """Lamps of 1-6 weighted rows (the rest padding, weight 0; lamp 3 without weight), 10 us
    apart, a 1 ms exposure, in 6 tracks of frames 1/30 s apart; y flickering at flicker_hz
    (duty 0.3) where given, else noise about 1."""
    rng = np.random.default_rng(seed)
    W = rng.uniform(0.2, 1.0, (n_lamps, n_rows))
    for m in range(n_lamps):
        W[m, rng.integers(1, n_rows + 1) :] = 0.0
    W[3] = 0.0
    W[W.sum(-1) > 0] /= W[W.sum(-1) > 0].sum(-1, keepdims=True)
    track = np.repeat(np.arange(6), n_lamps // 6)
    frame = np.tile(np.repeat(np.arange(n_lamps // 12), 2), 6)
    t0 = track * 0.5 + frame / 30.0 + 1e-3 * (np.arange(n_lamps) % 2)
    t = t0[:, None] + 1e-5 * np.arange(n_rows)[None]
    exposure = np.full(n_lamps, 1e-3)
    rows = fw.LampRows(
        W=W,
        t=t,
        exposure=exposure,
        y=np.ones(n_lamps),
        w=np.full(n_lamps, 1.0 / 0.01**2),
        track=track,
        vv=np.arange(n_rows) - (n_rows - 1) / 2 + 0.0 * W,
        rv=rng.normal(0.0, 0.05, n_lamps),
        sv=np.full(n_lamps, 0.05),
    )
    if flicker_hz is not None:
        g = _padded_gains(rows, np.array([flicker_hz]), np.array([0.3]), np.array([0.2]), 0.0)
        rows.y = np.maximum((W * g[0]).sum(-1), 1e-3)
    rows.y = rows.y * np.exp(rng.normal(0.0, 0.01, n_lamps))
    return rows


def _padded_gains(rows, f, duty, phase, drift):
    """scenes.emission.lit_window's gains on every (lamp, row), padding included: (C, M, R)."""
    from scenes.emission import lit_window

    e = rows.exposure[:, None]
    ph = phase[:, None, None] if np.ndim(phase) == 1 else phase[..., None]
    return lit_window(
        rows.t - e / 2, e, f[:, None, None], duty[:, None, None], ph, np.reshape(drift, (-1, 1, 1))
    )[0]


@pytest.mark.parametrize("per_lamp_phase", [False, True])
def test_packed_gains_are_the_padded_rows_lit_window(per_lamp_phase):
    rows = _rows()
    rng = np.random.default_rng(1)
    C = 9
    f, duty = rng.uniform(80.0, 900.0, C), rng.uniform(0.05, 0.95, C)
    drift = rng.normal(0.0, 0.3, C)
    phase = rng.uniform(0, 1, (C, len(rows.y)) if per_lamp_phase else C)
    g = _padded_gains(rows, f, duty, phase, drift)
    G = np.maximum((rows.W * g).sum(-1), 1e-3)
    shift = (rows.W * rows.vv * g).sum(-1) / G - (rows.W * rows.vv).sum(-1)
    d, v = fw.lamp_misfit(rows, f, duty, phase, drift)
    np.testing.assert_allclose(d, np.log(rows.y) - np.log(G), rtol=0, atol=1e-12)
    np.testing.assert_allclose(v, (rows.rv - shift) / rows.sv, rtol=0, atol=1e-9)
    # the lamp without weight (lamp 3) has flux gain 0, floored as before
    assert np.all(d[:, 3] == np.log(rows.y[3]) - np.log(1e-3))
    # a trial alone gives its numbers of the chunk
    one = fw.lamp_misfit(rows, f[4], duty[4], phase[4], drift[4])
    np.testing.assert_array_equal(one[0], d[4])


def test_in_threads_keeps_the_order_and_raises():
    assert ps.in_threads([(pow, (2, k)) for k in range(7)]) == [2**k for k in range(7)]
    with pytest.raises(ZeroDivisionError):
        ps.in_threads([(pow, (2, 1)), (divmod, (1, 0))])


def test_search_stages_in_threads_are_the_sequential_ones(monkeypatch):
    rows = _rows(flicker_hz=430.0)
    floor, band = 0.01, (50.0, 1500.0)
    searched = ps.find_flicker(rows, floor, band)[0]
    # the true frequency is the search's best (the recording: 6 tracks over 2.7 s)
    assert abs(searched[0].freq_hz - 430.0) < 0.5
    best = {"freq_hz": searched[0].freq_hz, "drift_hz_per_s": 0.0, "duty": searched[0].duty}
    fps = ps.frame_rate_hz(rows.t_mean, rows.track)

    def run():
        pair = ps.in_threads(
            [(ps.find_flicker, (rows, floor, band)), (ps.find_flicker_tracks, (rows, floor, band))]
        )
        folds = missing_folds(rows, floor, band, best, fps, [best["freq_hz"]], False)
        return pair, folds

    monkeypatch.setenv("V2V_THREADS", "2")
    threaded = run()
    monkeypatch.setenv("V2V_THREADS", "1")
    sequential = run()
    assert repr(threaded) == repr(sequential)
    assert len(threaded[1]) >= 2  # (folds polished side by side)


@pytest.mark.slow
def test_kept_evaluations_are_the_ones_computed_again(tmp_path):
    from _datasets import render_small
    from diagnose.data import load
    from diagnose.fit import make_effect
    from diagnose.problem import Problem

    sets = ("sweep.ego_speeds_mps=[10]", "sweep.target_speeds_mps=[0]", "sweep.gaps_m=[10]")
    sets += ("sweep.lateral_offsets_m=[0]", "sweep.n_frames=3")
    prob = Problem(load(render_small(tmp_path / "ds", sets)))
    model = [make_effect("clock_offset", {"offset_s": 0.004})]
    first = prob.evaluate(model)
    again = prob.evaluate([make_effect("clock_offset", {"offset_s": 0.004})])  # (a new object)
    assert again["r"] is first["r"] and again is not first
    # the same numbers as a problem that kept nothing computes
    fresh = Problem(prob.obs, prob.noise)
    fresh.sig_uv, fresh.sig_pos = prob.sig_uv, prob.sig_pos
    np.testing.assert_array_equal(fresh.evaluate(model)["r"], first["r"])
    # other values, other sigmas, other measurements: computed anew
    assert (
        prob.evaluate([make_effect("clock_offset", {"offset_s": 0.005})])["chi2"] != first["chi2"]
    )
    prob.sig_uv = prob.sig_uv * 2.0
    halved = prob.evaluate(model)
    assert halved["r"] is not first["r"] and halved["chi2"] < first["chi2"]
    assert prob.with_obs(prob.obs).evaluate(model)["r"] is not halved["r"]
