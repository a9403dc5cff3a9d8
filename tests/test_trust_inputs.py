"""Small pure checks of issue 27's inputs: the frame rate the periodic searches share, and a
per-track lamp geometry (lamps.json "per_track", estimate.evaluate.lamps_of_track).

One frame rate for every periodic search (effects.periodic_search.frame_rate_hz): led_pwm's
alias set and the sinusoid search's frame-rate folds both take it. "No frame rate" (no track
with two frames) is None, not 0 or inf: last session a 0 from 1 / inf divided led_pwm's alias
kinds by zero on recordings of one frame per track. Expected values from the frames' own
instants, written here."""

import numpy as np
import pytest

from effects.flicker_waveform import LampRows
from effects.library.led_pwm import alias_set
from effects.periodic_search import frame_rate_hz

FPS = 36.0


def _rows(t_frames, track):
    """Two lamps per frame (a few rows apart: 3 us), one row each."""
    t = np.repeat(np.asarray(t_frames, dtype=float), 2) + np.tile([0.0, 3e-6], len(t_frames))
    n = t.size
    one = np.ones((n, 1))
    return LampRows(
        W=one,
        t=t[:, None],
        exposure=np.full(n, 1e-3),
        y=np.ones(n),
        w=np.ones(n),
        track=np.repeat(np.asarray(track), 2),
    )


def test_the_frame_rate_is_the_median_gap_within_a_track_and_none_without_two_frames():
    # two tracks of 5 frames, 40 s apart: the gap between tracks is not a frame period
    t = np.r_[np.arange(5) / FPS, 40.0 + np.arange(5) / FPS]
    track = np.r_[np.zeros(5, int), np.ones(5, int)]
    rows = _rows(t, track)
    assert frame_rate_hz(rows.t_mean, rows.track) == pytest.approx(FPS, rel=1e-3)  # (to 1 us)
    assert frame_rate_hz(t[::-1], track[::-1]) == pytest.approx(FPS, rel=1e-3)  # any order
    assert frame_rate_hz([0.0, 5.0, 9.0], [0, 1, 2]) is None  # one frame per track
    assert frame_rate_hz([], []) is None


def test_led_pwms_alias_set_names_frame_rate_folds_and_survives_one_frame_tracks():
    scored = [(10.0, "one", None, {"freq_hz": 400.0}, 1)]
    scored += [(11.0, "one", None, {"freq_hz": 400.0 + 2 * FPS}, 1)]
    scored += [(30.0, "one", None, {"freq_hz": 1234.5}, 1)]
    t = np.arange(10) / FPS
    folds = alias_set(scored, _rows(t, np.zeros(10, int)))
    assert [a["kind"] for a in folds] == ["+2 x fps", "minimum"]
    assert [a["ambiguous"] for a in folds] == [True, False]  # dchi2 1 and 20 (limit 4)
    alone = alias_set(scored, _rows([0.0, 7.0, 13.0], [0, 1, 2]))  # no frame rate
    assert [a["kind"] for a in alone] == ["minimum", "minimum"]


def test_a_bad_per_track_lamp_geometry_is_refused_naming_the_track(tmp_path):
    import json

    from estimate.evaluate import lamps_of_track
    from frames.dataset import open_dataset
    from frames.errors import DatasetError

    lamps = {"separation_m": 1.0, "height_m": 0.8, "per_track": {"3": {"separation_m": 1.6}}}
    assert lamps_of_track(lamps, {"track": 3.0}) == {"separation_m": 1.6, "height_m": 0.8}
    assert lamps_of_track(lamps, {"track": 2}) == {"separation_m": 1.0, "height_m": 0.8}
    assert lamps_of_track(lamps, None)["separation_m"] == 1.0
    bad = {"lamps": {"separation_m": 1.0, "per_track": {"3": {"separation_m": -1.6}}}}
    (tmp_path / "dataset.json").write_text(json.dumps(bad))
    with pytest.raises(DatasetError, match=r"lamps\.per_track.*\['3'\]"):
        open_dataset(tmp_path)
